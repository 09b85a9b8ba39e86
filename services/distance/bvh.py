"""A compiled bounding-volume hierarchy over triangles and its closest-point queries (numba, float64).

The tree is built by binned SAH (16 bins, all three axes) into flat arrays in depth-first order (a node's
left child is the next node, its right child is ``right[node]``). Queries run in blocks of consecutive,
Morton-ordered points: each query starts with the previous query's closest triangle as its search bound,
so most of the tree is pruned by squared box distance at once, and a triangle whose plane is already
farther than the best point found is skipped before the exact point-triangle test. A cone search whose
warm start misses is first bounded by where the cone's axis line meets the mesh (a ray cast in the tree).
Of equally near triangles a query's partner is the first in the tree, so it does not depend on the warm
start, nor on which other queries share its batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from services.distance.triangle import (
    box_distance2,
    closest_point,
    cone_closest_point,
    line_box,
    line_hit,
    sphere_outside_cone,
)

LEAF_SIZE = 4
_BINS = 16


@dataclass
class BVH:
    """Flat tree arrays.

    Attributes
    ----------
    box : (M, 6) float64, node boxes (lo x y z, hi x y z)
    cbox : (M, 12) float64, an inner node's two child boxes side by side (one memory fetch per visit)
    right : (M,) int64, right child (the left one is node + 1); -1 for a leaf
    start, count : (M,) int64, a leaf's range in the tree's triangle order; count 0 for inner nodes
    tri : (F, 12) float64, corners a, b, c and the unit face normal (zero if no area), in tree order
    order : (F,) int64, the input face index of each triangle in tree order
    depth : int, the deepest level (sizes the traversal stack)
    """

    box: np.ndarray
    cbox: np.ndarray
    right: np.ndarray
    start: np.ndarray
    count: np.ndarray
    tri: np.ndarray
    order: np.ndarray
    depth: int


@njit(cache=True)
def _half_area(lo, hi):
    dx, dy, dz = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    return dx * dy + dy * dz + dz * dx


@njit(cache=True)
def _reset(a, value):
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            a[i, k] = value


@njit(cache=True, nogil=True)  # without the GIL: the pipeline builds the reference's tree in a thread
def _build(lo, hi, cen, leaf_size):
    # Plain loops only: array expressions would make numba's (cold-cache) compilation several seconds slower.
    n = cen.shape[0]
    perm = np.arange(n)
    cap = max(2 * n, 1)
    box = np.empty((cap, 6))
    right = np.full(cap, -1, np.int64)
    start = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    stack = np.empty((n + 1, 4), np.int64)  # pending right ranges are disjoint and non-empty: at most n
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0, n, -1, 0
    sp = 1
    nodes = 0
    max_depth = 0
    bounds = np.empty((2, 6))  # running box, centroid box
    bins = np.empty((_BINS, 6))
    bin_n = np.zeros(_BINS, np.int64)
    cost_l = np.empty(_BINS)
    acc_box = np.empty((1, 6))
    tmp = np.empty(n, np.int64)
    while sp > 0:
        sp -= 1
        s, e, parent, depth = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        while True:
            node = nodes
            nodes += 1
            max_depth = max(max_depth, depth)
            if parent >= 0:
                right[parent] = node
            parent = -1
            for k in range(3):
                bounds[0, k] = bounds[1, k] = np.inf
                bounds[0, 3 + k] = bounds[1, 3 + k] = -np.inf
            for i in range(s, e):
                f = perm[i]
                for k in range(3):
                    bounds[0, k] = min(bounds[0, k], lo[f, k])
                    bounds[0, 3 + k] = max(bounds[0, 3 + k], hi[f, k])
                    bounds[1, k] = min(bounds[1, k], cen[f, k])
                    bounds[1, 3 + k] = max(bounds[1, 3 + k], cen[f, k])
            for k in range(6):
                box[node, k] = bounds[0, k]
            m = e - s
            if m <= leaf_size:
                start[node] = s
                count[node] = m
                break
            mid = s + m // 2  # equal centroids: halves, so that leaves stay small
            best = np.inf
            best_b = -1
            best_ax = 0
            for ax in range(3):
                # Binned surface-area heuristic along each axis of the centroids' box.
                c0 = bounds[1, ax]
                ext = bounds[1, 3 + ax] - c0
                if not ext > 0.0:
                    continue
                scale = _BINS / ext
                for b in range(_BINS):
                    bin_n[b] = 0
                    for k in range(3):
                        bins[b, k] = np.inf
                        bins[b, 3 + k] = -np.inf
                for i in range(s, e):
                    f = perm[i]
                    b = min(int((cen[f, ax] - c0) * scale), _BINS - 1)
                    bin_n[b] += 1
                    for k in range(3):
                        bins[b, k] = min(bins[b, k], lo[f, k])
                        bins[b, 3 + k] = max(bins[b, 3 + k], hi[f, k])
                _reset(acc_box, np.inf)
                for k in range(3):
                    acc_box[0, 3 + k] = -np.inf
                acc = 0
                for b in range(_BINS - 1):
                    acc += bin_n[b]
                    for k in range(3):
                        acc_box[0, k] = min(acc_box[0, k], bins[b, k])
                        acc_box[0, 3 + k] = max(acc_box[0, 3 + k], bins[b, 3 + k])
                    cost_l[b] = acc * _half_area(acc_box[0, :3], acc_box[0, 3:]) if acc > 0 else np.inf
                _reset(acc_box, np.inf)
                for k in range(3):
                    acc_box[0, 3 + k] = -np.inf
                acc = 0
                for b in range(_BINS - 1, 0, -1):
                    acc += bin_n[b]
                    for k in range(3):
                        acc_box[0, k] = min(acc_box[0, k], bins[b, k])
                        acc_box[0, 3 + k] = max(acc_box[0, 3 + k], bins[b, 3 + k])
                    if acc > 0 and acc < m:
                        c = cost_l[b - 1] + acc * _half_area(acc_box[0, :3], acc_box[0, 3:])
                        if c < best:
                            best, best_b, best_ax = c, b, ax
            if best_b > 0:
                # Stable partition: bins below best_b to the left.
                ax = best_ax
                c0 = bounds[1, ax]
                scale = _BINS / (bounds[1, 3 + ax] - c0)
                a = s
                z = 0
                for i in range(s, e):
                    f = perm[i]
                    if min(int((cen[f, ax] - c0) * scale), _BINS - 1) < best_b:
                        perm[a] = f
                        a += 1
                    else:
                        tmp[z] = f
                        z += 1
                for i in range(z):
                    perm[a + i] = tmp[i]
                mid = a
            stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = mid, e, node, depth + 1
            sp += 1
            e = mid
            depth += 1
    return box[:nodes].copy(), right[:nodes].copy(), start[:nodes].copy(), count[:nodes].copy(), perm, max_depth


def build_bvh(vertices: np.ndarray, faces: np.ndarray, leaf_size: int = LEAF_SIZE) -> BVH:
    """Build the tree over triangles ``vertices[faces]`` ((V, 3) float64, (F, 3) int, F >= 1)."""
    corners = np.ascontiguousarray(vertices[faces], dtype=np.float64)  # (F, 3, 3)
    lo = corners.min(axis=1)
    hi = corners.max(axis=1)
    box, right, start, count, perm, depth = _build(lo, hi, corners.mean(axis=1), leaf_size)
    tri = np.zeros((len(perm), 12))
    tri[:, :9] = corners[perm].reshape(-1, 9)
    n = np.cross(tri[:, 3:6] - tri[:, 0:3], tri[:, 6:9] - tri[:, 0:3])
    length = np.linalg.norm(n, axis=1)
    tri[:, 9:] = np.divide(n, length[:, None], out=np.zeros_like(n), where=length[:, None] > 0)
    inner = np.nonzero(count == 0)[0]
    cbox = np.zeros((len(box), 12))
    cbox[inner, :6] = box[inner + 1]
    cbox[inner, 6:] = box[right[inner]]
    return BVH(box, cbox, right, start, count, tri, perm, int(depth))


@njit(cache=True)
def _search(box, cbox, right, start, count, tri, stack_n, stack_d, px, py, pz, use_cone, nx, ny, nz, cos_t, sin_t,
            bound2, prev):
    """One query: (squared distance, triangle, feature, x, y, z) of the closest point within bound2
    (triangle -1 if none), starting from triangle ``prev``'s distance as the bound when prev >= 0."""
    best = bound2
    bt = -1
    bf = -1
    cx = cy = cz = math.nan
    if prev >= 0:  # warm start: the previous (nearby) query's triangle bounds the search
        if use_cone:
            d2, x, y, z = cone_closest_point(tri, prev, px, py, pz, nx, ny, nz, cos_t, sin_t)
            f = -1
        else:
            d2, x, y, z, f = closest_point(tri, prev, px, py, pz)
        if d2 <= best and d2 < math.inf:
            best, bt, bf, cx, cy, cz = d2, prev, f, x, y, z
    if use_cone and bt < 0:
        # No warm start: without a bound the search would wander along the whole cone. The triangle where
        # the axis meets the mesh gives one (its cone point is at most that far).
        s, ta = _axis_bound(box, cbox, right, start, count, tri, stack_n, stack_d, px, py, pz, nx, ny, nz)
        if ta >= 0:
            d2, x, y, z = cone_closest_point(tri, ta, px, py, pz, nx, ny, nz, cos_t, sin_t)
            if d2 <= best and d2 < math.inf:
                best, bt, bf, cx, cy, cz = d2, ta, -1, x, y, z
    stack_n[0] = 0
    stack_d[0] = box_distance2(box, 0, 0, px, py, pz)
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack_n[sp]
        if stack_d[sp] > best:
            continue
        cnt = count[node]
        if cnt > 0:
            s0 = start[node]
            for t in range(s0, s0 + cnt):
                h = (px - tri[t, 0]) * tri[t, 9] + (py - tri[t, 1]) * tri[t, 10] + (pz - tri[t, 2]) * tri[t, 11]
                if h * h > best:
                    continue  # the triangle's plane is already farther than the best point
                if use_cone:
                    d2, x, y, z = cone_closest_point(tri, t, px, py, pz, nx, ny, nz, cos_t, sin_t)
                    f = -1
                else:
                    d2, x, y, z, f = closest_point(tri, t, px, py, pz)
                # of equally near triangles the first in the tree, whichever the warm start found: a sample on
                # an edge gets the same partner in every batch (its region, in a streamed run as in one pass)
                if d2 < best or (d2 <= best and d2 < math.inf and (bt < 0 or t < bt)):
                    best, bt, bf, cx, cy, cz = d2, t, f, x, y, z
            continue
        left = node + 1
        rgt = right[node]
        dl = box_distance2(cbox, node, 0, px, py, pz)
        dr = box_distance2(cbox, node, 6, px, py, pz)
        if use_cone:  # cone distance >= plain distance, so box pruning stays valid; also drop boxes off the cone
            if dl <= best and sphere_outside_cone(cbox, node, 0, px, py, pz, nx, ny, nz, cos_t, sin_t):
                dl = math.inf
            if dr <= best and sphere_outside_cone(cbox, node, 6, px, py, pz, nx, ny, nz, cos_t, sin_t):
                dr = math.inf
        # Push the farther child first so that the nearer one is searched first and tightens the bound.
        if dl <= dr:
            near, d_near, far, d_far = left, dl, rgt, dr
        else:
            near, d_near, far, d_far = rgt, dr, left, dl
        if d_far <= best:
            stack_n[sp], stack_d[sp] = far, d_far
            sp += 1
        if d_near <= best:
            stack_n[sp], stack_d[sp] = near, d_near
            sp += 1
    return best, bt, bf, cx, cy, cz


@njit(cache=True)
def _axis_bound(box, cbox, right, start, count, tri, stack_n, stack_d, px, py, pz, nx, ny, nz):
    """(|s|, triangle) of the nearest point where the cone's axis line p + s n meets the mesh (inf, -1 if
    nowhere). That point lies in the cone, so its distance bounds the cone search from above."""
    best = math.inf
    bt = -1
    stack_n[0] = 0
    stack_d[0] = line_box(box, 0, 0, px, py, pz, nx, ny, nz)
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack_n[sp]
        if stack_d[sp] >= best:
            continue
        cnt = count[node]
        if cnt > 0:
            for t in range(start[node], start[node] + cnt):
                s = abs(line_hit(tri, t, px, py, pz, nx, ny, nz))
                if s < best:
                    best, bt = s, t
            continue
        dl = line_box(cbox, node, 0, px, py, pz, nx, ny, nz)
        dr = line_box(cbox, node, 6, px, py, pz, nx, ny, nz)
        if dl <= dr:
            if dr < best:
                stack_n[sp], stack_d[sp] = right[node], dr
                sp += 1
            if dl < best:
                stack_n[sp], stack_d[sp] = node + 1, dl
                sp += 1
        else:
            if dl < best:
                stack_n[sp], stack_d[sp] = node + 1, dl
                sp += 1
            if dr < best:
                stack_n[sp], stack_d[sp] = right[node], dr
                sp += 1
    return best, bt


@njit(cache=True)
def _side(pn_face, pn_edge, pn_vertex, t, f, dx, dy, dz):
    # +1 outside, -1 inside: the sign of (q - closest) against the closest feature's pseudonormal.
    if f == 0:
        n = pn_face[t]
    elif f <= 3:
        n = pn_edge[t, f - 1]
    else:
        n = pn_vertex[t, f - 4]
    if n[0] * n[0] + n[1] * n[1] + n[2] * n[2] < 1e-24:
        n = pn_face[t]  # opposite faces folded onto one edge or vertex cancel: the closest face decides
    return -1.0 if dx * n[0] + dy * n[1] + dz * n[2] < 0.0 else 1.0


@njit(parallel=True, cache=True)
def query_chunk(box, cbox, right, start, count, tri, order, depth, q, idx, normals, cos_t, sin_t, bound2, block,
                sign_mode, pn_face, pn_edge, pn_vertex, out_d, out_c, out_i):
    """Closest points for the queries q[idx] (idx in Morton order), written to out_*[idx].

    normals : (N, 3) unit query normals for a double cone of half-angle acos(cos_t), or (0, 3): no cone
    bound2 : squared search bound (inf: none); farther partners give NaN / -1
    sign_mode : 0 unsigned; 1 signed by the closest feature's pseudonormal (``pn_*`` in tree order: face
        (F, 3), edge (F, 3, 3), vertex (F, 3, 3)); 2 the same sign from an unrestricted search (with a cone)
    out_d (N,), out_c (N, 3), out_i (N,): distance (signed: positive outside), point, input face index
    """
    m = idx.shape[0]
    use_cone = normals.shape[0] > 0
    nblocks = (m + block - 1) // block
    for b in prange(nblocks):
        j0 = b * block
        k = min(m, j0 + block) - j0
        stack_n = np.empty(depth + 2, np.int64)
        stack_d = np.empty(depth + 2)
        # Gather and scatter in loops of their own: the random accesses overlap there, not in the searches.
        qs = np.empty((k, 6))
        for j in range(k):
            i = idx[j0 + j]
            qs[j, 0], qs[j, 1], qs[j, 2] = q[i, 0], q[i, 1], q[i, 2]
            if use_cone:
                qs[j, 3], qs[j, 4], qs[j, 5] = normals[i, 0], normals[i, 1], normals[i, 2]
        res = np.empty((k, 4))
        ri = np.empty(k, np.int64)
        prev = -1
        prev_free = -1
        nx = ny = nz = 0.0
        for j in range(k):
            px, py, pz = qs[j, 0], qs[j, 1], qs[j, 2]
            if use_cone:
                nx, ny, nz = qs[j, 3], qs[j, 4], qs[j, 5]
            d2, t, f, cx, cy, cz = _search(box, cbox, right, start, count, tri, stack_n, stack_d, px, py, pz,
                                           use_cone, nx, ny, nz, cos_t, sin_t, bound2, prev)
            res[j, 1], res[j, 2], res[j, 3] = cx, cy, cz
            if t < 0:
                res[j, 0] = math.nan
                ri[j] = -1
                continue
            prev = t
            ri[j] = order[t]
            d = math.sqrt(d2)
            if sign_mode == 1:
                d *= _side(pn_face, pn_edge, pn_vertex, t, f, px - cx, py - cy, pz - cz)
            elif sign_mode == 2:
                _, t2, f2, x2, y2, z2 = _search(box, cbox, right, start, count, tri, stack_n, stack_d, px, py, pz,
                                                False, nx, ny, nz, cos_t, sin_t, math.inf, prev_free)
                prev_free = t2
                d *= _side(pn_face, pn_edge, pn_vertex, t2, f2, px - x2, py - y2, pz - z2)
            res[j, 0] = d
        for j in range(k):
            i = idx[j0 + j]
            out_d[i] = res[j, 0]
            out_i[i] = ri[j]
            out_c[i, 0], out_c[i, 1], out_c[i, 2] = res[j, 1], res[j, 2], res[j, 3]
