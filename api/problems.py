"""RFC 9457 problem details: every error the API answers, with a stable ``type`` and a readable detail."""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("abstand.api")
MEDIA_TYPE = "application/problem+json"

# slug -> (status, title); the type URI is /problems/<slug> (served, and listed in docs/service.md).
PROBLEMS = {
    "malformed-request": (422, "The request body is not valid JSON or form data"),
    "invalid-request": (422, "A parameter or header of the request is invalid"),
    "invalid-job": (422, "The job is invalid"),
    "invalid-preset": (422, "The preset is invalid"),
    "invalid-input": (422, "An input reference is not allowed"),
    "input-not-found": (422, "An input object does not exist"),
    "invalid-upload": (422, "An uploaded file is empty, of an unknown type or not readable"),
    "unauthorized": (401, "Missing or unknown API key"),
    "unknown-job": (404, "No such job"),
    "unknown-preset": (404, "No such preset"),
    "unknown-artifact": (404, "No such artifact"),
    "unknown-batch": (404, "No such batch"),
    "not-found": (404, "No such resource"),
    "method-not-allowed": (405, "Method not allowed"),
    "idempotency-conflict": (409, "The same Idempotency-Key is in flight"),
    "job-finished": (409, "The job has already finished"),
    "artifact-not-ready": (409, "The artifact is still being written"),
    "artifact-expired": (410, "The artifact was deleted by the retention policy"),
    "upload-too-large": (413, "The upload is over the size limit"),
    "unsupported-media-type": (415, "Unsupported content type"),
    "broker-unavailable": (503, "The job queue is unreachable"),
    "storage-unavailable": (503, "Object storage is unreachable"),
    "index-unavailable": (503, "The results index (its database) is unreachable"),
    "http-error": (400, "The request was refused"),
    "internal-error": (500, "Internal error"),
}
_BY_STATUS = {400: "malformed-request", 404: "not-found", 405: "method-not-allowed", 413: "upload-too-large",
              415: "unsupported-media-type"}


def problem_type(slug: str) -> str:
    return f"/problems/{slug}"


class Problem(Exception):
    """Raise anywhere in a route to answer a problem+json response."""

    def __init__(self, slug: str, detail: str, *, headers: dict[str, str] | None = None, **extra: object) -> None:
        self.slug, self.detail, self.headers, self.extra = slug, detail, headers, extra
        self.status = PROBLEMS[slug][0]
        super().__init__(detail)


def problem_response(slug: str, detail: str, instance: str | None = None, headers: Mapping[str, str] | None = None,
                     status: int | None = None, **extra: object) -> JSONResponse:
    default, title = PROBLEMS[slug]
    status = status or default
    body = {"type": problem_type(slug), "title": title, "status": status, "detail": detail}
    if instance:
        body["instance"] = instance
    body.update(extra)
    return JSONResponse(body, status_code=status, media_type=MEDIA_TYPE, headers=headers)


def _loc(loc: Sequence[int | str]) -> str:
    parts = [str(p) for p in loc if p not in ("body", "query", "path", "header")]
    return ".".join(parts) or "(body)"


def allowed_methods(request: Request) -> str:
    """The ``Allow`` header of a 405: the methods the OpenAPI document gives the path's resource.

    Starlette lists only the methods of the first route whose path matched, but a resource has a route
    per method (GET and DELETE /v1/jobs/{job_id}); and ``/v1/jobs/{id}:cancel`` matches
    ``/v1/jobs/{job_id}`` too, so the template with the most literal characters is the resource.
    """
    path, found, best = request.url.path, "", -1
    for template, operations in request.app.openapi()["paths"].items():
        pattern = re.sub(r"\\{[^}]*\\}", ".+", re.escape(template))  # {name:path} holds slashes
        literal = len(re.sub(r"{[^}]*}", "", template))
        if re.fullmatch(pattern, path) and literal > best:
            found, best = ", ".join(sorted(method.upper() for method in operations)), literal
    return found


def install(app: FastAPI) -> None:
    """Route every error through :func:`problem_response`; no traceback ever reaches a client."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response(exc.slug, exc.detail, request.url.path, exc.headers, **exc.extra)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": _loc(e["loc"]), "msg": e["msg"]} for e in exc.errors()]
        detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in errors)
        return problem_response("invalid-request", detail, request.url.path, errors=errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        slug = _BY_STATUS.get(exc.status_code)
        status = None if slug else exc.status_code
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:
            headers = dict(headers or {}, Allow=allowed_methods(request))
        return problem_response(slug or "http-error", str(exc.detail), request.url.path, headers, status=status)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return problem_response("internal-error", f"an internal error occurred ({type(exc).__name__}); "
                                "it has been logged", request.url.path)

    @app.get("/problems/{slug}", include_in_schema=False)
    async def _describe(slug: str) -> dict:
        if slug not in PROBLEMS:
            raise Problem("not-found", f"no problem type {slug!r}")
        status, title = PROBLEMS[slug]
        return {"type": problem_type(slug), "title": title, "status": status}
