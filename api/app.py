"""The FastAPI application: HTTP in, calls to ``services.jobs`` and task submissions out. Nothing else.

The API never imports ``worker/`` nor the distance engine: it submits work through the runtime's
send-only producer (:class:`services.jobs.producer.Producer`).
"""

from __future__ import annotations

import logging

from fastapi import FastAPI
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.jobs.runtime import Runtime
from services.jobs.settings import DEFAULT_TENANT, Settings, get_settings

from . import problems
from .problems import Problem

log = logging.getLogger("abstand.api")


class BodyLimit:
    """Answer 413 for a request body over ``limit`` bytes, declared or streamed."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared and declared.isdigit() and int(declared) > self.limit:
            return await self._too_large(scope, receive, send)
        seen = 0

        async def counting_receive() -> Message:
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise Problem("upload-too-large", f"the request body is over the limit of {self.limit} bytes")
            return message

        return await self.app(scope, counting_receive, send)

    async def _too_large(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = problems.problem_response(
            "upload-too-large", f"the request body is over the limit of {self.limit} bytes "
            "(ABSTAND_MAX_UPLOAD_BYTES)", scope.get("path"), {"Connection": "close"})
        await response(scope, receive, send)


def create_app(settings: Settings | None = None, runtime: Runtime | None = None) -> FastAPI:
    """The API for ``settings`` (default: from the environment), or for an existing ``runtime`` (the laptop
    mode shares its worker's)."""
    settings = runtime.settings if runtime is not None else settings or get_settings()
    runtime = runtime or Runtime(settings)
    keys = settings.tenants_by_key()
    if not keys:
        log.warning("!!! ABSTAND_API_KEYS is empty: authentication is OFF, every caller is tenant %r !!!",
                    DEFAULT_TENANT)
    app = FastAPI(title="Abstand", version="1", description="Distances between 3D surfaces, as jobs.",
                  docs_url="/docs", openapi_url="/openapi.json")
    app.state.settings, app.state.runtime, app.state.keys = settings, runtime, keys
    problems.install(app)
    app.add_middleware(BodyLimit, limit=settings.max_upload_bytes)

    from . import batches, health, jobs, listing, presets, trends, web

    for module in (health, presets, listing, jobs, batches, trends, web):
        app.include_router(module.router)
    app.mount("/static", web.static_files(), name="static")
    return app
