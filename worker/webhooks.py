"""Webhooks: when a job ends, POST its status to its ``callback_url``, signed, retried with backoff.

Each delivery attempt is a Celery task of its own (``abstand.deliver_webhook``) on a queue beside the
job's, ``<queue>.webhooks``, that every worker also consumes: Celery takes from its queues in turn, so a
callback waits for the next free pool child, not behind the whole backlog of jobs (measured: 30 s behind
100 queued jobs on the job queue itself). An attempt holds a child for at most ``webhook_timeout`` (plus a
little), and a retry is a new task with a countdown, not a sleep, so a slow or dead receiver never keeps
a worker from its next job for long. A task (acks_late) also survives a worker crash; a thread would not.
Every attempt (time, status code or error) is appended to ``<tenant>/jobs/<id>/webhook.json``, which the
job's status shows.

Not lost while the broker is down: an attempt the broker refuses is published again by a background
thread of the process once it is back (:class:`Resender`); if that process dies first, the job is still
in Redis's running set (its end could not be recorded either) and the watchdog that recovers it queues
the webhook (:func:`job_recovered`). So delivery is at least once; two copies of one attempt never run
at the same time (a claim in Redis), and a repeated attempt carries the same ``Abstand-Delivery``.

Where it connects: the URL's host is resolved and checked against the callback policy at every attempt
(:mod:`services.callbacks`), and the request goes to a checked address with the name as ``Host`` and TLS
server name, so the name is not resolved a second time between the check and the connection.

Signature: ``Abstand-Signature: t=<unix seconds>,v1=<hex HMAC-SHA256(secret, f"{t}." + raw body)>``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import threading
import time

from services import callbacks, jobs
from services.storage import StorageError

from . import metrics
from .state import LiveUnavailable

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
    enqueue(runtime.celery, manifest["tenant"], manifest["id"], 1, queue or runtime.settings.queue)


def job_recovered(runtime, manifest: dict, queue: str | None = None) -> bool:
    """Queue the first attempt of a finished job whose end Redis missed, unless it was attempted.

    The watchdog calls this for a job still marked running that has a manifest: its worker ended it
    while Redis was down (so the webhook may never have been queued) or died right after the manifest.
    Returns whether it queued one.
    """
    if not (manifest.get("spec") or {}).get("callback_url") or runtime.celery is None:
        return False
    try:
        record = jobs.read_webhook(runtime.store, manifest["tenant"], manifest["id"])
    except StorageError:
        record = None  # better twice than never: a repeated attempt is recognised by its delivery id
    if record is not None and (record["attempts"] or record["state"] != "pending"):
        return False
    log.warning("job %s ended while its end could not be recorded; queueing its webhook", manifest["id"])
    enqueue(runtime.celery, manifest["tenant"], manifest["id"], 1, queue or runtime.settings.queue)
    return True


def enqueue(app, tenant: str, job_id: str, attempt: int, queue: str, countdown: float = 0.0) -> None:
    """Publish attempt ``attempt``; if the broker refuses, the process's :class:`Resender` keeps trying."""
    try:
        app.send_task(TASK_NAME, args=[tenant, job_id, attempt, queue], queue=queue_for(queue),
                      countdown=countdown or None)
    except Exception as exc:  # noqa: BLE001 - kombu raises several types for an unreachable broker
        log.warning("job %s: webhook attempt %d not queued (%s); trying again in the background", job_id,
                    attempt, exc)
        RESENDER.add(app, [tenant, job_id, attempt, queue], time.time() + countdown)


class Resender:
    """Publishes, from a daemon thread, the webhook tasks the broker refused, once it takes them again.

    One per process (a forked pool child starts empty: threads do not survive a fork). The first try is
    after ``first`` seconds, then the wait doubles up to ``longest``.
    """

    def __init__(self, first: float = 0.5, longest: float = 5.0):
        self.first, self.longest = first, longest
        self.forget()

    def forget(self) -> None:
        """Start empty (in a forked child: the parent keeps its own items, lock and thread)."""
        self.lock = threading.Lock()
        self.pending: list[tuple] = []
        self.thread: threading.Thread | None = None

    def add(self, app, args: list, due: float) -> None:
        with self.lock:
            self.pending.append((app, args, due))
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
                app, args, due = item
                try:
                    app.send_task(TASK_NAME, args=args, queue=queue_for(args[3]),
                                  countdown=max(due - time.time(), 0) or None)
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


RESENDER = Resender()
os.register_at_fork(after_in_child=RESENDER.forget)


def register(app) -> None:
    settings = app.abstand.settings
    # Bounded: a receiver that hangs costs one pool child webhook_timeout seconds, then the task gives up.
    app.task(bind=True, name=TASK_NAME, acks_late=True, shared=False,
             soft_time_limit=_hold(settings) - 5, time_limit=_hold(settings))(deliver)


def _hold(settings) -> float:
    """The longest one attempt can take (its hard time limit, s)."""
    return settings.webhook_timeout * 2 + 10


def post(target: callbacks.Target, body: bytes, headers: dict, timeout: float, *, verify=True):
    """POST ``body`` to a checked target, connecting to its checked addresses only, in order.

    The host name goes in ``Host`` and, over https, as the TLS server name (SNI, and the name the
    certificate must carry). The next address is tried only when one cannot be connected to. No proxy
    from the environment (the checked address is the one connected to), no redirects.
    """
    import httpx

    headers = dict(headers, Host=target.host_header)
    extensions = {"sni_hostname": target.host} if target.scheme == "https" else {}
    deadline = time.monotonic() + timeout
    with httpx.Client(trust_env=False, verify=verify, follow_redirects=False, timeout=timeout) as client:
        for i, address in enumerate(target.addresses):
            try:
                return client.post(target.url_for(address), content=body, headers=headers, extensions=extensions)
            except (httpx.ConnectError, httpx.ConnectTimeout):
                if i == len(target.addresses) - 1 or time.monotonic() > deadline:
                    raise
    raise AssertionError("a checked target has at least one address")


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
    if not _claim(runtime, job_id, attempt):  # another copy of this attempt is running: look again later
        enqueue(self.app, tenant, job_id, attempt, queue, countdown=_hold(settings))
        return "deferred"
    status = jobs.status_from_manifest(manifest, store, settings.presign_expires,
                                       lambda name: f"/v1/jobs/{job_id}/artifacts/{name}")
    body = json.dumps(status, separators=(",", ":"), allow_nan=False).encode()
    timestamp = int(time.time())
    headers = {"Content-Type": "application/json", "User-Agent": "abstand-webhook/1",
               "Abstand-Event": f"job.{manifest['state']}", "Abstand-Delivery": f"{job_id}.{attempt}"}
    if settings.webhook_secret:
        headers["Abstand-Signature"] = sign(settings.webhook_secret, body, timestamp)
    entry = {"attempt": attempt, "at": jobs.now(), "status_code": None, "error": None}
    clock, refused = time.perf_counter(), False
    try:
        target = callbacks.check_callback_url(url, settings.callback_denied_networks,
                                              settings.callback_allowed_networks)
        response = post(target, body, headers, settings.webhook_timeout)
        entry["status_code"] = response.status_code
        if not 200 <= response.status_code < 300:
            entry["error"] = f"HTTP {response.status_code}"
    except callbacks.CallbackRefused as exc:  # the name points somewhere else now: no retry will help
        entry["error"], refused = f"refused: {exc}", True
    except callbacks.CallbackUnresolved as exc:
        entry["error"] = str(exc)
    except httpx.HTTPError as exc:
        entry["error"] = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    entry["duration"] = round(time.perf_counter() - clock, 4)
    record["attempts"].append(entry)
    record.pop("next_attempt_in", None)
    if entry["error"] is None:
        outcome = record["state"] = "delivered"
    elif refused or attempt >= settings.webhook_attempts:
        outcome = record["state"] = "failed"
    else:
        outcome, record["state"] = "retried", "retrying"
        delay = settings.webhook_backoff * 2 ** (attempt - 1)
        record["next_attempt_in"] = delay
    retry(jobs.write_json, store, jobs.webhook_key(tenant, job_id), record)
    metrics.count(runtime.live, "abstand_webhook_deliveries_total", outcome=outcome)
    if outcome == "retried":
        enqueue(self.app, tenant, job_id, attempt + 1, queue, countdown=delay)
    return outcome


def _claim(runtime, job_id: str, attempt: int) -> bool:
    """Take attempt ``attempt`` for this task for as long as an attempt can last; True without Redis."""
    try:
        return runtime.live.claim_recovery(f"webhook:{job_id}.{attempt}", _hold(runtime.settings))
    except LiveUnavailable:
        return True
