"""Best fit: trimmed point-to-plane Gauss-Newton on the exact point-to-surface distances of the engine.

Each iteration measures the actual's points (moved by the current pose) against the reference mesh with
:func:`services.distance.engine.surface_distances`, the same exact float64 closest points the comparison
reports (no separate approximate nearest-neighbour structure: the BVH is the one the comparison queries,
kept in the :class:`~services.distance.index.IndexCache`). The residual of a point is ``n . (p - q)`` with
``q`` its exact closest point and ``n`` the normal of the plane through ``q`` that the distance function
is tangent to: the closest triangle's normal when ``q`` lies inside it, ``(p - q) / |p - q|`` when ``q``
is on an edge or a vertex. Its magnitude is then the exact distance, and the step is Gauss-Newton on the
sum of squared distances that the comparison reports.

Trimming (Chetverikov et al. 2002, trimmed ICP): each iteration the ``trim`` fraction of points with the
largest ``|residual|`` is left out, so the part of a scan that the nominal lacks (a fixture) and
outliers do not pull the fit. Adaptive trimming (``trim_mode="adaptive"``, :func:`trimmed`) leaves out only
the residuals beyond ``CUTOFF`` robust standard deviations, with ``trim`` as the most it may leave out.

A growing subsample: the iterations start on a few thousand points (fixed seed) and the subsample grows
eightfold whenever the pose stops moving by more than what that subsample can resolve, up to all points:
the last iterations are exact, on every point. What a subsample resolves is its statistical precision:
a step of ``x`` (the fit's coordinates) is ``sqrt(x^T H x / sigma^2)`` standard deviations of the pose
that subsample determines (``H = J^T J`` of its kept points, ``sigma^2`` their residual variance). The
steps still to come are estimated from the steps' contraction ``rho`` (the ratio of the last two on one
subsample; Gauss-Newton on noisy data converges linearly) as ``rho / (1 - rho)`` times this one, or as
this one on a subsample's first step. On all points, whose passes cost the most, the first step takes the
``rho`` the subsample before measured (the same fit on an eighth of the points: the contraction is the
fit's, not the subsample's; a second pass over every point that only confirms it costs as much as all the
levels before, and would move the pose by less than its standard deviation). With ``precision`` the
subsample grows once the steps to come are within ``GROW_AT * precision`` standard deviations, and the fit
on all points ends once they are within ``precision`` (the pose is then known as well as its points' noise
allows; a noise-free fit has no such floor and runs to ``tolerance``). Without it (the initial pose's
short candidate fits) a subsample grows once no point moves more than ``rms / sqrt(m)``.

:func:`best_fits` runs several fits of the same points from different starts in lockstep (the initial
pose's candidates): one engine call per iteration for all of them.

The points are sorted once in the engine's processing order (of the actual's frame: a rigid motion keeps
the neighbours; each level is a subset of them in that order) and the per-point work runs in
:mod:`services.alignment.kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np

from services.alignment.analysis import held_step
from services.alignment.kernels import normal_equations, place, posed, tangent_planes
from services.alignment.rigid import AXES, about_centre, compose, rotation_matrix, rotation_vector
from services.distance.engine import BLOCK, DistanceResult, processing_order, surface_distances
from services.distance.index import IndexCache, mesh_index

FIRST = 4096  # points of the first subsample
GROWTH = 8  # how much the subsample grows at each level
# a step on all points within this many standard deviations of the pose ends a fit that asks for it: the
# pose is then known to the statistical precision of its points, and further passes would not improve it
PRECISION = 1.0
GROW_AT = 2.0  # a subsample (not yet all points) grows once the steps to come are within this many PRECISION
# adaptive trim: residuals beyond CUTOFF robust standard deviations are left out (3: a normal residual is
# within it with probability 0.997, so the noise's tails stay in while outliers and a fixture's points go)
CUTOFF = 3.0
MAD_SCALE = 1.482602218505602  # 1 / Phi^-1(3/4): the standard deviation of a normal from its median |r|
TRIM_MODES = ("fixed", "adaptive")
STALLED = 0.1  # best_fits' prune: a fit whose RMS fell by less than this fraction in an iteration has stalled
EDGE = 1e-9  # |cos| between (p - q) / |p - q| and the face normal below 1 - EDGE: q is on an edge or a vertex


@dataclass
class Fit:
    """The outcome of :func:`best_fit`.

    Attributes
    ----------
    transform : (4, 4) float, actual -> reference
    iterations : int
    converged : bool, the last step on all points moved no point by more than ``tolerance * diagonal``, or
        (with ``precision``) the steps still to come were within ``precision`` standard deviations of the pose
    rms : float, root mean square of the kept points' distances at the last iteration (input units)
    inliers : float, kept fraction of the points
    hessian : (6, 6) float, ``J^T J`` of the kept points at the last iteration (coordinates of ``plane_rows``)
    sigma2 : float, ``sum r^2 / (kept - dof)``
    scale : float, the length that scales the rotation coordinates
    free : (6,) bool, the coordinates not locked
    weak : (6, k) float, the held directions (see :mod:`services.alignment.analysis`)
    """

    transform: np.ndarray
    iterations: int
    converged: bool
    rms: float
    inliers: float
    hessian: np.ndarray
    sigma2: float
    scale: float
    free: np.ndarray
    weak: np.ndarray


class Pinned:
    """One mesh's built index, handed to the engine in place of an :class:`IndexCache` (its ``tree``).

    A fit queries the same mesh hundreds of times; the cache would hash the mesh's arrays for each query.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, index: IndexCache | None = None):
        self._built = index.tree(vertices, faces, False) if index is not None else mesh_index(vertices, faces, False)

    def tree(self, vertices, faces, signed: bool):
        return self._built


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals of a mesh's triangles."""
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = np.linalg.norm(n, axis=1)
    return n / np.where(length > 0, length, 1.0)[:, None]


def free_mask(locked) -> np.ndarray:
    """(6,) bool in the fit's coordinate order (rx ry rz tx ty tz) from the locked names."""
    locked = set(locked)
    return np.array([name not in locked for name in ("rx", "ry", "rz", "tx", "ty", "tz")])


def best_fit(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, *, start: np.ndarray,
             centre: np.ndarray, diagonal: float, trim: float = 0.0, locked=(), max_iterations: int = 100,
             tolerance: float = 1e-9, index: IndexCache | Pinned | None = None, normals: np.ndarray | None = None,
             first: int = FIRST, seed: int = 0, precision: float | None = None, trim_mode: str = "fixed") -> Fit:
    """Move ``points`` (actual coordinates) onto the mesh; returns the pose actual -> reference.

    Parameters
    ----------
    points : (N, 3) float, the actual's points (a cloud's points, or samples of a mesh)
    vertices, faces : the reference mesh, (V, 3) float and (F, 3) int
    start : (4, 4) float, the start pose
    centre : (3,) float, the rotation centre (reference frame; :mod:`services.alignment.rigid`)
    diagonal : float, the reference's bounding-box diagonal: ``tolerance`` is a fraction of it
    trim : float in [0, 0.5], fraction of the worst residuals left out in each iteration (with ``trim_mode``
        "adaptive": at most that fraction, see :func:`trimmed`)
    locked : names of ``AXES`` held at the start pose
    max_iterations : int, iterations in all (every subsample level together)
    tolerance : float, converged when a step moves no point by more than ``tolerance * diagonal``
    index : IndexCache or Pinned, where the reference's BVH is (or will be) kept
    normals : (F, 3) float, the faces' unit normals, if already known
    first, seed : size of the first subsample and the seed of the subsample's order
    precision : float, optional; also converged when the steps still to come on all points are at most this
        many standard deviations of the pose (``sqrt(x^T H x / sigma^2)``; see the module's docstring):
        further steps would move the pose by less than its own uncertainty. None: only ``tolerance`` ends
        the fit (exact copies have no uncertainty anyway)
    trim_mode : "fixed" or "adaptive", how ``trim`` is read (:func:`trimmed`)
    """
    return best_fits(points, vertices, faces, starts=[start], centre=centre, diagonal=diagonal, trim=trim,
                     locked=locked, max_iterations=max_iterations, tolerance=tolerance, index=index,
                     normals=normals, first=first, seed=seed, precision=precision, trim_mode=trim_mode)[0]


def best_fits(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, *, starts: list[np.ndarray],
              centre: np.ndarray, diagonal: float, trim: float = 0.0, locked=(), max_iterations: int = 100,
              tolerance: float = 1e-9, index: IndexCache | Pinned | None = None, normals: np.ndarray | None = None,
              first: int = FIRST, seed: int = 0, precision: float | None = None,
              trim_mode: str = "fixed", prune: float | None = None) -> list[Fit]:
    """:func:`best_fit` from each of ``starts`` (the same points and settings), run in lockstep: one engine
    call per iteration measures the points of every fit still running.

    Each fit is bit for bit what :func:`best_fit` from its start gives: each fit's points take whole blocks
    of the engine's processing (``BLOCK``; :func:`services.distance.engine.processing_order`), so sharing a
    call changes none of its rows. Returns one :class:`Fit` per start, in their order.

    ``prune``: a ratio; after each iteration a fit whose RMS is more than ``prune`` times the lowest of all
    fits and fell by less than ``STALLED`` of itself in its last iteration is stopped where it is (not
    converged); and once a single fit is left running with the lowest RMS, it stops too. For choosing the
    best start: a stalled fit far behind would need many more iterations to come level, and the one left
    is the choice, which the caller refines anyway. None: every fit runs to its own end.
    """
    unknown = set(locked) - set(AXES)
    if unknown:
        raise ValueError(f"unknown locked axes {sorted(unknown)}")
    if trim_mode not in TRIM_MODES:
        raise ValueError(f"unknown trim_mode {trim_mode!r}")
    pinned = index if isinstance(index, Pinned) else Pinned(vertices, faces, index)
    points = np.ascontiguousarray(points, dtype=float)
    order, rank = _orders(points, seed)
    problem = _Problem(points, vertices, faces, face_normals(vertices, faces) if normals is None else normals,
                       np.asarray(centre, dtype=float), diagonal, trim, trim_mode == "adaptive", free_mask(locked),
                       max_iterations, tolerance, precision, order, rank)
    runs = [_Run(problem, np.asarray(s, dtype=float), min(len(points), max(first, 1))) for s in starts]
    while True:
        active = [run for run in runs if not run.done]
        if not active:
            break
        for run, found in zip(active, _measure([run.queries() for run in active], vertices, faces, pinned)):
            run.take(found)
        if prune is not None:
            best = min((run.rms for run in runs if run.rms == run.rms), default=math.nan)
            for run in active:
                # far worse than the best and hardly improving: it will not catch up in the iterations left
                if not run.done and run.rms > prune * best and run.rms > (1.0 - STALLED) * run.previous_rms:
                    run.done = True
            running = [run for run in runs if not run.done]
            if len(runs) > 1 and len(running) == 1 and running[0].rms <= best:
                running[0].done = True  # the lowest RMS left alone: the choice is made, its refinement is not ours
    return [run.fit() for run in runs]


@dataclass
class _Problem:
    """What every fit of one :func:`best_fits` call shares."""

    points: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    centre: np.ndarray
    diagonal: float
    trim: float
    adaptive: bool
    free: np.ndarray
    max_iterations: int
    tolerance: float
    precision: float | None
    order: np.ndarray  # (N,) the points in the engine's processing order (of the actual's frame)
    rank: np.ndarray  # (N,) the subsample draw's rank of each point of ``order``: a level of m is rank < m


class _Run:
    """One fit's state between iterations: :meth:`queries` gives the points to measure at the current pose,
    :meth:`take` their closest points, which make one Gauss-Newton step (and maybe a larger subsample)."""

    def __init__(self, problem: _Problem, start: np.ndarray, m: int):
        self.problem, self.start = problem, start
        self.scale = max(problem.diagonal / 2.0, 1e-300)
        self.r, self.t = np.eye(3), np.zeros(3)
        self.iterations, self.converged, self.done = 0, False, problem.max_iterations < 1
        self.hessian, self.sigma2, self.rms, self.kept_fraction = np.zeros((6, 6)), 0.0, math.nan, 0.0
        self.previous_rms = math.inf  # the rms of the iteration before the last
        self.contraction = math.nan  # the steps' contraction rho last measured (on any subsample)
        self.weak = np.zeros((6, 0))
        self._grow_to(m)

    def _grow_to(self, m: int) -> None:
        self.m = m
        pr = self.problem
        index = pr.order if m == len(pr.points) else pr.order[pr.rank < m]
        self.base = np.empty((len(index), 3))
        # a turn keeps the points' distances from the centre (reach): once per subsample
        self.reach = posed(pr.points, index, self.start, pr.centre, self.base)
        self.lever, self.p = np.empty_like(self.base), np.empty_like(self.base)
        self.last = math.inf  # the previous step in standard deviations (inf: none yet on this subsample)

    def queries(self) -> np.ndarray:
        """(m, 3) the subsample at the current pose, in the engine's processing order."""
        place(self.base, self.r, self.problem.centre, self.t, self.lever, self.p)
        return self.p

    def take(self, found: DistanceResult) -> None:
        """One iteration from the closest points of :meth:`queries`' points."""
        pr, m = self.problem, self.m
        self.iterations += 1
        normal, residual = np.empty_like(self.p), np.empty(m)
        tangent_planes(self.p, found.closest, found.distance, found.index, pr.normals, 1e-12 * pr.diagonal, EDGE,
                       normal, residual)
        keep = trimmed(residual, pr.trim, pr.adaptive)
        self.hessian, gradient, squares = normal_equations(self.lever, normal, residual, keep, self.scale)
        step, self.weak = held_step(self.hessian, gradient, pr.free)
        dof = int(pr.free.sum()) - self.weak.shape[1]
        self.sigma2 = squares / max(len(keep) - dof, 1)
        self.previous_rms = self.rms
        self.rms = math.sqrt(squares / len(keep)) if len(keep) else math.nan
        self.kept_fraction = len(keep) / max(m, 1)
        w, v = step[:3] / self.scale, step[3:]
        moved = float(np.linalg.norm(w)) * self.reach + float(np.linalg.norm(v))
        # the step in standard deviations of the pose this subsample determines (inf without residuals)
        deviations = math.sqrt(float(step @ self.hessian @ step) / self.sigma2) if self.sigma2 > 0 else math.inf
        self.r = rotation_matrix(w) @ self.r
        if not pr.free[:3].all():  # held components of the rotation vector stay zero (exactly)
            rv = rotation_vector(self.r)
            rv[~pr.free[:3]] = 0.0
            self.r = rotation_matrix(rv)
        self.t = self.t + v
        # with a steady contraction rho the steps still to come add up to rho / (1 - rho) of this one
        last, n_points = self.last, len(pr.points)
        if last < math.inf:  # a later step on this subsample: its contraction is measured
            rho = deviations / last if 0.0 < deviations < last else math.nan  # (a zero step ends it anyway)
            self.contraction = rho
        else:  # the first: on all points, the contraction the level before measured (see the module's docstring)
            rho = self.contraction if m == n_points else math.nan
        remaining = deviations * rho / (1.0 - rho) if rho == rho else deviations
        self.last = deviations
        still = moved <= pr.tolerance * pr.diagonal
        if m == n_points:
            if still or (pr.precision is not None and remaining <= pr.precision):
                self.converged = self.done = True
        elif still or (pr.precision is not None and remaining <= GROW_AT * pr.precision) or (
                pr.precision is None and moved <= self.rms / math.sqrt(m)):
            self._grow_to(min(n_points, m * GROWTH))  # a new subsample: its first step has no contraction
        if self.iterations >= pr.max_iterations:
            self.done = True

    def fit(self) -> Fit:
        transform = compose(about_centre(self.r, self.t, self.problem.centre), self.start)
        return Fit(transform, self.iterations, self.converged, self.rms, self.kept_fraction, self.hessian,
                   self.sigma2, self.scale, self.problem.free, self.weak)


def _measure(queries: list[np.ndarray], vertices: np.ndarray, faces: np.ndarray,
             index: Pinned) -> list[DistanceResult]:
    """The engine's exact closest points of each array of ``queries`` (each in processing order), in one
    call: each array padded to whole ``BLOCK`` s with copies of its last point, so its rows are the ones a
    call of its own gives."""
    # the engine asks its index for tree() alone: the pinned one answers it without hashing the mesh
    cache = cast(IndexCache, index)
    if len(queries) == 1:
        return [surface_distances(queries[0], vertices, faces, index=cache, ordered=True)]
    sizes = [len(q) for q in queries]
    slots = [-(-size // BLOCK) * BLOCK for size in sizes]
    joined = np.empty((sum(slots), 3))
    at = 0
    for q, size, slot in zip(queries, sizes, slots):
        joined[at : at + size] = q
        joined[at + size : at + slot] = q[size - 1] if size else 0.0
        at += slot
    found = surface_distances(joined, vertices, faces, index=cache, ordered=True)
    out, at = [], 0
    for size, slot in zip(sizes, slots):
        part = slice(at, at + size)
        out.append(DistanceResult(found.distance[part], found.closest[part], found.index[part]))
        at += slot
    return out


def _orders(points: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(the points' processing order, the rank of each of them in a random draw seeded by ``seed``).

    A level of ``m`` points is the first ``m`` of the draw, measured in processing order: ``order[rank < m]``.
    The order is the actual frame's: a rigid motion keeps which points are neighbours, so it serves every
    start pose and level, and the points are sorted once per fit, not once per level and start.
    """
    order = processing_order(points)
    drawn = np.empty(len(points), np.int64)
    drawn[np.random.default_rng(seed).permutation(len(points))] = np.arange(len(points))
    return order, drawn[order]


def trimmed(residual: np.ndarray, trim: float, adaptive: bool = False) -> np.ndarray:
    """Indices of the residuals a step uses.

    Fixed: the ``1 - trim`` fraction smallest in magnitude. Adaptive: those within ``CUTOFF`` robust
    standard deviations (``MAD_SCALE`` times the median ``|residual|``, the normal distribution's scale from
    its median absolute deviation about the fit's zero), unless that leaves out more than the ``trim``
    fraction: then the fixed rule (``trim`` is the most ever left out).
    """
    n = len(residual)
    k = n - int(math.floor(trim * n))
    if adaptive and n:
        magnitude = np.abs(residual)
        within = np.flatnonzero(magnitude <= CUTOFF * MAD_SCALE * float(np.median(magnitude)))
        if len(within) >= k:
            return within
    if k >= n:
        return np.arange(n)
    return np.argpartition(np.abs(residual), k - 1)[:k]
