"""What a worker process and the API hold besides Celery: settings, the store, the live state, a producer,
and (for a worker) the caches its comparisons share."""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING

from services.jobs.live import LiveState, open_live
from services.jobs.producer import Producer
from services.jobs.settings import Settings
from services.jobs.storage import Storage, open_storage

if TYPE_CHECKING:
    from services.jobs.index import Index
    from services.pipeline import Caches


class Runtime:
    """The service's objects for one process, made on first use from ``settings``.

    ``producer`` sends tasks (the API's is send-only; a worker's publishes through its own Celery app).
    ``caches`` are made only where comparisons run: importing them loads the distance engine.
    """

    def __init__(self, settings: Settings, producer: Producer | None = None):
        self.settings = settings
        self._producer = producer

    @cached_property
    def store(self) -> Storage:
        return open_storage(self.settings.storage_url, self.settings)

    @cached_property
    def live(self) -> LiveState:
        return open_live(self.settings.live_url, self.settings.record_ttl)

    @cached_property
    def index(self) -> Index:
        """The results index (:mod:`services.jobs.index`), its schema brought up to date on first use."""
        from services.jobs.index import open_index
        from services.jobs.index.database import default_url

        return open_index(self.settings.database_url or default_url(self.settings.storage_url))

    def forget_inherited(self) -> None:
        """Drop the clients a forked child inherited from its parent, so it makes its own on first use.

        A pool child forked after its parent's watchdog opened the store and the index would otherwise
        share the parent's sockets (two processes reading one HTTP keep-alive connection take each other's
        answers) and its SQLite connections (SQLite forbids using a connection across fork). The parent's
        connections are left open for the parent: ``dispose(close=False)`` only forgets them here.
        """
        index = self.__dict__.pop("index", None)
        if index is not None:
            index.engine.dispose(close=False)
        for name in ("store", "live"):
            self.__dict__.pop(name, None)

    @property
    def producer(self) -> Producer:
        if self._producer is None:
            self._producer = Producer.connect(self.settings)
        return self._producer

    @cached_property
    def caches(self) -> Caches:
        from services.distance.index import IndexCache
        from services.pipeline import Caches
        from services.surface.load import SurfaceCache

        return Caches(SurfaceCache(self.settings.surface_cache_bytes), IndexCache())
