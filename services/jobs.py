"""The core side of a job: its spec, where its objects live, running it, and its manifest.

A job is one comparison whose inputs and outputs live in object storage. Running it means: fetch both
inputs to a temporary folder, call :func:`services.pipeline.run_comparison`, upload every file it wrote
under the job's prefix with a deterministic name (a rerun overwrites, never duplicates), and write
``manifest.json`` last: its presence marks the job complete. No queue or HTTP code here.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from . import presets
from .errors import AbstandInputError
from .storage import Storage, StorageError, check_key
from .uploads import Uploads

log = logging.getLogger("abstand.jobs")
MANIFEST_VERSION = 1
STATES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")
# Share of the whole job each stage stands for, for an overall fraction; distances dominate.
STAGE_WEIGHTS = {"fetching": 0.05, "loading": 0.1, "sampling": 0.1, "distances": 0.5, "statistics": 0.05,
                 "exporting": 0.15, "uploading": 0.05}
UPLOAD_PREFIX = "upload:"

Progress = Callable[[str, float], None]


class JobSpec(BaseModel):
    """What a client submits: two inputs, a preset, overrides and free labels."""

    model_config = ConfigDict(extra="forbid")

    reference: str = Field(description="Object key (e.g. 'tenant-a/scans/cad.obj'), s3:// or file:// URI "
                                       "inside the store, or 'upload:<id>' from POST /v1/uploads.",
                           min_length=1, max_length=1024)
    actual: str = Field(description="Like reference.", min_length=1, max_length=1024)
    preset: str | dict[str, Any] = Field("asymmetric", description="A built-in name, or an inline preset "
                                                                   "(which may 'extends' a built-in).")
    overrides: dict[str, Any] = Field(default_factory=dict, description="Nested keys shaped like a preset.")
    labels: dict[str, str] = Field(default_factory=dict, description="Free key/values returned with the job.")
    callback_url: str | None = Field(None, max_length=2048, description="http(s) URL that gets the job's status, "
                                                                      "signed, once it ends (see docs/service.md).")

    @field_validator("callback_url")
    @classmethod
    def _http_only(cls, url: str | None) -> str | None:
        # Only the form here: the worker validates specs again, offline. Where the host points is checked
        # at submit and at each delivery (services.callbacks.check_callback_url).
        from .callbacks import split_callback_url

        if url is not None:
            try:
                split_callback_url(url)
            except AbstandInputError as exc:
                raise ValueError(str(exc)) from None
        return url


def new_job_id(at: float | None = None) -> str:
    """32 hex digits that sort by creation time (milliseconds first, then 80 random bits).

    Object stores list keys in order, so the jobs folder listed in order is the jobs in creation order:
    the listing and its cursor need no index besides the store.
    """
    ms = int((time.time() if at is None else at) * 1000)
    return f"{ms:012x}{os.urandom(10).hex()}"


def id_floor(at: float) -> str:
    """The smallest job id created at or after ``at`` (epoch s), for a time range on the listing."""
    return f"{int(at * 1000):012x}" + "0" * 20


def tenant_prefix(tenant: str) -> str:
    return f"{tenant}/"


def job_prefix(tenant: str, job_id: str) -> str:
    return f"{tenant}/jobs/{job_id}/"


def manifest_key(tenant: str, job_id: str) -> str:
    return job_prefix(tenant, job_id) + "manifest.json"


def jobs_prefix(tenant: str) -> str:
    return f"{tenant}/jobs/"


def webhook_key(tenant: str, job_id: str) -> str:
    return job_prefix(tenant, job_id) + "webhook.json"


def artifact_key(tenant: str, job_id: str, name: str) -> str:
    return job_prefix(tenant, job_id) + "artifacts/" + check_key(name)


def upload_key(tenant: str, upload_id: str) -> str:
    return f"{tenant}/uploads/{check_key(upload_id)}"


def input_key(ref: str, tenant: str, store: Storage) -> str:
    """The store key that input reference ``ref`` names, checked against the tenant's prefix.

    Raises :class:`AbstandInputError` for a URL outside the store, another bucket, ``..`` or a key
    outside ``<tenant>/``; nothing is ever fetched from anywhere but the configured store.
    """
    if ref.startswith(UPLOAD_PREFIX):
        upload_id = ref[len(UPLOAD_PREFIX):]
        if "/" in upload_id:
            raise AbstandInputError(f"{ref!r}: an upload id has no '/'")
        return upload_key(tenant, upload_id)
    if "://" in ref:
        if ref.split("://", 1)[0].lower() in ("http", "https", "ftp"):
            raise AbstandInputError(f"{ref!r}: inputs are read from the store only, never fetched from a URL")
        key = store.key_from_uri(ref)
    else:
        key = check_key(ref)
    if not key.startswith(tenant_prefix(tenant)):
        raise AbstandInputError(f"{ref!r} is outside your storage prefix {tenant_prefix(tenant)!r}")
    return key


def overall_fraction(stage: str, fraction: float, stages: tuple[str, ...]) -> float:
    """Fraction of the whole job done, ``stage`` being ``fraction`` done, given the stages this job runs."""
    weights = [STAGE_WEIGHTS.get(name, 0.05) for name in stages]
    index = stages.index(stage) if stage in stages else 0
    done = sum(weights[:index]) + weights[index] * min(max(fraction, 0.0), 1.0)
    return round(done / sum(weights), 4)


def job_stages(preset: presets.Preset | None) -> tuple[str, ...]:
    """The stages a job with ``preset`` goes through (None: not known yet, taken as without exports)."""
    exporting = preset is not None and bool(preset.export.formats)
    middle = ("loading", "sampling", "distances", "statistics") + (("exporting",) if exporting else ())
    return ("fetching",) + middle + ("uploading",)


class Retrying:
    """Calls a storage operation, retrying :class:`StorageError` with doubling delays; counts the retries."""

    def __init__(self, attempts: int = 4, backoff: float = 1.0, sleep: Callable[[float], None] = time.sleep):
        self.attempts, self.backoff, self.sleep = attempts, backoff, sleep
        self.retries = 0
        self._counting = threading.Lock()  # uploads retry from several threads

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


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def run_job(job: dict, store: Storage, progress: Progress | None = None, *, attempts: int = 4,
            backoff: float = 1.0, max_input_bytes: int | None = None, measure=None) -> dict:
    """Run one job and return its manifest (also written to the store, last).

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

    Raises
    ------
    AbstandInputError
        Bad spec, preset or input file; the message names the key and the problem. Not worth a retry.
    StorageError
        The store failed ``attempts`` times in a row.
    """
    from .pipeline import measure_here, run_comparison  # pulls in the compiled distance engine

    report = progress or (lambda stage, fraction: None)
    job_id, tenant = job["id"], job["tenant"]
    preset = job_preset(job)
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
                                         on_artifact=uploads.add)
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
    retry(write_manifest, store, manifest)
    return manifest


def job_preset(job: dict) -> presets.Preset:
    """The job's resolved preset (raises :class:`AbstandInputError` for a bad spec or preset)."""
    spec = JobSpec.model_validate(job["spec"])
    return presets.resolve(spec.preset, spec.overrides)


class Inputs:
    """A job's two inputs fetched to a local folder: ``keys`` and ``local`` by side."""

    def __init__(self, store: Storage, keys: dict[str, str], local: dict[str, Path]):
        self.store, self.keys, self.local = store, keys, local

    @contextmanager
    def naming_stored_objects(self):
        """Input errors raised inside name the stored objects, not the worker's temporary copies."""
        try:
            yield
        except AbstandInputError as exc:
            message = str(exc)
            for side, path in self.local.items():
                message = message.replace(str(path), f"{self.store.url}/{self.keys[side]}")
            raise AbstandInputError(message) from None


def fetch_inputs(job: dict, store: Storage, folder: Path, retry: Retrying, report: Progress) -> Inputs:
    """Fetch the job's reference and actual into ``folder`` (stage "fetching")."""
    spec = JobSpec.model_validate(job["spec"])
    keys = {side: input_key(getattr(spec, side), job["tenant"], store) for side in ("reference", "actual")}
    report("fetching", 0.0)
    local = {}
    for i, (side, key) in enumerate(keys.items()):
        local[side] = folder / "inputs" / side / PurePosixPath(key).name
        local[side].parent.mkdir(parents=True)
        retry(store.get_file, key, local[side])
        report("fetching", (i + 1) / 2)
    return Inputs(store, keys, local)


def build_manifest(job: dict, state: str, *, started_at: str | None = None, preset: dict | None = None,
                   summary: dict | None = None, artifacts: list | None = None, timings: dict | None = None,
                   error: dict | None = None, storage_retries: int = 0, attempts: int | None = None) -> dict:
    """The record of a finished job: everything the status route shows, from the store alone."""
    return {
        "manifest_version": MANIFEST_VERSION,
        "id": job["id"],
        "tenant": job["tenant"],
        "state": state,
        "spec": job["spec"],
        "labels": job["spec"].get("labels", {}),
        "created_at": job.get("created_at"),
        "started_at": started_at,
        "finished_at": now(),
        "preset": preset,
        "timings": {k: round(v, 6) for k, v in (timings or {}).items()},
        "summary": summary,
        "artifacts": artifacts or [],
        "error": error,
        "storage_retries": storage_retries,
        "attempts": attempts if attempts is not None else job.get("attempt"),
    }


def write_manifest(store: Storage, manifest: dict) -> int:
    data = json.dumps(manifest, indent=2, allow_nan=False).encode()
    return store.put_bytes(manifest_key(manifest["tenant"], manifest["id"]), data)


def read_manifest(store: Storage, tenant: str, job_id: str) -> dict | None:
    """The job's manifest, or None while it has none (queued, running, or unknown)."""
    from .storage import ObjectNotFound

    try:
        return json.loads(store.get_bytes(manifest_key(tenant, job_id)))
    except ObjectNotFound:
        return None


def write_json(store: Storage, key: str, document: dict) -> int:
    return store.put_bytes(key, json.dumps(document, indent=2, allow_nan=False).encode())


def read_webhook(store: Storage, tenant: str, job_id: str) -> dict | None:
    """The job's webhook delivery record (``{"url", "state", "attempts": [...]}``), or None before the first."""
    from .storage import ObjectNotFound

    try:
        return json.loads(store.get_bytes(webhook_key(tenant, job_id)))
    except ObjectNotFound:
        return None


def status_from_manifest(manifest: dict, store: Storage, presign_expires: int,
                         artifact_url: Callable[[str], str]) -> dict:
    """A finished job's status document (what ``GET /v1/jobs/{id}`` answers), from its manifest alone.

    ``artifact_url(name)`` is the URL of an artifact where the store cannot presign one (the filesystem).
    """
    job_id, tenant = manifest["id"], manifest["tenant"]
    artifacts = []
    for item in manifest["artifacts"]:
        url = store.presigned_url(artifact_key(tenant, job_id, item["name"]), presign_expires) or artifact_url(
            item["name"])
        artifacts.append(dict(item, url=url))
    done = manifest["state"] == "succeeded"
    summary = manifest.get("summary")
    return {"id": job_id, "state": manifest["state"], "labels": manifest.get("labels") or {},
            "created_at": manifest.get("created_at"), "started_at": manifest.get("started_at"),
            "finished_at": manifest.get("finished_at"), "attempts": manifest.get("attempts"),
            "progress": {"stage": "uploading", "fraction": 1.0, "overall": 1.0} if done else None,
            "timings": manifest.get("timings") or {}, "summary": summary,
            "verdict": (summary or {}).get("verdict"), "artifacts": artifacts, "error": manifest.get("error")}
