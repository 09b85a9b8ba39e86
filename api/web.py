"""The page at ``/`` and its assets under ``/static/``: plain files, no server-side rendering.

The page (``services/web/static/``) talks to the same API as every other client, with the key its user
enters; it holds no data of its own. Its assets are committed, so an offline factory needs no CDN.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(str(resources.files("services") / "web" / "static"))
router = APIRouter(include_in_schema=False)


@router.get("/")
def page() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})


def static_files() -> StaticFiles:
    """The page's scripts, styles and the vendored viewer."""
    return StaticFiles(directory=STATIC, check_dir=True)
