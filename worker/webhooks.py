"""Webhooks: when a job ends, POST its status to its ``callback_url``, signed, retried with backoff.

Each delivery attempt is a Celery task of its own (``abstand.deliver_webhook``) on a queue beside the
job's, ``<queue>.webhooks``, that every worker also consumes: Celery takes from its queues in turn, so a
callback waits for the next free pool child, not behind the whole backlog of jobs (measured: 30 s behind
100 queued jobs on the job queue itself). An attempt holds a child for at most ``webhook_timeout`` (plus a
little), and a retry is a new task with a countdown, not a sleep, so a slow or dead receiver never keeps
a worker from its next job for long. A task (acks_late) also survives a worker crash; a thread would not. Every attempt (time, status
code or error) is appended to ``<tenant>/jobs/<id>/webhook.json``, which the job's status shows.

Signature: ``Abstand-Signature: t=<unix seconds>,v1=<hex HMAC-SHA256(secret, f"{t}." + raw body)>``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import time

from services import jobs

from . import metrics

log = logging.getLogger("abstand.webhooks")
TASK_NAME = "abstand.deliver_webhook"


def sign(secret: str, body: bytes, timestamp: int) -> str:
    """The ``Abstand-Signature`` header value for ``body`` sent at ``timestamp`` (unix seconds)."""
    mac = hmac.new(secret.encode(), f"{timestamp}.".encode() + body, hashlib.sha256).hexdigest()
    return f"t={timestamp},v1={mac}"


def queue_for(queue: str) -> str:
    """The webhook queue beside job queue ``queue``."""
    return f"{queue}.webhooks"


def job_ended(runtime, manifest: dict, queue: str | None = None) -> None:
    """Everything that follows a terminal state: count it, and queue its webhook if it has one."""
    metrics.job_ended(runtime.live, manifest)
    if not (manifest.get("spec") or {}).get("callback_url") or runtime.celery is None:
        return
    queue = queue or runtime.settings.queue
    try:
        runtime.celery.send_task(TASK_NAME, args=[manifest["tenant"], manifest["id"], 1, queue],
                                 queue=queue_for(queue))
    except Exception as exc:  # noqa: BLE001 - the broker is down; the job itself is done and recorded
        log.warning("job %s: webhook not queued: %s", manifest["id"], exc)


def register(app) -> None:
    settings = app.abstand.settings
    # Bounded: a receiver that hangs costs one pool child webhook_timeout seconds, then the task gives up.
    app.task(bind=True, name=TASK_NAME, acks_late=True, shared=False,
             soft_time_limit=settings.webhook_timeout * 2 + 5, time_limit=settings.webhook_timeout * 2 + 10)(deliver)


def deliver(self, tenant: str, job_id: str, attempt: int, queue: str) -> str:
    """Attempt ``attempt`` of the job's webhook; queue the next one with a doubled delay if it fails."""
    import httpx

    runtime = self.app.abstand
    settings, store = runtime.settings, runtime.store
    retry = jobs.Retrying(settings.storage_attempts, settings.storage_backoff)
    manifest = retry(jobs.read_manifest, store, tenant, job_id)
    url = ((manifest or {}).get("spec") or {}).get("callback_url")
    if not url:
        return "no callback"
    record = retry(jobs.read_webhook, store, tenant, job_id) or {"url": url, "state": "pending", "attempts": []}
    if record["state"] in ("delivered", "failed") or any(a["attempt"] >= attempt for a in record["attempts"]):
        return "already attempted"  # a redelivered message: never call the receiver twice for one attempt
    status = jobs.status_from_manifest(manifest, store, settings.presign_expires,
                                       lambda name: f"/v1/jobs/{job_id}/artifacts/{name}")
    body = json.dumps(status, separators=(",", ":"), allow_nan=False).encode()
    timestamp = int(time.time())
    headers = {"Content-Type": "application/json", "User-Agent": "abstand-webhook/1",
               "Abstand-Event": f"job.{manifest['state']}", "Abstand-Delivery": f"{job_id}.{attempt}"}
    if settings.webhook_secret:
        headers["Abstand-Signature"] = sign(settings.webhook_secret, body, timestamp)
    entry = {"attempt": attempt, "at": jobs.now(), "status_code": None, "error": None}
    clock = time.perf_counter()
    try:
        response = httpx.post(url, content=body, headers=headers, timeout=settings.webhook_timeout,
                              follow_redirects=False)
        entry["status_code"] = response.status_code
        if not 200 <= response.status_code < 300:
            entry["error"] = f"HTTP {response.status_code}"
    except httpx.HTTPError as exc:
        entry["error"] = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    entry["duration"] = round(time.perf_counter() - clock, 4)
    record["attempts"].append(entry)
    record.pop("next_attempt_in", None)
    if entry["error"] is None:
        outcome = record["state"] = "delivered"
    elif attempt >= settings.webhook_attempts:
        outcome = record["state"] = "failed"
    else:
        outcome, record["state"] = "retried", "retrying"
        delay = settings.webhook_backoff * 2 ** (attempt - 1)
        record["next_attempt_in"] = delay
    retry(jobs.write_json, store, jobs.webhook_key(tenant, job_id), record)
    metrics.count(runtime.live, "abstand_webhook_deliveries_total", outcome=outcome)
    if outcome == "retried":
        self.app.send_task(TASK_NAME, args=[tenant, job_id, attempt + 1, queue], queue=queue_for(queue),
                           countdown=delay)
    return outcome
