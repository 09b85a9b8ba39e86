"""What a job is: the spec a client submits, its id, where its objects live, its stages.

A job is one comparison whose inputs and outputs live in object storage under ``<tenant>/jobs/<id>/``.
"""

from __future__ import annotations

import os
import re
import time
from datetime import datetime, timezone
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from services import presets
from services.errors import AbstandInputError
from services.jobs.storage import Storage, check_key
from services.limits import Limits

STATES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")
UPLOAD_PREFIX = "upload:"
# The form of a callback URL, in the schema too (clients see it); the validator below is the whole check.
CALLBACK_PATTERN = r"^[Hh][Tt][Tt][Pp][Ss]?://[^/?#\s]+([/?#]\S*)?$"
Event = Literal["job.succeeded", "job.failed", "job.cancelled", "trend.alarm"]
# a job's end, sent to callback_url by default
JOB_EVENTS: tuple[Event, ...] = ("job.succeeded", "job.failed", "job.cancelled")
EVENTS: tuple[Event, ...] = JOB_EVENTS + ("trend.alarm",)  # trend.alarm: only to a callback that opts in


class JobSpec(BaseModel):
    """What a client submits: two inputs, a preset, overrides and free labels."""

    model_config = ConfigDict(extra="forbid")

    reference: str = Field(description="Object key (e.g. 'tenant-a/scans/cad.obj'), s3:// or file:// URI "
                                       "inside the store, or 'upload:<id>' from POST /v1/uploads.",
                           min_length=1, max_length=1024, examples=["tenant-a/scans/cad.obj"])
    actual: str = Field(description="Like reference.", min_length=1, max_length=1024,
                        examples=["tenant-a/scans/part-0042.obj"])
    preset: str | dict[str, Any] = Field("asymmetric", description="A built-in name, or an inline preset "
                                                                   "(which may 'extends' a built-in).")
    overrides: dict[str, Any] = Field(default_factory=dict, description="Nested keys shaped like a preset.")
    labels: dict[str, str] = Field(default_factory=dict, description="Free key/values returned with the job.")
    callback_url: str | None = Field(None, min_length=8, max_length=2048,
                                     json_schema_extra={"pattern": CALLBACK_PATTERN},
                                     description="http(s) URL that gets the job's status, signed, once it ends "
                                                 "(see docs/service.md).")
    callback_events: list[Event] = Field(list(JOB_EVENTS), min_length=1, max_length=len(EVENTS),
                                         description="The events callback_url gets: the job's end (job.<state>, "
                                                     "by default) and, when listed, trend.alarm (its point on a "
                                                     "label's control chart violates a rule; see docs/service.md).")

    @field_validator("callback_url")
    @classmethod
    def _http_only(cls, url: str | None) -> str | None:
        # Only the form here: the worker validates specs again, offline. Where the host points is checked
        # at submit and at each delivery (services.jobs.callbacks.check_callback_url).
        from services.jobs.callbacks import split_callback_url

        if url is not None:
            if not re.match(CALLBACK_PATTERN, url):
                raise ValueError("must be an http:// or https:// URL with a host, and no spaces")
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


def job_record_key(tenant: str, job_id: str) -> str:
    """The job as the API accepted it: written before the API answers 202, so the store is its record."""
    return job_prefix(tenant, job_id) + "job.json"


ACCEPTED_PREFIX = "_accepted/"
"""Jobs accepted and not yet ended, across tenants: what the watchdog queues again if Redis lost them."""


def accepted_key(tenant: str, job_id: str) -> str:
    return f"{ACCEPTED_PREFIX}{tenant}.{job_id}"


def webhook_key(tenant: str, job_id: str) -> str:
    return job_prefix(tenant, job_id) + "webhook.json"


def alarm_key(tenant: str, job_id: str) -> str:
    """The job's trend.alarm: what it found and its delivery attempts (like ``webhook.json``)."""
    return job_prefix(tenant, job_id) + "alarm.json"


def subscribed(spec: dict, event: str) -> bool:
    """Whether a job's callback gets ``event`` (a job spec as stored: ``callback_events`` defaults to the
    job's end, as for jobs accepted before it existed)."""
    events = spec.get("callback_events")
    return bool(spec.get("callback_url")) and event in (JOB_EVENTS if events is None else events)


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


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def job_preset(job: dict, limits: Limits | None = None) -> presets.Preset:
    """The job's resolved preset within ``limits`` (default: the environment's); raises
    :class:`AbstandInputError` for a bad spec or preset, :class:`services.limits.OverLimit` over a limit.

    A string preset is a built-in name only: a job never reads a preset file on the worker's disk.
    """
    spec = JobSpec.model_validate(job["spec"])
    return presets.resolve(spec.preset, spec.overrides, limits=limits, files=False)

