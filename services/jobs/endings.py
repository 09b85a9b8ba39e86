"""How a job ends: its manifest written (or, while the store is down, held in Redis and written when it
answers again), its live record, its count and its webhook; and the jobs Redis lost, queued again.

The store is the record of every job from the moment the API accepted it (``job.json`` and an entry
under ``_accepted/``), and the manifest is the record of its end. Redis only carries work and progress:
when it loses its data (or the laptop mode restarts), :func:`requeue_lost` finds the accepted jobs
that it no longer knows and queues them again; when the store is down as a job ends,
:func:`finish` holds the outcome in Redis without expiry and :func:`flush_held` writes it later.
"""

from __future__ import annotations

import logging
from datetime import datetime, timezone

from services.errors import StorageError
from services.jobs import webhooks
from services.jobs.live import quietly
from services.jobs.manifests import (
    accepted_not_ended,
    build_manifest,
    exports_failed,
    exports_writing,
    forget_accepted,
    read_accepted,
    read_manifest,
    write_manifest,
)
from services.jobs.run import Retrying
from services.jobs.runtime import Runtime

log = logging.getLogger("abstand.jobs")


def finish(runtime: Runtime, manifest: dict, queue: str | None = None) -> bool:
    """Record a job's end: write ``manifest`` (with retries), update the live record, count it and queue
    its webhook. Returns False when the store refused: the outcome is then held in Redis, and the
    manifest, the count and the webhook follow when :func:`flush_held` can write it."""
    try:
        Retrying.from_settings(runtime.settings)(write_manifest, runtime.store, manifest)
    except StorageError as exc:
        log.warning("job %s ended %s, but its manifest cannot be written (%s); held until the store answers",
                    manifest["id"], manifest["state"], exc)
        quietly(runtime.live.update, manifest["id"], state=manifest["state"], error=manifest.get("error"),
                finished_at=manifest["finished_at"], note="ended; its record is written when storage is back")
        quietly(runtime.live.hold_outcome, dict(manifest, queue=queue))  # after the update: no expiry now
        return False
    quietly(runtime.live.update, manifest["id"], state=manifest["state"], error=manifest.get("error"),
            finished_at=manifest["finished_at"], exports=manifest.get("exports"))
    webhooks.job_ended(runtime, manifest, queue)
    return True


def end_exports(runtime: Runtime, manifest: dict, queue: str | None = None) -> bool:
    """Record the end of a succeeded job's exports (``manifest["exports"]`` "stored" or "failed"): rewrite
    its manifest, its live record's ``exports``, its index row (the artifacts' bytes) and queue the job's
    webhook, which waits for this (:func:`services.jobs.webhooks.exports_ended`). Returns False when the
    store refused: held in Redis as :func:`finish` holds an ending."""
    try:
        Retrying.from_settings(runtime.settings)(write_manifest, runtime.store, manifest)
    except StorageError as exc:
        log.warning("job %s: its exports ended %s, but its manifest cannot be written (%s); held until the "
                    "store answers", manifest["id"], manifest["exports"], exc)
        quietly(runtime.live.update, manifest["id"], exports=manifest["exports"])
        quietly(runtime.live.hold_outcome, dict(manifest, queue=queue))
        return False
    quietly(runtime.live.update, manifest["id"], exports=manifest["exports"], note="")
    webhooks.exports_ended(runtime, manifest, queue)
    return True


def fail(runtime: Runtime, job: dict, problem: str, detail: str, *, state: str = "failed",
         attempts: int | None = None) -> None:
    """End ``job`` as ``state`` (failed or cancelled) with the reason ``problem`` (a slug) and ``detail``.

    A job whose numbers are stored (its manifest says succeeded, its exports still writing) stays
    succeeded: its exports fail with the reason instead (a time limit or a lost worker during them)."""
    numbers = _numbers_stored(runtime, job)
    if numbers is not None:
        end_exports(runtime, exports_failed(numbers, problem, detail), job.get("queue"))
        return
    error = None if state == "cancelled" else {"type": problem, "detail": detail}
    finish(runtime, build_manifest(job, state, started_at=None, error=error, attempts=attempts), job.get("queue"))


def _numbers_stored(runtime: Runtime, job: dict) -> dict | None:
    """The manifest of ``job`` if it succeeded and its exports are being written; None otherwise or when
    the store does not answer (the job was not reported succeeded then: :func:`finish` would have held it)."""
    try:
        manifest = read_manifest(runtime.store, job["tenant"], job["id"])
    except StorageError:
        manifest = quietly(runtime.live.held_outcome, job["id"])
    return manifest if exports_writing(manifest) else None


def flush_held(runtime: Runtime) -> list[str]:
    """Write the manifests held while the store was down; return the ids written."""
    written = []
    for held in runtime.live.held_outcomes():
        queue = held.pop("queue", None)
        try:
            write_manifest(runtime.store, held)
        except StorageError as exc:
            log.info("held outcomes not written yet: %s", exc)
            break
        runtime.live.release_outcome(held["id"])
        runtime.live.update(held["id"], note="")
        if held.get("exports") in ("stored", "failed"):  # its numbers' ending was counted and indexed
            webhooks.exports_ended(runtime, held, queue)
        else:
            webhooks.job_ended(runtime, held, queue)
        written.append(held["id"])
    return written


def requeue_lost(runtime: Runtime, grace: float, queue: str | None = None) -> list[str]:
    """Queue again every accepted job that has not ended and that Redis does not know (it lost its data,
    or the laptop mode restarted); return their ids. Jobs accepted less than ``grace`` seconds ago are
    left alone. Each goes back to the queue it was submitted to, or to ``queue`` if given (the laptop
    mode's queue is named after its process)."""
    store, live = runtime.store, runtime.live
    queued = []
    for tenant, job_id in accepted_not_ended(store):
        if live.get(job_id) is not None:
            continue
        manifest = read_manifest(store, tenant, job_id)
        if manifest is not None and not exports_writing(manifest):  # ended; its entry was not cleared
            forget_accepted(store, tenant, job_id)
            continue
        job = read_accepted(store, tenant, job_id)
        if job is None or _age(job.get("created_at")) < grace:
            continue
        if not live.claim_recovery("accepted:" + job_id, max(grace, 30.0)):
            continue  # another watchdog does it
        log.warning("job %s: accepted but unknown to Redis; queueing it again", job_id)
        job = dict(job, queue=queue or job.get("queue") or runtime.settings.queue)
        if manifest is not None:  # succeeded, its exports lost with their worker: they are redone
            live.create(job_id, {"tenant": tenant, "state": "succeeded", "job": job, "exports": "writing",
                                 "created_at": job.get("created_at"), "finished_at": manifest["finished_at"],
                                 "note": "exports queued again: the live state had lost them"})
        else:
            live.create(job_id, {"tenant": tenant, "state": "queued", "job": job, "created_at": job.get("created_at"),
                                 "note": "queued again: the live state had lost it"})
        runtime.producer.send_job(job, job["queue"])
        queued.append(job_id)
    return queued


def _age(iso: str | None) -> float:
    if not iso:
        return float("inf")
    return (datetime.now(timezone.utc) - datetime.fromisoformat(iso)).total_seconds()


__all__ = ["end_exports", "fail", "finish", "flush_held", "requeue_lost"]
