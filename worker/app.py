"""The Celery application of the workers: its tasks, its runtime, and ``abstand worker``."""

from __future__ import annotations

import logging

from celery import Celery

from services.jobs.producer import Producer, celery_config, webhook_queue
from services.jobs.runtime import Runtime
from services.jobs.settings import Settings, get_settings

log = logging.getLogger("abstand.worker")


def make_celery(settings: Settings) -> Celery:
    """A Celery app configured from ``settings`` with every task bound; ``app.abstand`` is its :class:`Runtime`."""
    app = Celery("abstand", set_as_current=False)
    app.conf.update(celery_config(settings))
    app.abstand = Runtime(settings, Producer(app))  # a worker queues helpers and webhooks through its own app
    from . import split, tasks, webhooks

    tasks.register(app)
    split.register(app)
    webhooks.register(app)
    return app


def warm_up() -> None:
    """Compile every kernel a job calls and import the exporters (matplotlib and co.)
    once in the parent, so every forked pool child starts warm: a fresh child's first job with exports
    otherwise spends seconds importing, inside its time limit."""
    import numba

    # The children are forked after these kernels ran here. numba's GNU OpenMP layer kills a forked child
    # (it is what numba picks when a library bundling an old TBB, e.g. pymeshlab or open3d, loaded first).
    numba.config.THREADING_LAYER = "forksafe"
    try:
        from services.picture import export  # noqa: F401
        from services.picture.report.pdf import pdf_writer_missing

        pdf_writer_missing()  # imports WeasyPrint (seconds): the report's PDF writer
        from services.pipeline import warm_up_kernels

        warm_up_kernels()
    except Exception:  # warming is an optimisation; a broken engine shows in the first job instead
        log.warning("could not warm up the compiled kernels and exporters", exc_info=True)


def run_worker(concurrency: int | None = None) -> None:
    """``abstand worker``: consume jobs from ``ABSTAND_BROKER_URL`` with ``concurrency`` pool children."""
    from services.logs import configure_logging, stacks_on_signal

    configure_logging()
    stacks_on_signal()
    settings = get_settings()
    app = make_celery(settings)
    warm_up()
    queues = f"{settings.queue},{webhook_queue(settings.queue)}"  # jobs, and the webhooks of jobs that ended
    argv = ["worker", "--loglevel=INFO", "-Q", queues, "--pool=prefork", "--without-gossip",
            "--without-mingle"]
    if concurrency:
        argv.append(f"--concurrency={concurrency}")
    app.worker_main(argv)
