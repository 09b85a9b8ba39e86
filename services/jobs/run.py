"""Running a job: fetch both inputs, run the pipeline, upload every file it wrote, build the manifest.

Uploads use deterministic names under the job's prefix (a rerun overwrites, never duplicates), and
``manifest.json`` is written last (:mod:`services.jobs.endings`): its presence marks the job complete.
No queue or HTTP code here.
"""

from __future__ import annotations

import json
import logging
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

from services.errors import AbstandInputError, PresetError
from services.jobs.inputs import input_name
from services.jobs.manifests import build_manifest
from services.jobs.settings import Settings
from services.jobs.spec import JobSpec, artifact_key, input_key, job_preset, now
from services.jobs.storage import Storage, StorageError
from services.jobs.uploads import Uploads
from services.limits import Limits
from services.stages import Progress

log = logging.getLogger("abstand.jobs")


class Retrying:
    """Calls a storage operation, retrying :class:`StorageError` with doubling delays; counts the retries."""

    def __init__(self, attempts: int = 4, backoff: float = 1.0, sleep: Callable[[float], None] = time.sleep):
        self.attempts, self.backoff, self.sleep = attempts, backoff, sleep
        self.retries = 0
        self._counting = threading.Lock()  # uploads retry from several threads

    @classmethod
    def from_settings(cls, settings: Settings) -> Retrying:
        """``ABSTAND_STORAGE_ATTEMPTS`` tries, ``ABSTAND_STORAGE_BACKOFF`` seconds before the first retry."""
        return cls(settings.storage_attempts, settings.storage_backoff)

    def __call__(self, fn, *args):
        for attempt in range(self.attempts):
            try:
                return fn(*args)
            except StorageError as exc:
                if attempt == self.attempts - 1:
                    raise
                with self._counting:
                    self.retries += 1
                delay = self.backoff * 2**attempt
                log.warning("%s; retrying in %.1f s (try %d of %d)", exc, delay, attempt + 2, self.attempts)
                self.sleep(delay)


def run_job(job: dict, store: Storage, progress: Progress | None = None, *, attempts: int = 4,
            backoff: float = 1.0, max_input_bytes: int | None = None, measure=None, caches=None,
            limits: Limits | None = None) -> dict:
    """Run one job: fetch its inputs, compare, upload every artifact; return its manifest, to be written
    last (:func:`services.jobs.endings.finish`, which holds it while the store is down).

    Parameters
    ----------
    job : dict
        ``{"id", "tenant", "spec": JobSpec dict, "created_at"}`` as the API queued it.
    store : Storage
    progress : callable(stage, fraction), optional
        Stages ``fetching``, the pipeline's, then ``uploading``.
    attempts, backoff
        Storage calls are tried ``attempts`` times, waiting ``backoff * 2**n`` seconds between.
    measure : callable, optional
        Who measures the distances (:data:`services.pipeline.Measure`); default: this process.
    caches : services.pipeline.Caches, optional
        Surfaces and indexes kept between the process's jobs; default: none kept.
    limits : services.limits.Limits, optional
        The work-size limits (the worker's :class:`~services.jobs.settings.Settings`); default: the environment.

    Raises
    ------
    AbstandInputError
        Bad spec, preset or input file; the message names the key and the problem. Not worth a retry.
    StorageError
        The store failed ``attempts`` times in a row.
    """
    from services.pipeline import measure_here, run_comparison  # pulls in the compiled distance engine

    report = progress or (lambda stage, fraction: None)
    job_id, tenant = job["id"], job["tenant"]
    preset = job_preset(job, limits)
    retry = Retrying(attempts, backoff)
    started, clock = now(), time.perf_counter()
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix=f"abstand-{job_id}-") as tmp:
        inputs = fetch_inputs(job, store, Path(tmp), retry, report)
        timings["fetching"] = time.perf_counter() - clock
        out_dir = Path(tmp, "out")
        with Uploads(store, out_dir, lambda name: artifact_key(tenant, job_id, name), retry) as uploads:
            with inputs.naming_stored_objects():
                summary = run_comparison(inputs.local["reference"], inputs.local["actual"], preset, out_dir,
                                         report, max_bytes=max_input_bytes, measure=measure or measure_here,
                                         on_artifact=uploads.add, caches=caches, limits=limits,
                                         labels=job["spec"].get("labels"))
            for side, key in inputs.keys.items():  # name the stored object, not the worker's temporary copy
                summary["inputs"][side]["path"] = f"{store.url}/{key}"
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
            clock_upload = time.perf_counter()
            artifacts = uploads.finish(lambda fraction: report("uploading", fraction))
            # what was left to upload once the comparison had finished (the rest went while it ran)
            timings["uploading"] = time.perf_counter() - clock_upload
    timings.update({k: v for k, v in summary.get("timings", {}).items() if k != "total"})
    timings["total"] = time.perf_counter() - clock
    manifest = build_manifest(job, "succeeded", started_at=started, preset=preset.model_dump(mode="json"),
                              summary=summary, artifacts=artifacts, timings=timings,
                              storage_retries=retry.retries)
    return manifest


class Inputs:
    """A job's two inputs fetched to a local folder: ``keys`` and ``local`` by side."""

    def __init__(self, store: Storage, keys: dict[str, str], local: dict[str, Path]):
        self.store, self.keys, self.local = store, keys, local

    @contextmanager
    def naming_stored_objects(self):
        """Input errors raised inside name the stored objects, not the worker's temporary copies."""
        try:
            yield
        except PresetError:  # names no file, and keeps its type: the job fails as invalid-preset
            raise
        except AbstandInputError as exc:
            message = str(exc)
            for side, path in self.local.items():
                message = message.replace(str(path), f"{self.store.url}/{self.keys[side]}")
            raise AbstandInputError(message) from None


def fetch_inputs(job: dict, store: Storage, folder: Path, retry: Retrying, report: Progress) -> Inputs:
    """Fetch the job's reference and actual into ``folder`` (stage "fetching").

    Each local copy carries the name the user knows it by (:func:`services.jobs.inputs.input_name`), so
    the preview's title and the summary name the uploaded files, not ``actual.obj against reference.obj``.
    """
    spec = JobSpec.model_validate(job["spec"])
    keys = {side: input_key(getattr(spec, side), job["tenant"], store) for side in ("reference", "actual")}
    report("fetching", 0.0)
    local = {}
    for i, (side, key) in enumerate(keys.items()):
        name = input_name(key, job.get("names"), side)
        if PurePosixPath(name).suffix.lower() != PurePosixPath(key).suffix.lower() or name in (".", ".."):
            name = PurePosixPath(key).name  # the readers go by the extension: the stored object's decides
        local[side] = folder / "inputs" / side / name
        local[side].parent.mkdir(parents=True)
        retry(store.get_file, key, local[side])
        report("fetching", (i + 1) / 2)
    return Inputs(store, keys, local)

