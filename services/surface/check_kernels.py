"""A mesh's repairs and checks at load in one compiled call (``services.surface.repair``: ``clean_mesh``,
``check_mesh``, ``signed_volume``).

The single-pass kernels of :mod:`services.surface.repair_kernels` chained inside numba with the steps
between them (vertices no face uses dropped, merged vertices and kept faces gathered), so that loading a
small file costs one dispatch instead of a dozen kernel calls and the numpy steps around them, each of
which costs microseconds whatever the mesh's size (bench/README.md, "bench_loading.py"). The steps are
those of the numpy implementation they replace, in the same order with the same results:
``tests/core/test_repair_kernels.py`` holds that implementation and compares them bit for bit.

- :func:`clean`: unused vertices dropped, identical vertices merged (``-0.0`` with ``0.0``), degenerate
  and duplicate faces dropped, vertices left unused dropped.
- :func:`check`: the indices' range and the coordinates' finiteness first (a refusal: nothing else is
  done), then :func:`clean`, the edge counts, the bounding box, each face's area and, for a closed and
  consistently oriented mesh, each face's signed volume term.
- :func:`volume_terms`: numpy's ``einsum("ij,ij->i", v0 - c, np.cross(v1 - c, v2 - c))`` about the
  centroid ``c = vertices.mean(axis=0)``, operation for operation: the mean a sum row after row divided
  by the count (numpy's reduction over the rows' axis), the cross product's components each a product
  minus a product, and einsum's sum of three products ``(p0 + p2) + p1`` (its vector loop adds the
  upper half of the lanes onto the lower), plus the zero einsum starts from (``-0.0`` becomes ``0.0``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from services.surface import repair_kernels as kernels

OK, OUT_OF_RANGE, NOT_FINITE, NO_FACES = 0, 1, 2, 3  # check's status


@njit(cache=True)
def _drop_unused(vertices, faces):
    """Vertices no face uses dropped, the others in order and the faces renumbered; (the same arrays if all
    are used) and how many were dropped."""
    n, m = vertices.shape[0], faces.shape[0]
    used = np.zeros(n, dtype=np.bool_)
    for f in range(m):
        for k in range(3):
            used[faces[f, k]] = True
    count = np.count_nonzero(used)
    if count == n:  # the usual case: nothing more allocated
        return vertices, faces, 0
    remap = np.empty(n, dtype=np.int64)
    j = 0
    for i in range(n):
        remap[i] = j
        if used[i]:
            j += 1
    kept = np.empty((count, 3), dtype=np.float64)
    for i in range(n):
        if used[i]:
            kept[remap[i]] = vertices[i]
    renumbered = np.empty_like(faces)
    for f in range(m):
        for k in range(3):
            renumbered[f, k] = remap[faces[f, k]]
    return kept, renumbered, n - count


@njit(cache=True)
def _rows(a, take):
    """``a[take]`` for an (N, 3) array and a (K,) bool mask."""
    out = np.empty((np.count_nonzero(take), 3), dtype=a.dtype)
    j = 0
    for i in range(a.shape[0]):
        if take[i]:
            out[j] = a[i]
            j += 1
    return out


@njit(cache=True)
def clean(vertices, faces, ratio):
    """The repairs of ``repair.clean_mesh`` on (V, 3) float64 ``vertices`` and (F, 3) int64 ``faces`` (indices
    in range); ``ratio`` the degenerate-area threshold.

    Returns
    -------
    vertices, faces, kept (F',) int64, unreferenced, merged, degenerate, duplicate (counts)
    """
    vertices, faces, unreferenced = _drop_unused(vertices, faces)
    first, group = kernels.first_rows(vertices.view(np.uint64), True)  # + 0.0: -0.0 merges with 0.0
    merged = vertices.shape[0] - first.shape[0]
    if merged:  # each merged vertex keeps the place where it first appeared
        vertices = vertices[first]
        renumbered = np.empty_like(faces)
        for f in range(faces.shape[0]):
            for k in range(3):
                renumbered[f, k] = group[faces[f, k]]
        faces = renumbered
    degenerate = kernels.degenerate_faces(vertices, faces, ratio)
    removed = np.count_nonzero(degenerate)
    kept = np.flatnonzero(~degenerate)
    if removed:
        faces = _rows(faces, ~degenerate)
    repeat = kernels.duplicate_faces(faces, vertices.shape[0])  # the first of equal faces is kept
    duplicate = np.count_nonzero(repeat)
    if duplicate:
        faces, kept = _rows(faces, ~repeat), kept[~repeat]
    vertices, faces, orphaned = _drop_unused(vertices, faces)
    return vertices, faces, kept, unreferenced + orphaned, merged, removed, duplicate


@njit(cache=True)
def volume_terms(vertices, faces):
    """(F,) float64: six times each face's signed volume about the centroid, numpy's arithmetic (above)."""
    n = vertices.shape[0]
    cx = cy = cz = 0.0
    for i in range(n):
        cx += vertices[i, 0]
        cy += vertices[i, 1]
        cz += vertices[i, 2]
    cx, cy, cz = cx / n, cy / n, cz / n
    m = faces.shape[0]
    out = np.empty(m, dtype=np.float64)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = vertices[a, 0] - cx, vertices[a, 1] - cy, vertices[a, 2] - cz
        bx, by, bz = vertices[b, 0] - cx, vertices[b, 1] - cy, vertices[b, 2] - cz
        qx, qy, qz = vertices[c, 0] - cx, vertices[c, 1] - cy, vertices[c, 2] - cz
        px = by * qz - bz * qy
        py = bz * qx - bx * qz
        pz = bx * qy - by * qx
        out[f] = ((ax * px + az * pz) + ay * py) + 0.0
    return out


@njit(cache=True)
def check(vertices, faces, ratio):
    """Everything the loader checks and repairs in a mesh (``repair.check_mesh``).

    Parameters
    ----------
    vertices : (V, 3) float64, faces : (F, 3) int64 (V, F >= 1), ratio : the degenerate-area threshold

    Returns
    -------
    status : OK, OUT_OF_RANGE (a face's index outside 0..V-1), NOT_FINITE (a coordinate NaN or infinite) or
        NO_FACES (every face degenerate); past OK the arrays below are empty or the input's
    vertices, faces, kept, unreferenced, merged, degenerate, duplicate : as :func:`clean`
    boundary, non_manifold, inconsistent : the edge counts (``repair_kernels.edge_counts``)
    low, high : (3,) the bounding box; areas : (F',); volume : (F',) volume terms, or (0,) if the mesh is
        not closed and consistently oriented
    """
    n = vertices.shape[0]
    status = OK
    for f in range(faces.shape[0]):
        for k in range(3):
            if faces[f, k] < 0 or faces[f, k] >= n:
                status = OUT_OF_RANGE
    if status == OK:
        for i in range(n):
            for k in range(3):
                if not np.isfinite(vertices[i, k]):
                    status = NOT_FINITE
    nothing, none = np.zeros(3), np.zeros(0)
    if status != OK:
        return (status, vertices, faces, np.zeros(0, dtype=np.int64), 0, 0, 0, 0, 0, 0, 0, nothing, nothing,
                none, none)
    vertices, faces, kept, unreferenced, merged, degenerate, duplicate = clean(vertices, faces, ratio)
    if faces.shape[0] == 0:
        return (NO_FACES, vertices, faces, kept, unreferenced, merged, degenerate, duplicate, 0, 0, 0, nothing,
                nothing, none, none)
    boundary, non_manifold, inconsistent = kernels.edge_counts(faces, faces.max() + 1)
    low, high = kernels.bounds(vertices)
    volume = none
    if boundary == 0 and non_manifold == 0 and inconsistent == 0:
        volume = volume_terms(vertices, faces)
    return (OK, vertices, faces, kept, unreferenced, merged, degenerate, duplicate, boundary, non_manifold,
            inconsistent, low, high, kernels.triangle_areas(vertices, faces), volume)


def warm_up() -> None:
    """Compile the kernels (or load them from numba's cache) with the types the loader calls them with."""
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]])
    faces = np.array([[0, 1, 2], [2, 3, 0]], dtype=np.int64)
    check(vertices, faces, 1e-14)
    clean(vertices, faces, 1e-14)
    volume_terms(vertices, faces)
