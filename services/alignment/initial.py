"""The coarse pose before the best fit: moments, and a global search from any start.

``moments``: the pose that maps the actual's centroid and principal axes (area-weighted second moments of
a mesh, in closed form; of the points for a cloud) onto the reference's. The axes have no sign and, where
two principal moments are close, no defined direction in their plane: so ``moments`` tries every sign
choice (the four proper ones) and keeps the one whose short trimmed fit ends with the lowest trimmed RMS.

``global``: the same, with candidates for everything the moments leave open, each refined by a short
trimmed point-to-plane fit on a small subsample and ranked by its trimmed RMS; the best is returned. The
candidates' fits run in lockstep (:func:`services.alignment.fit.best_fits`, one engine call per iteration for
all), and a finalist far worse than the best that has stalled is dropped (``PRUNE``); the best one left
running alone stops there (the fine fit refines it).

- the 24 rotations that map the principal frame onto itself up to sign and order (the cube's rotation
  group): a partial scan's moments can swap or turn its axes, and this covers every swap;
- where two principal moments are within ``CLOSE`` of each other (near symmetry about the third axis),
  turns about that axis in steps of ``TURN`` degrees, both ways up;
- where all three are (a sphere-like or cube-like part), a quasi-uniform set of ``SPREAD`` rotations of
  the whole group (super-Fibonacci spirals, Alexa 2022).

Why this and not feature matching with RANSAC (FPFH, Open3D's global registration): the candidates are
built from the actual's own moments, which move with it. Rotating or translating the actual's file moves
its moments frame the same way, so the candidate poses, their fits and the winner are the same
(to rounding) whatever the start pose: the search succeeds or fails per shape, not per start, which is
what "from any pose" asks. It is deterministic (no random sampling: the same input gives the same pose,
run after run) and needs no feature radius or voxel size tuned to the part. Its limit is a part whose
moments a partial scan changes beyond what a short fit from the nearest candidate can repair; then
``alignment.transform`` gives a start and ``initial = none`` uses it.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from services.alignment.fit import FIRST, Pinned, best_fits, face_normals
from services.alignment.rigid import pose
from services.distance.index import IndexCache

CLOSE = 0.1  # relative gap of two principal moments below which their axes are taken as undetermined
TURN = 15.0  # degrees between turns about a near-symmetry axis
SPREAD = 512  # rotations tried for a part whose three moments are close
COARSE_POINTS = 512  # subsample of a candidate's short fit
COARSE_ITERATIONS = 10
FINAL_CANDIDATES = 3  # best candidates refined further before choosing
FINE_POINTS = 4096
FINE_ITERATIONS = 30
PRUNE = 4.0  # a finalist whose RMS is this many times the best's and has stalled is dropped (best_fits)


def mesh_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid (3,), covariance (3, 3)) of a mesh's surface, area-weighted, in closed form.

    A triangle with corners ``a, b, c`` and area ``A`` has ``int x dA = A (a + b + c) / 3`` and
    ``int x x^T dA = A / 12 (a a^T + b b^T + c c^T + s s^T)``, ``s = a + b + c``.
    """
    t = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    total = area.sum()
    centroid = (area @ t.sum(axis=1)) / (3.0 * total)
    d = t - centroid  # centred first: no cancellation for a part far from the origin
    s = d.sum(axis=1)
    corners = d.reshape(-1, 3)  # as matrix products: an einsum over (F, 3, 3) took several times as long
    second = (corners * np.repeat(area, 3)[:, None]).T @ corners + (s * area[:, None]).T @ s
    return centroid, second / (12.0 * total)


def point_moments(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centroid, covariance) of points."""
    centroid = points.mean(axis=0)
    d = points - centroid
    return centroid, d.T @ d / len(points)


def principal_frame(covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues ascending (3,), right-handed axes as columns (3, 3))."""
    values, axes = np.linalg.eigh(covariance)
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return values, axes


def frame_rotations(values: np.ndarray, everything: bool) -> list[np.ndarray]:
    """Rotations ``Q`` (in the principal frame) to try: the reference frame is ``A_ref Q A_act^T``."""
    group = [np.diag(s) for s in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])]
    if everything:
        group = []
        for perm in itertools.permutations(range(3)):
            for signs in itertools.product((1.0, -1.0), repeat=3):
                q = np.zeros((3, 3))
                q[list(perm), [0, 1, 2]] = signs
                if np.linalg.det(q) > 0:
                    group.append(q)
    out = list(group)
    gaps = [abs(values[i + 1] - values[i]) / max(values[2], 1e-300) for i in range(2)]
    if everything and gaps[0] < CLOSE and gaps[1] < CLOSE:
        out += _spread(SPREAD)
    elif everything:
        for k, gap in enumerate(gaps):
            if gap < CLOSE:  # axes k and k+1 undetermined: turns about the third
                axis = 2 if k == 0 else 0
                for angle in np.arange(TURN, 360.0, TURN):
                    turn = _axis_turn(axis, math.radians(angle))
                    out += [turn @ g for g in group[:4]]
    return out


def initial_pose(points: np.ndarray, actual_moments: tuple[np.ndarray, np.ndarray], vertices: np.ndarray,
                 faces: np.ndarray, *, method: str, diagonal: float, centre: np.ndarray, trim: float,
                 index: IndexCache | Pinned | None) -> np.ndarray:
    """4x4 coarse pose actual -> reference by ``method`` ("moments" or "global"); see the module's docstring."""
    c_act, cov_act = actual_moments
    c_ref, cov_ref = mesh_moments(vertices, faces)
    values_ref, axes_ref = principal_frame(cov_ref)
    _, axes_act = principal_frame(cov_act)
    candidates = []
    for q in frame_rotations(values_ref, everything=method == "global"):
        r = axes_ref @ q @ axes_act.T
        candidates.append(pose(r, c_ref - r @ c_act))
    normals = face_normals(vertices, faces)
    index = index if isinstance(index, Pinned) else Pinned(vertices, faces, index)
    trim_coarse = max(trim, 0.1)  # a candidate's fit: partial overlap is the rule, not the exception

    def fits(some, starts, iterations, first, prune=None):  # in lockstep: one engine call per iteration for all
        return best_fits(some, vertices, faces, starts=starts, centre=centre, diagonal=diagonal, trim=trim_coarse,
                         max_iterations=iterations, tolerance=1e-6, index=index, normals=normals, first=first,
                         prune=prune)

    coarse = fits(_subsample(points, COARSE_POINTS), candidates, COARSE_ITERATIONS, FIRST)
    ranked = sorted(range(len(coarse)), key=lambda i: coarse[i].rms)  # stable: ties keep the candidates' order
    some = _subsample(points, FINE_POINTS)
    finalists = fits(some, [coarse[i].transform for i in ranked[:FINAL_CANDIDATES]], FINE_ITERATIONS, len(some),
                     PRUNE)
    return min(finalists, key=lambda fit: fit.rms).transform


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    if len(points) <= count:
        return points
    return points[np.random.default_rng(1).choice(len(points), count, replace=False)]


def _axis_turn(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    q = np.eye(3)
    q[i, i], q[i, j], q[j, i], q[j, j] = c, -s, s, c
    return q


def _spread(count: int) -> list[np.ndarray]:
    """``count`` quasi-uniform rotations (super-Fibonacci spirals, Alexa 2022)."""
    phi, psi = math.sqrt(2.0), 1.533751168755204288118041
    out = []
    for i in range(count):
        s = i + 0.5
        r, big = math.sqrt(s / count), math.sqrt(1.0 - s / count)
        alpha, beta = 2.0 * math.pi * s / phi, 2.0 * math.pi * s / psi
        x, y, z, w = r * math.sin(alpha), r * math.cos(alpha), big * math.sin(beta), big * math.cos(beta)
        out.append(np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                             [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                             [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]))
    return out

