"""Compiled passes of the loader's checks (``services.surface.repair``): one pass each, no sorts of the whole.

- :func:`first_rows`: identical rows grouped by a hash table over their 64-bit words, in order of first
  appearance (vertices at the same position).
- :func:`duplicate_faces`: faces with the corners of an earlier one, bucketed by their lowest corner.
- :func:`degenerate_faces`: a repeated corner, or zero area up to float64 rounding, with exactly numpy's
  arithmetic (``np.cross``, ``np.linalg.norm``, ``einsum`` of the edges: the same operations in the same
  order, no fused multiply-add), so a face on the threshold falls on the same side as before.
- :func:`triangle_areas`: each face's area, numpy's arithmetic as above (the summed area the loader
  reports, the sampler's weights).
- :func:`bounds`: the bounding box in one pass (numpy's reductions over an (N, 3) array's columns stride).
- :func:`edge_counts`: boundary, non-manifold and inconsistently wound edges, the edges bucketed by their
  lower vertex (a counting sort) and each bucket sorted on its own (a few entries each).

The kernels are cached by numba (``cache=True``); :func:`warm_up` compiles or loads them, as a worker does
before it forks (``services.pipeline.warm_up_kernels``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _mix(x):
    """The splitmix64 finaliser (uint64 -> uint64, a bijection spreading every bit)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@njit(cache=True)
def _word(w, plus_zero):
    """``w``, or with ``plus_zero`` the bits of the float64 whose bits ``w`` are plus 0.0 (-0.0 becomes 0.0, as
    numpy's ``rows + 0.0`` makes it, done by the same addition)."""
    if plus_zero:
        return np.float64(np.uint64(w).view(np.float64) + 0.0).view(np.uint64)
    return w


@njit(cache=True)
def first_rows(bits, plus_zero):
    """Identical rows of ``bits`` ((N, 3) uint64: the words of each row), exactly, in order of first appearance;
    with ``plus_zero`` each word is read as a float64 plus 0.0 (the rows of ``(rows + 0.0).view(np.uint64)``,
    without the copy).

    Returns
    -------
    first : (U,) int64, ascending: the row where each distinct row first appears
    group : (N,) int64: for each row, the position in ``first`` of its distinct row
    """
    n = bits.shape[0]
    capacity = 16
    while capacity < 2 * n:  # at most half full: short probe runs
        capacity *= 2
    mask = np.uint64(capacity - 1)
    # a slot holds the top 32 bits of its row's hash above the row's group id (all ones: empty), so a probe
    # reads one word and looks at the rows only when the hashes agree
    empty = np.uint64(0xFFFFFFFFFFFFFFFF)
    low32, high32 = np.uint64(0xFFFFFFFF), np.uint64(0xFFFFFFFF00000000)
    table = np.full(capacity, empty, dtype=np.uint64)
    first = np.empty(n, dtype=np.int64)
    group = np.empty(n, dtype=np.int64)
    distinct = 0
    for i in range(n):
        b0, b1, b2 = _word(bits[i, 0], plus_zero), _word(bits[i, 1], plus_zero), _word(bits[i, 2], plus_zero)
        h = _mix(_mix(_mix(b0) ^ b1) ^ b2)
        slot, tag = h & mask, h & high32
        while True:
            entry = table[slot]
            if entry == empty:
                table[slot] = tag | np.uint64(distinct)
                first[distinct] = i
                group[i] = distinct
                distinct += 1
                break
            if entry & high32 == tag:
                g = np.int64(entry & low32)
                r = first[g]
                if (_word(bits[r, 0], plus_zero) == b0 and _word(bits[r, 1], plus_zero) == b1
                        and _word(bits[r, 2], plus_zero) == b2):
                    group[i] = g
                    break
            slot = (slot + np.uint64(1)) & mask
    return first[:distinct], group  # (a view: the caller gathers with it, or copies it where it keeps it)


@njit(cache=True)
def degenerate_faces(vertices, faces, ratio):
    """(F,) bool: a repeated corner, or |cross product| <= ``ratio`` times the longest edge squared.

    The arithmetic is numpy's, operation for operation: ``np.cross(v1 - v0, v2 - v0)`` (each component
    a product minus a product), its norm the square root of ((x*x + y*y) + z*z), each edge's squared
    length summed the same way, the longest a NaN-propagating maximum (a NaN is never degenerate).
    """
    m = faces.shape[0]
    out = np.empty(m, dtype=np.bool_)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if a == b or b == c or a == c:
            out[f] = True
            continue
        x0, y0, z0 = vertices[a, 0], vertices[a, 1], vertices[a, 2]
        x1, y1, z1 = vertices[b, 0], vertices[b, 1], vertices[b, 2]
        x2, y2, z2 = vertices[c, 0], vertices[c, 1], vertices[c, 2]
        ux, uy, uz = x1 - x0, y1 - y0, z1 - z0  # v1 - v0
        wx, wy, wz = x2 - x0, y2 - y0, z2 - z0  # v2 - v0
        cx = uy * wz - uz * wy
        cy = uz * wx - ux * wz
        cz = ux * wy - uy * wx
        cross = np.sqrt(cx * cx + cy * cy + cz * cz)
        px, py, pz = x2 - x1, y2 - y1, z2 - z1  # v2 - v1
        qx, qy, qz = x0 - x2, y0 - y2, z0 - z2  # v0 - v2
        l0 = ux * ux + uy * uy + uz * uz
        l1 = px * px + py * py + pz * pz
        l2 = qx * qx + qy * qy + qz * qz
        if l0 != l0 or l1 != l1 or l2 != l2:
            out[f] = False
            continue
        longest = max(l0, max(l1, l2))
        out[f] = cross <= ratio * longest
    return out


@njit(cache=True)
def triangle_areas(vertices, faces):
    """(F,) float64 areas, numpy's ``0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)`` operation
    for operation (the same cross product as :func:`degenerate_faces`)."""
    m = faces.shape[0]
    out = np.empty(m, dtype=np.float64)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ux, uy, uz = vertices[b, 0] - vertices[a, 0], vertices[b, 1] - vertices[a, 1], vertices[b, 2] - vertices[a, 2]
        wx, wy, wz = vertices[c, 0] - vertices[a, 0], vertices[c, 1] - vertices[a, 1], vertices[c, 2] - vertices[a, 2]
        cx = uy * wz - uz * wy
        cy = uz * wx - ux * wz
        cz = ux * wy - uy * wx
        out[f] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
    return out


@njit(cache=True)
def _edge(faces, f, k):
    """Edge ``k`` of face ``f`` (from corner k to corner k + 1): (lower vertex, 2 * upper + 1 if it runs
    upwards else 2 * upper)."""
    a = faces[f, k]
    b = faces[f, k + 1] if k < 2 else faces[f, 0]
    if a < b:
        return a, 2 * b + 1
    return b, 2 * a


@njit(cache=True)
def edge_counts(faces, n):
    """Edge checks of triangles ``faces`` ((F, 3) int64, corners in 0..n-1).

    Returns
    -------
    boundary : int, undirected edges of one face
    non_manifold : int, undirected edges of three or more faces
    inconsistent : int, edges of exactly two faces that both traverse it the same way
    """
    m = faces.shape[0]
    if 2 * n + 1 < 2**31 and 3 * m < 2**31:  # 32-bit codes and bucket ends: half the memory to fill and read
        return _edge_counts(faces, n, np.zeros(n + 1, dtype=np.int32), np.empty(3 * m, dtype=np.int32))
    return _edge_counts(faces, n, np.zeros(n + 1, dtype=np.int64), np.empty(3 * m, dtype=np.int64))


@njit(cache=True)
def _edge_counts(faces, n, end, code):
    """:func:`edge_counts` with ``end`` ((n + 1,) zeros) and ``code`` ((3F,)) of an integer type wide enough."""
    m = faces.shape[0]
    # a counting sort of the edges by their lower vertex: end[v] counts up to the end of v's bucket, then
    # filling from the last edge back leaves it at the bucket's start (one array, no copy of the counts)
    for f in range(m):
        for k in range(3):
            end[_edge(faces, f, k)[0]] += 1
    for v in range(n):
        end[v + 1] += end[v]
    # per edge in its lower vertex's bucket: 2 * upper + direction
    for f in range(m - 1, -1, -1):
        for k in range(2, -1, -1):
            low, c = _edge(faces, f, k)
            end[low] -= 1
            code[end[low]] = c
    boundary = non_manifold = inconsistent = 0
    for v in range(n):
        s, e = end[v], end[v + 1]  # (end[n] is the count of all)
        if e - s > 16:
            code[s:e].sort()
        else:  # most buckets hold a few edges: an insertion sort, no call
            for i in range(s + 1, e):
                x, j = code[i], i - 1
                while j >= s and code[j] > x:
                    code[j + 1] = code[j]
                    j -= 1
                code[j + 1] = x
        i = s
        while i < e:
            upper = code[i] >> 1
            j, forward = i, 0
            while j < e and code[j] >> 1 == upper:
                forward += code[j] & 1
                j += 1
            count = j - i
            if count == 1:
                boundary += 1
            elif count == 2:
                if forward != 1:  # both the same way (an edge from a vertex to itself counts as such)
                    inconsistent += 1
            else:
                non_manifold += 1
            i = j
    return boundary, non_manifold, inconsistent


@njit(cache=True)
def _sorted_corners(faces, f):
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    if a > b:
        a, b = b, a
    if b > c:
        b, c = c, b
    if a > b:
        a, b = b, a
    return a, b, c


@njit(cache=True)
def duplicate_faces(faces, n):
    """(F,) bool: the face's corner set (whatever the order) appeared in an earlier face.

    Faces are bucketed by their lowest corner (a counting sort, face order kept within a bucket); a
    bucket's faces are compared with the earlier ones of the bucket, or, in a large bucket (the apex of a
    fan), ordered by a stable sort of their other two corners.
    """
    m = faces.shape[0]
    if n + 1 < 2**31 and m < 2**31:  # 32-bit bucket ends and members, as in edge_counts
        return _duplicate_faces(faces, n, np.zeros(n + 1, dtype=np.int32), np.empty(m, dtype=np.int32))
    return _duplicate_faces(faces, n, np.zeros(n + 1, dtype=np.int64), np.empty(m, dtype=np.int64))


@njit(cache=True)
def _duplicate_faces(faces, n, end, member):
    """:func:`duplicate_faces` with ``end`` ((n + 1,) zeros) and ``member`` ((F,)) of an integer type wide enough."""
    m = faces.shape[0]
    # as in edge_counts: bucket ends, then starts
    for f in range(m):
        end[_sorted_corners(faces, f)[0]] += 1
    for v in range(n):
        end[v + 1] += end[v]
    for f in range(m - 1, -1, -1):
        low = _sorted_corners(faces, f)[0]
        end[low] -= 1
        member[end[low]] = f
    out = np.zeros(m, dtype=np.bool_)
    for v in range(n):
        s, e = end[v], end[v + 1]
        if e - s > 16:
            keys = np.empty(e - s, dtype=np.int64)
            for i in range(s, e):
                _, b, c = _sorted_corners(faces, member[i])
                keys[i - s] = b * n + c
            order = np.argsort(keys, kind="mergesort")  # stable: the first face of equal ones comes first
            for i in range(1, e - s):
                if keys[order[i]] == keys[order[i - 1]]:
                    out[member[s + order[i]]] = True
            continue
        for i in range(s + 1, e):
            _, bi, ci = _sorted_corners(faces, member[i])
            for j in range(s, i):
                _, bj, cj = _sorted_corners(faces, member[j])
                if bj == bi and cj == ci:
                    out[member[i]] = True
                    break
    return out


@njit(cache=True)
def bounds(points):
    """Per column the least and the greatest value of ``points`` ((N, 3) float64, N >= 1, no NaN)."""
    low, high = points[0].copy(), points[0].copy()
    for i in range(points.shape[0]):
        for k in range(3):
            x = points[i, k]
            if x < low[k]:
                low[k] = x
            if x > high[k]:
                high[k] = x
    return low, high


def warm_up() -> None:
    """Compile the kernels (or load them from numba's cache) with the types the loader calls them with."""
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]])
    faces = np.array([[0, 1, 2], [2, 3, 0]], dtype=np.int64)
    first_rows(vertices.view(np.uint64), False)
    duplicate_faces(faces, 4)
    degenerate_faces(vertices, faces, 1e-14)
    triangle_areas(vertices, faces)
    bounds(vertices)
    edge_counts(faces, 4)
