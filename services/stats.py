"""Set distances and histograms from per-sample distances.

The six functions of Dubuisson and Jain over the directed distances d(x, Y), x in X:
d1 = min, d2 = median, d3 = 75th percentile, d4 = 90th percentile, d5 = max (the directed Hausdorff
distance), d6 = mean. Both ways, Di(X, Y) = max(di(X, Y), di(Y, X)); D5 is the Hausdorff distance.

Percentiles are order statistics without interpolation between samples ("lower" ranked value, as
Dubuisson and Jain define the K-th ranked distance), so every reported figure is a distance that
some sample actually has.

Boundaries follow ``services.boundaries``: distances within ``on_surface`` of zero are on the surface
(their own share, binned as 0), a value on a histogram edge is in the bin nearer zero, and the
tolerance band is closed.
"""

from __future__ import annotations

import math

import numpy as np

from services.boundaries import bin_index, snap_to_surface
from services.presets import Histogram, Tolerance
from services.results import KEPT, STATUS_NAMES

SET_FUNCTIONS = ("min", "p50", "p75", "p90", "max", "mean")


def _ranked(sorted_values: np.ndarray, percent: float) -> float:
    """The ``percent``-th ranked value of an ascending array (nearest rank, no interpolation)."""
    rank = max(1, math.ceil(percent * len(sorted_values) / 100.0))  # percent/100 first would round 7% of 200 up to 15
    return float(sorted_values[rank - 1])


def _nan_if_empty(keys) -> dict:
    return {key: None for key in keys}


FIGURES = ("min", "p50", "p75", "p90", "max", "mean", "rms", "std")


def sorted_figures(unsigned: np.ndarray, percentiles) -> dict:
    """The unsigned figures of a direction from its kept |d| sorted ascending, (N,): ``FIGURES`` and
    ``percentiles`` ({"p<q>": value}); every one None when N is 0."""
    if not len(unsigned):
        return {**_nan_if_empty(FIGURES), "percentiles": {f"p{p:g}": None for p in percentiles}}
    return {
        "min": float(unsigned[0]),
        "p50": _ranked(unsigned, 50),
        "p75": _ranked(unsigned, 75),
        "p90": _ranked(unsigned, 90),
        "max": float(unsigned[-1]),
        "mean": float(unsigned.mean()),
        "rms": float(np.sqrt(np.mean(unsigned**2))),
        "std": float(unsigned.std()),
        "percentiles": {f"p{p:g}": _ranked(unsigned, p) for p in percentiles},
    }


def histogram(values: np.ndarray, settings: Histogram, *, signed: bool, on_surface: float = 0.0) -> dict:
    """Histogram of ``values`` (already signed or unsigned, as the caller wants them binned).

    Returns ``{"edges": [bins + 1], "counts": [bins], "signed": bool, "outside_range": n}``; with an
    automatic range the range covers every value (symmetric about zero when signed). Values within
    ``on_surface`` of zero are binned as 0; a value on an inner edge counts in the bin nearer zero, the
    range's ends are closed (``services.boundaries.bin_index``).
    """
    values = snap_to_surface(values, on_surface)
    if settings.range is not None:
        low, high = settings.range
    elif len(values) == 0:
        low, high = (-1.0, 1.0) if signed else (0.0, 1.0)
    elif signed:
        extent = float(np.max(np.abs(values))) or 1.0
        low, high = -extent, extent
    else:
        low, high = 0.0, float(values.max()) or 1.0
    edges = np.histogram_bin_edges(values, bins=settings.bins, range=(low, high))
    index = bin_index(edges, values)
    counts = np.bincount(index[(index >= 0) & (index < settings.bins)], minlength=settings.bins)
    outside = int(len(values) - counts.sum())
    return {"edges": edges.tolist(), "counts": counts.tolist(), "signed": signed, "outside_range": outside}


def histogram_bins(histogram: dict, values: np.ndarray) -> np.ndarray:
    """(N,) int bin of each of ``values`` (N,) in a summary's ``histogram`` (as :func:`histogram` returns it).

    The values are taken as that histogram took its samples (their magnitudes when it is unsigned) and binned
    by the same rule (``services.boundaries.bin_index``): -1 below the range and for NaN, B above it. The
    picture groups its faces and colours its glyphs by these bins.
    """
    edges = np.asarray(histogram["edges"], dtype=float)
    return bin_index(edges, values if histogram["signed"] else np.abs(values))


def direction_statistics(
    distance: np.ndarray,
    status: np.ndarray,
    *,
    signed: bool,
    percentiles: list[float],
    histogram_settings: Histogram,
    on_surface: float = 0.0,
) -> dict:
    """Statistics of one direction.

    Parameters
    ----------
    distance : (N,) float64
        Per-sample distances (signed when ``signed``); only entries with ``status == KEPT`` count.
    status : (N,) uint8
        ``KEPT`` or the exclusion reason (``services.results``).
    signed : bool
        Whether ``distance`` carries a sign; the set functions always use |distance|.
    percentiles : list of float
        Extra percentiles to report, 0..100.
    histogram_settings : Histogram
        Bins and range; ``histogram_settings.signed`` None follows ``signed``.
    on_surface : float
        Distances with ``|d| <= on_surface`` are on the surface (``services.boundaries``): their own share
        in ``signed`` (neither inside nor outside), binned as 0.
    """
    kept = distance[status == KEPT]
    unsigned = np.sort(np.abs(kept))
    excluded = {name: int(np.count_nonzero(status == code)) for code, name in STATUS_NAMES.items()}
    stats: dict = {"count": int(len(unsigned)), "total": int(len(distance)), "excluded": excluded}
    stats.update(sorted_figures(unsigned, percentiles))
    if signed:
        stats["signed"] = _signed_statistics(kept, on_surface)
    bin_signed = signed if histogram_settings.signed is None else (histogram_settings.signed and signed)
    stats["histogram"] = histogram(kept if bin_signed else unsigned, histogram_settings, signed=bin_signed,
                                   on_surface=on_surface)
    return stats


def _signed_statistics(kept: np.ndarray, on_surface: float) -> dict:
    """Signed figures; ``inside``, ``on_surface``, ``outside``: shares of the kept samples (counts that add up to
    the kept count, divided by it)."""
    if len(kept) == 0:
        return {"min": None, "max": None, "mean": None, "rms": None, "inside": None, "on_surface": None,
                "outside": None}
    inside = int(np.count_nonzero(kept < -on_surface))
    outside = int(np.count_nonzero(kept > on_surface))
    return {
        "min": float(kept.min()),
        "max": float(kept.max()),
        "mean": float(kept.mean()),
        "rms": float(np.sqrt(np.mean(kept**2))),
        "inside": inside / len(kept),
        "on_surface": (len(kept) - inside - outside) / len(kept),
        "outside": outside / len(kept),
    }


def symmetric_statistics(forward: dict, backward: dict) -> dict:
    """D1..D6 (as ``min``, ``p50``, ``p75``, ``p90``, ``max``, ``mean``): the max of the two directions."""
    result = {}
    for key in SET_FUNCTIONS:
        values = [d[key] for d in (forward, backward) if d.get(key) is not None]
        result[key] = max(values) if len(values) == 2 else None
    return result


def relative(values: dict, diagonal: float) -> dict:
    """The set functions of ``values`` divided by ``diagonal`` (as Metro prints them)."""
    return {
        key: (None if values.get(key) is None or diagonal == 0 else values[key] / diagonal)
        for key in SET_FUNCTIONS + ("rms",)
        if key in values
    }


def verdict(
    distance: np.ndarray, status: np.ndarray, points: np.ndarray, tolerance: Tolerance, *, signed: bool,
    on_surface: float = 0.0, bounds: dict | None = None, area_weighted: np.ndarray | None = None,
    confidence: float = 0.95, deflection: float = 0.0,
) -> dict:
    """Pass/fail of the kept samples against the closed tolerance band [lower, upper] (signed when the
    distances are); a sample exactly on either edge is in tolerance, one within ``on_surface`` of zero
    counts as 0 (as the colours show it).

    ``pass`` is the samples' verdict (as before); ``outcome`` (:func:`outcome`) says whether it is certain,
    from the direction's certified ``bounds`` (``services.certify.direction_bounds``) and the share's
    ``confidence`` interval over the ``area_weighted`` samples ((N,) bool; None: all of them). The distances
    may be off by up to ``deflection`` (a CAD nominal's tessellation, ``bounds`` already widened by it): a
    sample outside the band by no more than that decides nothing."""
    keep = status == KEPT
    values, where = distance[keep], points[keep]
    if len(values) == 0:
        return {"pass": False, "reason": "no sample counted", "share_in_tolerance": None,
                "worst_deviation": None, "worst_location": None, "lower": tolerance.lower,
                "upper": tolerance.upper, "min_share": tolerance.min_share, "outcome": "indeterminate",
                "basis": None, "share_interval": None, "decide": "no sample counted: nothing decides it"}
    deviation = snap_to_surface(values if signed else np.abs(values), on_surface)
    inside = (deviation >= tolerance.lower) & (deviation <= tolerance.upper)
    share = float(np.count_nonzero(inside) / len(values))
    # The worst deviation is the one furthest outside the band (or nearest its edge if all are in).
    excess = np.maximum(deviation - tolerance.upper, tolerance.lower - deviation)
    worst = int(np.argmax(excess))
    weighted = inside[area_weighted[keep]] if area_weighted is not None else inside
    sampled_out = bool(np.any(excess > deflection))
    certainty = outcome(tolerance, signed=signed, bounds=bounds, sampled_out=sampled_out,
                        inside=int(np.count_nonzero(weighted)), count=len(weighted), confidence=confidence)
    return {
        **certainty,
        "pass": bool(share >= tolerance.min_share),
        "share_in_tolerance": share,
        "worst_deviation": float(deviation[worst]),
        "worst_location": [float(c) for c in where[worst]],
        "lower": tolerance.lower,
        "upper": tolerance.upper,
        "min_share": tolerance.min_share,
    }


def share_interval(inside: int, count: int, confidence: float) -> dict | None:
    """Clopper-Pearson interval of an area share from ``inside`` of ``count`` area-weighted samples.

    The samples are independent and uniform over the surface's area (``services.surface.sampling``), so
    ``inside`` is binomial with the true area share as its probability. Clopper-Pearson inverts the
    binomial tests exactly: its coverage is at least ``confidence`` for every true share, where Wilson's
    dips below it for shares near 0 and 1, exactly where a QA band's shares lie (a verdict that says
    "certain" must not be optimistic). It is wider than Wilson's by little at these sample counts.
    """
    if count == 0:
        return None
    from scipy.special import betaincinv  # the beta quantile (scipy.stats takes seconds to import)

    alpha = 1.0 - confidence
    low = 0.0 if inside == 0 else float(betaincinv(inside, count - inside + 1, alpha / 2))
    high = 1.0 if inside == count else float(betaincinv(inside + 1, count - inside, 1 - alpha / 2))
    return {"lower": low, "upper": high, "confidence": confidence, "method": "clopper-pearson", "samples": count}


def _extremes(bounds: dict | None, signed: bool) -> tuple[float | None, float | None]:
    """(upper bound of the largest deviation, lower bound of the smallest) over the whole surface, as the
    verdict measures deviations (signed or |d|); None where there is no bound."""
    if bounds is None:
        return None, None
    if signed:
        return bounds["signed"]["max"]["upper"], bounds["signed"]["min"]["lower"]
    smallest = bounds["min"]["lower"] if "min" in bounds else 0.0  # |d| >= 0 whatever the bounds
    return bounds["max"]["upper"], smallest


def _found_outside(bounds: dict | None, signed: bool, band: tuple[float, float]) -> bool:
    """Whether the bounds' measured extremes (lower of the max, upper of the min) lie outside the band."""
    if bounds is None:
        return False
    pairs = (bounds["signed"]["max"], bounds["signed"]["min"]) if signed else (bounds["max"], bounds.get("min"))
    top, bottom = pairs[0]["lower"], None if pairs[1] is None else pairs[1]["upper"]
    return (top is not None and top > band[1]) or (bottom is not None and bottom < band[0])


def outcome(tolerance: Tolerance, *, signed: bool, bounds: dict | None, sampled_out: bool, inside: int,
            count: int, confidence: float) -> dict:
    """``outcome`` (pass | fail | indeterminate), its ``basis`` and, when indeterminate, what would ``decide`` it.

    - **bounds**: the certified extremes lie in the band: every point of the surface is in tolerance (pass).
    - **samples** (``min_share`` 1): a sample outside the band is a point of the surface outside it, and so
      is a neighbourhood of positive area (the distance is continuous, the band closed): fail; **bounds**
      too when a point the refinement measured is outside the band.
    - **share_interval** (``min_share`` below 1): the share's interval (:func:`share_interval`) lies above
      ``min_share`` (pass) or below it (fail), at its confidence.
    """
    band = (tolerance.lower, tolerance.upper)
    interval = share_interval(inside, count, confidence)
    top, bottom = _extremes(bounds, signed)
    result = {"share_interval": interval, "decide": None}
    if top is not None and bottom is not None and top <= band[1] and bottom >= band[0]:
        return {**result, "outcome": "pass", "basis": "bounds"}
    if tolerance.min_share >= 1.0:
        if sampled_out:
            return {**result, "outcome": "fail", "basis": "samples"}
        if _found_outside(bounds, signed, band):  # the refinement measured a point outside the band
            return {**result, "outcome": "fail", "basis": "bounds"}
        return {**result, "outcome": "indeterminate", "basis": None, "decide": _decide_bounds(bounds, top, bottom)}
    if interval is not None and interval["lower"] >= tolerance.min_share:
        return {**result, "outcome": "pass", "basis": "share_interval"}
    if interval is not None and interval["upper"] < tolerance.min_share:
        return {**result, "outcome": "fail", "basis": "share_interval"}
    where = "no area-weighted sample" if interval is None else (
        f"the share's {confidence:.0%} interval [{interval['lower']:.6g}, {interval['upper']:.6g}] contains "
        f"min_share {tolerance.min_share:g}")
    return {**result, "outcome": "indeterminate", "basis": None,
            "decide": f"{where}: more samples (sampling.count) narrow it"}


def _decide_bounds(bounds: dict | None, top: float | None, bottom: float | None) -> str:
    """What would decide a verdict whose samples are all in the band but whose bounds reach outside it."""
    if bounds is None or top is None or bottom is None:
        reason = None if bounds is None else bounds.get("reason")
        return ("every sample is in the band, but the surface between them has no certified bound"
                + (f" ({reason})" if reason else "") + ": it cannot be decided so")
    if bounds.get("deflection"):
        return (f"every sample is in the band (or outside it by less than the CAD tessellation's deflection), but "
                f"the bounds [{bottom:.6g}, {top:.6g}], widened by that deflection ({bounds['deflection']:.3g}), "
                "reach outside it: a smaller cad.deflection (or statistics.certify) decides it")
    if not bounds.get("epsilon"):
        return (f"every sample is in the band, but the bounds [{bottom:.6g}, {top:.6g}] reach outside it: "
                "statistics.certify refines them until they decide it (or more samples)")
    if bounds.get("certified"):
        return ("every sample is in the band and the bounds are certified to statistics.certify_epsilon, but the "
                "band's edge lies within them: a smaller statistics.certify_epsilon decides it")
    return ("every sample is in the band, but the refinement stopped at its budget (services.certify.BUDGET exact "
            "distances) before the bounds decided it: the band's edge lies very near the true extreme")


def pose_shift(covariance, radius: float, sigma: float = 2.0) -> dict:
    """How far a pose ``sigma`` standard deviations off along its weakest directions moves a point.

    Parameters
    ----------
    covariance : (6, 6) the pose's covariance (``alignment.uncertainty.covariance``: rx ry rz in radians,
        tx ty tz in input units; a turn about the fit's centre, then a translation)
    radius : float, the largest distance of a point of the actual from that centre (input units)
    sigma : float, the number of standard deviations

    Returns
    -------
    dict: ``max_shift`` (input units), the largest over the covariance's eigenvectors ``e`` of
    ``sigma * sd(e) * (|translation of e| + radius * |rotation of e|)``: a turn by ``theta`` about the
    centre and a translation ``t`` move a point at distance ``r`` from the centre by at most
    ``|t| + theta * r``; and ``direction`` (that motion as ``translation`` and ``rotation_deg``).

    The eigenvectors are those of the covariance in the coordinates ``[radius * w, t]`` (both lengths), so
    that the weakest direction is the one whose standard deviation moves the actual's points furthest.
    """
    cov = np.asarray(covariance, dtype=float)
    unit = np.r_[np.full(3, radius), np.ones(3)]
    values, vectors = np.linalg.eigh(cov * np.outer(unit, unit))
    best, direction = 0.0, np.zeros(6)
    for value, vector in zip(values, vectors.T):
        step = sigma * math.sqrt(max(float(value), 0.0)) * vector  # [radius * w, t]
        shift = float(np.linalg.norm(step[:3]) + np.linalg.norm(step[3:]))
        if shift > best:
            best, direction = shift, step
    turn = direction[:3] / radius if radius > 0 else np.zeros(3)
    return {"max_shift": best, "direction": {"translation": [float(x) for x in direction[3:]],
                                             "rotation_deg": [math.degrees(float(x)) for x in turn]}}


def pose_robustness(distance: np.ndarray, status: np.ndarray, points: np.ndarray, tolerance: Tolerance, *,
                    signed: bool, shift: dict, sigma: float, lipschitz: bool, nominal: str, **verdict_options) -> dict:
    """Whether the verdict's ``outcome`` holds with the pose moved by ``shift`` (:func:`pose_shift`).

    Moving the pose by ``max_shift = s`` moves every point of the actual by at most ``s``, and the distance
    to the reference is 1-Lipschitz (the signed one to a closed, consistently oriented reference:
    ``services.certify``), so every deviation, sampled or bounded, changes by at most ``s``. The outcome
    with the band narrowed by ``s`` is then what the moved pose gives at worst (what is in the narrowed
    band stays in the band), and with it widened by ``s`` at best; the verdict holds when both are the
    outcome at the fitted pose. With an unsigned band whose lower edge is at most 0 that edge is kept
    (``|d| >= 0`` whatever the pose). ``lipschitz`` False (signed distances to an open reference, whose sign
    may flip off the surface) makes the answer not certified; ``verdict_options`` go to :func:`verdict`.
    """
    s = float(shift["max_shift"])
    keep_lower = not signed and tolerance.lower <= 0.0
    narrowed = tolerance.model_copy(update={"lower": tolerance.lower if keep_lower else tolerance.lower + s,
                                            "upper": tolerance.upper - s})
    widened = tolerance.model_copy(update={"lower": tolerance.lower - s, "upper": tolerance.upper + s})
    worst = verdict(distance, status, points, narrowed, signed=signed, **verdict_options)["outcome"]
    best = verdict(distance, status, points, widened, signed=signed, **verdict_options)["outcome"]
    at_shift = worst if worst != nominal else best
    return {"holds": worst == nominal and best == nominal, "sigma": sigma, "max_shift": s,
            "outcome_at_shift": at_shift, "outcomes": {"band_narrowed": worst, "band_widened": best},
            "direction": shift["direction"], "certified": lipschitz}
