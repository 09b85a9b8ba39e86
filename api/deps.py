"""Dependencies and error translations that every route module shares."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Annotated, ParamSpec, TypeVar

from fastapi import Query, Request
from pydantic import BeforeValidator, ValidationError

from services import limits
from services.errors import LiveUnavailable, StorageError
from services.jobs.runtime import Runtime

from .auth import tenant
from .problems import MEDIA_TYPE, Problem

__all__ = ["ERRORS", "JOB_ID", "CreatedWindow", "DateTime", "created_window", "errors_of", "live_errors", "get_runtime",
           "parse_json", "storage_errors", "tenant"]
T = TypeVar("T")
P = ParamSpec("P")
JOB_ID = re.compile(r"^[0-9a-f]{32}$")
ERRORS = {code: {"content": {MEDIA_TYPE: {}}} for code in (401, 404, 409, 410, 413, 415, 422, 503)}
_DATE_TIME = re.compile(r"^\d{4}-\d{2}-\d{2}[Tt ]\d{2}:\d{2}:\d{2}")


def _date_time_text(value: object) -> object:
    # a date and a time of day as text (the schema's date-time): pydantic alone would also take a bare
    # date, or a number as unix seconds
    if isinstance(value, str) and not _DATE_TIME.match(value):
        raise ValueError("not a date-time like 2026-12-13T08:00:00Z (UTC if no offset)")
    return value


DateTime = Annotated[datetime, BeforeValidator(_date_time_text)]


def _utc(at: datetime | None) -> str | None:
    if at is None:
        return None
    return (at.replace(tzinfo=timezone.utc) if at.tzinfo is None else at).isoformat()


@dataclass(frozen=True)
class CreatedWindow:
    """The creation-time bounds of a listing or a trend, as ISO strings in UTC (None: unbounded)."""

    after: str | None
    before: str | None


def created_window(
        created_after: DateTime | None = Query(None, description="Only jobs created at or after this time "  # noqa: B008
                                               "(inclusive; ISO 8601, UTC if no offset)."),
        created_before: DateTime | None = Query(None, description="Only jobs created before this time "  # noqa: B008
                                                "(exclusive; ISO 8601, UTC if no offset)."),
) -> CreatedWindow:
    """The ``created_after`` / ``created_before`` query parameters that ``GET /v1/jobs`` and ``GET /v1/trends``
    share (a dependency: one declaration, one schema)."""
    return CreatedWindow(_utc(created_after), _utc(created_before))


def get_runtime(request: Request) -> Runtime:
    """The process's :class:`Runtime` (settings, store, live state, producer)."""
    return request.app.state.runtime


def live_errors(fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)``, with Redis unreachable answered as 503 broker-unavailable."""
    try:
        return fn(*args, **kwargs)
    except LiveUnavailable as exc:
        raise Problem("broker-unavailable", f"the job queue is unreachable, nothing was queued: {exc}") from None


def storage_errors(fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)``, with the store failing answered as 503 storage-unavailable."""
    try:
        return fn(*args, **kwargs)
    except StorageError as exc:
        raise Problem("storage-unavailable", str(exc)) from None


def errors_of(exc: ValidationError) -> list[dict]:
    """pydantic's errors as the problem documents' ``errors``: ``[{"loc": "a.b", "msg": ...}]``."""
    return [{"loc": ".".join(str(p) for p in e["loc"]) or "(body)", "msg": e["msg"]} for e in exc.errors()]


def parse_json(data: str | bytes, where: str) -> dict:
    """A JSON object from a body or form field, nested at most ``limits.MAX_JSON_DEPTH`` deep and at most
    ``limits.MAX_JSON_BYTES`` long; a 422 malformed-request if not. CPU-bound: call it off the event loop.

    FastAPI's own body parsing has no depth limit (a few hundred levels end in a RecursionError).
    """
    try:
        document = limits.loads(data, where)
    except limits.TooDeep as exc:
        raise Problem("malformed-request", str(exc)) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Problem("malformed-request", f"{where} is not valid JSON: {exc}") from None
    if not isinstance(document, dict):
        raise Problem("malformed-request", f"{where} must be a JSON object")
    return document
