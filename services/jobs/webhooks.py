"""Webhooks: when a job ends, POST its status to its ``callback_url``, signed, retried with backoff; a
succeeded job's once its exports are stored or failed (so its receiver finds every artifact listed).

Each delivery attempt is a task of its own (``abstand.deliver_webhook``, run by ``worker/``) on a queue
beside the job's, ``<queue>.webhooks``, that every worker also consumes: Celery takes from its queues in
turn, so a callback waits for the next free pool child, not behind the whole backlog of jobs (see
bench/README.md). An attempt holds a child for at most ``webhook_timeout`` (plus a little), and a retry
is a new task with a countdown, not a sleep, so a slow or dead receiver never keeps a worker from its
next job for long. A task (acks_late) also survives a worker crash; a thread would not. Every attempt
(time, status code or error) is appended to ``<tenant>/jobs/<id>/webhook.json``, which the job's status
shows.

Not lost while the broker is down: an attempt the broker refuses is published again by a background
thread of the process once it is back (:class:`services.jobs.producer.Resender`); if that process dies
first, the job is still in Redis's running set (its end could not be recorded either) and the watchdog
that recovers it queues the webhook (:func:`job_recovered`). So delivery is at least once; two copies of
one attempt never run at the same time (a claim in Redis), and a repeated attempt carries the same
``Abstand-Delivery``.

Where it connects: the URL's host is resolved and checked against the callback policy at every attempt
(:mod:`services.jobs.callbacks`), and the request goes to a checked address with the name as ``Host`` and TLS
server name, so the name is not resolved a second time between the check and the connection.

Events: a job's callback gets the job's end (``job.<state>``) unless its spec's ``callback_events``
leaves it out, and ``trend.alarm`` only if it lists it: a succeeded job whose point violates a Western
Electric rule on a label's control chart (:func:`trend_alarm`). An alarm is its own delivery (its
record ``alarm.json`` holds the body it found, so every attempt sends the same; ``Abstand-Delivery``
``<id>.alarm.<attempt>``), signed and retried as the job's own; the task names it as its fifth argument.

Signature: ``Abstand-Signature: t=<unix seconds>,v2=<hex HMAC-SHA256(secret, f"{t}\\n{delivery}\\n{event}\\n"
+ raw body)>`` over the ``Abstand-Delivery`` and ``Abstand-Event`` headers too (:mod:`services.jobs.signature`;
receivers check it with ``services.jobs.verify_webhook``).
"""

from __future__ import annotations

import json
import logging
import time
from typing import TYPE_CHECKING

from services import jobs
from services.errors import CallbackRefused, CallbackUnresolved, LiveUnavailable, StorageError
from services.jobs import callbacks, metrics, trends
from services.jobs.index import writes as index_writes
from services.jobs.settings import Settings
from services.jobs.signature import sign_webhook
from services.jobs.spec import alarm_key, subscribed

if TYPE_CHECKING:
    from services.jobs.runtime import Runtime

log = logging.getLogger("abstand.webhooks")
ALARM = "trend.alarm"
JOB = "job"  # the job's own end (job.<state>): the event of a webhook task that names none


def job_ended(runtime: Runtime, manifest: dict, queue: str | None = None) -> None:
    """Everything that follows a terminal state: count it, index it, queue its webhook if its callback
    gets the job's end, and its trend.alarm if its callback opted in and its point violates a rule."""
    metrics.job_ended(runtime.live, manifest)
    index_writes.ended(runtime, manifest)
    spec = manifest.get("spec") or {}
    queue = queue or runtime.settings.queue
    # a job whose exports are being written gets its webhook when they end (exports_ended): its receiver
    # finds every artifact listed; the trend alarm is the numbers' and goes now
    if subscribed(spec, f"job.{manifest['state']}") and not jobs.exports_writing(manifest):
        runtime.producer.send_webhook([manifest["tenant"], manifest["id"], 1, queue])
    if subscribed(spec, ALARM) and manifest["state"] == "succeeded":
        trend_alarm(runtime, manifest, queue)


def exports_ended(runtime: Runtime, manifest: dict, queue: str | None = None) -> None:
    """A succeeded job's exports stored or failed (its manifest rewritten): its index row again (the
    artifacts' bytes), and the job's webhook (``job.succeeded``, carrying ``exports``) if its callback
    gets it."""
    metrics.exports_ended(runtime.live, manifest)
    index_writes.ended(runtime, manifest)
    if subscribed(manifest.get("spec") or {}, f"job.{manifest['state']}"):
        runtime.producer.send_webhook([manifest["tenant"], manifest["id"], 1, queue or runtime.settings.queue])


def trend_alarm(runtime: Runtime, manifest: dict, queue: str) -> bool:
    """Judge the job's point on its labels' control charts (:func:`services.jobs.trends.alarms`, the keys
    of ``ABSTAND_TREND_LABELS``); if it violates a rule, write ``alarm.json`` (what was found: the body
    every attempt sends) and queue its first attempt. Returns whether it did. The index unreachable or
    the store refusing: logged, no alarm (the job's own end is recorded already)."""
    from sqlalchemy.exc import SQLAlchemyError

    tenant, job_id = manifest["tenant"], manifest["id"]
    keys = [key.strip() for key in runtime.settings.trend_labels.split(",") if key.strip()]
    try:
        found = trends.alarms(runtime.index, tenant, job_id, manifest.get("labels") or {}, keys)
    except SQLAlchemyError as exc:
        log.warning("job %s: its trends not judged (the results index failed): %s", job_id,
                    " ".join(str(exc).split())[:300])
        return False
    if not found:
        return False
    body = {"event": ALARM, "job_id": job_id, "created_at": manifest.get("created_at"),
            "labels": manifest.get("labels") or {}, "alarms": found}
    record = {"url": manifest["spec"]["callback_url"], "state": "pending", "attempts": [], "body": body}
    try:
        jobs.Retrying.from_settings(runtime.settings)(jobs.write_json, runtime.store, alarm_key(tenant, job_id),
                                                      record)
    except StorageError as exc:
        log.warning("job %s: its trend alarm not recorded, so not sent: %s", job_id, exc)
        return False
    runtime.producer.send_webhook([tenant, job_id, 1, queue, ALARM])
    return True


def job_recovered(runtime: Runtime, manifest: dict, queue: str | None = None) -> bool:
    """Queue the first attempt of a finished job whose end Redis missed, unless it was attempted.

    The watchdog calls this for a job still marked running that has a manifest: its worker ended it
    while Redis was down (so the webhook may never have been queued) or died right after the manifest.
    Returns whether it queued one.
    """
    index_writes.ended(runtime, manifest)
    if not subscribed(manifest.get("spec") or {}, f"job.{manifest['state']}") or jobs.exports_writing(manifest):
        return False  # not wanted; or sent when its exports end
    try:
        record = jobs.read_webhook(runtime.store, manifest["tenant"], manifest["id"])
    except StorageError:
        record = None  # better twice than never: a repeated attempt is recognised by its delivery id
    if record is not None and (record["attempts"] or record["state"] != "pending"):
        return False
    log.warning("job %s ended while its end could not be recorded; queueing its webhook", manifest["id"])
    runtime.producer.send_webhook([manifest["tenant"], manifest["id"], 1, queue or runtime.settings.queue])
    return True


def hold(settings: Settings) -> float:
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


def deliver(runtime: Runtime, tenant: str, job_id: str, attempt: int, queue: str, event: str = JOB) -> str:
    """Attempt ``attempt`` of the job's webhook (``event``: :data:`JOB`, the job's end, or :data:`ALARM`);
    queue the next one with a doubled delay if it fails."""
    import httpx

    settings, store = runtime.settings, runtime.store
    retry = jobs.Retrying.from_settings(settings)
    manifest = retry(jobs.read_manifest, store, tenant, job_id)
    url = ((manifest or {}).get("spec") or {}).get("callback_url")
    if not url:
        return "no callback"
    alarm = event == ALARM
    key = alarm_key(tenant, job_id) if alarm else jobs.webhook_key(tenant, job_id)
    record = retry(_read_record, store, key) if alarm else retry(jobs.read_webhook, store, tenant, job_id)
    if record is None:
        if alarm:
            return "no alarm"
        record = {"url": url, "state": "pending", "attempts": []}
    if record["state"] in ("delivered", "failed") or any(a["attempt"] >= attempt for a in record["attempts"]):
        return "already attempted"  # a redelivered message: never call the receiver twice for one attempt
    delivery = f"{job_id}.alarm.{attempt}" if alarm else f"{job_id}.{attempt}"
    again = [tenant, job_id, attempt, queue] + ([ALARM] if alarm else [])
    if not _claim(runtime, delivery):  # another copy of this attempt is running: look again later
        runtime.producer.send_webhook(again, countdown=hold(settings))
        return "deferred"
    if alarm:
        document = record["body"]
    else:
        document = jobs.status_from_manifest(manifest, store, settings.presign_expires,
                                             lambda name: f"/v1/jobs/{job_id}/artifacts/{name}")
    body = json.dumps(document, separators=(",", ":"), allow_nan=False).encode()
    timestamp = int(time.time())
    headers = {"Content-Type": "application/json", "User-Agent": "abstand-webhook/1",
               "Abstand-Event": ALARM if alarm else f"job.{manifest['state']}", "Abstand-Delivery": delivery}
    if settings.webhook_secret:
        headers["Abstand-Signature"] = sign_webhook(settings.webhook_secret, body, timestamp,
                                                    headers["Abstand-Delivery"], headers["Abstand-Event"])
    entry = {"attempt": attempt, "at": jobs.now(), "status_code": None, "error": None}
    clock, refused = time.perf_counter(), False
    try:
        target = callbacks.check_callback_url(url, settings.callback_denied_networks,
                                              settings.callback_allowed_networks)
        response = post(target, body, headers, settings.webhook_timeout)
        entry["status_code"] = response.status_code
        if not 200 <= response.status_code < 300:
            entry["error"] = f"HTTP {response.status_code}"
    except CallbackRefused as exc:  # the name points somewhere else now: no retry will help
        entry["error"], refused = f"refused: {exc}", True
    except CallbackUnresolved as exc:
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
    retry(jobs.write_json, store, key, record)
    if not alarm:  # the index keeps the outcome of the job's own webhook
        index_writes.webhook(runtime, tenant, job_id, record)
    metrics.count(runtime.live, "abstand_webhook_deliveries_total", outcome=outcome)
    if outcome == "retried":
        again[2] = attempt + 1
        runtime.producer.send_webhook(again, countdown=delay)
    return outcome


def _read_record(store, key: str) -> dict | None:
    from services.errors import ObjectNotFound

    try:
        return json.loads(store.get_bytes(key))
    except ObjectNotFound:
        return None


def _claim(runtime: Runtime, delivery: str) -> bool:
    """Take the attempt ``delivery`` for this task for as long as an attempt can last; True without Redis."""
    try:
        return runtime.live.claim_recovery(f"webhook:{delivery}", hold(runtime.settings))
    except LiveUnavailable:
        return True
