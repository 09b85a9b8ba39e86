"""What every reader returns (:class:`RawSurface`) and the steps all of them share: the declared-count
check before a parse, polygons triangulated as fans, vertices no face uses dropped."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.errors import MeshError


@dataclass
class RawSurface:
    """What a reader found in a file, before checks and repairs."""

    vertices: np.ndarray
    faces: np.ndarray | None
    normals: np.ndarray | None = None
    units: str | None = None
    unreferenced: int = 0  # vertices the file lists but no face uses, already dropped by the parser
    warnings: list[str] = field(default_factory=list)
    regions: np.ndarray | None = None  # (F,) int64 into region_names: the region of each face (None: no regions)
    region_names: list[str] | None = None
    cad: dict | None = None  # a CAD nominal's tessellation (services.surface.cad): deflection, faces, triangles
    # per point of a cloud: "intensity" (V,) float32, "colors" (V, 3) uint8, where the file has them
    point_attributes: dict[str, np.ndarray] = field(default_factory=dict)


def _check_declared(path: Path, count: int, max_elements: int | None) -> None:
    """Refuse before the expensive parse when a cheap look at the file already shows too many elements."""
    if max_elements is not None and count > max_elements:
        raise MeshError(path, f"the file declares at least {count:,} elements, over the limit of {max_elements:,}")


def _fan(corners: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Triangles of polygons stored one after another, each as a fan from its first corner.

    Parameters
    ----------
    corners : (K,) int64, the corners of every polygon in turn
    lengths : (P,) int64, corners of each polygon, every one at least 3

    Returns
    -------
    (sum(lengths - 2), 3) int64: (c0 c1 c2), (c0 c2 c3), ... for each polygon, polygons in file order
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if len(lengths) and np.all(lengths == 3):
        return corners.reshape(-1, 3).astype(np.int64, copy=False)
    first = np.cumsum(lengths) - lengths
    per = lengths - 2
    owner = np.repeat(np.arange(len(lengths)), per)
    step = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + 1  # 1 .. k-2 within a polygon
    base = first[owner]
    return np.column_stack([corners[base], corners[base + step], corners[base + step + 1]]).astype(np.int64)


def _used_only(vertices: np.ndarray, faces: np.ndarray) -> RawSurface:
    """Vertices no face uses dropped (and counted), the others kept in file order."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    inverse = np.zeros(len(vertices), dtype=np.int64)
    inverse[used] = np.arange(int(used.sum()))
    return RawSurface(vertices[used], inverse[faces], units=None, unreferenced=int(len(vertices) - used.sum()))
