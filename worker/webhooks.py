"""The webhook task: one delivery attempt of a job's callback (:func:`services.jobs.webhooks.deliver`)."""

from __future__ import annotations

from celery import Celery, Task

from services.jobs import webhooks
from services.jobs.producer import DELIVER_WEBHOOK


def register(app: Celery) -> None:
    # Bounded: a receiver that hangs costs one pool child webhook_timeout seconds, then the task gives up.
    limit = webhooks.hold(app.abstand.settings)
    app.task(bind=True, name=DELIVER_WEBHOOK, acks_late=True, shared=False, soft_time_limit=limit - 5,
             time_limit=limit)(deliver_webhook)


def deliver_webhook(self: Task, tenant: str, job_id: str, attempt: int, queue: str, event: str = webhooks.JOB) -> str:
    return webhooks.deliver(self.app.abstand, tenant, job_id, attempt, queue, event)
