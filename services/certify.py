"""Certified bounds of the largest (and smallest) distance over a whole source surface, not only its samples.

The largest sampled deviation is a lower bound of the true one: the sample is a point of the surface. The
upper bound comes from two properties of ``f(p) = min_t dist(p, t)``, the distance to the target's
triangles ``t``, on each source triangle ``T`` with corners ``v_j``:

- **1-Lipschitz**: ``f(p) <= f(v_j) + |p - v_j|``, so ``max_T f <= max_j f(v_j) + R(T)`` with ``R(T)`` the
  covering radius of the corners on ``T`` (:func:`covering_radius`: the circumradius of an acute triangle).
- **Convexity** (Tang et al. 2009, "Interactive Hausdorff distance computation for general polygonal
  models"): ``f <= dist(., t)`` for any one target triangle ``t``, and ``dist(., t)`` is convex, so its max
  over ``T`` is at a corner: ``max_T f <= min_t max_j dist(v_j, t)``; ``t`` runs over the corners' closest
  triangles and the parent's best. This bound is second order where the target is smooth near ``T``, so
  it closes the gap far faster than the Lipschitz bound alone.

Refinement splits the triangles whose bound is above the best lower bound into four at the edge midpoints
(each midpoint measured exactly by the engine), widest bound first, and drops a piece once its bound is
below ``lower + epsilon``: it can no longer hide a distance that widens the gap. A child's bound is at most
its parent's (it lies inside it). Sub-triangles are not shared between neighbours: an edge midpoint may be
measured twice, which costs at most 2x the queries and keeps the pieces independent.

**Signed distances.** To a closed, consistently oriented mesh, the engine's sign (the pseudonormal of the
closest feature) is the inside/outside of the solid, and the signed distance ``s`` is 1-Lipschitz
everywhere: on a segment from inside to outside it crosses the surface at some ``x`` and
``|s(p) - s(q)| = f(p) + f(q) <= |p - x| + |x - q| = |p - q|``. So the Lipschitz bound holds for ``s`` and
``-s``, and the convexity bound too (``s <= f`` and ``-s <= f``). To an open mesh or a point cloud the sign
flips where the closest feature's side flips, away from the surface, and ``s`` jumps there: only the
convexity bound (through ``|s| <= f``) is valid, which bounds ``max s`` by ``max f``, not tighter, and the
signed extremes are not refined.

Only the plain distance is bounded: with a cone, an upper bound (``distance.upper_bound`` cuts partners off)
or distances to samples, the function measured is none of the above (the preset refuses
``statistics.certify`` with them; the bounds are then ``upper: null`` with the reason). Bounds are float64
results with a margin of 1e-13 of the diagonal added to the upper one for the rounding of the distances.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from services.distance.triangle import closest_point

ROUNDING = 1e-13  # of the diagonal: added to every upper bound for the float64 rounding of the distances
ROUND_PIECES = 1 << 18  # pieces split per round at most: bounds the temporaries (4 children, 136 bytes each)
BUDGET = 8_000_000  # exact distances a refinement may measure at most; reported as not converged beyond

# What is maximised over the source surface, from the engine's (signed or unsigned) distance v:
# abs_max: |v|; signed_max: v; signed_min: -v (its max is minus the min of v); abs_min: -|v|.
OBJECTIVES = {"abs_max": (1.0, True), "signed_max": (1.0, False), "signed_min": (-1.0, False),
              "abs_min": (-1.0, True)}

Measure = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""points (N, 3) -> (distance (N,), the partner triangle (N,) int): the engine, exactly as the samples."""


def objective_values(objective: str, distance: np.ndarray) -> np.ndarray:
    """(N,) the value an objective maximises, from the engine's distances (signed where the run is)."""
    factor, absolute = OBJECTIVES[objective]
    return factor * (np.abs(distance) if absolute else distance)


def covering_radius(corners: np.ndarray) -> np.ndarray:
    """(K,) the largest distance from a point of each triangle to its nearest corner.

    Parameters
    ----------
    corners : (K, 3, 3) float64, the triangles' corners

    Notes
    -----
    Acute or right: the circumradius (the circumcentre is in the triangle). Obtuse at ``C`` (``c = |AB|``
    the longest edge): the points of ``AB`` as far from ``C`` as from ``A`` or from ``B``, at
    ``b / (2 cos A) = b^2 c / (b^2 + c^2 - a^2)`` and ``a^2 c / (a^2 + c^2 - b^2)``; on a degenerate
    (collinear) triangle these give half of the longer part of the longest edge.
    """
    edges = np.stack([corners[:, 2] - corners[:, 1], corners[:, 0] - corners[:, 2],
                      corners[:, 1] - corners[:, 0]], axis=1)  # opposite corner 0, 1, 2
    length = np.linalg.norm(edges, axis=2)
    longest = np.argmax(length, axis=1)
    rows = np.arange(len(corners))
    c = length[rows, longest]
    a = length[rows, (longest + 1) % 3]
    b = length[rows, (longest + 2) % 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        twice_area = np.linalg.norm(np.cross(edges[:, 0], edges[:, 1]), axis=1)
        circum = a * b * c / (2.0 * twice_area)
        from_a = b * b * c / (b * b + c * c - a * a)
        from_b = a * a * c / (a * a + c * c - b * b)
    obtuse = a * a + b * b < c * c
    radius = np.where(obtuse, np.fmax(from_a, from_b), circum)
    # 0/0 and x/0 (two corners coincide: a segment): half the longest edge is then the exact answer
    return np.where(np.isfinite(radius), radius, 0.5 * c)


@njit(parallel=True, cache=True)
def _convex_bound(tri, corners, partner, best, bound, chosen):
    """bound[k] = min over candidate target triangles t (the corners' partners and best[k]) of
    max_j dist(corners[k, j], t); chosen[k] the t that gives it (Tang et al. 2009)."""
    for k in prange(corners.shape[0]):
        lowest = math.inf
        which = best[k]
        for c in range(4):
            t = best[k] if c == 3 else partner[k, c]
            if t < 0:
                continue
            worst = 0.0
            for j in range(3):
                d2 = closest_point(tri, t, corners[k, j, 0], corners[k, j, 1], corners[k, j, 2])[0]
                worst = max(worst, d2)
            if worst < lowest:
                lowest, which = worst, t
        bound[k] = math.sqrt(lowest)
        chosen[k] = which


@dataclass
class Pieces:
    """Source sub-triangles still in question.

    Attributes
    ----------
    corners : (K, 3, 3) float64
    distance : (K, 3) float64, the engine's distance at each corner (signed where the run is)
    partner : (K, 3) int64, each corner's closest target triangle (-1: none)
    best : (K,) int64, the target triangle that gave the parent's convexity bound (-1: none yet)
    bound : (K,) float64, the parent's bound of the objective (inf at the start)
    """

    corners: np.ndarray
    distance: np.ndarray
    partner: np.ndarray
    best: np.ndarray
    bound: np.ndarray

    def take(self, rows: np.ndarray) -> Pieces:
        return Pieces(self.corners[rows], self.distance[rows], self.partner[rows], self.best[rows], self.bound[rows])

    def __len__(self) -> int:
        return len(self.corners)


def initial_pieces(vertices: np.ndarray, faces: np.ndarray, distance: np.ndarray, partner: np.ndarray) -> Pieces:
    """The source's own triangles, with the engine's results at its vertices ((V,) each)."""
    n = len(faces)
    return Pieces(np.ascontiguousarray(vertices[faces]), distance[faces], partner[faces].astype(np.int64),
                  np.full(n, -1, np.int64), np.full(n, np.inf))


def piece_bounds(objective: str, pieces: Pieces, target_triangles: np.ndarray, *, lipschitz: bool) -> np.ndarray:
    """(K,) an upper bound of the objective over each piece; updates ``pieces.best`` and ``pieces.bound``.

    ``lipschitz``: whether the objective is 1-Lipschitz (always for ``abs_*``; for ``signed_*`` only to a
    closed, consistently oriented target). The convexity bound holds for every objective but ``abs_min``.
    """
    factor, absolute = OBJECTIVES[objective]
    bound = pieces.bound.copy()
    if lipschitz:
        values = objective_values(objective, pieces.distance)
        bound = np.minimum(bound, values.max(axis=1) + covering_radius(pieces.corners))
    if objective != "abs_min":
        convex = np.empty(len(pieces))
        chosen = np.empty(len(pieces), np.int64)
        _convex_bound(target_triangles, pieces.corners, pieces.partner, pieces.best, convex, chosen)
        better = convex < bound
        pieces.best[better] = chosen[better]
        bound = np.minimum(bound, convex)
    pieces.bound = bound
    return bound


def split(pieces: Pieces, measure: Measure) -> Pieces:
    """Each piece into four at its edge midpoints, the midpoints measured with ``measure``."""
    c = pieces.corners
    mid = np.stack([0.5 * (c[:, 0] + c[:, 1]), 0.5 * (c[:, 1] + c[:, 2]), 0.5 * (c[:, 2] + c[:, 0])], axis=1)
    distance, partner = measure(mid.reshape(-1, 3))
    md, mp = distance.reshape(-1, 3), partner.reshape(-1, 3).astype(np.int64)
    # children: (v0, m01, m20), (m01, v1, m12), (m20, m12, v2), (m01, m12, m20); (point, distance, partner)
    layout = [((0, 0), (1, 0), (1, 2)), ((1, 0), (0, 1), (1, 1)), ((1, 2), (1, 1), (0, 2)), ((1, 0), (1, 1), (1, 2))]
    sources = ((c, pieces.distance, pieces.partner), (mid, md, mp))
    kids = [np.stack([sources[s][part][:, j] for s, j in child], axis=1) for part in range(3) for child in layout]
    corners = np.concatenate(kids[0:4])
    return Pieces(corners, np.concatenate(kids[4:8]), np.concatenate(kids[8:12]),
                  np.tile(pieces.best, 4), np.tile(pieces.bound, 4))


@dataclass
class Bound:
    """Bounds of the max of an objective over the source surface: ``lower <= true max <= upper``.

    ``converged``: refined as asked (gap below epsilon, or decided against ``stop_at``); ``measured``: exact
    distances the refinement measured; ``where``: a point with the value ``lower``, when the refinement
    found one above the samples (None: a sample's).
    """

    lower: float
    upper: float
    converged: bool
    measured: int
    where: list[float] | None = None


def refine(objective: str, pieces: Pieces, measure: Measure, target_triangles: np.ndarray, *, lower: float,
           diagonal: float, lipschitz: bool, epsilon: float | None = None, stop_at: float | None = None,
           budget: int = BUDGET) -> Bound:
    """Bound the max of ``objective`` over the pieces, refining them until ``upper - lower < epsilon``.

    Parameters
    ----------
    objective : a key of ``OBJECTIVES``
    pieces : Pieces, the source's triangles (:func:`initial_pieces`)
    measure : Measure, the engine as the run measures its samples
    target_triangles : (F, 9) float64, the target's triangles (a point cloud's points as degenerate ones)
    lower : the best known value (the samples' max of the objective; -inf: none)
    diagonal : the comparison's scale (for the rounding margin)
    lipschitz : see :func:`piece_bounds`
    epsilon : absolute gap to reach; None: no refinement (the bounds from the pieces as given)
    stop_at : stop as soon as the max is known to be at most this or above it (a band's edge)
    budget : exact distances to measure at most
    """
    where = None
    values = objective_values(objective, pieces.distance)
    if len(pieces) and values.max() > lower:
        k = np.unravel_index(np.argmax(values), values.shape)
        lower, where = float(values[k]), pieces.corners[k].tolist()
    dropped, measured, converged = -np.inf, 0, True
    if len(pieces):
        piece_bounds(objective, pieces, target_triangles, lipschitz=lipschitz)
    while len(pieces) and epsilon is not None:
        bound = pieces.bound
        drop = bound < lower + epsilon - ROUNDING * diagonal  # the margin added at the end stays inside epsilon
        if stop_at is not None:
            drop |= bound <= stop_at
        if drop.any():
            dropped = max(dropped, float(bound[drop].max()))
            pieces = pieces.take(~drop)
        if not len(pieces) or (stop_at is not None and lower > stop_at):
            break
        if measured >= budget:
            converged = False
            break
        order = np.argsort(-pieces.bound, kind="stable")  # widest bound first
        now, later = order[:ROUND_PIECES], order[ROUND_PIECES:]
        children = split(pieces.take(now), measure)
        piece_bounds(objective, children, target_triangles, lipschitz=lipschitz)  # at most the parent's
        measured += 3 * len(now)
        values = objective_values(objective, children.distance)
        if values.max() > lower:
            k = np.unravel_index(np.argmax(values), values.shape)
            lower, where = float(values[k]), children.corners[k].tolist()
        pieces = _join(pieces.take(later), children)
    upper = max(dropped, float(pieces.bound.max()) if len(pieces) else -np.inf, lower)
    return Bound(lower, upper + ROUNDING * diagonal, converged, measured, where)


def _join(a: Pieces, b: Pieces) -> Pieces:
    return Pieces(*(np.concatenate([getattr(a, name), getattr(b, name)])
                    for name in ("corners", "distance", "partner", "best", "bound")))


def target_triangles(vertices: np.ndarray, faces: np.ndarray | None) -> np.ndarray:
    """(F, 9) float64 corners of the target's triangles, as the engine's partner indices number them; a point
    cloud's points as triangles of three equal corners (the distance to a point is convex too)."""
    if faces is None:
        return np.ascontiguousarray(np.tile(vertices, (1, 3)), dtype=np.float64)
    return np.ascontiguousarray(vertices[faces].reshape(-1, 9), dtype=np.float64)


def warm_up() -> None:
    """Compile the bound kernel (or load it from numba's cache)."""
    tri = np.array([[0.0, 0, 0, 1, 0, 0, 0, 1, 0]])
    corners = np.array([[[0.0, 0, 1], [1, 0, 1], [0, 1, 1]]])
    _convex_bound(tri, corners, np.zeros((1, 3), np.int64), np.full(1, -1, np.int64), np.empty(1),
                  np.empty(1, np.int64))


def plain_reason(distance) -> str | None:
    """Why a run's distance has no certified bound (None: it has one). ``distance``: the preset's ``Distance``."""
    if distance.cone_angle is not None:
        return "distance.cone_angle: the distance within a cone is not 1-Lipschitz, so it has no certified bound"
    if distance.upper_bound is not None:
        return "distance.upper_bound: partners beyond it are cut off, so the distance measured has no certified bound"
    if distance.mode != "surface":
        return "distance.mode='samples': distances to samples are not bounded here (only to the target's surface)"
    return None


def direction_bounds(source, target, samples, distance: np.ndarray, status: np.ndarray, measure: Measure, *,
                     signed: bool, diagonal: float, reason: str | None, certify: bool, epsilon: float,
                     band=None) -> dict:
    """The summary's ``bounds`` of one direction: the max of |d| over the whole source surface, and with
    ``signed`` the signed max and min, each as ``{"lower", "upper"}`` (``upper`` None without a bound).

    Parameters
    ----------
    source, target : Surface, the direction's source (measured from) and target
    samples : Samples on the source; ``distance`` (N,) and ``status`` (N,) their results
    measure : Measure, the engine as the run measures its samples
    signed : whether ``distance`` is signed
    diagonal : the comparison's scale; ``epsilon`` is a fraction of it
    reason : :func:`plain_reason` of the run (not None: only the samples' lower bounds)
    certify : refine until the gap of the max of |d| is below ``epsilon * diagonal``; with a tolerance
        ``band`` (``Tolerance``) also the signed max and min (or the min of |d| above a positive lower edge),
        until decided against the band's edge or closed to epsilon
    """
    kept = distance[status == 0]
    names = ["abs_max"] + (["signed_max", "signed_min"] if signed else [])
    if band is not None and not signed and band.lower > 0:
        names.append("abs_min")
    sampled = {name: (float(objective_values(name, kept).max()) if len(kept) else -np.inf) for name in names}
    absolute = epsilon * diagonal if certify else None
    found: dict[str, Bound] = {}
    measured = 0
    if reason is None and source.faces is None:
        if len(samples) < len(source.vertices):
            if not certify:
                reason = (f"{len(samples):,} of the cloud's {len(source.vertices):,} points were measured: "
                          "statistics.certify (or sampling.count at least the points) measures them all")
            else:
                everything, _ = measure(source.vertices)
                measured = len(everything)
                sampled = {name: float(objective_values(name, everything).max()) for name in names}
        if reason is None:  # a cloud is its points: with all of them measured the extremes are exact
            found = {name: Bound(value, value, True, 0) for name, value in sampled.items()}
    elif reason is None:
        at_vertices, partner = measure(source.vertices)
        measured = len(source.vertices)
        start = initial_pieces(source.vertices, source.faces, at_vertices, partner)
        triangles = target_triangles(target.vertices, target.faces)
        report = target.report
        closed = target.faces is not None and bool(report.get("watertight")) and bool(
            report.get("consistently_oriented"))
        for name in names:
            lipschitz = name.startswith("abs") or closed
            stop_at = None
            if name != "abs_max":
                stop_at = None if band is None else (band.upper if name == "signed_max" else -band.lower)
            refined = certify and (name == "abs_max" or (band is not None and lipschitz))
            found[name] = refine(name, start.take(np.arange(len(start))), measure, triangles,
                                 lower=sampled[name], diagonal=diagonal, lipschitz=lipschitz,
                                 epsilon=absolute if refined else None, stop_at=stop_at)
            measured += found[name].measured

    def pair(name: str, flip: bool = False) -> dict:
        bound = found.get(name)
        found_low, high = (sampled[name], None) if bound is None else (bound.lower, bound.upper)
        low = found_low if np.isfinite(found_low) else None
        if flip:  # the max of -v gives the min of v
            return {"lower": None if high is None else -high, "upper": None if low is None else -low}
        return {"lower": low, "upper": high}

    out: dict = {"max": pair("abs_max")}
    if signed:
        out["signed"] = {"max": pair("signed_max"), "min": pair("signed_min", flip=True)}
    if "abs_min" in names:
        out["min"] = pair("abs_min", flip=True)
    top = found.get("abs_max")
    out.update(
        gap=None if top is None else top.upper - top.lower,
        certified=bool(certify and top is not None and all(b.converged for b in found.values())
                       and absolute is not None and top.upper - top.lower < absolute),
        epsilon=absolute,
        measured=measured,
        worst_location=None if top is None else top.where,
        reason=reason,
    )
    return out


def widened(bounds: dict, by: float) -> dict:
    """``bounds`` (:func:`direction_bounds`) of the distances to and from surfaces within ``by`` of those measured:
    a CAD nominal's facets lie within the tessellation's deflection of its surface (both ways), so every
    distance to (or from) the CAD surface is within ``by`` of the one to the facets. Each lower bound moves
    down by ``by`` (those of |d| not below 0), each upper bound up; ``gap`` and ``certified`` follow, and
    ``deflection`` says by how much. ``by`` 0 returns ``bounds`` as they are."""
    if not by > 0:
        return bounds
    out = {**bounds, "deflection": by}

    def pair(bound: dict, floor: float | None = None) -> dict:
        low, high = bound["lower"], bound["upper"]
        if low is not None:
            low = low - by if floor is None else max(low - by, floor)
        return {"lower": low, "upper": None if high is None else high + by}

    out["max"] = pair(bounds["max"], 0.0)
    if "min" in bounds:
        out["min"] = pair(bounds["min"], 0.0)
    if "signed" in bounds:
        out["signed"] = {"max": pair(bounds["signed"]["max"]), "min": pair(bounds["signed"]["min"])}
    top = out["max"]
    out["gap"] = None if bounds.get("gap") is None or top["upper"] is None else top["upper"] - top["lower"]
    out["certified"] = bool(bounds.get("certified") and bounds.get("epsilon") is not None
                            and out["gap"] is not None and out["gap"] < bounds["epsilon"])
    return out


def hausdorff_bounds(forward: dict, backward: dict) -> dict:
    """Bounds of the (symmetric) Hausdorff distance, the larger of the two directed maxima."""
    lows = [b["max"]["lower"] for b in (forward, backward)]
    highs = [b["max"]["upper"] for b in (forward, backward)]
    return {"lower": None if None in lows else max(lows), "upper": None if None in highs else max(highs),
            "certified": forward["certified"] and backward["certified"]}
