"""Z-order (Morton) sorting of points, so that consecutive points of the order are close in space."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

BITS = 10  # per axis: a 1024^3 grid over the points' bounding box
DIGIT = 10  # bits per pass of the radix sort: 3 passes over the 30-bit codes, 1024 counters each


def morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation that sorts (N, 3) points along a Z-order curve, so that neighbours in it are close.

    Points with the same code keep their input order (the order is that of the pairs (code, index)).
    """
    if len(points) == 0:
        return np.zeros(0, np.int64)
    lo, hi = bounds(points)
    extent = float((hi - lo).max())
    scale = float((1 << BITS) - 1) / extent if extent > 0 else 0.0
    # A stable radix sort of the codes: linear in the points, where a comparison sort of (code, index)
    # was the larger part of the order's cost on a chunk of a streamed scan.
    return _stable_order(morton_codes(points, lo, scale))


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) lowest and (3,) highest coordinates of (N, 3) float64 points, N >= 1 (``points.min(axis=0)``,
    ``points.max(axis=0)``, in one compiled pass: numpy reduces an (N, 3) array along its rows slowly)."""
    lo, hi = np.empty((2, 3)), np.empty((2, 3))
    _bounds(np.ascontiguousarray(points, dtype=np.float64), lo, hi)
    return lo.min(axis=0), hi.max(axis=0)


@njit(parallel=True, cache=True)
def _bounds(q, lo, hi):  # pragma: no cover - compiled
    """(lo[h], hi[h]) of each half h in 0, 1 of the rows of finite points q (N, 3), N >= 1."""
    n = q.shape[0]
    half = (n + 1) // 2
    for h in prange(2):
        a, b = h * half, min(n, (h + 1) * half)
        for k in range(3):
            lo[h, k], hi[h, k] = q[min(a, n - 1), k], q[min(a, n - 1), k]
        for i in range(a, b):
            for k in range(3):
                v = q[i, k]
                if v < lo[h, k]:
                    lo[h, k] = v
                if v > hi[h, k]:
                    hi[h, k] = v


@njit(parallel=True, cache=True)
def morton_codes(q, lo, scale):  # pragma: no cover - compiled
    """(N,) int64 30-bit Morton codes of points q (N, 3) in the box starting at lo (scale = 1023 / extent)."""
    n = q.shape[0]
    out = np.empty(n, np.int64)
    for i in prange(n):
        code = 0
        for k in range(3):
            v = int((q[i, k] - lo[k]) * scale)
            v = min(max(v, 0), 1023)
            v = (v | (v << 16)) & 0x030000FF
            v = (v | (v << 8)) & 0x0300F00F
            v = (v | (v << 4)) & 0x030C30C3
            v = (v | (v << 2)) & 0x09249249
            code |= v << k
        out[i] = code
    return out


@njit(cache=True)
def _stable_order(codes):  # pragma: no cover - compiled
    """(N,) int64 indices sorting ``codes`` (N,) int64 in [0, 2**30), equal codes in index order: an LSD radix
    sort, ``DIGIT`` bits a pass, carrying (code, index) pairs."""
    n = codes.shape[0]
    key, index = codes.copy(), np.arange(n)
    key_out, index_out = np.empty(n, np.int64), np.empty(n, np.int64)
    buckets = 1 << DIGIT
    count = np.empty(buckets + 1, np.int64)
    for shift in range(0, 3 * BITS, DIGIT):
        count[:] = 0
        for i in range(n):
            count[((key[i] >> shift) & (buckets - 1)) + 1] += 1
        for d in range(buckets):
            count[d + 1] += count[d]
        for i in range(n):
            d = (key[i] >> shift) & (buckets - 1)
            at = count[d]
            key_out[at], index_out[at] = key[i], index[i]
            count[d] = at + 1
        key, key_out = key_out, key
        index, index_out = index_out, index
    return index
