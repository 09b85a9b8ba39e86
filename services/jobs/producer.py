"""Sending work to the workers: the Celery configuration both sides share, the task names and queues, and
:class:`Producer`, a send-only client that the API uses (it never loads a task's code, nor the engine).
"""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any

from services.jobs.settings import Settings

log = logging.getLogger("abstand.producer")
RUN_JOB = "abstand.run_job"
HELP_JOB = "abstand.help_job"
DELIVER_WEBHOOK = "abstand.deliver_webhook"


def webhook_queue(queue: str) -> str:
    """The webhook queue beside job queue ``queue`` (every worker consumes both)."""
    return f"{queue}.webhooks"


def celery_config(settings: Settings) -> dict[str, Any]:
    """Celery settings for ``settings``: the same for the workers' app and the API's producer."""
    memory = settings.broker_url.startswith("memory://")
    # Redis redelivers an unacked message once the visibility timeout passes, even while its task runs:
    # it must exceed the hard time limit, and Celery reads it from all three of these places.
    transport: dict[str, Any] = {"visibility_timeout": settings.visibility_timeout}
    if memory:
        transport = {"polling_interval": 0.01}
    return dict(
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


class Producer:
    """Publishes job, helper and webhook tasks by name through ``celery_app`` (whose tasks it never runs).

    Webhook tasks the broker refuses are kept and published again from a daemon thread once it takes
    them (:class:`Resender`); a job the broker refuses raises, so that the API can answer 503.
    """

    def __init__(self, celery_app: Any):
        self.celery = celery_app
        self.resender = Resender(self._publish_webhook)

    @classmethod
    def connect(cls, settings: Settings) -> Producer:
        """A send-only Celery app for ``settings``: no task is registered in it."""
        from celery import Celery

        app = Celery("abstand-producer", set_as_current=False)
        app.conf.update(celery_config(settings))
        return cls(app)

    def send_job(self, job: dict, queue: str) -> None:
        self.celery.send_task(RUN_JOB, args=[job], task_id=job["id"], queue=queue)

    def send_helper(self, job: dict, queue: str) -> None:
        self.celery.send_task(HELP_JOB, args=[job], queue=queue)

    def send_webhook(self, args: list, countdown: float = 0.0) -> None:
        """Publish webhook attempt ``args = [tenant, job_id, attempt, queue]`` (and the event, for a
        ``trend.alarm``); keep it if the broker refuses."""
        try:
            self._publish_webhook(args, countdown)
        except Exception as exc:  # noqa: BLE001 - kombu raises several types for an unreachable broker
            log.warning("job %s: webhook attempt %d not queued (%s); trying again in the background", args[1],
                        args[2], exc)
            self.resender.add(args, time.time() + countdown)

    def _publish_webhook(self, args: list, countdown: float) -> None:
        self.celery.send_task(DELIVER_WEBHOOK, args=args, queue=webhook_queue(args[3]), countdown=countdown or None)

    def check(self) -> None:
        """Raise if the broker cannot be reached within a couple of seconds."""
        with self.celery.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=2)


class Resender:
    """Publishes, from a daemon thread, the webhook tasks the broker refused, once it takes them again.

    A forked child starts empty (threads do not survive a fork). The first try is after ``first``
    seconds, then the wait doubles up to ``longest``.
    """

    def __init__(self, publish: Callable[[list, float], None], first: float = 0.5, longest: float = 5.0):
        self.publish = publish
        self.first, self.longest = first, longest
        self.forget()
        alive = weakref.ref(self)

        def after_fork() -> None:
            resender = alive()
            if resender is not None:
                resender.forget()

        os.register_at_fork(after_in_child=after_fork)

    def forget(self) -> None:
        """Start empty (in a forked child: the parent keeps its own items, lock and thread)."""
        self.lock = threading.Lock()
        self.pending: list[tuple[list, float]] = []
        self.thread: threading.Thread | None = None

    def add(self, args: list, due: float) -> None:
        with self.lock:
            self.pending.append((args, due))
            if self.thread is None:
                self.thread = threading.Thread(target=self._run, daemon=True, name="abstand-webhook-resender")
                self.thread.start()

    def _run(self) -> None:
        wait = self.first
        while True:
            time.sleep(wait)
            with self.lock:
                items = list(self.pending)
            for item in items:
                args, due = item
                try:
                    self.publish(args, max(due - time.time(), 0))
                except Exception as exc:  # noqa: BLE001 - still down: wait longer, keep the order
                    log.info("webhook attempts still not queued: %s", exc)
                    break
                log.warning("job %s: webhook attempt %d queued after all", args[1], args[2])
                with self.lock:
                    self.pending.remove(item)
            with self.lock:
                if not self.pending:
                    self.thread = None
                    return
            wait = min(wait * 2, self.longest)
