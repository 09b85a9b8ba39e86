"""Small, odd and broken surface files, written fresh into tmp_path for each test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile
import pytest

# A unit cube, faces wound counter-clockwise seen from outside (positive volume).
CUBE_VERTICES = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64
)
# fmt: off
CUBE_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom z=0, normal -z
        [4, 5, 6], [4, 6, 7],  # top z=1, normal +z
        [0, 1, 5], [0, 5, 4],  # front y=0, normal -y
        [2, 3, 7], [2, 7, 6],  # back y=1, normal +y
        [1, 2, 6], [1, 6, 5],  # right x=1, normal +x
        [0, 4, 7], [0, 7, 3],  # left x=0, normal -x
    ],
    dtype=np.int64,
)
# fmt: on


def obj_text(vertices, faces) -> str:
    """OBJ text of a mesh (1-based indices, positions printed exactly)."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in face) for face in np.asarray(faces).tolist()]
    return "\n".join(lines) + "\n"


def write_strip_ply(path: Path, vertices, strips, *, binary: bool = True) -> Path:
    """A PLY whose faces are stored as one 'tristrips' element (vertex_indices lists, -1 restarts)."""
    vertex = np.array([tuple(v) for v in vertices], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    strip = np.empty(len(strips), dtype=[("vertex_indices", "O")])
    strip["vertex_indices"] = [np.asarray(s, dtype=np.int32) for s in strips]
    elements = [
        plyfile.PlyElement.describe(vertex, "vertex"),
        plyfile.PlyElement.describe(strip, "tristrips", val_types={"vertex_indices": "i4"}),
    ]
    plyfile.PlyData(elements, text=not binary).write(str(path))
    return path


@pytest.fixture
def write(tmp_path):
    """write(name, content) -> Path: a file in tmp_path holding str (UTF-8) or bytes."""

    def _write(name: str, content: str | bytes) -> Path:
        path = tmp_path / name
        path.write_bytes(content.encode() if isinstance(content, str) else content)
        return path

    return _write


@pytest.fixture
def cube():
    """(vertices (8, 3), faces (12, 3)) of the unit cube [0, 1]^3, outward; fresh copies per test."""
    return CUBE_VERTICES.copy(), CUBE_FACES.copy()


@pytest.fixture
def write_obj(write):
    """write_obj(name, vertices, faces) -> Path of an OBJ file in tmp_path."""
    return lambda name, vertices, faces: write(name, obj_text(vertices, faces))


@pytest.fixture
def cube_obj(write_obj):
    return write_obj("cube.obj", CUBE_VERTICES, CUBE_FACES)


@pytest.fixture
def strip_ply(tmp_path):
    """strip_ply(name, vertices, strips) -> Path of a binary PLY storing its faces as triangle strips."""
    return lambda name, vertices, strips: write_strip_ply(tmp_path / name, vertices, strips)
