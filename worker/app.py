"""The Celery application: configuration from :mod:`services.settings`, and ``abstand worker``."""

from __future__ import annotations

import logging
from functools import cached_property

from celery import Celery

from services.settings import Settings, get_settings
from services.storage import open_storage

from .state import open_live

log = logging.getLogger("abstand.worker")
TASK_NAME = "abstand.run_job"


class Runtime:
    """What a task and the API need besides Celery: settings, the store and the live state."""

    def __init__(self, settings: Settings):
        from services.load import set_cache_budget

        self.settings = settings
        set_cache_budget(settings.surface_cache_bytes)
        self.celery = None  # the Celery app, to queue webhook deliveries from anywhere a job ends

    @cached_property
    def store(self):
        return open_storage(self.settings.storage_url, self.settings)

    @cached_property
    def live(self):
        return open_live(self.settings.live_url, self.settings.record_ttl)


def make_celery(settings: Settings) -> Celery:
    """A Celery app configured from ``settings``; ``app.abstand`` is its :class:`Runtime`."""
    app = Celery("abstand", set_as_current=False)
    memory = settings.broker_url.startswith("memory://")
    # Redis redelivers an unacked message once the visibility timeout passes, even while its task runs:
    # it must exceed the hard time limit, and Celery reads it from all three of these places.
    transport = {"visibility_timeout": settings.visibility_timeout}
    if memory:
        transport = {"polling_interval": 0.01}
    app.conf.update(
        broker_url=settings.broker_url,
        broker_transport_options=transport,
        result_backend_transport_options=dict(transport),
        visibility_timeout=settings.visibility_timeout,
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=3,
        broker_connection_max_retries=None,  # the worker waits for Redis to come back
        task_default_queue=settings.queue,
        task_ignore_result=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_acks_on_failure_or_timeout=True,
        task_soft_time_limit=settings.soft_time_limit,
        task_time_limit=settings.hard_time_limit,
        task_publish_retry=True,
        # A submit while Redis is down must fail fast (the API answers 503), not hang.
        task_publish_retry_policy={"max_retries": 1, "interval_start": 0, "interval_step": 0.5},
        # A job that loses Redis keeps running: its manifest is the record, and the copy Redis hands out
        # again after the visibility timeout is skipped because that manifest exists.
        worker_cancel_long_running_tasks_on_connection_loss=False,
        worker_prefetch_multiplier=1,  # one job per child at a time; the others stay in the queue
        worker_proc_alive_timeout=60,
        worker_send_task_events=False,
        worker_hijack_root_logger=False,
        task_serializer="json",
        accept_content=["json"],
    )
    app.abstand = Runtime(settings)
    app.abstand.celery = app
    from . import split, tasks, webhooks

    tasks.register(app)
    split.register(app)
    webhooks.register(app)
    return app


def warm_up() -> None:
    """Compile the distance, sampling and preview kernels and import the exporters (matplotlib and co.)
    once in the parent, so every forked pool child starts warm: a fresh child's first job with exports
    otherwise spends seconds importing, inside its time limit."""
    import numba

    # The children are forked after these kernels ran here. numba's GNU OpenMP layer kills a forked child
    # (it is what numba picks when a library bundling an old TBB, e.g. pymeshlab or open3d, loaded first).
    numba.config.THREADING_LAYER = "forksafe"
    try:
        from services import export  # noqa: F401
        from services.distance import warm_up as warm_up_engine
        from services.raster import warm_up as warm_up_raster
        from services.sampling import warm_up as warm_up_sampling

        warm_up_engine()
        warm_up_sampling()
        warm_up_raster()
    except Exception:  # warming is an optimisation; a broken engine shows in the first job instead
        log.warning("could not warm up the compiled kernels and exporters", exc_info=True)


def run_worker(concurrency: int | None = None) -> None:
    """``abstand worker``: consume jobs from ``ABSTAND_BROKER_URL`` with ``concurrency`` pool children."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings = get_settings()
    app = make_celery(settings)
    warm_up()
    from .webhooks import queue_for

    queues = f"{settings.queue},{queue_for(settings.queue)}"  # jobs, and the webhooks of jobs that ended
    argv = ["worker", "--loglevel=INFO", "-Q", queues, "--pool=prefork", "--without-gossip",
            "--without-mingle"]
    if concurrency:
        argv.append(f"--concurrency={concurrency}")
    app.worker_main(argv)
