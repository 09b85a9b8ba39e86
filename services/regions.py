"""The summary's ``regions``: per region of the reference, the figures of the samples measured there.

The figures come from per-region sums (:class:`RegionSums`: count, sum, sum of squares, signed extremes,
with a band the count in it and the largest excess over it), so that the in-memory run
(:func:`region_statistics`, every sample at once) and the streamed run (:class:`RegionTally`, a chunk at a
time, ``services.streaming``) report them through one function (:func:`region_entries`). Counts and extremes
merge exactly; the sums are numpy's pairwise sums of a region's values, merged across chunks with Neumaier's
compensation, so a streamed mean or RMS is that of the whole within a few units in the last place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.boundaries import snap_to_surface
from services.presets import Tolerance
from services.results import KEPT
from services.stats import outcome


@dataclass
class RegionSums:
    """Per region, (R,) arrays over the kept samples measured there: ``count``, ``total`` (sum of d),
    ``squares`` (sum of d**2), ``low`` / ``high`` (min / max of d; +inf / -inf with none), ``inside`` (in the
    band, as the verdict snaps and takes |d| where unsigned) and ``excess`` (the largest of
    max(dev - upper, lower - dev); -inf with none). ``total_error`` / ``squares_error`` carry the
    compensation of the merged sums."""

    count: np.ndarray
    total: np.ndarray
    squares: np.ndarray
    low: np.ndarray
    high: np.ndarray
    inside: np.ndarray
    excess: np.ndarray
    total_error: np.ndarray
    squares_error: np.ndarray

    @classmethod
    def empty(cls, regions: int) -> RegionSums:
        zeros = np.zeros(regions)
        return cls(np.zeros(regions, np.int64), zeros.copy(), zeros.copy(), np.full(regions, np.inf),
                   np.full(regions, -np.inf), np.zeros(regions, np.int64), np.full(regions, -np.inf),
                   zeros.copy(), zeros.copy())

    def add(self, region: np.ndarray, values: np.ndarray, tolerance: Tolerance | None, *, signed: bool,
            on_surface: float) -> None:
        """Add kept ``values`` (n,) float64 in regions ``region`` (n,) int (-1: none, left out)."""
        named = region >= 0
        region, values = region[named], values[named]
        if not len(values):
            return
        order = np.argsort(region.astype(np.uint16) if len(self.count) <= 1 << 16 else region, kind="stable")
        region, values = region[order], values[order]  # each region's values in their order
        starts = np.flatnonzero(np.r_[True, region[1:] != region[:-1]])
        present = region[starts]
        ends = np.r_[starts[1:], len(region)]
        self.count[present] += ends - starts
        np.minimum.at(self.low, present, np.minimum.reduceat(values, starts))
        np.maximum.at(self.high, present, np.maximum.reduceat(values, starts))
        squared = values**2
        totals = np.array([values[a:b].sum() for a, b in zip(starts, ends)])  # pairwise, as values.mean() sums
        squares = np.array([squared[a:b].sum() for a, b in zip(starts, ends)])
        _compensated(self.total, self.total_error, present, totals)
        _compensated(self.squares, self.squares_error, present, squares)
        if tolerance is not None:
            deviation = snap_to_surface(values if signed else np.abs(values), on_surface)
            excess = np.maximum(deviation - tolerance.upper, tolerance.lower - deviation)
            self.inside[present] += np.add.reduceat((excess <= 0).astype(np.int64), starts)
            np.maximum.at(self.excess, present, np.maximum.reduceat(excess, starts))


def _compensated(total: np.ndarray, error: np.ndarray, where: np.ndarray, add: np.ndarray) -> None:
    """``total[where] += add`` with Neumaier's compensation kept in ``error`` (``where`` distinct)."""
    s = total[where]
    t = s + add
    error[where] += np.where(np.abs(s) >= np.abs(add), (s - t) + add, (add - t) + s)
    total[where] = t


def region_entries(names: list[str], areas: np.ndarray, sums: dict[str, RegionSums], *, signed: bool,
                   tolerance: Tolerance | None, deflection: float = 0.0, confidence: float = 0.95,
                   whole: dict | None = None) -> list[dict]:
    """The summary's ``regions`` from each direction's :class:`RegionSums` (see :func:`region_statistics`)."""
    out = []
    for k, name in enumerate(names):
        entry: dict = {"name": name, "area": float(areas[k])}
        for direction, s in sums.items():
            figures = _region_figures(s, k)
            if direction == "actual_to_reference":
                entry.update(figures)
                if tolerance is not None:
                    entry.update(_region_verdict(s, k, tolerance, signed, deflection, confidence, whole))
            else:
                entry[direction] = figures
        out.append(entry)
    return out


def region_statistics(names: list[str], areas: np.ndarray, region: dict[str, np.ndarray],
                      distance: dict[str, np.ndarray], status: dict[str, np.ndarray], *, signed: bool,
                      tolerance: Tolerance | None, on_surface: float = 0.0, deflection: float = 0.0,
                      confidence: float = 0.95, whole: dict | None = None) -> list[dict]:
    """The summary's ``regions``: per region of the reference, the figures of the samples measured there.

    Parameters
    ----------
    names : list of str, the regions' names; ``areas`` (R,) their areas
    region : direction -> (N,) int64, each sample's region (-1: none): actual_to_reference, the region of
        the reference triangle its closest point is on; reference_to_actual, of the triangle it lies on
    distance, status : direction -> (N,), the direction's results
    signed : whether the distances are signed (``min``/``mean``/``max`` are then signed, else of |d|)
    tolerance : the band; with one, ``share_in_tolerance`` and ``verdict`` (actual_to_reference's samples)
    deflection : how far the distances may be off (a CAD nominal's tessellation): a sample outside the band
        by no more decides nothing
    whole : the run's ``verdict``; where its outcome is a pass by the bounds, every region passes so too

    Returns
    -------
    list of dict, one per region in ``names``' order: name, area, count, min, mean, max, rms (of the
    actual_to_reference samples), share_in_tolerance and verdict {pass, outcome, basis} (with a band), and
    ``reference_to_actual`` {count, min, mean, max, rms} when that direction was measured.
    """
    sums = {}
    for direction in distance:
        s = RegionSums.empty(len(names))
        kept = status[direction] == KEPT
        s.add(region[direction][kept], distance[direction][kept], tolerance if direction == "actual_to_reference"
              else None, signed=signed, on_surface=on_surface)
        sums[direction] = s
    return region_entries(names, areas, sums, signed=signed, tolerance=tolerance, deflection=deflection,
                          confidence=confidence, whole=whole)


class RegionTally:
    """The streamed run's per-region sums of actual_to_reference, a chunk at a time: a sample is in the region
    of its partner triangle (the reference triangle its closest point is on), as :func:`region_statistics`
    has it; memory is a few arrays per region, none per sample."""

    def __init__(self, regions: np.ndarray, count: int, tolerance: Tolerance | None, *, signed: bool,
                 on_surface: float):
        self.regions, self.tolerance, self.signed, self.on_surface = regions, tolerance, signed, on_surface
        self.sums = RegionSums.empty(count)

    def add(self, distance: np.ndarray, status: np.ndarray, triangle: np.ndarray | None) -> None:
        """One chunk: (n,) distances, status and partner triangles (None: partners are samples, no region)."""
        if triangle is None:
            return
        kept = status == KEPT
        index = triangle[kept]
        region = np.where(index >= 0, self.regions[np.maximum(index, 0)], -1)
        self.sums.add(region, distance[kept], self.tolerance, signed=self.signed, on_surface=self.on_surface)


def _region_figures(s: RegionSums, k: int) -> dict:
    n = int(s.count[k])
    if n == 0:
        return {"count": 0, "min": None, "mean": None, "max": None, "rms": None}
    total, squares = s.total[k] + s.total_error[k], s.squares[k] + s.squares_error[k]
    return {"count": n, "min": float(s.low[k]), "mean": float(total / n), "max": float(s.high[k]),
            "rms": float(np.sqrt(squares / n))}


def _region_verdict(s: RegionSums, k: int, tolerance: Tolerance, signed: bool, deflection: float,
                    confidence: float, whole: dict | None) -> dict:
    """A region's share in the band and its verdict: the samples' (``pass``), and ``outcome`` from them alone
    (no bounds per region) unless the whole surface passes by its bounds."""
    n = int(s.count[k])
    if n == 0:
        return {"share_in_tolerance": None, "verdict": {"pass": None, "outcome": "indeterminate", "basis": None}}
    inside = int(s.inside[k])
    share = inside / n
    if whole is not None and whole.get("outcome") == "pass" and whole.get("basis") == "bounds":
        decided = {"outcome": "pass", "basis": "bounds"}
    else:
        found = outcome(tolerance, signed=signed, bounds=None, sampled_out=bool(s.excess[k] > deflection),
                        inside=inside, count=n, confidence=confidence)
        decided = {"outcome": found["outcome"], "basis": found["basis"]}
    return {"share_in_tolerance": share, "verdict": {"pass": bool(share >= tolerance.min_share), **decided}}
