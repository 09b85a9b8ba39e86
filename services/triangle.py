"""Compiled point-to-triangle geometry in float64: the closest point (with the feature it lies on) and the
closest point inside a double cone.

Feature codes (used for pseudonormal signs): 0 the face interior, 1 + e the edge e (0: ab, 1: bc, 2: ca),
4 + k the vertex k (0: a, 1: b, 2: c).
"""

from __future__ import annotations

import math

from numba import njit

FACE, EDGE_AB, EDGE_BC, EDGE_CA, VERTEX_A, VERTEX_B, VERTEX_C = 0, 1, 2, 3, 4, 5, 6


@njit(cache=True, inline="always")
def box_distance2(box, i, px, py, pz):
    """Squared distance from point p to the axis-aligned box ``box[i] = (lo x y z, hi x y z)``."""
    d = 0.0
    t = box[i, 0] - px
    if t > 0.0:
        d += t * t
    else:
        t = px - box[i, 3]
        if t > 0.0:
            d += t * t
    t = box[i, 1] - py
    if t > 0.0:
        d += t * t
    else:
        t = py - box[i, 4]
        if t > 0.0:
            d += t * t
    t = box[i, 2] - pz
    if t > 0.0:
        d += t * t
    else:
        t = pz - box[i, 5]
        if t > 0.0:
            d += t * t
    return d


@njit(cache=True)
def _closest_on_segments(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    # Fallback for a triangle of zero area (collinear or coincident corners): the closest point on its edges.
    best = math.inf
    rx = ry = rz = 0.0
    feat = FACE
    for e in range(3):
        if e == 0:
            sx, sy, sz, tx, ty, tz = ax, ay, az, bx, by, bz
        elif e == 1:
            sx, sy, sz, tx, ty, tz = bx, by, bz, cx, cy, cz
        else:
            sx, sy, sz, tx, ty, tz = cx, cy, cz, ax, ay, az
        dx, dy, dz = tx - sx, ty - sy, tz - sz
        dd = dx * dx + dy * dy + dz * dz
        s = 0.0
        if dd > 0.0:
            s = ((px - sx) * dx + (py - sy) * dy + (pz - sz) * dz) / dd
            s = min(max(s, 0.0), 1.0)
        qx, qy, qz = sx + s * dx, sy + s * dy, sz + s * dz
        d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        if d2 < best:
            best = d2
            rx, ry, rz = qx, qy, qz
            if s <= 0.0:
                feat = VERTEX_A + e
            elif s >= 1.0:
                feat = VERTEX_A + (e + 1) % 3
            else:
                feat = EDGE_AB + e
    return best, rx, ry, rz, feat


@njit(cache=True, inline="always")
def closest_point(tri, t, px, py, pz):
    """Closest point of triangle ``tri[t] = (a, b, c)`` (9 floats) to p (Ericson, Real-Time Collision Detection
    5.1.5), in float64. Returns (squared distance, x, y, z, feature)."""
    ax, ay, az = tri[t, 0], tri[t, 1], tri[t, 2]
    bx, by, bz = tri[t, 3], tri[t, 4], tri[t, 5]
    cx, cy, cz = tri[t, 6], tri[t, 7], tri[t, 8]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz, ax, ay, az, VERTEX_A
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz, bx, by, bz, VERTEX_B
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
        v = d1 / (d1 - d3)
        qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
        return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2, qx, qy, qz, EDGE_AB
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cpx * cpx + cpy * cpy + cpz * cpz, cx, cy, cz, VERTEX_C
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
        w = d2 / (d2 - d6)
        qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
        return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2, qx, qy, qz, EDGE_CA
    va = d3 * d6 - d5 * d4
    e1 = d4 - d3
    e2 = d5 - d6
    if va <= 0.0 and e1 >= 0.0 and e2 >= 0.0 and e1 + e2 > 0.0:
        w = e1 / (e1 + e2)
        qx, qy, qz = bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
        return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2, qx, qy, qz, EDGE_BC
    den = va + vb + vc
    if not den > 0.0:
        return _closest_on_segments(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    v = vb / den
    w = vc / den
    qx = ax + abx * v + acx * w
    qy = ay + aby * v + acy * w
    qz = az + abz * v + acz * w
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2, qx, qy, qz, FACE
