"""Simulated scans for the alignment tests and bench/bench_alignment.py: partial, noisy, with outliers, moved.

Every figure is drawn from numpy's seeded generator, so a case is the same on every run.
"""

from __future__ import annotations

import numpy as np

from services.alignment.rigid import apply, pose, rotation_matrix


def random_pose(diagonal: float, rng: np.random.Generator, max_angle_deg: float = 180.0,
                max_shift: float = 1.0) -> np.ndarray:
    """A rigid motion: a rotation of up to ``max_angle_deg`` about a uniformly random axis, a translation of
    up to ``max_shift`` diagonals in a uniformly random direction."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_angle_deg))
    shift = rng.normal(size=3)
    shift *= rng.uniform(0.0, max_shift) * diagonal / np.linalg.norm(shift)
    return pose(rotation_matrix(axis * angle), shift)


def partial_scan(vertices: np.ndarray, faces: np.ndarray, *, count: int, missing: float, noise: float,
                 outliers: float, reach: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(points (count, 3), inlier mask (count,)) of a scan of a mesh, in the mesh's frame.

    ``missing``: the share of the surface's area cut away on one side of a random plane (the side on the
    fixture); ``noise``: standard deviation per axis (input units); ``outliers``: the share of points moved
    a uniform distance of up to ``reach`` in a random direction.
    """
    t = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    height = t.mean(axis=1) @ direction
    by_height = np.argsort(-height)
    cut = np.cumsum(area[by_height]) / area.sum() <= missing
    kept = np.setdiff1d(np.arange(len(faces)), by_height[cut])
    chosen = rng.choice(kept, size=count, p=area[kept] / area[kept].sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = t[chosen]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    points += rng.normal(scale=noise, size=points.shape)
    inlier = np.ones(count, dtype=bool)
    bad = rng.choice(count, size=int(round(outliers * count)), replace=False)
    inlier[bad] = False
    away = rng.normal(size=(len(bad), 3))
    away *= (rng.uniform(0.0, reach, len(bad)) / np.linalg.norm(away, axis=1))[:, None]
    points[bad] += away
    return points, inlier


def moved_partial_scan(vertices: np.ndarray, faces: np.ndarray, diagonal: float, *, rng: np.random.Generator,
                       **scan: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A :func:`partial_scan` (keywords ``scan``) seen from a :func:`random_pose`: (points in the mesh's frame,
    inlier mask, the pose ``truth`` (4, 4) mapping the scanner's frame to the mesh's, the points in the
    scanner's frame). ``rng`` draws the scan first, then the pose."""
    points, inlier = partial_scan(vertices, faces, rng=rng, **scan)
    truth = random_pose(diagonal, rng)
    return points, inlier, truth, apply(np.linalg.inv(truth), points)
