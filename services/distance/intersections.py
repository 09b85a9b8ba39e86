"""Pairs of faces of one mesh that intersect each other, where inside and outside become ambiguous.

Candidate pairs come from a traversal of the mesh's BVH against itself (pairs of nodes whose boxes
overlap); each candidate whose triangles' boxes overlap gets an exact test. The tests decide with the exact
orientation predicates of :mod:`.exact`, so there is no tolerance: two closed triangles intersect when they
have a point in common, as computed exactly from their float64 corners (touching counts). The
triangle-triangle test is Guigue and Devillers' ("Fast and robust triangle-triangle overlap test using
orientation predicates", 2003), with coplanar pairs tested in the projection that drops the normal's largest
component (exact too, since that projection is one-to-one on the common plane).

Faces that share corners (corners at the same position, whatever their vertex numbers) touch by
construction; they are counted only where they also meet elsewhere:

- one shared corner: counted when either triangle's opposite edge meets the other triangle (the two meet
  at a point other than the shared corner exactly then: the first point where a ray from the corner leaves
  either triangle lies on such an edge);
- a shared edge: counted when the two lie in one plane on the same side of the edge (folded flat onto each
  other; otherwise two triangles sharing an edge meet only on it);
- all three corners shared (the same triangle twice): counted.

Faces of zero area (exactly collinear corners) are not tested: they enclose nothing (the loader removes them).

The work is bounded: the traversal stops when ``limit`` intersecting pairs are found or ``max_tests``
triangle pairs have been tested, and the result says it is a lower bound (``capped``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from services.distance.arrays import checked_mesh
from services.distance.bvh import BVH, build_bvh
from services.distance.exact import EXPANSION_SIZE, orient2d, orient3d
from services.distance.index import IndexCache
from services.surface.repair import first_occurrences

DEFAULT_LIMIT = 10_000
TESTS_PER_FACE = 64  # the default max_tests is this many per face: clean meshes need a few (bench/README.md)
EXAMPLES = 5


@dataclass(frozen=True)
class SelfIntersections:
    """What :func:`self_intersections` found.

    Attributes
    ----------
    count : int, intersecting face pairs found (all of them unless ``capped``)
    capped : bool, whether the search stopped at its limit (``count`` is then a lower bound)
    pairs : (count, 2) int64, the pairs' input face indices, each row ascending, rows sorted
    tests : int, triangle pairs given the exact test
    """

    count: int
    capped: bool
    pairs: np.ndarray
    tests: int

    def report(self) -> dict:
        """The input report's ``self_intersections``: count, capped and a few example pairs."""
        return {"count": self.count, "capped": self.capped, "examples": self.pairs[:EXAMPLES].tolist()}

    def warning(self, role: str) -> str:
        """One line for the summary's warnings (only meaningful when ``count > 0``)."""
        many = f"at least {self.count:,}" if self.capped else f"{self.count:,}"
        i, j = self.pairs[0]
        return (f"{role}: {many} pairs of faces intersect each other (e.g. faces {i} and {j}): inside and outside "
                "are ambiguous there, so signs of distances near those faces may be wrong")


def self_intersections(vertices: np.ndarray, faces: np.ndarray, *, limit: int = DEFAULT_LIMIT,
                       max_tests: int | None = None, index: IndexCache | None = None) -> SelfIntersections:
    """Find the pairs of faces of a mesh that intersect each other (rules in the module's docstring).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    limit : int
        Stop after finding this many pairs (``capped``).
    max_tests : int, optional
        Stop after this many exact triangle-pair tests (``capped``); default ``TESTS_PER_FACE * F``.
    index : IndexCache, optional
        Where the mesh's BVH is kept (the engine's, so that a target's tree is built once), and with it this
        result (a mesh with the same content and the same limits is not searched again); default: build one.
    """
    v, f = checked_mesh(vertices, faces)
    if len(f) < 2:
        return SelfIntersections(0, False, np.zeros((0, 2), np.int64), 0)
    budget = TESTS_PER_FACE * len(f) if max_tests is None else int(max_tests)
    if index is None:
        return _search(v, f, int(limit), budget, None)
    return index.remembered(v, f, ("self_intersections", int(limit), budget),
                            lambda: _search(v, f, int(limit), budget, index))


def _search(v: np.ndarray, f: np.ndarray, limit: int, budget: int, index: IndexCache | None) -> SelfIntersections:
    tree: BVH = index.tree(v, f, signed=False)[0] if index is not None else build_bvh(v, f)
    corner = first_occurrences(v + 0.0)[1][f[tree.order]]  # corners by position (-0.0 == 0.0), tree order
    corners = tree.tri[:, :9].reshape(-1, 3, 3)
    boxes = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    out = np.empty((max(limit, 0), 2), np.int64)
    found, tests, capped = _traverse(tree.box, tree.right, tree.start, tree.count, tree.tri, boxes, corner,
                                     tree.depth, out, budget)
    pairs = np.sort(tree.order[out[:found]], axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    pairs.flags.writeable = False  # an IndexCache shares the result between runs
    return SelfIntersections(int(found), bool(capped), pairs, int(tests))


def warm_up() -> None:
    """Compile the kernels (or load them from numba's cache) on two crossing triangles."""
    v = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 0]])
    self_intersections(v, np.array([[0, 1, 2], [3, 4, 5]]))


@njit(cache=True)
def _overlap(box, i, j):
    for k in range(3):
        if box[i, k] > box[j, 3 + k] or box[j, k] > box[i, 3 + k]:
            return False
    return True


@njit(cache=True)
def _half_area(box, i):
    dx, dy, dz = box[i, 3] - box[i, 0], box[i, 4] - box[i, 1], box[i, 5] - box[i, 2]
    return dx * dy + dy * dz + dz * dx


@njit(cache=True)
def _traverse(box, right, start, count, tri, tbox, corner, depth, out, budget):
    """Every pair of triangles (tree order) whose closed boxes overlap, tested; intersecting ones in ``out``.
    Returns (found, tests, capped)."""
    n = tri.shape[0]
    degenerate = np.zeros(n, np.bool_)
    P = np.empty((6, 3))
    S = np.empty(EXPANSION_SIZE)
    for t in range(n):
        for k in range(3):
            P[0, k], P[1, k], P[2, k] = tri[t, k], tri[t, 3 + k], tri[t, 6 + k]
        degenerate[t] = (orient2d(P, 0, 1, 2, 0, 1, S) == 0 and orient2d(P, 0, 1, 2, 1, 2, S) == 0
                         and orient2d(P, 0, 1, 2, 2, 0, S) == 0)
    cap = 64 * (depth + 2)
    stack = np.empty((cap, 2), np.int64)
    stack[0, 0], stack[0, 1] = 0, 0
    sp = 1
    found = 0
    tests = 0
    limit = out.shape[0]
    while sp > 0:
        sp -= 1
        a, b = stack[sp, 0], stack[sp, 1]
        if sp + 4 > cap:  # a self-pair pushes three, a pair two: grow before pushing
            bigger = np.empty((2 * cap, 2), np.int64)
            bigger[:cap] = stack
            stack, cap = bigger, 2 * cap
        leaf_a, leaf_b = count[a] > 0, count[b] > 0
        if leaf_a and leaf_b:  # a leaf with itself (pairs i < j) or two leaves
            for i in range(start[a], start[a] + count[a]):
                if degenerate[i]:
                    continue
                for j in range(i + 1 if a == b else start[b], start[b] + count[b]):
                    if not degenerate[j] and _overlap(tbox, i, j):
                        tests += 1
                        if _pair(tri, corner, i, j, P, S):
                            if found == limit:
                                return found, tests, True
                            out[found, 0], out[found, 1] = i, j
                            found += 1
        elif a == b:
            left, rgt = a + 1, right[a]
            stack[sp, 0], stack[sp, 1] = left, left
            stack[sp + 1, 0], stack[sp + 1, 1] = rgt, rgt
            sp += 2
            if _overlap(box, left, rgt):
                stack[sp, 0], stack[sp, 1] = left, rgt
                sp += 1
        else:
            if leaf_a or (not leaf_b and _half_area(box, b) > _half_area(box, a)):
                a, b = b, a  # descend the inner node (of two, the larger one)
            for child in (a + 1, right[a]):
                if _overlap(box, child, b):
                    stack[sp, 0], stack[sp, 1] = child, b
                    sp += 1
        if tests >= budget:
            return found, tests, sp > 0
    return found, tests, False


@njit(cache=True)
def _pair(tri, corner, i, j, P, S):
    """Whether triangles i and j (tree order) intersect beyond the corners they share (module docstring)."""
    for k in range(3):
        P[0, k], P[1, k], P[2, k] = tri[i, k], tri[i, 3 + k], tri[i, 6 + k]
        P[3, k], P[4, k], P[5, k] = tri[j, k], tri[j, 3 + k], tri[j, 6 + k]
    shared = 0
    si = sj = -1  # a shared corner's place in each triangle
    for p in range(3):
        for q in range(3):
            if corner[i, p] == corner[j, q]:
                shared += 1
                si, sj = p, q
    if shared == 0:
        return _tri_tri(P, S)
    if shared >= 3:
        return True
    if shared == 1:
        # Rows of P: triangle i is (si, si+1, si+2) mod 3, triangle j the same from 3 + sj.
        a, b = (si + 1) % 3, (si + 2) % 3
        c, d = 3 + (sj + 1) % 3, 3 + (sj + 2) % 3
        return _segment_triangle(P, S, a, b, 3, 4, 5) or _segment_triangle(P, S, c, d, 0, 1, 2)
    # A shared edge: the corners not shared are the third corners a and b.
    a = b = -1
    for p in range(3):
        alone = True
        for q in range(3):
            if corner[i, p] == corner[j, q]:
                alone = False
        if alone:
            a = p
    for q in range(3):
        alone = True
        for p in range(3):
            if corner[i, p] == corner[j, q]:
                alone = False
        if alone:
            b = 3 + q
    u, w = (a + 1) % 3, (a + 2) % 3  # the shared edge, as rows of triangle i
    if orient3d(P, u, w, a, b, S) != 0:
        return False
    x, y = _projection(P, 0, 1, 2)
    return orient2d(P, u, w, a, x, y, S) * orient2d(P, u, w, b, x, y, S) > 0


@njit(cache=True)
def _projection(P, a, b, c):
    """The two coordinates kept when projecting along the largest component of triangle abc's normal."""
    ux, uy, uz = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
    vx, vy, vz = P[c, 0] - P[a, 0], P[c, 1] - P[a, 1], P[c, 2] - P[a, 2]
    nx, ny, nz = abs(uy * vz - uz * vy), abs(uz * vx - ux * vz), abs(ux * vy - uy * vx)
    if nx >= ny and nx >= nz:
        return 1, 2
    if ny >= nz:
        return 2, 0
    return 0, 1


@njit(cache=True)
def _canonical(dp, dq, dr):
    """Guigue-Devillers' permutation from a triangle's corner signs against the other's plane: (rotation k,
    so that the triangle reads from its corner k; whether to swap the other triangle's q and r), or (-1, _)
    when all three are zero (coplanar)."""
    if dp > 0:
        if dq > 0:
            return 2, True
        if dr > 0:
            return 1, True
        return 0, False
    if dp < 0:
        if dq < 0:
            return 2, False
        if dr < 0:
            return 1, False
        return 0, True
    if dq < 0:
        return (1, True) if dr >= 0 else (0, False)
    if dq > 0:
        return (0, True) if dr > 0 else (1, False)
    if dr > 0:
        return 2, False
    if dr < 0:
        return 2, True
    return -1, False


@njit(cache=True)
def _tri_tri(P, S):
    """Guigue-Devillers: whether the closed triangles P[0:3] and P[3:6] meet."""
    dp1, dq1, dr1 = orient3d(P, 3, 4, 0, 5, S), orient3d(P, 3, 4, 1, 5, S), orient3d(P, 3, 4, 2, 5, S)
    if dp1 * dq1 > 0 and dp1 * dr1 > 0:
        return False
    dp2, dq2, dr2 = orient3d(P, 0, 1, 3, 2, S), orient3d(P, 0, 1, 4, 2, S), orient3d(P, 0, 1, 5, 2, S)
    if dp2 * dq2 > 0 and dp2 * dr2 > 0:
        return False
    # Triangle 1 from its corner alone on its side of plane 2 (swapping q2, r2 to keep the sense), then the
    # same for triangle 2; then the two orientation tests on the planes' common line.
    k1, swap2 = _canonical(dp1, dq1, dr1)
    if k1 < 0:
        return _coplanar(P, S)
    p1, q1, r1 = k1, (k1 + 1) % 3, (k1 + 2) % 3
    q2, r2 = 4, 5
    if swap2:
        q2, r2, dq2, dr2 = 5, 4, dr2, dq2
    k2, swap1 = _canonical(dp2, dq2, dr2)
    if k2 < 0:
        return _coplanar(P, S)
    rows = (3, q2, r2)
    p2, q2, r2 = rows[k2], rows[(k2 + 1) % 3], rows[(k2 + 2) % 3]
    if swap1:
        q1, r1 = r1, q1
    return _check(P, S, p1, q1, r1, p2, q2, r2)


@njit(cache=True)
def _check(P, S, p1, q1, r1, p2, q2, r2):
    # CHECK_MIN_MAX: the intervals the planes' common line cuts from the triangles overlap.
    if orient3d(P, p2, p1, q2, q1, S) > 0:
        return False
    return orient3d(P, p2, r1, r2, p1, S) <= 0


@njit(cache=True)
def _coplanar(P, S):
    """Whether the coplanar closed triangles P[0:3] and P[3:6] meet: an edge of one crosses an edge of the
    other, or one holds a corner of the other."""
    x, y = _projection(P, 0, 1, 2)
    for e in range(3):
        for g in range(3):
            if _segments(P, S, e, (e + 1) % 3, 3 + g, 3 + (g + 1) % 3, x, y):
                return True
    return _inside(P, S, 3, 0, 1, 2, x, y) or _inside(P, S, 0, 3, 4, 5, x, y)


@njit(cache=True)
def _inside(P, S, p, a, b, c, x, y):
    """Whether point p lies in the closed (non-degenerate) triangle abc, in the coordinates (x, y)."""
    s1, s2, s3 = orient2d(P, a, b, p, x, y, S), orient2d(P, b, c, p, x, y, S), orient2d(P, c, a, p, x, y, S)
    return not ((s1 < 0 or s2 < 0 or s3 < 0) and (s1 > 0 or s2 > 0 or s3 > 0))


@njit(cache=True)
def _between(P, a, b, c, x, y):
    # c, known to be on the line ab, lies within the closed segment ab
    return (min(P[a, x], P[b, x]) <= P[c, x] <= max(P[a, x], P[b, x])
            and min(P[a, y], P[b, y]) <= P[c, y] <= max(P[a, y], P[b, y]))


@njit(cache=True)
def _segments(P, S, a, b, c, d, x, y):
    """Whether the closed segments ab and cd meet, in the coordinates (x, y)."""
    o1, o2 = orient2d(P, a, b, c, x, y, S), orient2d(P, a, b, d, x, y, S)
    o3, o4 = orient2d(P, c, d, a, x, y, S), orient2d(P, c, d, b, x, y, S)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return ((o1 == 0 and _between(P, a, b, c, x, y)) or (o2 == 0 and _between(P, a, b, d, x, y))
            or (o3 == 0 and _between(P, c, d, a, x, y)) or (o4 == 0 and _between(P, c, d, b, x, y)))


@njit(cache=True)
def _segment_triangle(P, S, a, b, t0, t1, t2):
    """Whether the closed segment ab meets the closed triangle (t0, t1, t2)."""
    sa, sb = orient3d(P, t0, t1, t2, a, S), orient3d(P, t0, t1, t2, b, S)
    if sa * sb > 0:
        return False
    if sa == 0 and sb == 0:
        x, y = _projection(P, t0, t1, t2)
        if _inside(P, S, a, t0, t1, t2, x, y) or _inside(P, S, b, t0, t1, t2, x, y):
            return True
        return (_segments(P, S, a, b, t0, t1, x, y) or _segments(P, S, a, b, t1, t2, x, y)
                or _segments(P, S, a, b, t2, t0, x, y))
    # The segment reaches the plane: its line must pass through the triangle (no two strict opposite signs).
    o1, o2, o3 = orient3d(P, a, b, t0, t1, S), orient3d(P, a, b, t1, t2, S), orient3d(P, a, b, t2, t0, S)
    return not ((o1 < 0 or o2 < 0 or o3 < 0) and (o1 > 0 or o2 > 0 or o3 > 0))
