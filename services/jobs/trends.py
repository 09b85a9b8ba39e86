"""Trends: a part number's series over the archive as an individuals control chart, with the Western
Electric rules and Cpk against its tolerance band.

The chart (one value per job, no subgroups) is an individuals (X) chart: the centre line is the mean of
the series and sigma is estimated from the mean moving range, ``sigma = mean(|x[i] - x[i-1]|) / d2``
with ``d2 = 1.128`` (the expected range of two normal values in units of sigma). This is the within
(short-term) sigma, which the 3-sigma limits and Cpk both use; a drift inflates it much less than it
inflates the overall standard deviation, so the chart still sees the drift. The limits come from every
point of the series given (the window the caller asked for).

The rules (numbered as in the Western Electric handbook), judged at each point ``i`` from the points up
to it, each on one side of the centre (above or below) and always with point ``i`` itself among the
points beyond its line (so a rule is flagged at the point that completes it):

- ``we1``: point ``i`` is more than 3 sigma from the centre;
- ``we2``: 2 of the 3 points ending at ``i`` are more than 2 sigma from it on the same side;
- ``we3``: 4 of the 5 points ending at ``i`` are more than 1 sigma from it on the same side;
- ``we4``: the 8 points ending at ``i`` are all on the same side of the centre.

"Beyond" is strict: a point exactly on a limit (on the 3-sigma line, say) or on the centre line is not
beyond it, and a point on the centre line ends a run of rule 4. Fewer points than a window hold (the
start of the series) count as they are: 2 points both beyond 2 sigma are 2 of 3. Fewer than 2 points
have no moving range: no sigma, no limits, no violation. A sigma of zero (every point equal) gives
limits on the centre line and no violation (no point is beyond it).

Cpk: ``min(upper - centre, centre - lower) / (3 sigma)`` over the sides a metric can cross. The
distance metrics (``p90``, ``max``, ``mean``, ``rms``) are magnitudes of the deviation (never below 0):
against the jobs' band ``[lower, upper]`` their upper side counts, and the lower side only where
``lower > 0``. ``share_in_tolerance`` (0..1) is held to the band's ``min_share``: Cpk is
``(centre - min_share) / (3 sigma)`` and its tolerance is ``[min_share, 1]``. No band, no sigma or a
sigma of zero: Cpk is None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.jobs.index.rows import iso_times

WINDOW = 1000  # points an alarm's chart holds: the chart GET /v1/trends draws by default
D2 = 1.128  # E[range of 2 normal values] / sigma: the moving range's bias constant for n = 2
# metric name (the route's contract) -> column of the results index
METRICS = {"p90": "p90", "max": "max_deviation", "mean": "mean", "rms": "rms",
           "share_in_tolerance": "share_in_tolerance"}
RULES = ("we1", "we2", "we3", "we4")
# (name, points beyond the line needed, window, the line in sigma); rule 4's line is the centre itself
_ZONE_RULES = (("we1", 1, 1, 3.0), ("we2", 2, 3, 2.0), ("we3", 4, 5, 1.0), ("we4", 8, 8, 0.0))


@dataclass(frozen=True)
class Chart:
    """An individuals chart of one series.

    Attributes
    ----------
    centre : float or None
        Mean of the values (None without any).
    sigma : float or None
        Mean moving range / :data:`D2` (None with fewer than 2 values).
    lower, upper : float or None
        ``centre -/+ 3 sigma``.
    violations : list of list of str
        Per point, the rules (:data:`RULES`) it violates, in rule order.
    """

    centre: float | None
    sigma: float | None
    lower: float | None
    upper: float | None
    violations: list[list[str]]


def moving_range_sigma(values: np.ndarray) -> float | None:
    """Sigma of an individuals chart: the mean of ``|x[i] - x[i-1]|`` over :data:`D2`.

    Parameters
    ----------
    values : (N,) float array

    Returns
    -------
    float or None
        None for fewer than 2 values.
    """
    if len(values) < 2:
        return None
    return float(np.mean(np.abs(np.diff(values))) / D2)


def beyond(values: np.ndarray, centre: float, sigma: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Which points lie strictly beyond ``centre +/- k sigma``: (above, below), (N,) bool each."""
    offset = values - centre
    line = k * sigma
    return offset > line, offset < -line


def rule_hits(side: np.ndarray, needed: int, window: int) -> np.ndarray:
    """(N,) bool: point ``i`` is on ``side`` and at least ``needed`` of the ``window`` points ending at ``i``
    (fewer at the start) are."""
    counts = np.concatenate([[0], np.cumsum(side.astype(np.int64))])  # counts[i]: points on side before i
    ends = np.arange(1, len(side) + 1)
    in_window = counts[ends] - counts[np.maximum(ends - window, 0)]
    return side & (in_window >= needed)


def western_electric(values: np.ndarray, centre: float, sigma: float) -> list[list[str]]:
    """The Western Electric rules 1-4 violated at each point (see the module's docstring).

    Parameters
    ----------
    values : (N,) float array
        The series, oldest first.
    centre, sigma : float
        The chart's centre line and sigma (sigma >= 0).

    Returns
    -------
    list of list of str
        Per point, the names of the rules it violates (``"we1"`` ... ``"we4"``).
    """
    if sigma == 0:  # every point is on the centre line (a zero moving range everywhere): nothing is beyond
        return [[] for _ in values]
    hits = {}
    for name, needed, window, k in _ZONE_RULES:
        above, below = beyond(values, centre, sigma, k)
        hits[name] = rule_hits(above, needed, window) | rule_hits(below, needed, window)
    out: list[list[str]] = [[] for _ in values]
    for name in RULES:  # in rule order, and only where a rule fires: most points have none
        for i in np.flatnonzero(hits[name]).tolist():
            out[i].append(name)
    return out


def chart(values: np.ndarray) -> Chart:
    """The individuals chart of ``values`` ((N,) float, oldest first)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return Chart(None, None, None, None, [])
    centre = float(np.mean(values))
    sigma = moving_range_sigma(values)
    if sigma is None:
        return Chart(centre, None, None, None, [[]])
    return Chart(centre, sigma, centre - 3 * sigma, centre + 3 * sigma, western_electric(values, centre, sigma))


def tolerance_of(metric: str, lower: float | None, upper: float | None,
                 min_share: float | None) -> dict[str, float] | None:
    """The band a metric is held to: the jobs' ``[lower, upper]`` for a distance metric, ``[min_share, 1]``
    for ``share_in_tolerance``; None without one."""
    if metric == "share_in_tolerance":
        return None if min_share is None else {"lower": float(min_share), "upper": 1.0}
    if lower is None or upper is None:
        return None
    return {"lower": float(lower), "upper": float(upper)}


def cpk(metric: str, centre: float | None, sigma: float | None, tolerance: dict[str, float] | None) -> float | None:
    """Cpk of the chart against ``tolerance`` (:func:`tolerance_of`), over the sides ``metric`` can cross."""
    if tolerance is None or centre is None or not sigma:
        return None
    if metric == "share_in_tolerance":  # a share is at most 1: only its lower side (min_share) counts
        return (centre - tolerance["lower"]) / (3 * sigma)
    sides = [tolerance["upper"] - centre]
    if tolerance["lower"] > 0:  # a magnitude is never below 0: a lower limit at or below 0 cannot be crossed
        sides.append(centre - tolerance["lower"])
    return min(sides) / (3 * sigma)


def document(label: dict[str, str], metric: str, found: list[tuple]) -> dict:
    """The trend of ``GET /v1/trends`` from the index's rows (:meth:`services.jobs.index.Index.trend`:
    ``(job id, created ms, value, tolerance_lower, tolerance_upper, min_share)``, oldest first).

    The band is the newest job's that has one (a part number's band seldom changes; when it does, the
    chart is held to the band in force now).
    """
    values = np.array([row[2] for row in found], dtype=float)
    drawn = chart(values)
    band = None
    for row in reversed(found):
        band = tolerance_of(metric, row[3], row[4], row[5])
        if band is not None:
            break
    times = iso_times([row[1] for row in found])  # the ISO times of services.jobs.now, all at once
    return {"label": dict(label), "metric": metric,
            "points": [{"job_id": row[0], "time": at, "value": float(row[2]), "violations": rules}
                       for row, at, rules in zip(found, times, drawn.violations, strict=True)],
            "centre": drawn.centre, "sigma": drawn.sigma,
            "limits": None if drawn.sigma is None else {"lower": drawn.lower, "upper": drawn.upper},
            "cpk": cpk(metric, drawn.centre, drawn.sigma, band), "tolerance": band, "count": len(found)}


def alarms(index, tenant: str, job_id: str, labels: dict[str, str], keys: list[str],
           window: int = WINDOW) -> list[dict]:
    """The rules a newly ended job's point violates, on each chart it is on: the series of each of its
    labels whose key is in ``keys``, for every metric, the ``window`` points ending at the job.

    Parameters
    ----------
    index : services.jobs.index.Index
    labels : dict
        The job's labels.

    Returns
    -------
    list of dict
        ``{"label", "metric", "value", "violations", "centre", "sigma", "limits"}`` per chart with a
        violation at the job's point ([] if none).
    """
    out = []
    for key in keys:
        if key not in labels:
            continue
        label = {key: labels[key]}
        for metric, column in METRICS.items():
            found = index.trend(tenant, column, labels=label, until_id=job_id, limit=window)
            if not found or found[-1][0] != job_id:  # no such figure for this job
                continue
            drawn = document(label, metric, found)
            point = drawn["points"][-1]
            if point["violations"]:
                out.append({"label": label, "metric": metric, "value": point["value"],
                            "violations": point["violations"], "centre": drawn["centre"], "sigma": drawn["sigma"],
                            "limits": drawn["limits"], "count": drawn["count"]})
    return out


__all__ = ["D2", "METRICS", "RULES", "WINDOW", "Chart", "alarms", "chart", "cpk", "document", "moving_range_sigma",
           "tolerance_of", "western_electric"]
