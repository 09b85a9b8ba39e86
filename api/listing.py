"""``GET /v1/jobs``: a tenant's jobs in creation order, filtered, a page at a time, from the results index.

The index (:mod:`services.jobs.index`) holds one row per job, written as jobs are accepted, start and
end, so a page costs what the page holds, not what the store holds. A cursor is the last id of a page
(ids sort by creation time); ``next_cursor`` is null exactly when nothing more matches. The index is
derived: a queued or running job's progress and note come from the live state, as its status does.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Literal, ParamSpec, TypeVar

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response
from pydantic import BaseModel

from services import jobs
from services.jobs.index import rows as index_rows

from .deps import ERRORS, JOB_ID, CreatedWindow, created_window, get_runtime, tenant
from .jobs import Job, find_job
from .problems import Problem

router = APIRouter(prefix="/v1", tags=["jobs"])
VERDICTS = {"pass": True, "fail": False}
T = TypeVar("T")
P = ParamSpec("P")
State = Literal["queued", "running", "succeeded", "failed", "cancelled"]  # services.jobs.STATES


class JobList(BaseModel):
    jobs: list[Job]
    next_cursor: str | None = None


def index_errors(fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
    """``fn(*args, **kwargs)`` on the index, with its database unreachable answered as 503."""
    from sqlalchemy.exc import SQLAlchemyError

    try:
        return fn(*args, **kwargs)
    except SQLAlchemyError as exc:
        raise Problem("index-unavailable", "the results index is unreachable: "
                      + " ".join(str(exc).split())[:300]) from None


def label_filter(request: Request) -> dict[str, str]:
    """``{key: value}`` of the request's ``label.<key>=<value>`` parameters; a 422 for an empty key."""
    labels = {}
    for key, value in request.query_params.multi_items():
        if key.startswith("label."):
            if not key[len("label."):]:
                raise Problem("invalid-request", "label.: name the label, e.g. label.part=4711",
                              errors=[{"loc": key, "msg": "empty label name"}])
            labels[key[len("label."):]] = value
    return labels


def listed_document(row: dict, empty: dict) -> dict:
    """The JSON of an ended job's listing from its index row: what ``Job.model_validate(listed(row))
    .model_dump(mode="json")`` gives, without the two passes (the row's fields are already of the schema's
    types; ``tests/service/test_index.py`` holds the two equal). ``empty``: :func:`empty_job`."""
    return {**empty, **index_rows.listed(row)}


def empty_job() -> dict:
    """A listed job's fields that the index does not fill, as the model dumps them (its defaults)."""
    return Job.model_construct(id="", state="").model_dump(mode="json")


def listed_jobs(request: Request, tenant: str, found: list[dict], states: list[str] = ()) -> list[dict]:
    """Listed jobs (``Job``'s JSON) from index rows; a job not ended is shown as its status shows it (live
    progress), and left out when that state is no longer one of ``states``."""
    out = []
    empty = empty_job()
    for row in found:
        if row["state"] in jobs.TERMINAL:
            out.append(listed_document(row, empty))
            continue
        try:
            job = find_job(request, tenant, row["id"], details=False)
        except Problem as exc:  # the live state and the store are both out of reach: the index's view
            if exc.slug not in ("broker-unavailable", "storage-unavailable", "unknown-job"):
                raise
            job = Job.model_validate(index_rows.listed(row))
        if not states or job.state in states:
            out.append(job.model_copy(update={"summary": None, "artifacts": []}).model_dump(mode="json"))
    return out


def dumps(value: object) -> str:
    """JSON as ``JSONResponse`` renders it (and as the index stores it: ``database.dumps``)."""
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


# a succeeded job's progress as a listing shows it (complete)
DONE = dumps(index_rows.listed({"state": "succeeded", "id": "", "labels": {}, "created_ms": None, "started_ms": None,
                                "finished_ms": None, "attempts": None, "verdict": None, "error": None})["progress"])


def listed_template() -> str:
    """A listed job's JSON as a ``%`` format: the model's fields in its order, the fixed JSON of those an
    index row does not fill, ``%(name)s`` for those it does (:func:`services.jobs.index.rows.listed`'s)."""
    filled = set(index_rows.listed(dict.fromkeys(("id", "state", "labels", "created_ms", "started_ms", "finished_ms",
                                                  "attempts", "verdict", "error"))))
    return "{" + ",".join(f"{dumps(name)}:" + (f"%({name})s" if name in filled else dumps(value).replace("%", "%%"))
                          for name, value in empty_job().items()) + "}"


def listed_texts(found: list[tuple], template: str) -> list[str]:
    """Ended jobs' listings, the JSON text of :func:`listed_document`, from their
    :meth:`~services.jobs.index.Index.listing` tuples: the stored JSON is answered as it is (compact, as
    ``dumps`` renders it), nothing decoded, the times formatted all at once; ``tests/service/test_index.py``
    holds the bytes equal to the model's."""
    times = iter(index_rows.iso_times([ms for row in found for ms in row[2:5]]))
    out = []
    for job_id, state, _, _, _, attempts, labels, verdict, error in found:
        created, started, finished = ("null" if at is None else f'"{at}"' for at in (next(times), next(times),
                                                                                     next(times)))
        out.append(template % {
            "id": f'"{job_id}"', "state": STATE_TEXT.get(state) or dumps(state), "labels": labels,
            "created_at": created, "started_at": started, "finished_at": finished,
            "attempts": "null" if attempts is None else int(attempts),
            "progress": DONE if state == "succeeded" else "null", "verdict": verdict or "null",
            "error": error or "null"})
    return out


LISTED_TEMPLATE = listed_template()  # made once: the model's fields do not change while the process runs
STATE_TEXT = {state: dumps(state) for state in jobs.STATES}


def row_of(row: tuple) -> dict:
    """The row :func:`services.jobs.index.rows.listed` reads, from a listing tuple (JSON decoded)."""
    job_id, state, created, started, finished, attempts, labels, verdict, error = row
    return {"id": job_id, "state": state, "created_ms": created, "started_ms": started, "finished_ms": finished,
            "attempts": attempts, "labels": json.loads(labels),
            **{name: None if text is None else json.loads(text) for name, text in (("verdict", verdict),
                                                                                   ("error", error))}}


def page_text(request: Request, tenant: str, found: list[tuple], next_cursor: str | None, states: list[str]) -> str:
    """``JobList``'s JSON of a page of listing tuples: an ended job's made from its row's text, a job
    not ended as its status shows it (:func:`listed_jobs`)."""
    ended = [row for row in found if row[1] in jobs.TERMINAL]
    texts = dict(zip((row[0] for row in ended), listed_texts(ended, LISTED_TEMPLATE), strict=True))
    out = []
    for row in found:
        if row[0] in texts:
            out.append(texts[row[0]])
        else:
            out += [dumps(job) for job in listed_jobs(request, tenant, [row_of(row)], states)]
    return '{"jobs":[' + ",".join(out) + '],"next_cursor":' + dumps(next_cursor) + "}"


@router.get("/jobs", response_model=JobList, responses=ERRORS, summary="List your jobs, oldest first",
            description="Filter by label with `label.<key>=<value>` (e.g. `?label.part=4711`; several must all "
                        "match), by `state` (repeatable: any of them), by `verdict` (`pass` or `fail`: jobs with a "
                        "tolerance verdict) and by creation time (`created_after` inclusive, `created_before` "
                        "exclusive, ISO 8601). Pages of `limit` jobs; pass `next_cursor` as `cursor` for the next "
                        "page (null: no more). Listed jobs carry no summary, timings or artifacts (the verdict "
                        "they do): GET /v1/jobs/{id} for those.")
def list_jobs(request: Request, tenant: str = Depends(tenant),
              state: list[State] = Query([], description="Only jobs in one of these states."),  # noqa: B008
              verdict: Literal["pass", "fail"] | None = Query(None, description="Only jobs with that verdict."),
              created: CreatedWindow = Depends(created_window),  # noqa: B008
              limit: int = Query(50, ge=1, le=200),
              cursor: str | None = Query(None, pattern=JOB_ID.pattern, description="next_cursor of the page before."),
              ) -> Response:
    # state, verdict, cursor and the times are checked by their declared types, as the schema says (422 if not)
    labels = label_filter(request)
    index = index_errors(lambda: get_runtime(request).index)
    found, next_cursor = index_errors(
        index.listing, tenant, labels=labels, states=state, verdict=VERDICTS.get(verdict),
        created_after=created.after, created_before=created.before, cursor=cursor, limit=limit)
    # JobList's JSON as JSONResponse would answer it, made from the rows' text (listed_text)
    return Response(page_text(request, tenant, found, next_cursor, state).encode(), media_type="application/json")


def batch_jobs(request: Request, record: dict) -> dict[str, dict]:
    """``{job id: listed job with its max_deviation}`` of a batch's jobs, from the index (the jobs are
    labelled ``batch=<id>``); a job the index does not have yet is missing from it."""
    from services.jobs.batches import MAX_PAIRS

    tenant = record["tenant"]
    index = index_errors(lambda: get_runtime(request).index)
    found, _ = index_errors(index.list_jobs, tenant, labels={"batch": record["id"]}, limit=MAX_PAIRS)
    deviations = {row["id"]: row["max_deviation"] for row in found}
    return {job["id"]: dict(job, max_deviation=deviations[job["id"]]) for job in listed_jobs(request, tenant, found)}
