"""Running a job: fetch both inputs, measure, store the numbers, then draw and store the exports.

Uploads use deterministic names under the job's prefix (a rerun overwrites, never duplicates), and
``manifest.json`` is written after the files it lists (:mod:`services.jobs.endings`): once the numbers
are stored (the job has ended, ``succeeded``, its ``exports`` "writing") and again when the exports are
(docs/service.md, *A job's exports*). No queue or HTTP code here.
"""

from __future__ import annotations

import copy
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
from services.jobs.manifests import build_manifest, exports_stored, summary_with_exports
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
            limits: Limits | None = None, on_numbers: Callable[[dict], None] | None = None,
            numbers: dict | None = None) -> dict:
    """Run one job: fetch its inputs, compare, store the numbers, then draw and store the exports; return
    its final manifest, to be written last (:func:`services.jobs.endings.finish`, which holds it while the
    store is down).

    The numbers (the summary with its verdict, ``summary.json``) are uploaded first and make a manifest of
    their own, ``succeeded`` with ``exports`` "writing" and the names still to come (``exports_pending``:
    whatever the preset's ``export`` section asks for, the per-sample arrays of ``export.samples`` and the
    files of ``export.formats``), or "none" when it asks for nothing; ``on_numbers`` is called with
    it before the exports are drawn, so the caller can record the job's end at once. The manifest returned
    then has ``exports`` "stored" (:func:`services.jobs.manifests.exports_stored`).

    Parameters
    ----------
    job : dict
        ``{"id", "tenant", "spec": JobSpec dict, "created_at"}`` as the API queued it.
    store : Storage
    progress : callable(stage, fraction), optional
        Stages ``fetching``, the pipeline's, ``uploading``; then ``exporting`` and ``uploading`` again.
    attempts, backoff
        Storage calls are tried ``attempts`` times, waiting ``backoff * 2**n`` seconds between.
    measure : callable, optional
        Who measures the distances (:data:`services.pipeline.Measure`); default: this process.
    caches : services.pipeline.Caches, optional
        Surfaces and indexes kept between the process's jobs; default: none kept.
    limits : services.limits.Limits, optional
        The work-size limits (the worker's :class:`~services.jobs.settings.Settings`); default: the environment.
    on_numbers : callable(manifest), optional
        Called with the numbers' manifest once they are stored, before the exports are drawn.
    numbers : dict, optional
        The stored manifest of a job whose exports were being written when its worker was lost: redo the
        exports only. The comparison is measured again (deterministically, from the stored inputs) to
        draw them; nothing of its numbers is stored, and the manifest's summary stays as reported.

    Raises
    ------
    AbstandInputError
        Bad spec, preset or input file; the message names the key and the problem. Not worth a retry.
    StorageError
        The store failed ``attempts`` times in a row.

    An exception raised after ``on_numbers`` was called concerns the exports alone: the caller records it
    with :func:`services.jobs.manifests.exports_failed`.
    """
    from services.picture.export import export_names
    from services.pipeline import draw_exports, measure_comparison, measure_here, sample_names, write_samples

    report = progress or (lambda stage, fraction: None)
    job_id, tenant = job["id"], job["tenant"]
    preset = job_preset(job, limits)
    retry = Retrying(attempts, backoff)
    started, clock = now(), time.perf_counter()
    timings: dict[str, float] = {}
    key = lambda name: artifact_key(tenant, job_id, name)  # noqa: E731 - one line, used twice
    with tempfile.TemporaryDirectory(prefix=f"abstand-{job_id}-") as tmp:
        inputs = fetch_inputs(job, store, Path(tmp), retry, report)
        timings["fetching"] = time.perf_counter() - clock
        with inputs.naming_stored_objects():
            measured = measure_comparison(inputs.local["reference"], inputs.local["actual"], preset, report,
                                          max_bytes=max_input_bytes, measure=measure or measure_here,
                                          caches=caches, limits=limits)
        if numbers is None:
            pending = sorted(sample_names(measured) + export_names(preset, list(measured.results)))
            numbers = _store_numbers(job, store, measured, inputs, Path(tmp, "out"), retry, report, timings,
                                     pending, started, clock)
            if on_numbers is not None:
                on_numbers(numbers)
        if not numbers.get("exports_pending"):
            return numbers
        out_dir = Path(tmp, "exports")
        out_dir.mkdir()
        drawn = copy.deepcopy(numbers["summary"])  # the exports record themselves in it; the stored one stays
        clock = time.perf_counter()
        with Uploads(store, out_dir, key, retry) as uploads:
            samples = write_samples(measured, out_dir, uploads.add)  # uploaded while the pictures are drawn
            drawn_artifacts = draw_exports(measured, drawn, out_dir, report, on_artifact=uploads.add,
                                           labels=job["spec"].get("labels"))
            summary = summary_with_exports(numbers["summary"], drawn, samples + drawn_artifacts)
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
            uploads.add(out_dir / "summary.json")
            clock_upload = time.perf_counter()
            exported = uploads.finish(lambda fraction: report("uploading", fraction))
    done = time.perf_counter()
    # writing what the export section asks for (the per-sample arrays, then the pictures), uploads overlapping
    spent = {"exporting": clock_upload - clock, "exports_uploading": done - clock_upload,
             "exports_total": done - clock}
    warnings = [w for w in drawn.get("warnings", []) if w not in numbers["summary"].get("warnings", [])]
    return exports_stored(dict(numbers, summary=summary), exported, drawn.get("picture"), warnings, spent)


def _store_numbers(job: dict, store: Storage, measured, inputs: Inputs, out_dir: Path, retry: Retrying,
                   report: Progress, timings: dict[str, float], pending: list[str], started: str,
                   clock: float) -> dict:
    """Upload the summary of ``measured``; the numbers' manifest."""
    summary = measured.summary
    out_dir.mkdir()
    key = lambda name: artifact_key(job["tenant"], job["id"], name)  # noqa: E731
    with Uploads(store, out_dir, key, retry) as uploads:
        for side, stored in inputs.keys.items():  # name the stored object, not the worker's temporary copy
            summary["inputs"][side]["path"] = f"{store.url}/{stored}"
        summary["timings"] = {k: round(v, 6) for k, v in
                              dict(measured.timings, total=time.perf_counter() - measured.started).items()}
        summary["artifacts"] = [{"name": "summary.json", "content_type": "application/json"}]
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
        clock_upload = time.perf_counter()
        artifacts = uploads.finish(lambda fraction: report("uploading", fraction))
        # what was left to upload once the comparison had finished (the rest went while it ran)
        timings["uploading"] = time.perf_counter() - clock_upload
    timings.update({k: v for k, v in measured.timings.items() if k != "total"})
    timings["total"] = time.perf_counter() - clock
    preset = measured.preset.model_dump(mode="json")
    return build_manifest(job, "succeeded", started_at=started, preset=preset, summary=summary,
                          artifacts=artifacts, timings=timings, storage_retries=retry.retries,
                          exports_pending=pending)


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

