"""Mesh repairs that change no geometry, and the checks the loader reports: pure functions on arrays.

Vertex merging (exact duplicates, found by a hash table over rows), unreferenced vertices, degenerate and
duplicate faces; topology (boundary and non-manifold edges, orientation) and signed volume. The passes over
every vertex, face and edge are compiled (``services.surface.repair_kernels``).
"""

from __future__ import annotations

import numpy as np

from services.surface.repair_kernels import bounds as _bounds
from services.surface.repair_kernels import degenerate_faces, duplicate_faces, edge_counts, first_rows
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
    faces : (F, 3) int64

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F', 3) int64, in the input's order
    removed : dict of counts: unreferenced_vertices, merged_vertices, degenerate_faces, duplicate_faces
    kept : (F',) int64, ascending: which input face each output face is (per-face data follows with it)
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    vertices, faces, unreferenced = _drop_unused(vertices, faces)
    first, group = first_occurrences(vertices + 0.0)  # + 0.0 turns -0.0 into 0.0 so that both merge
    merged = len(vertices) - len(first)
    if merged:  # each merged vertex keeps the place where it first appeared
        vertices, faces = vertices[first], group[faces]
    degenerate = degenerate_faces(_for_kernel(vertices, np.float64), _for_kernel(faces, np.int64), DEGENERATE_RATIO)
    kept = np.flatnonzero(~degenerate)
    if len(kept) < len(faces):
        faces = faces[kept]
    repeat = duplicate_faces(faces, len(vertices))  # the first of equal faces is kept
    duplicate = int(repeat.sum())
    if duplicate:
        faces, kept = faces[~repeat], kept[~repeat]
    vertices, faces, orphaned = _drop_unused(vertices, faces)
    removed = {
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate),
        "unreferenced_vertices": int(unreferenced + orphaned),
        "merged_vertices": int(merged),
    }
    return vertices, faces, removed, kept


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
    return first_rows(rows.view(np.uint64))


def _for_kernel(a: np.ndarray, dtype) -> np.ndarray:
    """``a`` as the kernels' one array type: C-contiguous and writeable (numba compiles read-only arrays and
    other layouts apart, each a compilation of seconds at first use)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def _drop_unused(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    if used.all():
        return vertices, faces, 0
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], int(len(vertices) - used.sum())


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
    """Volume enclosed by a closed mesh, positive when its faces wind counter-clockwise seen from outside."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    centre = vertices.mean(axis=0)  # about the centroid: less cancellation far from the origin
    return float(np.einsum("ij,ij->i", v0 - centre, np.cross(v1 - centre, v2 - centre)).sum() / 6.0)
