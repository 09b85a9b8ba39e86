"""Job routes: submit (JSON or multipart), status from Redis or the manifest, artifacts, uploads, cancel."""

from __future__ import annotations

import logging
import re
import uuid
from collections.abc import Callable
from pathlib import PurePosixPath
from typing import Any

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, ValidationError
from starlette.datastructures import UploadFile

from services import jobs, limits, presets
from services.errors import AbstandInputError, LiveUnavailable, ObjectNotFound, PresetError, StorageError
from services.jobs import callbacks, metrics, retention, webhooks
from services.jobs.index import writes as index_writes
from services.jobs.live import quietly
from services.jobs.spec import subscribed
from services.jobs.storage import content_type

from .deps import ERRORS, JOB_ID, errors_of, get_runtime, live_errors, parse_json, storage_errors, tenant
from .problems import Problem

router = APIRouter(prefix="/v1", tags=["jobs"])
log = logging.getLogger("abstand.api")
SAFE_SUFFIX = re.compile(r"^\.[A-Za-z0-9]{1,8}$")
RETRY_AFTER = 2  # s: an artifact still being written (the QA line's exports take a few seconds)


class StageProgress(BaseModel):
    stage: str
    fraction: float
    overall: float


class Artifact(BaseModel):
    name: str
    size: int | None = None
    content_type: str
    url: str


class Job(BaseModel):
    id: str
    state: str
    labels: dict[str, str] = {}
    created_at: str | None = None
    started_at: str | None = None
    finished_at: str | None = None
    progress: StageProgress | None = None
    attempts: int | None = None
    timings: dict[str, float] = {}
    summary: dict[str, Any] | None = None
    verdict: dict[str, Any] | None = None  # summary.verdict, at the top for a QA line (tolerance presets)
    alignment: dict[str, Any] | None = None  # summary.alignment: the pose the actual was moved by
    artifacts: list[Artifact] = []
    error: dict[str, Any] | None = None
    note: str | None = None
    webhook: dict[str, Any] | None = None  # {"url", "state", "attempts": [{"attempt", "at", "status_code", "error"}]}
    expired: list[dict[str, Any]] = []  # artifacts the retention policy deleted: {"name", "kind", "size", "expired_at"}
    # a succeeded job's exports: "writing" (exports_pending still to come), "stored", "failed" (exports_error), "none"
    exports: str | None = None
    exports_pending: list[str] = []
    exports_error: dict[str, Any] | None = None
    exports_warnings: list[str] = []
    picture: dict[str, Any] | None = None  # what the exports drew (colours, groups, glyphs), once stored


SUBMIT_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": jobs.JobSpec.model_json_schema()},
            "multipart/form-data": {"schema": {
                "type": "object", "required": ["reference", "actual"],
                "properties": {
                    "reference": {"type": "string", "format": "binary"},
                    "actual": {"type": "string", "format": "binary"},
                    "job": {"type": "string", "description": "The job JSON without reference and actual."},
                }}},
        },
    }
}


async def _read_submission(request: Request) -> tuple[dict, dict[str, UploadFile]]:
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind == "multipart/form-data":
        form = await request.form()
        files = {side: form.get(side) for side in ("reference", "actual")}
        for side, value in files.items():
            if not isinstance(value, UploadFile):
                raise Problem("invalid-job", f"{side}: a multipart job needs a file field {side!r}",
                              errors=[{"loc": side, "msg": "file missing"}])
        raw = form.get("job") or "{}"
        if not isinstance(raw, str):
            raise Problem("malformed-request", "job: the form field 'job' holds the job JSON as text")
        document = await run_in_threadpool(parse_json, raw, "the form field 'job'")
        for side in files:
            if side in document:
                raise Problem("invalid-job", f"{side}: given both as a file and in the job JSON",
                              errors=[{"loc": side, "msg": "given twice"}])
            document[side] = "upload:pending"
        return document, files
    if kind in ("application/json", "") or kind.endswith("+json"):
        return await run_in_threadpool(parse_json, await request.body(), "the request body"), {}
    raise Problem("unsupported-media-type", f"send the job as application/json or multipart/form-data, not {kind!r}")


@router.post("/jobs", status_code=202, response_model=Job, openapi_extra=SUBMIT_BODY, responses=ERRORS,
             summary="Submit a comparison job")
async def submit_job(request: Request, tenant: str = Depends(tenant),
                     idempotency_key: str | None = Header(None, max_length=200)) -> JSONResponse:
    document, files = await _read_submission(request)
    try:
        spec = jobs.JobSpec.model_validate(document)
    except ValidationError as exc:
        errors = errors_of(exc)
        raise Problem("invalid-job", "; ".join(f"{e['loc']}: {e['msg']}" for e in errors), errors=errors) from None
    return await run_in_threadpool(submit, request, tenant, spec, files, idempotency_key)


def submit(request: Request, tenant: str, spec: jobs.JobSpec, files: dict, idempotency_key: str | None,
            job_id: str | None = None) -> JSONResponse:
    runtime = get_runtime(request)
    store, live, settings = runtime.store, runtime.live, runtime.settings
    try:  # a string preset is a built-in name, never a file on this server; within this service's limits
        presets.resolve(spec.preset, spec.overrides, limits=settings, files=False)
    except PresetError as exc:
        raise Problem("invalid-preset", str(exc), errors=exc.errors) from None
    try:
        limits.check_labels(spec.labels, settings)
    except limits.OverLimit as exc:
        raise Problem("invalid-job", str(exc), errors=exc.errors) from None
    if spec.callback_url and not settings.webhook_secret:
        raise Problem("invalid-job", "callback_url: this service has no webhook secret configured "
                      "(ABSTAND_WEBHOOK_SECRET), so it cannot sign callbacks", errors=[
                          {"loc": "callback_url", "msg": "webhooks are not configured"}])
    if spec.callback_url:  # before anything is stored or queued: a refused URL leaves no trace
        try:
            callbacks.check_callback_url(spec.callback_url, settings.callback_denied_networks,
                                         settings.callback_allowed_networks)
        except AbstandInputError as exc:
            raise Problem("invalid-job", str(exc), errors=[{"loc": "callback_url", "msg": str(exc)}]) from None
    names = {side: checked_upload(upload, side) for side, upload in files.items()}
    if not files:
        for side in ("reference", "actual"):
            try:
                key = jobs.input_key(getattr(spec, side), tenant, store)
            except AbstandInputError as exc:
                raise Problem("invalid-input", f"{side}: {exc}", errors=[{"loc": side, "msg": str(exc)}]) from None
            if storage_errors(store.size, key) is None:
                raise Problem("input-not-found", f"{side}: object {key!r} does not exist in the store",
                              errors=[{"loc": side, "msg": "no such object"}])
    job_id = job_id or jobs.new_job_id()
    if idempotency_key:
        existing = live_errors(live.claim_idempotency, tenant, idempotency_key, job_id)
        if existing:
            try:
                return job_response(request, tenant, existing, 202)
            except Problem as exc:
                if exc.slug != "unknown-job":
                    raise
                raise Problem("idempotency-conflict", f"a request with Idempotency-Key {idempotency_key!r} is "
                              "still being submitted; retry in a moment") from None
    accepted = False
    try:
        for side, upload in files.items():
            suffix = PurePosixPath(upload.filename or "").suffix
            name = side + (suffix.lower() if SAFE_SUFFIX.match(suffix) else "")
            key = jobs.job_prefix(tenant, job_id) + "inputs/" + name
            storage_errors(store.put_file, key, upload.file)
            setattr(spec, side, key)
        job = {"id": job_id, "tenant": tenant, "spec": spec.model_dump(mode="json"), "created_at": jobs.now(),
               "queue": settings.queue}
        if names:  # the uploaded files' own names, for the summary and the preview's title
            job["names"] = names
        live_errors(live.create, job_id, {"tenant": tenant, "state": "queued", "job": job,
                                           "created_at": job["created_at"]})
        try:  # the store is the job's record from here on, before it is queued
            accepted = True
            storage_errors(jobs.write_accepted, store, job)
            index_writes.accepted(runtime, job)
        except Problem:
            quietly(live.delete, job_id)
            raise
        try:
            runtime.producer.send_job(job, settings.queue)
        except Exception as exc:  # noqa: BLE001 - kombu raises several types for an unreachable broker
            quietly(live.delete, job_id)
            raise Problem("broker-unavailable", f"the job queue is unreachable, nothing was queued: {exc}") from None
        metrics.count(live, "abstand_jobs_submitted_total")
    except Problem:
        if idempotency_key:
            quietly(live.release_idempotency, tenant, idempotency_key)
        if accepted:  # answered as not accepted: no watchdog may queue it later
            _quietly_in_store(jobs.forget_accepted, store, tenant, job_id)
            _quietly_in_store(store.delete, jobs.job_record_key(tenant, job_id))
            index_writes.forgotten(runtime, tenant, job_id)
        raise
    return job_response(request, tenant, job_id, 202)


def checked_upload(upload: UploadFile, field: str) -> str:
    """The sanitised name of an uploaded input that the readers can use; a 422 invalid-upload naming the
    file if not (:func:`services.jobs.check_input_file`)."""
    name = jobs.sanitised_name(upload.filename, field)
    try:
        jobs.check_input_file(upload.file, name)
    except AbstandInputError as exc:
        raise Problem("invalid-upload", f"{field}: {exc}", errors=[{"loc": field, "msg": str(exc),
                                                                   "filename": name}]) from None
    return name


def _quietly_in_store(fn: Callable[..., object], *args: object) -> None:
    try:
        fn(*args)
    except StorageError as exc:
        log.warning("store not cleaned up: %s", exc)


def job_response(request: Request, tenant: str, job_id: str, status: int = 200) -> JSONResponse:
    job = find_job(request, tenant, job_id)
    return JSONResponse(job.model_dump(mode="json"), status_code=status,
                        headers={"Location": f"/v1/jobs/{job_id}"})


def find_job(request: Request, tenant: str, job_id: str, details: bool = True) -> Job:
    """Live state from Redis while the job runs; the manifest once it is done or when Redis has forgotten."""
    if not JOB_ID.match(job_id):
        raise Problem("unknown-job", f"no job {job_id!r}")
    runtime = get_runtime(request)
    live_down = None
    try:
        record = runtime.live.get(job_id)
    except LiveUnavailable as exc:
        record, live_down = None, exc  # finished jobs are still served from their manifests
    if record and record.get("tenant") != tenant:
        record = None
    if record is None or record.get("state") in jobs.TERMINAL:
        try:
            manifest = jobs.read_manifest(runtime.store, tenant, job_id)
        except StorageError as exc:
            if record is None:
                raise Problem("storage-unavailable", str(exc)) from None
            manifest = None
        if manifest is None and record is not None:  # ended while the store was down: its outcome is held
            manifest = quietly(runtime.live.held_outcome, job_id)
        if manifest is not None:
            return from_manifest(request, manifest, details)
    if record is None:  # accepted, but unknown to the live state: the store has its record
        accepted = storage_errors(jobs.read_accepted, runtime.store, tenant, job_id)
        if accepted is not None:
            why = "its live state is out of reach" if live_down else "the live state lost it"
            return Job(id=job_id, state="queued", labels=accepted["spec"].get("labels", {}),
                       created_at=accepted.get("created_at"), note=f"accepted; {why}: it is queued again")
    if record is None and live_down:
        raise Problem("broker-unavailable", f"job {job_id} has no manifest yet, and its live state is out of "
                      f"reach: {live_down}")
    if record is None:
        raise Problem("unknown-job", f"no job {job_id!r}")
    spec = (record.get("job") or {}).get("spec", {})
    return Job(id=job_id, state=record["state"], labels=spec.get("labels", {}), created_at=record.get("created_at"),
               started_at=record.get("started_at"), finished_at=record.get("finished_at"),
               progress=record.get("progress"), attempts=record.get("attempts"), error=record.get("error"),
               note=record.get("note"))


def from_manifest(request: Request, manifest: dict, details: bool = True) -> Job:
    """The status of a finished job; without ``details`` (the listing) no artifact URLs or webhook record."""
    runtime = get_runtime(request)
    job_id, tenant = manifest["id"], manifest["tenant"]
    if not details:
        manifest = dict(manifest, artifacts=[])
    status = jobs.status_from_manifest(manifest, runtime.store, runtime.settings.presign_expires, lambda name: str(
        request.url_for("get_artifact", job_id=job_id, name=name)))
    if details and subscribed(manifest.get("spec") or {}, f"job.{manifest['state']}"):
        try:
            record = jobs.read_webhook(runtime.store, tenant, job_id)
        except StorageError:  # the job's status still answers while the store is down
            record = None
        status["webhook"] = record or {"url": manifest["spec"]["callback_url"], "state": "pending", "attempts": []}
    return Job.model_validate(status)


@router.get("/jobs/{job_id}", response_model=Job, responses=ERRORS, summary="A job's state, progress and results")
def get_job(job_id: str, request: Request, tenant: str = Depends(tenant)) -> Job:
    return find_job(request, tenant, job_id)


@router.delete("/jobs/{job_id}", response_model=Job, status_code=202, responses=ERRORS,
               summary="Cancel a queued or running job (a running one stops at its next progress report)",
               description="DELETE cancels; it does not erase. The job stays readable with GET /v1/jobs/{job_id} "
                           "(state `cancelled`, its manifest and webhook kept), because the store is the record of "
                           "every job the API accepted. A job that already succeeded or failed answers 409 "
                           "job-finished; cancelling a cancelled job answers 202 with its state.")
@router.post("/jobs/{job_id}:cancel", response_model=Job, status_code=202, responses=ERRORS, deprecated=True,
             summary="Cancel a job: the same as DELETE /v1/jobs/{job_id}")
def cancel_job(job_id: str, request: Request, tenant: str = Depends(tenant)) -> JSONResponse:
    job = find_job(request, tenant, job_id)
    if job.state in ("succeeded", "failed"):
        raise Problem("job-finished", f"job {job_id} already {job.state}; there is nothing to cancel")
    if job.state not in jobs.TERMINAL:
        runtime = get_runtime(request)
        live_errors(runtime.live.update, job_id, state="cancelled", finished_at=jobs.now())
        if job.state == "queued":  # no worker will write its manifest: the API does
            record = live_errors(runtime.live.get, job_id)
            manifest = jobs.build_manifest(record["job"], "cancelled")
            storage_errors(jobs.write_manifest, runtime.store, manifest)
            webhooks.job_ended(runtime, manifest, record["job"].get("queue"))
    return JSONResponse(find_job(request, tenant, job_id).model_dump(mode="json"), status_code=202)


@router.get("/jobs/{job_id}/artifacts/{name:path}", name="get_artifact", responses=ERRORS,
            summary="Download an artifact (the filesystem store's artifact URL)")
def get_artifact(job_id: str, name: str, request: Request, tenant: str = Depends(tenant)) -> StreamingResponse:
    if not JOB_ID.match(job_id):
        raise Problem("unknown-job", f"no job {job_id!r}")
    runtime = get_runtime(request)
    manifest = storage_errors(jobs.read_manifest, runtime.store, tenant, job_id)
    if manifest is None:
        raise Problem("unknown-job", f"no finished job {job_id!r}")
    gone = retention.expired_entry(manifest, name)
    if gone is not None:
        raise Problem("artifact-expired", f"artifact {name!r} of job {job_id} was deleted on {gone['expired_at']} "
                      f"by the retention policy ({gone['kind']})", expired_at=gone["expired_at"])
    if name not in {item["name"] for item in manifest["artifacts"]}:
        if jobs.exports_writing(manifest) and name in manifest.get("exports_pending", []):
            raise Problem("artifact-not-ready", f"artifact {name!r} of job {job_id} is still being written (the "
                          "job's exports: writing); ask again later", headers={"Retry-After": str(RETRY_AFTER)})
        raise Problem("unknown-artifact", f"job {job_id} has no artifact {name!r}")
    try:
        body = storage_errors(runtime.store.open, jobs.artifact_key(tenant, job_id, name))
    except ObjectNotFound:
        raise Problem("unknown-artifact", f"artifact {name!r} of job {job_id} is missing from the store") from None
    chunks = iter(lambda: body.read(1 << 20), b"")
    return StreamingResponse(chunks, media_type=content_type(name),
                             headers={"Content-Disposition": f'attachment; filename="{PurePosixPath(name).name}"'})


@router.post("/uploads", status_code=201, responses=ERRORS, summary="Upload an input; use it as 'upload:<id>'",
             openapi_extra={"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
                 "type": "object", "required": ["file"],
                 "properties": {"file": {"type": "string", "format": "binary"}}}}}}})
async def upload(request: Request, tenant: str = Depends(tenant)) -> dict:
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "multipart/form-data":
        raise Problem("unsupported-media-type", "upload a file as multipart/form-data field 'file'")
    form = await request.form()
    file = form.get("file")
    if not isinstance(file, UploadFile):
        raise Problem("invalid-request", "file: the multipart field 'file' is missing",
                      errors=[{"loc": "file", "msg": "file missing"}])
    name = await run_in_threadpool(checked_upload, file, "file")
    # the id carries the file's name, so a job using it names the file as the client sent it
    upload_id = f"{uuid.uuid4().hex}-{name}"
    key = jobs.upload_key(tenant, upload_id)
    size = await run_in_threadpool(storage_errors, get_runtime(request).store.put_file, key, file.file)
    return {"id": upload_id, "ref": jobs.UPLOAD_PREFIX + upload_id, "key": key, "size": size, "name": name}


@router.get("/uploads", responses=ERRORS, summary="Your uploads, to use again as 'upload:<id>'")
def list_uploads(request: Request, tenant: str = Depends(tenant),
                 limit: int = Query(200, ge=1, le=1000)) -> dict:
    ids = storage_errors(get_runtime(request).store.objects, jobs.tenant_prefix(tenant) + "uploads/", limit)
    # an id is "<uuid hex>-<the file's name>" (POST /v1/uploads)
    return {"uploads": [{"id": i, "ref": jobs.UPLOAD_PREFIX + i, "name": i.partition("-")[2] or i} for i in ids]}
