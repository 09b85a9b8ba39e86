"""The one table of readers: every input format's extension and the function that parses it.

``formats`` holds the mesh readers (OBJ, PLY, STL, OFF, glTF) and NPY; ``textclouds`` XYZ/TXT and PTS;
``threemf`` 3MF; ``scanners`` E57 and LAS/LAZ (whose libraries are imported when such a file is read).
Which extensions are meshes and which clouds: ``formats.MESH_FORMATS`` / ``formats.CLOUD_FORMATS``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from services.surface import formats, scanners, textclouds, threemf
from services.surface.formats import RawSurface

READERS: dict[str, Callable[[Path, bytes, int | None], RawSurface]] = {
    **formats.READERS,
    "3mf": threemf.read_3mf,
    "xyz": textclouds.read_xyz,
    "txt": textclouds.read_xyz,
    "pts": textclouds.read_pts,
    "e57": scanners.read_scan,
    "las": scanners.read_scan,
    "laz": scanners.read_scan,
}


def read_surface(path: Path, data: bytes, fmt: str, max_elements: int | None = None) -> RawSurface:
    """Parse ``data`` (the bytes of ``path``) as format ``fmt`` (a key of ``READERS``)."""
    return READERS[fmt](path, data, max_elements)
