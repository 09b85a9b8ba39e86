"""The best fit's per-point work in one pass each (numba): a subsample at the start pose, placing its points,
their tangent planes, and the normal equations of the kept ones.

On a million points the numpy version of these steps took about as long as the engine's distances
themselves (temporaries of (N, 3) and (N, 6) for each operation); each kernel here reads its inputs once.
Every sum has a fixed order whatever the threads: points are summed in chunks of ``CHUNK`` in index
order, and the chunks' sums one after the other, so the fit is the same bit for bit run after run.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CHUNK = 4096  # points per partial sum of the normal equations


@njit(parallel=True, cache=True)
def place(base, r, centre, t, lever, moved):
    """lever[i] = R (base[i] - centre); moved[i] = lever[i] + centre + t (each (N, 3), written in place)."""
    for i in prange(base.shape[0]):
        x, y, z = base[i, 0] - centre[0], base[i, 1] - centre[1], base[i, 2] - centre[2]
        for k in range(3):
            value = (r[k, 0] * x + r[k, 1] * y) + r[k, 2] * z
            lever[i, k] = value
            moved[i, k] = (value + centre[k]) + t[k]


@njit(parallel=True, cache=True)
def posed(points, index, matrix, centre, base):
    """base[i] = R points[index[i]] + t (``matrix`` (4, 4); in :func:`services.alignment.rigid.apply`'s
    order of sums); returns the largest ``|base[i] - centre|``."""
    n = index.shape[0]
    reach2 = np.zeros(n)
    for i in prange(n):
        j = index[i]
        x, y, z = points[j, 0], points[j, 1], points[j, 2]
        square = 0.0
        for k in range(3):
            value = ((x * matrix[k, 0] + y * matrix[k, 1]) + z * matrix[k, 2]) + matrix[k, 3]
            base[i, k] = value
            square += (value - centre[k]) * (value - centre[k])
        reach2[i] = square
    return math.sqrt(reach2.max()) if n else 0.0


@njit(parallel=True, cache=True)
def moved_rows(points, matrix, translate, out):
    """out[i] = R points[i] (+ t with ``translate``): :func:`services.alignment.rigid.apply` (and ``rotate``)
    in one parallel pass, with their order of sums, so the same numbers bit for bit."""
    for i in prange(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for k in range(3):
            value = (x * matrix[k, 0] + y * matrix[k, 1]) + z * matrix[k, 2]
            out[i, k] = value + matrix[k, 3] if translate else value


@njit(parallel=True, cache=True)
def tangent_planes(p, closest, distance, face, face_normals, far_limit, edge, normal, residual):
    """Each point's tangent plane at its closest point ``q`` (see :mod:`services.alignment.fit`).

    ``normal[i]``: ``(p - q) / |p - q|`` when ``|d| > far_limit`` and that direction is off the closest
    face's normal by more than ``edge`` in ``|cos|`` (``q`` on an edge or a vertex), else the face's
    normal; ``residual[i] = normal[i] . (p - q)``.
    """
    for i in prange(p.shape[0]):
        f = face[i]
        ox, oy, oz = p[i, 0] - closest[i, 0], p[i, 1] - closest[i, 1], p[i, 2] - closest[i, 2]
        nx, ny, nz = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
        d = abs(distance[i])
        if d > far_limit:
            dx, dy, dz = ox / d, oy / d, oz / d
            if abs(dx * nx + dy * ny + dz * nz) < 1.0 - edge:
                nx, ny, nz = dx, dy, dz
        normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
        residual[i] = nx * ox + ny * oy + nz * oz


@njit(parallel=True, cache=True)
def _partial_sums(lever, normal, residual, keep, scale, h, g, rr):
    for c in prange(h.shape[0]):
        row = np.empty(6)
        for j in range(c * CHUNK, min((c + 1) * CHUNK, keep.shape[0])):
            i = keep[j]
            lx, ly, lz = lever[i, 0], lever[i, 1], lever[i, 2]
            nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
            row[0] = (ly * nz - lz * ny) / scale
            row[1] = (lz * nx - lx * nz) / scale
            row[2] = (lx * ny - ly * nx) / scale
            row[3], row[4], row[5] = nx, ny, nz
            res = residual[i]
            for a in range(6):
                g[c, a] += row[a] * res
                for b in range(a, 6):
                    h[c, a, b] += row[a] * row[b]
            rr[c] += res * res


def normal_equations(lever: np.ndarray, normal: np.ndarray, residual: np.ndarray, keep: np.ndarray,
                     scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(``J^T J`` (6, 6), ``J^T r`` (6,), ``r . r``) over the points ``keep`` (K,) int.

    ``J``'s rows are :func:`services.alignment.rigid.plane_rows` of ``lever`` and ``normal`` (about the
    origin of ``lever``): ``[(l x n) / scale, n]``; ``r`` the ``residual``.
    """
    chunks = max(1, math.ceil(len(keep) / CHUNK))
    h, g, rr = np.zeros((chunks, 6, 6)), np.zeros((chunks, 6)), np.zeros(chunks)
    _partial_sums(lever, normal, residual, np.ascontiguousarray(keep, dtype=np.int64), float(scale), h, g, rr)
    total_h, total_g, total_rr = np.zeros((6, 6)), np.zeros(6), 0.0
    for c in range(chunks):  # in order: the same sums whatever the threads
        total_h += h[c]
        total_g += g[c]
        total_rr += rr[c]
    upper = np.triu(total_h)
    return upper + np.triu(upper, 1).T, total_g, float(total_rr)


def warm_up() -> None:
    """Compile the kernels (or load them from numba's cache)."""
    base = np.zeros((2, 3))
    lever, moved = np.empty_like(base), np.empty_like(base)
    place(base, np.eye(3), np.zeros(3), np.zeros(3), lever, moved)
    posed(base, np.arange(2), np.eye(4), np.zeros(3), lever)
    moved_rows(base, np.eye(4), True, lever)
    normal, residual = np.empty_like(base), np.empty(2)
    tangent_planes(moved, base, np.zeros(2), np.zeros(2, np.int64), np.array([[0.0, 0.0, 1.0]]), 1e-12, 1e-9,
                   normal, residual)
    normal_equations(lever, normal, residual, np.arange(2), 1.0)
