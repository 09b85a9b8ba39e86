"""What the geometry determines: the normal equations' weak directions, the held step, the pose's uncertainty.

The Gauss-Newton step of a point-to-plane fit solves ``H x = -g`` with ``H = J^T J`` (6 x 6 in the
coordinates ``[scale * w, v]``: rotation vector ``w`` times a length ``scale``, translation ``v``; see
:func:`services.alignment.rigid.plane_rows`). ``H``'s eigenvalue along a unit motion is the sum of the
squared residual changes it causes. A motion whose eigenvalue is below ``WEAK`` times the largest changes
the residuals by less than ``sqrt(WEAK)`` (3%) of what the best-determined motion does: the surface
slides along itself (a cylinder along and about its axis, a plane within itself, a sphere about its
centre). Such a direction is **held**: the step has no component along it, so the pose does not drift
where noise alone would steer it, and the summary names it (``alignment.unconstrained``).
"""

from __future__ import annotations

import math

import numpy as np

WEAK = 1e-3  # relative eigenvalue below which a direction of the normal equations counts as free
ROTATION_SHARE = 0.5  # a free motion whose (scaled) rotation part is at least this long is a rotation


def held_step(h: np.ndarray, g: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton step with weak directions held, and the weak directions.

    Parameters
    ----------
    h : (6, 6) float, ``J^T J``
    g : (6,) float, ``J^T r``
    free : (6,) bool, the coordinates the fit may move (False: locked, step 0 there)

    Returns
    -------
    step : (6,) float, ``x`` minimising ``|J x + r|^2`` within the strong directions of the free coordinates
    weak : (6, k) float, orthonormal weak directions (in the full 6 coordinates; zero on locked ones)
    """
    idx = np.flatnonzero(free)
    step = np.zeros(6)
    weak = np.zeros((6, 0))
    if not len(idx):
        return step, weak
    values, vectors = np.linalg.eigh(h[np.ix_(idx, idx)])
    top = float(values.max())
    if not top > 0.0:
        weak = np.zeros((6, len(idx)))
        weak[idx, np.arange(len(idx))] = 1.0
        return step, weak
    strong = values > WEAK * top
    sub = vectors[:, strong]
    step[idx] = -sub @ ((sub.T @ g[idx]) / values[strong])
    weak = np.zeros((6, int((~strong).sum())))
    weak[idx] = vectors[:, ~strong]
    return step, weak


def name_directions(weak: np.ndarray) -> list[dict]:
    """The weak motions as ``{"kind": "rotation"|"translation", "axis": [x, y, z]}`` (unit axes).

    A weak subspace may mix turning and sliding (a plane: two slides and a turn about its normal, any
    combination of them equally free). Its rotation parts are separated first (an SVD of the rotation
    rows): each significant one is a turn about its axis, the rest of the subspace is pure slides.
    """
    if weak.shape[1] == 0:
        return []
    u, s, vt = np.linalg.svd(weak[:3], full_matrices=True)
    out = []
    turns = [i for i in range(min(3, weak.shape[1])) if s[i] >= ROTATION_SHARE]
    for i in turns:
        out.append({"kind": "rotation", "axis": _canonical(u[:, i])})
    rest = weak @ vt[len(turns):].T  # the combinations without a significant turn: slides
    if rest.shape[1]:
        tu, ts, _ = np.linalg.svd(rest[3:], full_matrices=False)
        for i in range(rest.shape[1]):
            if ts[i] > 1e-6:
                out.append({"kind": "translation", "axis": _canonical(tu[:, i])})
    return out


def _canonical(axis: np.ndarray) -> list[float]:
    """A unit axis with its largest component positive (an axis has no sign)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    if a[int(np.argmax(np.abs(a)))] < 0:
        a = -a
    return [float(x) for x in a]


def uncertainty(h: np.ndarray, sigma2: float, free: np.ndarray, weak: np.ndarray, scale: float,
                centre: np.ndarray) -> dict:
    """Standard deviations of the pose's translation (input units) and rotation (degrees) about each axis,
    and the whole covariance.

    ``cov = sigma^2 H^+`` over the strong directions: the textbook linearised estimate, which takes the
    residuals as independent with variance ``sigma2`` (the fit's ``sum r^2 / (n - dof)``). A component
    that a locked or weak direction reaches (more than 1e-3 of it) is not estimated: null.

    ``covariance`` (6 x 6, order rx ry rz tx ty tz; radians and input units) is that of a small motion
    after the pose: a turn by the rotation vector ``w`` about ``centre`` (3,) (reference frame), then the
    translation ``v``. It is zero along locked and held (weak) directions: those the geometry does not
    determine move no point off the surface to first order.
    """
    cov = np.zeros((6, 6))
    idx = np.flatnonzero(free)
    if len(idx):
        values, vectors = np.linalg.eigh(h[np.ix_(idx, idx)])
        top = float(values.max()) if len(values) else 0.0
        strong = values > WEAK * top if top > 0 else np.zeros(len(values), bool)
        sub = vectors[:, strong]
        cov[np.ix_(idx, idx)] = sigma2 * (sub / values[strong]) @ sub.T
    reach = np.linalg.norm(weak, axis=1) if weak.shape[1] else np.zeros(6)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    known = free & (reach <= 1e-3)
    rotation = [math.degrees(std[i] / scale) if known[i] else None for i in range(3)]
    translation = [float(std[i]) if known[i] else None for i in range(3, 6)]
    unit = np.r_[np.full(3, 1.0 / scale), np.ones(3)]  # [scale * w, v] -> [w (radians), v]
    physical = cov * np.outer(unit, unit)
    return {"translation": translation, "rotation_deg": rotation, "covariance": physical.tolist(),
            "centre": [float(c) for c in centre]}
