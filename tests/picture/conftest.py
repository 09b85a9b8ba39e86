"""Comparisons on the shared meshes (small sample counts), run once per session."""

from __future__ import annotations

import pytest
from picture_helpers import Run, compare

from services.presets import builtin_names


@pytest.fixture(scope="session")
def runs(meshes_dir, tmp_path_factory) -> dict[str, Run]:
    """Every built-in preset on fandisk (reference) against its 20% simplification (actual)."""
    return {name: compare(meshes_dir, tmp_path_factory.mktemp(name), name) for name in builtin_names()}


@pytest.fixture(scope="session")
def asymmetric(runs) -> Run:
    return runs["asymmetric"]
