"""Mesh repairs that change no geometry, and the checks the loader reports: pure functions on arrays.

Vertex merging (exact duplicates, found by a hash table over rows), unreferenced vertices, degenerate and
duplicate faces; topology (boundary and non-manifold edges, orientation) and signed volume. The passes over
every vertex, face and edge are compiled (``services.surface.repair_kernels``), and chained in one compiled
call per mesh (``services.surface.check_kernels``): :func:`check_mesh` is all the loader does to a mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.surface import check_kernels
from services.surface.repair_kernels import bounds as _bounds
from services.surface.repair_kernels import edge_counts, first_rows
from services.surface.repair_kernels import triangle_areas as _triangle_areas

# |cross product| below this share of the longest edge squared is zero area up to float64 rounding.
DEGENERATE_RATIO = 64 * np.finfo(np.float64).eps


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles ``vertices[faces]``."""
    return _triangle_areas(_for_kernel(vertices, np.float64), _for_kernel(faces, np.int64))


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) float64 least and (3,) greatest coordinates of ``points`` ((N, 3), N >= 1, finite): the values of
    ``points.min(axis=0)`` and ``points.max(axis=0)`` (a zero bound may come out as 0.0 where numpy gives -0.0)."""
    if len(points) == 0:
        raise ValueError("the bounds of no points")
    return _bounds(_for_kernel(points, np.float64))


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
    """Repairs that change no geometry.

    Drops vertices no face uses, merges vertices at identical positions, drops degenerate faces
    (a repeated vertex, or zero area up to float64 rounding) and duplicate faces (the same vertex set,
    whatever the winding; the first one is kept), then drops vertices left unused.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64, indices in 0..V-1

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F', 3) int64, in the input's order
    removed : dict of counts: unreferenced_vertices, merged_vertices, degenerate_faces, duplicate_faces
    kept : (F',) int64, ascending: which input face each output face is (per-face data follows with it)
    """
    vertices, faces, kept, unreferenced, merged, degenerate, duplicate = check_kernels.clean(
        _for_kernel(vertices, np.float64), _for_kernel(faces, np.int64), DEGENERATE_RATIO)
    return vertices, faces, _removed(unreferenced, merged, degenerate, duplicate), kept


def _removed(unreferenced: int, merged: int, degenerate: int, duplicate: int) -> dict:
    return {"degenerate_faces": int(degenerate), "duplicate_faces": int(duplicate),
            "unreferenced_vertices": int(unreferenced), "merged_vertices": int(merged)}


@dataclass(frozen=True)
class MeshCheck:
    """What :func:`check_mesh` found and repaired.

    Attributes
    ----------
    problem : None, or why the mesh is refused: "out of range" (a face's index outside 0..V-1),
        "not finite" (a NaN or infinite coordinate), "no faces" (every face degenerate); the arrays are
        then the input's (or, for "no faces", the cleaned ones) and the figures below meaningless
    vertices, faces, removed, kept : as :func:`clean_mesh` returns them
    topology : dict, as :func:`mesh_topology` returns it
    low, high : (3,) float64, the bounding box (:func:`bounds`)
    area : float, the summed area (``triangle_areas(...).sum()``)
    volume : float or None, :func:`signed_volume` of a closed, consistently oriented mesh; None otherwise
    """

    problem: str | None
    vertices: np.ndarray
    faces: np.ndarray
    removed: dict
    kept: np.ndarray
    topology: dict
    low: np.ndarray
    high: np.ndarray
    area: float
    volume: float | None


_PROBLEMS = {check_kernels.OUT_OF_RANGE: "out of range", check_kernels.NOT_FINITE: "not finite",
             check_kernels.NO_FACES: "no faces"}


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshCheck:
    """Every check and repair the loader makes of a mesh, in one compiled call: the indices' range, finite
    coordinates, :func:`clean_mesh`, :func:`mesh_topology`, :func:`bounds`, the area and
    :func:`signed_volume`, each with the result it gives alone.

    Parameters
    ----------
    vertices : (V, 3) float64, V >= 1
    faces : (F, 3) int64, F >= 1
    """
    (status, vertices, faces, kept, unreferenced, merged, degenerate, duplicate, boundary, non_manifold,
     inconsistent, low, high, areas, terms) = check_kernels.check(
        _for_kernel(vertices, np.float64), _for_kernel(faces, np.int64), DEGENERATE_RATIO)
    closed = status == check_kernels.OK and boundary == 0 and non_manifold == 0
    topology = {"boundary_edges": int(boundary), "non_manifold_edges": int(non_manifold), "watertight": closed,
                "consistently_oriented": inconsistent == 0}
    volume = float(terms.sum() / 6.0) if closed and inconsistent == 0 else None
    return MeshCheck(_PROBLEMS.get(status), vertices, faces, _removed(unreferenced, merged, degenerate, duplicate),
                     kept, topology, low, high, float(areas.sum()), volume)


def first_occurrences(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group identical rows, exactly (bit for bit), keeping the order of first appearance.

    Parameters
    ----------
    rows : (N, 3) array of an 8-byte dtype (float64 or int64)

    Returns
    -------
    first : (U,) int64, ascending: the index of each distinct row's first appearance
    group : (N,) int64: for each row, the position in ``first`` of its distinct row
    """
    rows = _for_kernel(rows, None)
    if rows.dtype.itemsize != 8 or rows.ndim != 2 or rows.shape[1] != 3:
        raise ValueError(f"expected (N, 3) rows of an 8-byte dtype, got {rows.shape} {rows.dtype}")
    if len(rows) >= 2**32 - 1:  # the hash table holds 32-bit group ids
        raise ValueError(f"{len(rows):,} rows are too many to group")
    first, group = first_rows(rows.view(np.uint64), False)
    return first.copy(), group


def _for_kernel(a: np.ndarray, dtype) -> np.ndarray:
    """``a`` as the kernels' one array type: C-contiguous and writeable (numba compiles read-only arrays and
    other layouts apart, each a compilation of seconds at first use)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def mesh_topology(faces: np.ndarray) -> dict:
    """Edge-based checks of a triangle mesh.

    Returns
    -------
    dict
        boundary_edges (edges of one face), non_manifold_edges (edges of three or more faces), watertight
        (neither), consistently_oriented (every edge of exactly two faces is traversed once each way).
    """
    faces = _for_kernel(faces, np.int64)
    boundary, non_manifold, inconsistent = edge_counts(faces, int(faces.max()) + 1)
    return {
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "watertight": boundary == 0 and non_manifold == 0,
        "consistently_oriented": inconsistent == 0,
    }


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed mesh, positive when its faces wind counter-clockwise seen from outside;
    summed about the centroid (less cancellation far from the origin)."""
    return float(check_kernels.volume_terms(_for_kernel(vertices, np.float64), _for_kernel(faces, np.int64)).sum()
                 / 6.0)
