"""The FastAPI application: HTTP in, calls to ``services`` and task submissions out. Nothing else."""

from __future__ import annotations

import logging

from fastapi import Body, Depends, FastAPI
from fastapi.responses import JSONResponse, PlainTextResponse, Response

from services import presets
from services.errors import PresetError
from services.settings import DEFAULT_TENANT, Settings, get_settings
from services.storage import StorageError

from . import problems
from .auth import tenant as tenant_of
from .problems import Problem

log = logging.getLogger("abstand.api")


class BodyLimit:
    """Answer 413 for a request body over ``limit`` bytes, declared or streamed."""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared and declared.isdigit() and int(declared) > self.limit:
            return await self._too_large(scope, receive, send)
        seen = 0

        async def counting_receive():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.limit:
                raise Problem("upload-too-large", f"the request body is over the limit of {self.limit} bytes")
            return message

        return await self.app(scope, counting_receive, send)

    async def _too_large(self, scope, receive, send):
        response = problems.problem_response(
            "upload-too-large", f"the request body is over the limit of {self.limit} bytes "
            "(ABSTAND_MAX_UPLOAD_BYTES)", scope.get("path"), {"Connection": "close"})
        await response(scope, receive, send)


def create_app(settings: Settings | None = None, celery_app=None) -> FastAPI:
    """The API for ``settings`` (default: from the environment), submitting to ``celery_app``."""
    from worker.app import make_celery

    settings = settings or get_settings()
    celery_app = celery_app or make_celery(settings)
    keys = settings.tenants_by_key()
    if not keys:
        log.warning("!!! ABSTAND_API_KEYS is empty: authentication is OFF, every caller is tenant %r !!!",
                    DEFAULT_TENANT)
    app = FastAPI(title="Abstand", version="1", description="Distances between 3D surfaces, as jobs.",
                  docs_url="/docs", openapi_url="/openapi.json")
    app.state.settings, app.state.celery, app.state.runtime = settings, celery_app, celery_app.abstand
    problems.install(app)
    app.add_middleware(BodyLimit, limit=settings.max_upload_bytes)

    app.state.keys = keys

    @app.get("/healthz", tags=["health"], summary="The process is up")
    def healthz():
        return {"status": "ok"}

    @app.get("/readyz", tags=["health"], summary="The broker and the storage are reachable",
             responses={503: {"description": "Not ready", "content": {problems.MEDIA_TYPE: {}}}})
    def readyz():
        runtime = app.state.runtime
        checks = {}
        try:
            runtime.live.ping()
            if settings.broker_url != settings.live_url:
                with celery_app.connection_for_write() as conn:
                    conn.ensure_connection(max_retries=1, timeout=2)
            checks["broker"] = "ok"
        except Exception as exc:  # noqa: BLE001 - any failure to reach the broker means not ready
            checks["broker"] = f"unreachable: {exc}"
        try:
            runtime.store.check()
            checks["storage"] = "ok"
        except StorageError as exc:
            checks["storage"] = f"unreachable: {exc}"
        if all(value == "ok" for value in checks.values()):
            return {"status": "ready", "checks": checks}
        slug = "broker-unavailable" if checks["broker"] != "ok" else "storage-unavailable"
        return problems.problem_response(slug, "; ".join(f"{k}: {v}" for k, v in checks.items()), "/readyz",
                                         checks=checks)

    @app.get("/v1/presets", tags=["presets"], summary="The built-in presets")
    def list_presets(tenant: str = Depends(tenant_of)):
        return {"presets": [{"name": name, "description": presets.resolve(name).description}
                            for name in presets.builtin_names()]}

    @app.get("/v1/presets/{name}", tags=["presets"], summary="One built-in preset, fully resolved",
             responses={404: {"content": {problems.MEDIA_TYPE: {}}}})
    def get_preset(name: str, tenant: str = Depends(tenant_of)):
        if name not in presets.builtin_names():
            raise Problem("unknown-preset", f"no built-in preset {name!r}; built-ins: "
                          f"{', '.join(presets.builtin_names())}")
        return presets.resolve(name).model_dump(mode="json")

    @app.get("/v1/schemas/preset", tags=["presets"], summary="The preset JSON Schema")
    def preset_schema(tenant: str = Depends(tenant_of)):
        return JSONResponse(presets.json_schema(), media_type="application/schema+json")

    @app.post("/v1/presets:validate", tags=["presets"], summary="Validate a preset; every error with its path")
    def validate_preset(document: dict = Body(..., description="A preset document (may 'extends' a built-in)."),  # noqa: B008
                        tenant: str = Depends(tenant_of)):
        try:
            resolved = presets.resolve(document)
        except PresetError as exc:
            errors = exc.errors or [{"loc": "(root)", "msg": str(exc)}]
            return {"valid": False, "errors": [dict(e, pointer=_pointer(e["loc"])) for e in errors], "preset": None}
        return {"valid": True, "errors": [], "preset": resolved.model_dump(mode="json")}

    @app.get("/metrics", tags=["health"], summary="Prometheus metrics (text format), service-wide",
             response_class=PlainTextResponse,
             responses={503: {"description": "Redis unreachable", "content": {problems.MEDIA_TYPE: {}}}})
    def metrics_route():
        from prometheus_client import CONTENT_TYPE_LATEST

        from worker.metrics import exposition
        from worker.state import LiveUnavailable
        from worker.webhooks import queue_for

        try:
            body = exposition(app.state.runtime.live, [settings.queue, queue_for(settings.queue)])
        except LiveUnavailable as exc:
            raise Problem("broker-unavailable", f"metrics live in Redis, which is unreachable: {exc}") from None
        return Response(body, media_type=CONTENT_TYPE_LATEST)

    from .batches import router as batches
    from .jobs import router
    from .listing import router as listing

    app.include_router(listing)
    app.include_router(router)
    app.include_router(batches)
    return app


def _pointer(loc: str) -> str:
    """``sampling.count`` as the JSON Pointer ``/sampling/count``."""
    if loc in ("(root)", ""):
        return ""
    return "/" + "/".join(part.replace("~", "~0").replace("/", "~1") for part in loc.split("."))
