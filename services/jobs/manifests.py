"""A finished job's record in the store (``manifest.json``) and its webhook record, and the status read from them."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable

from services.errors import StorageError
from services.jobs.spec import (
    ACCEPTED_PREFIX,
    accepted_key,
    artifact_key,
    job_record_key,
    manifest_key,
    now,
    webhook_key,
)
from services.jobs.storage import ObjectNotFound, Storage

log = logging.getLogger("abstand.jobs")

MANIFEST_VERSION = 1
# A succeeded job's exports (``manifest["exports"]``): none asked; being drawn and uploaded (the numbers are
# stored: the job is done for listing, trends and its verdict); all stored; failed (``exports_error`` says why).
EXPORTS_NONE, EXPORTS_WRITING, EXPORTS_STORED, EXPORTS_FAILED = "none", "writing", "stored", "failed"


def build_manifest(job: dict, state: str, *, started_at: str | None = None, preset: dict | None = None,
                   summary: dict | None = None, artifacts: list | None = None, timings: dict | None = None,
                   error: dict | None = None, storage_retries: int = 0, attempts: int | None = None,
                   exports_pending: list[str] | None = None) -> dict:
    """The record of a finished job: everything the status route shows, from the store alone.

    A succeeded job's ``exports`` is "writing" with ``exports_pending`` (the artifact names still to
    come) when there are any, else "none"; :func:`exports_stored` and :func:`exports_failed` end them.
    """
    exports = None
    if state == "succeeded":
        exports = EXPORTS_WRITING if exports_pending else EXPORTS_NONE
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
        "exports": exports,
        "exports_pending": list(exports_pending or []) if exports == EXPORTS_WRITING else [],
        "exports_error": None,
        "picture": None,
    }


def exports_writing(manifest: dict | None) -> bool:
    """Whether ``manifest`` is a succeeded job's whose exports are still being written."""
    return manifest is not None and manifest.get("state") == "succeeded" and manifest.get("exports") == EXPORTS_WRITING


def summary_with_exports(summary: dict, drawn: dict, exported: list[dict]) -> dict:
    """The stored summary once its exports are drawn: the same numbers, plus what a comparison's summary
    says of its exports (``picture``, the exports' warnings, their artifacts), so ``summary.json`` reads as
    the CLI's once the exports are stored.

    Parameters
    ----------
    summary : dict
        The summary as reported at ``succeeded``; not changed.
    drawn : dict
        The copy of it the exports recorded themselves in (``picture``, ``warnings``).
    exported : list of dict
        The exports' artifacts (``name``, ``content_type``) as the pipeline lists them.
    """
    listed = [a for a in summary.get("artifacts", []) if a["name"] != "summary.json"]
    own = [a for a in summary.get("artifacts", []) if a["name"] == "summary.json"]
    completed = dict(summary, artifacts=listed + exported + own)
    if "warnings" in drawn:
        completed["warnings"] = list(drawn["warnings"])
    if drawn.get("picture") is not None:
        completed["picture"] = drawn["picture"]
    return completed


def exports_stored(manifest: dict, exported: list[dict], picture: dict | None, warnings: list[str],
                   timings: dict[str, float]) -> dict:
    """The manifest once every export is stored: ``exported`` joins ``artifacts``, the picture's record
    (``summary["picture"]`` of a comparison) is ``picture``, the exports' own warnings ``exports_warnings``,
    and ``timings`` gains the exports' stages. The numbers, the verdict and ``finished_at`` stay as reported
    (the caller passes the summary completed by :func:`summary_with_exports`)."""
    names = {item["name"] for item in exported}
    artifacts = sorted([a for a in manifest["artifacts"] if a["name"] not in names] + exported,
                       key=lambda item: item["name"])
    return dict(manifest, exports=EXPORTS_STORED, exports_pending=[], exports_error=None, artifacts=artifacts,
                picture=picture, exports_warnings=warnings,
                timings=dict(manifest.get("timings") or {}, **{k: round(v, 6) for k, v in timings.items()}))


def exports_failed(manifest: dict, problem: str, detail: str) -> dict:
    """The manifest once its exports have failed (``problem``: a slug, as a failed job's ``error``); the
    job stays succeeded with its numbers, and no export is listed."""
    return dict(manifest, exports=EXPORTS_FAILED, exports_pending=[],
                exports_error={"type": problem, "detail": detail})


def write_manifest(store: Storage, manifest: dict) -> int:
    """Write the job's manifest (its presence marks the job ended), then take it off the accepted list
    (once its exports are written, if it has any)."""
    data = json.dumps(manifest, indent=2, allow_nan=False).encode()
    size = store.put_bytes(manifest_key(manifest["tenant"], manifest["id"]), data)
    if exports_writing(manifest):  # not ended for good: a job Redis lost is still found (endings.requeue_lost)
        return size
    try:
        forget_accepted(store, manifest["tenant"], manifest["id"])
    except StorageError as exc:  # the watchdog finds the manifest and clears the entry later
        log.warning("job %s: still on the accepted list: %s", manifest["id"], exc)
    return size


def read_manifest(store: Storage, tenant: str, job_id: str) -> dict | None:
    """The job's manifest, or None while it has none (queued, running, or unknown)."""
    try:
        return json.loads(store.get_bytes(manifest_key(tenant, job_id)))
    except ObjectNotFound:
        return None


def write_json(store: Storage, key: str, document: dict) -> int:
    return store.put_bytes(key, json.dumps(document, indent=2, allow_nan=False).encode())


def read_webhook(store: Storage, tenant: str, job_id: str) -> dict | None:
    """The job's webhook delivery record (``{"url", "state", "attempts": [...]}``), or None before the first."""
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
    # a manifest from before exports left the path to succeeded had every artifact stored at its end
    exports = manifest.get("exports", EXPORTS_STORED if done else None)
    return {"id": job_id, "state": manifest["state"], "labels": manifest.get("labels") or {},
            "created_at": manifest.get("created_at"), "started_at": manifest.get("started_at"),
            "finished_at": manifest.get("finished_at"), "attempts": manifest.get("attempts"),
            "progress": {"stage": "uploading", "fraction": 1.0, "overall": 1.0} if done else None,
            "timings": manifest.get("timings") or {}, "summary": summary,
            "verdict": (summary or {}).get("verdict"), "alignment": (summary or {}).get("alignment"),
            "artifacts": artifacts, "error": manifest.get("error"), "expired": manifest.get("expired") or [],
            "exports": exports, "exports_pending": manifest.get("exports_pending") or [],
            "exports_error": manifest.get("exports_error"), "exports_warnings": manifest.get("exports_warnings") or [],
            "picture": manifest.get("picture")}



def write_accepted(store: Storage, job: dict) -> None:
    """Record an accepted job in the store: its record under its prefix, and an entry in the list of
    accepted jobs not yet ended (which :func:`write_manifest` clears)."""
    data = json.dumps(job, indent=2, allow_nan=False).encode()
    store.put_bytes(job_record_key(job["tenant"], job["id"]), data)
    store.put_bytes(accepted_key(job["tenant"], job["id"]), data)


def read_accepted(store: Storage, tenant: str, job_id: str) -> dict | None:
    """The job as the API accepted it, or None (unknown, or accepted before the store was the record)."""
    try:
        return json.loads(store.get_bytes(job_record_key(tenant, job_id)))
    except ObjectNotFound:
        return None


def accepted_not_ended(store: Storage, limit: int = 1000) -> list[tuple[str, str]]:
    """(tenant, job id) of the jobs accepted whose manifest had not been written when last looked at."""
    out = []
    for name in store.objects(ACCEPTED_PREFIX.rstrip("/"), limit=limit):
        tenant, _, job_id = name.rpartition(".")
        if tenant:
            out.append((tenant, job_id))
    return out


def forget_accepted(store: Storage, tenant: str, job_id: str) -> None:
    store.delete(accepted_key(tenant, job_id))
