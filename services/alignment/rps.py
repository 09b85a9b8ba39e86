"""Reference point system (RPS) alignment: points that fix the axes they name (3-2-1 and beyond).

Each point ``i`` asks ``(M a_i)_k = r_i,k`` for each axis ``k`` it names (``a_i`` measured on the actual,
``r_i`` the nominal position, reference frame). 3-2-1: three points fixing z (a plane: tz, rx, ry), two
fixing y (ty, rz), one fixing x (tx): six equations for six unknowns, solved exactly (Gauss-Newton from
a Kabsch start converges to residuals at rounding level); more equations are solved in the least-squares
sense. A set whose equations leave a motion free (the Jacobian's null space) is refused, naming it.
"""

from __future__ import annotations

import math

import numpy as np

from services.alignment.analysis import name_directions
from services.alignment.rigid import about_centre, kabsch, rotation_matrix
from services.errors import AbstandInputError

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
RANK = 1e-9  # singular value of the scaled Jacobian, relative to its largest, below which a motion is free


def _arrays(points: list[dict]):
    reference = np.array([p["reference"] for p in points], dtype=float).reshape(-1, 3)
    actual = np.array([p["actual"] for p in points], dtype=float).reshape(-1, 3)
    rows = [(i, AXIS_INDEX[k]) for i, p in enumerate(points) for k in p["axes"]]
    return reference, actual, rows


def _jacobian(lever: np.ndarray, rows, scale: float) -> np.ndarray:
    """(m, 6) rows ``d (M a)_k / d [scale * w, v]`` at the current pose (``lever = R (a0 - c)``)."""
    out = np.zeros((len(rows), 6))
    for j, (i, k) in enumerate(rows):
        e = np.zeros(3)
        e[k] = 1.0
        out[j, :3] = np.cross(lever[i], e) / scale  # (w x l) . e = w . (l x e)
        out[j, 3 + k] = 1.0
    return out


def free_motions(points: list[dict]) -> list[dict]:
    """The motions the points leave free (``name_directions`` form); empty when they fix the pose."""
    reference, actual, rows = _arrays(points)
    start = _start(reference, actual)
    lever = actual @ start[:3, :3].T + start[:3, 3] - reference.mean(axis=0)
    scale = max(float(np.sqrt((lever**2).sum(axis=1).mean())), 1e-12)
    jac = _jacobian(lever, rows, scale)
    _, s, vt = np.linalg.svd(jac, full_matrices=True)
    s = np.concatenate([s, np.zeros(6 - len(s))])
    null = vt[s <= RANK * max(s.max(), 1e-300)].T
    return name_directions(null)


def describe_free(motions: list[dict]) -> str:
    """``tx, rz`` where a free motion lies along an axis (within a degree), else the axis as numbers."""
    names = []
    for m in motions:
        axis = np.abs(np.asarray(m["axis"]))
        k = int(np.argmax(axis))
        prefix = "r" if m["kind"] == "rotation" else "t"
        if axis[k] >= math.cos(math.radians(1.0)):
            names.append(prefix + "xyz"[k])
        else:
            names.append(f"{m['kind']} along [{', '.join(f'{a:.3g}' for a in m['axis'])}]")
    order = ("tx", "ty", "tz", "rx", "ry", "rz")
    return ", ".join(sorted(names, key=lambda name: order.index(name) if name in order else len(order)))


def check_determined(points: list[dict]) -> None:
    """Raise ``AbstandInputError`` naming the free motions when the points do not fix the pose."""
    free = free_motions(points)
    if free:
        raise AbstandInputError(f"alignment.reference_points: the points do not determine the pose: free "
                                f"{describe_free(free)} (3-2-1: three points fixing z, two y, one x)")


def _start(reference: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """Kabsch on the full coordinates where three or more points are not collinear, else a translation."""
    if len(reference) >= 3:
        spread = np.linalg.svd(actual - actual.mean(axis=0), compute_uv=False)
        if spread[1] > 1e-9 * max(spread[0], 1e-300):
            return kabsch(actual, reference)
    out = np.eye(4)
    out[:3, 3] = reference.mean(axis=0) - actual.mean(axis=0)
    return out


def reference_point_fit(points: list[dict], max_iterations: int = 50) -> dict:
    """Solve the RPS equations; returns transform (4, 4), iterations, converged, rms, residuals (m,), sigma2,
    hessian (6, 6), scale and centre (3,) (for :func:`services.alignment.analysis.uncertainty`)."""
    check_determined(points)
    reference, actual, rows = _arrays(points)
    target = np.array([reference[i, k] for i, k in rows])
    start = _start(reference, actual)
    base = actual @ start[:3, :3].T + start[:3, 3]
    centre = reference.mean(axis=0)
    r, t = np.eye(3), np.zeros(3)
    scale = max(float(np.sqrt(((base - centre) ** 2).sum(axis=1).mean())), 1e-12)
    iterations, converged = 0, False
    jac = np.zeros((len(rows), 6))
    residual = np.zeros(len(rows))
    size = max(float(np.abs(reference).max()), scale)
    while iterations < max_iterations:
        iterations += 1
        lever = (base - centre) @ r.T
        moved = lever + centre + t
        residual = np.array([moved[i, k] for i, k in rows]) - target
        jac = _jacobian(lever, rows, scale)
        step = -np.linalg.lstsq(jac, residual, rcond=None)[0]
        w, v = step[:3] / scale, step[3:]
        r, t = rotation_matrix(w) @ r, t + v
        if float(np.linalg.norm(w)) * scale + float(np.linalg.norm(v)) <= 1e-14 * size:
            converged = True
            break
    lever = (base - centre) @ r.T
    moved = lever + centre + t
    residual = np.array([moved[i, k] for i, k in rows]) - target
    transform = about_centre(r, t, centre) @ start
    dof = len(rows) - 6
    return {"transform": transform, "iterations": iterations, "converged": converged,
            "rms": float(np.sqrt(np.mean(residual**2))), "residuals": residual,
            "sigma2": float(residual @ residual) / dof if dof > 0 else None,
            "hessian": jac.T @ jac, "scale": scale, "centre": centre}
