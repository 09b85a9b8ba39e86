"""The one Celery task: run a job through :func:`services.jobs.run_job`, with lease, progress and failures."""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import uuid
from typing import TYPE_CHECKING

from celery import Celery, Task, signals
from celery.exceptions import Reject, SoftTimeLimitExceeded, TimeLimitExceeded

from services import jobs
from services.errors import AbstandInputError, LiveUnavailable, PresetError, StorageError
from services.jobs.endings import end_exports, fail, finish
from services.jobs.index import writes as index_writes
from services.jobs.live import LiveState, quietly
from services.jobs.producer import RUN_JOB
from services.jobs.runtime import Runtime
from services.jobs.settings import Settings
from services.logs import stacks_on_signal
from services.presets import Preset

from .split import SharedMeasure

if TYPE_CHECKING:
    from celery.worker.consumer import Consumer

log = logging.getLogger("abstand.worker")
HOST = socket.gethostname()


class JobCancelled(Exception):
    pass


class SoftLimit:
    """Celery's soft-limit signal, held off while a job's ending is recorded.

    The limit arrives two ways: our own deadline (:class:`Reporter`) and Celery's signal, which raises
    wherever the main thread is. Whichever comes second must not interrupt the recording of the ending
    the first one started (the job would stay "running" with nothing to end it), nor turn a success
    being recorded into a failure. :meth:`hold` swaps the signal's handler for one that only notes it;
    :meth:`release` puts the pool's handler back (Celery sends the signal once per job).
    """

    def __init__(self) -> None:
        self.held, self.previous, self.arrived = False, None, False

    def hold(self) -> None:
        if self.held or threading.current_thread() is not threading.main_thread():
            return  # held already; or not the pool child's main thread, the only one signals are handled in
        self.previous = signal.getsignal(signal.SIGUSR1)
        signal.signal(signal.SIGUSR1, self._note)
        self.held = True

    def release(self) -> None:
        if self.held:
            signal.signal(signal.SIGUSR1, self.previous if self.previous is not None else signal.SIG_DFL)
            self.held = False

    def _note(self, signum: int, frame: object) -> None:
        self.arrived = True


class Reporter:
    """The core's progress callback: throttled writes to the live record, lease renewal, cancel checks."""

    def __init__(self, live: LiveState, job_id: str, owner: str, stages: tuple[str, ...], settings: Settings,
                 started: float, soft_limit: SoftLimit | None = None) -> None:
        self.live, self.job_id, self.owner, self.stages, self.settings = live, job_id, owner, stages, settings
        self.soft_limit = soft_limit or SoftLimit()
        self.last_stage, self.last_write = None, 0.0
        # Celery's soft limit is a signal that a library may swallow (urllib3 catches broadly); this
        # deadline is checked at every stage and distance chunk, so the limit holds in the core too.
        # It counts from the task's start (``started``, time.monotonic()), as Celery's own timer does.
        self.deadline = started + settings.soft_time_limit

    def expired(self) -> bool:
        return time.monotonic() > self.deadline

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now > self.deadline:
            self.soft_limit.hold()  # the job ends now: Celery's own signal, still to come, must not cut that short
            raise SoftTimeLimitExceeded()
        if stage == self.last_stage and fraction < 1.0 and now - self.last_write < self.settings.progress_interval:
            return
        self.last_stage, self.last_write = stage, now
        progress = {"stage": stage, "fraction": round(float(fraction), 4),
                    "overall": jobs.overall_fraction(stage, fraction, self.stages)}
        quietly(self.live.update, self.job_id, progress=progress, updated_at=jobs.now())
        quietly(self.live.renew_lease, self.job_id, self.owner, self.settings.heartbeat_timeout)
        record = quietly(self.live.get, self.job_id)
        if record and record.get("state") == "cancelled":
            raise JobCancelled()


class Heartbeat(threading.Thread):
    """Renews the job's lease while it runs, so a worker that dies whole is noticed within a timeout."""

    def __init__(self, live: LiveState, job_id: str, owner: str, settings: Settings) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{job_id}")
        self.live, self.job_id, self.owner, self.settings = live, job_id, owner, settings
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.wait(self.settings.heartbeat_interval):
            quietly(self.live.renew_lease, self.job_id, self.owner, self.settings.heartbeat_timeout)


def _from_time_limit(exc: BaseException) -> bool:
    """Whether the soft-limit signal is somewhere in ``exc``'s chain (``raise ... from None`` keeps the context)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, SoftTimeLimitExceeded):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _dead_here(owner: str | None) -> bool:
    """A lease held by a process of this host that no longer exists (a killed pool child)."""
    if not owner or owner.count(":") < 2:
        return False
    host, pid, _ = owner.split(":", 2)
    if host != HOST:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except (OSError, ValueError):
        return False
    return False


def register(app: Celery) -> None:
    """Bind the task to ``app`` only (a shared task would land on Celery's default app too), and connect
    the worker signals it relies on (once per process: Celery's signals are process-wide)."""
    app.task(bind=True, name=RUN_JOB, acks_late=True, reject_on_worker_lost=True, shared=False)(run_job_task)
    signals.task_failure.connect(_on_hard_time_limit, weak=False, dispatch_uid="abstand-hard-time-limit")
    signals.worker_ready.connect(_start_watchdog, weak=False, dispatch_uid="abstand-watchdog")

    def open_clients(**kwargs: object) -> None:
        # in each pool child before its first task: a storage client takes a while to make, and a job's
        # time limit should not be spent on it
        app.abstand.forget_inherited()
        stacks_on_signal()  # again in the child, whatever the pool did to its signals: `kill -USR2` shows a hung job
        try:
            app.abstand.store, app.abstand.live  # noqa: B018 - made on first use
        except Exception:  # noqa: BLE001 - the first job meets the same error, and reports it
            log.warning("could not open the store or the live state in a new pool child", exc_info=True)

    signals.worker_process_init.connect(open_clients, weak=False, dispatch_uid=f"abstand-clients-{id(app)}")


def run_job_task(self: Task, job: dict) -> str:
    started = time.monotonic()
    try:
        owner, starts, numbers = _start(self.app.abstand, job)
    except LiveUnavailable as exc:  # Redis went away between delivery and start: hand the message back
        raise Reject(str(exc), requeue=True) from None
    except SoftTimeLimitExceeded:  # the limit counts from delivery: a job must not end unrecorded
        fail(self.app.abstand, job, "time-limit",
             f"the job ran longer than its time limit of {self.app.abstand.settings.soft_time_limit} s")
        return "failed"
    if owner is None:
        return str(starts)
    return _run(self.app.abstand, job, owner, int(starts), started, numbers)


def _start(runtime: Runtime, job: dict) -> tuple[str | None, int | str, dict | None]:
    """Take the job's lease and count the start: (owner, starts, numbers), or (None, why not, None) to skip
    it. ``numbers`` is the stored manifest of a job that succeeded while its exports were being written
    when its worker was lost: only its exports are to be written again."""
    settings, live, store = runtime.settings, runtime.live, runtime.store
    job_id = job["id"]
    record = live.get(job_id)
    if record and record.get("state") in jobs.TERMINAL and record.get("exports") != "writing":
        return None, f"skipped: already {record['state']}", None
    try:
        manifest = jobs.Retrying.from_settings(settings)(
            jobs.read_manifest, store, job["tenant"], job_id)
    except StorageError as exc:
        fail(runtime, job, "storage-unavailable", f"object storage failed {settings.storage_attempts} times in a "
             f"row: {exc}")
        return None, "failed: storage unavailable", None
    if manifest is not None and not jobs.exports_writing(manifest):
        return None, "skipped: has a manifest", None
    owner = f"{HOST}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
    if not live.acquire_lease(job_id, owner, settings.heartbeat_timeout):
        old = live.lease_owner(job_id)
        if not (_dead_here(old) and live.steal_lease(job_id, old, owner, settings.heartbeat_timeout)):
            # its holder renews the lease; if it dies, the watchdog acts
            return None, "skipped: running elsewhere", None
    starts = live.count_start(job_id)
    if starts > settings.max_deliveries:  # with its numbers stored, fail() fails its exports alone
        fail(runtime, job, "worker-lost", f"the job's worker died {starts - 1} times while running it (killed, "
             f"e.g. out of memory); not started again", attempts=starts - 1)
        live.release_lease(job_id, owner)
        return None, "failed: worker lost too often", None
    if manifest is not None:  # succeeded: the job stays so for listing and trends while its exports are redone
        live.update(job_id, exports="writing", worker=owner, attempts=starts,
                    note=f"writing its exports again (start {starts})")
        live.mark_running(job_id, True)
        return owner, starts, manifest
    started_at = jobs.now()
    live.update(job_id, state="running", started_at=started_at, attempts=starts, worker=owner,
                progress={"stage": "fetching", "fraction": 0.0, "overall": 0.0})
    index_writes.started(runtime, job, started_at, starts)
    live.mark_running(job_id, True)
    return owner, starts, None


def _run(runtime: Runtime, job: dict, owner: str, starts: int, started: float, numbers: dict | None = None) -> str:
    """Run the job (or, given its stored ``numbers``, its exports alone) and record how it ends.

    The job is recorded succeeded as soon as its numbers are stored; the exports follow under the same
    lease and heartbeat, and whatever stops them (the time limit, the store, a bug) fails the exports
    alone (:func:`services.jobs.endings.end_exports`), never the job.
    """
    settings, live, store = runtime.settings, runtime.live, runtime.store
    job_id = job["id"]
    heartbeat = Heartbeat(live, job_id, owner, settings)
    heartbeat.start()
    soft_limit = SoftLimit()
    reporter = Reporter(live, job_id, owner, jobs.job_stages(None), settings, started, soft_limit)
    timed_out = f"the job ran longer than its time limit of {settings.soft_time_limit} s"
    measure = SharedMeasure(runtime, job, owner)
    reported = [numbers]  # the numbers' manifest once the job is recorded succeeded

    def record_numbers(manifest: dict) -> None:
        soft_limit.hold()  # its results are complete: a limit reached while they are recorded does not undo them
        quietly(live.update, job_id, progress={"stage": "uploading", "fraction": 1.0, "overall": 1.0})
        finish(runtime, manifest, job.get("queue"))
        reported[0] = manifest
        if jobs.exports_writing(manifest):
            soft_limit.release()  # the exports may meet the limit: they fail alone (our deadline sees it too)

    try:  # everything from here on, imports included, may meet the time limit: the finally must run
        preset = _preset_or_none(job, settings)  # a bad preset fails in run_job, with the reason
        if preset is not None:
            reporter.stages = jobs.job_stages(bool(preset.export.formats), preset.alignment.mode != "none")
            measure.start(preset)
        job = dict(job, attempt=starts)
        manifest = jobs.run_job(job, store, reporter, attempts=settings.storage_attempts,
                                backoff=settings.storage_backoff, measure=measure,
                                caches=runtime.caches, limits=settings, on_numbers=record_numbers,
                                numbers=numbers)
        soft_limit.hold()  # the exports are stored: their recording is not cut short either
        if manifest.get("exports") == "stored":
            end_exports(runtime, manifest, job.get("queue"))
        return "succeeded"
    except JobCancelled:
        soft_limit.hold()
        fail(runtime, job, "cancelled", "cancelled on request", state="cancelled", attempts=starts)
    except Exception as exc:
        soft_limit.hold()
        problem, detail = _why(exc, reporter, timed_out, settings)
        if reported[0] is not None:  # succeeded already: its exports failed
            if problem == "internal-error":
                log.exception("job %s: its exports failed unexpectedly", job_id)
            end_exports(runtime, jobs.exports_failed(reported[0], problem, detail), job.get("queue"))
            return "succeeded"
        if problem == "internal-error":  # a bug of ours: fail the job with the reason rather than redeliver it
            log.exception("job %s failed unexpectedly", job_id)
        fail(runtime, job, problem, detail, attempts=starts)
    finally:
        heartbeat.stopped.set()
        quietly(live.mark_running, job_id, False)
        quietly(live.release_lease, job_id, owner)
        measure.clean_up()  # the job has ended: its parts are in its artifacts, or no longer wanted
        soft_limit.release()
    return "failed"


def _why(exc: Exception, reporter: Reporter, timed_out: str, settings: Settings) -> tuple[str, str]:
    """The problem slug and detail of what stopped a job (or its exports)."""
    if reporter.expired() or _from_time_limit(exc):
        # Celery's signal may surface as another error: a parser's broad except makes it a "bad file",
        # a compiled kernel interrupted by it returns a SystemError caused by it.
        return "time-limit", timed_out
    if isinstance(exc, PresetError):  # e.g. sampling.density giving more samples than the limit
        return "invalid-preset", str(exc)
    if isinstance(exc, AbstandInputError):
        return "invalid-input", str(exc)
    if isinstance(exc, StorageError):
        return "storage-unavailable", f"object storage failed {settings.storage_attempts} times in a row: {exc}"
    return "internal-error", f"internal error: {type(exc).__name__}: {exc}"


def _preset_or_none(job: dict, settings: Settings) -> Preset | None:
    try:
        return jobs.job_preset(job, settings)
    except AbstandInputError:
        return None


def _on_hard_time_limit(sender: Task | None = None, task_id: str | None = None,
                        exception: BaseException | None = None, args: list | None = None, **kwargs: object) -> None:
    """A child killed at the hard limit cannot report; its parent ends the job with the reason."""
    if getattr(sender, "name", None) != RUN_JOB or not isinstance(exception, TimeLimitExceeded):
        return
    runtime = sender.app.abstand
    job = args[0] if args else None
    if job:
        # billiard calls this on its one timeout thread *before* it kills the child: the store and Redis
        # writes go to a thread of their own, so the child dies at its hard limit whatever they take.
        threading.Thread(target=_fail_past_hard_limit, args=(runtime, job), daemon=True,
                         name=f"hard-limit-{job['id']}").start()


def _fail_past_hard_limit(runtime: Runtime, job: dict) -> None:
    try:
        fail(runtime, job, "time-limit",
             f"the job ran past its hard time limit of {runtime.settings.hard_time_limit} s and was killed")
        quietly(runtime.live.mark_running, job["id"], False)
    except Exception:  # noqa: BLE001 - the watchdog ends the job when its lease lapses
        log.exception("job %s: could not record its hard time limit", job["id"])


def _start_watchdog(sender: Consumer, **kwargs: object) -> None:
    app = sender.app
    if hasattr(app, "abstand") and not app.abstand.settings.broker_url.startswith("memory://"):
        from .watchdog import Watchdog

        Watchdog(app).start()
