"""Shared fixtures: where the shared test meshes live."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_meshes_dir() -> Path:
    """ABSTAND_SHARED_MESHES if set, else ``<repo>/../shared/data/meshes`` (CI lays shared/ beside the clone)."""
    return Path(os.environ.get("ABSTAND_SHARED_MESHES", REPO.parent / "shared" / "data" / "meshes"))


@pytest.fixture(scope="session")
def meshes_dir() -> Path:
    path = shared_meshes_dir()
    assert path.is_dir(), f"shared test meshes not found at {path} (set ABSTAND_SHARED_MESHES)"
    return path
