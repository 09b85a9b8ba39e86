"""Finds jobs whose worker died whole (no lease renewal) and queues them again (a succeeded job's
exports, when they were being written: the job's start then writes them alone).

Redis would only redeliver such a job after the visibility timeout (an hour by default); every worker
runs this thread, and one of them re-queues a job within ``heartbeat_timeout + watchdog_interval``.
"""

from __future__ import annotations

import logging
import threading
from datetime import datetime, timezone

from celery import Celery

from services import jobs
from services.errors import LiveUnavailable, StorageError
from services.jobs import retention, webhooks
from services.jobs.endings import fail, flush_held, requeue_lost
from services.jobs.index import writes as index_writes

log = logging.getLogger("abstand.watchdog")
UPKEEP_INTERVAL = 30.0  # s between index repairs and purges of one watchdog (each lists every tenant's folder)


class Watchdog(threading.Thread):
    def __init__(self, app: Celery) -> None:
        super().__init__(daemon=True, name="abstand-watchdog")
        self.app = app
        self.runtime = app.abstand
        self.stopped = threading.Event()

    def run(self) -> None:
        # The index repair and the purge list every tenant's folder, which can take long on a large store:
        # in a thread of their own they never hold up the recovery of a dead job.
        threading.Thread(target=self._keep_up, daemon=True, name="abstand-upkeep").start()
        settings = self.runtime.settings
        while not self.stopped.wait(settings.watchdog_interval):
            try:
                self.sweep()
            except LiveUnavailable as exc:
                log.warning("watchdog paused: %s", exc)
            except Exception:  # keep watching whatever one job's record holds
                log.exception("watchdog sweep failed")

    def sweep(self) -> list[str]:
        """Recover every running job without a live lease, write the outcomes held while the store was
        down, and queue again the accepted jobs that Redis lost; return the ids of the jobs recovered."""
        recovered = self.recover_dead()
        try:
            flush_held(self.runtime)
            recovered += requeue_lost(self.runtime, grace=3 * self.runtime.settings.watchdog_interval)
        except StorageError as exc:
            log.warning("watchdog: the store is unreachable: %s", exc)
        return recovered

    def upkeep(self) -> None:
        """Repair the index's rows that are missing or behind the store, and purge expired artifacts (a
        bounded number of jobs per run)."""
        try:
            index_writes.repair(self.runtime)
            retention.purge(self.runtime)
        except StorageError as exc:
            log.warning("watchdog: the store is unreachable: %s", exc)

    def _keep_up(self) -> None:
        interval = max(UPKEEP_INTERVAL, self.runtime.settings.watchdog_interval)
        while True:
            try:
                self.upkeep()
            except Exception:  # the next round tries again
                log.exception("index repair or purge failed")
            if self.stopped.wait(interval):
                return

    def recover_dead(self) -> list[str]:
        """Recover every running job without a live lease; return their ids."""
        live, settings = self.runtime.live, self.runtime.settings
        recovered = []
        for job_id in live.running():
            record = live.get(job_id)
            busy = record and (record.get("state") == "running" or record.get("exports") == "writing")
            if not busy or not record.get("job"):
                live.mark_running(job_id, False)
                continue
            if live.lease_owner(job_id) is not None or not live.claim_recovery(job_id, settings.heartbeat_timeout):
                continue
            self.recover(job_id, record)
            recovered.append(job_id)
        return recovered

    def recover(self, job_id: str, record: dict) -> None:
        live, settings, store = self.runtime.live, self.runtime.settings, self.runtime.store
        job = record["job"]
        live.mark_running(job_id, False)
        manifest = jobs.read_manifest(store, job["tenant"], job_id)
        if jobs.exports_writing(manifest):  # succeeded, and its exports were lost with their worker: redo them
            log.warning("job %s: its worker %s stopped renewing the lease while writing the exports; queueing "
                        "them again", job_id, record.get("worker"))
            live.update(job_id, exports="writing", note="exports queued again: their worker stopped answering")
            self.runtime.producer.send_job(job, job.get("queue") or settings.queue)
            return
        if manifest is not None:  # it finished, but Redis missed the news (and perhaps its webhook too)
            live.update(job_id, state=manifest["state"], finished_at=manifest["finished_at"])
            webhooks.job_recovered(self.runtime, manifest, job.get("queue"))
            return
        started = record.get("started_at")
        if started and _age(started) > settings.hard_time_limit:
            fail(self.runtime, job, "time-limit",
                 f"the job's worker stopped answering after its hard time limit of {settings.hard_time_limit} s")
            return
        log.warning("job %s: its worker %s stopped renewing the lease; queueing it again", job_id,
                    record.get("worker"))
        live.update(job_id, state="queued", progress={"stage": "queued", "fraction": 0.0, "overall": 0.0},
                    note="queued again: its worker stopped answering")
        index_writes.requeued(self.runtime, job["tenant"], job_id)
        # Back to the queue it was submitted to: workers of other queues watch the same Redis.
        self.runtime.producer.send_job(job, job.get("queue") or settings.queue)


def _age(iso: str) -> float:
    return (datetime.now(timezone.utc) - datetime.fromisoformat(iso)).total_seconds()
