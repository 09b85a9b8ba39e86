"""The one table of readers: every input format's extension and the function that parses it.

``formats`` holds the mesh readers (OBJ, PLY, STL, OFF, glTF) and NPY; ``textclouds`` XYZ/TXT and PTS;
``threemf`` 3MF; ``scanners`` E57 and LAS/LAZ; ``cad`` STEP/IGES (tessellated as a ``Tessellation`` says). The
libraries of scans and CAD files are imported only when such a file is read.
Which extensions are meshes and which clouds: ``formats.MESH_FORMATS`` / ``formats.CLOUD_FORMATS``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from services.surface import formats, scanners, textclouds, threemf
from services.surface.cad import CAD_FORMATS, Tessellation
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


def _read_cad(path: Path, data: bytes, fmt: str, max_elements: int | None,
              tessellation: Tessellation | None = None) -> RawSurface:
    from services.surface.cad import read_cad  # Open CASCADE is imported only when a CAD file is read

    mesh = read_cad(path, data, fmt, max_elements, tessellation)
    return RawSurface(mesh.vertices, mesh.faces, units="millimeters", warnings=mesh.warnings,
                      regions=mesh.regions, region_names=mesh.region_names, cad=mesh.cad)


def _cad_reader(fmt: str) -> Callable[[Path, bytes, int | None], RawSurface]:
    return lambda path, data, max_elements: _read_cad(path, data, fmt, max_elements)


READERS.update({fmt: _cad_reader(fmt) for fmt in CAD_FORMATS})  # with the default tessellation


def read_surface(path: Path, data: bytes, fmt: str, max_elements: int | None = None,
                 tessellation: Tessellation | None = None) -> RawSurface:
    """Parse ``data`` (the bytes of ``path``) as format ``fmt`` (a key of ``READERS``); a CAD format is
    tessellated as ``tessellation`` says (default: ``services.surface.cad.Tessellation()``)."""
    if fmt in CAD_FORMATS:
        return _read_cad(path, data, fmt, max_elements, tessellation)
    return READERS[fmt](path, data, max_elements)
