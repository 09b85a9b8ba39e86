"""The summary's statistics of a streamed direction, the same numbers as ``services.stats``, in bounded memory.

:func:`services.stats.direction_statistics` holds several full-length copies of the distances at once (the
kept ones, their magnitudes, those sorted, the snapped values and their bin indices): 4 GB and more for
100 million distances. Here the one distance array is worked on in place (the kept values moved to its
front, their magnitudes sorted there) and the histograms are counted a chunk at a time, so at most one
temporary of the array's length exists at a time. The numbers are the same bit for bit: the same
numpy reductions run on arrays with the same values in the same order (tests/core/test_streaming.py
compares them with :func:`services.stats.direction_statistics`).

The verdict needs each sample's position (the worst deviation's location), which a streamed run does not
keep: :class:`VerdictTally` counts it chunk by chunk, as :func:`services.stats.verdict` counts it whole.
"""

from __future__ import annotations

import numpy as np

from services.boundaries import bin_index, snap_to_surface
from services.presets import Histogram, Tolerance
from services.results import KEPT, STATUS_NAMES
from services.stats import _signed_statistics, outcome, sorted_figures, verdict

CHUNK = 1 << 22  # values per step of the chunked passes: 32 MB of float64


def direction_statistics_in_place(distance: np.ndarray, status: np.ndarray, *, signed: bool,
                                  percentiles: list[float], histogram_settings: Histogram,
                                  on_surface: float = 0.0, chunk: int = CHUNK) -> dict:
    """:func:`services.stats.direction_statistics` of ``distance`` (N,) float64 and ``status`` (N,) uint8,
    overwriting ``distance``: afterwards its first ``count`` entries are the kept |d|, sorted."""
    excluded = {name: int(np.count_nonzero(status == code)) for code, name in STATUS_NAMES.items()}
    count = _compact(distance, status, chunk)
    kept = distance[:count]
    stats: dict = {"count": count, "total": int(len(distance)), "excluded": excluded}
    bin_signed = signed if histogram_settings.signed is None else (histogram_settings.signed and signed)
    signed_part = _signed_statistics(kept, on_surface) if signed else None
    counted = histogram_chunked(kept, histogram_settings, signed=True, on_surface=on_surface,
                                chunk=chunk) if bin_signed else None
    np.abs(kept, out=kept)
    kept.sort()
    unsigned = kept
    stats.update(sorted_figures(unsigned, percentiles))
    if signed_part is not None:
        stats["signed"] = signed_part
    stats["histogram"] = counted if counted is not None else histogram_chunked(
        unsigned, histogram_settings, signed=False, on_surface=on_surface, chunk=chunk)
    return stats


def _compact(distance: np.ndarray, status: np.ndarray, chunk: int) -> int:
    """Move the kept entries of ``distance`` to its front, in their order; returns how many there are.
    The write position never passes the chunk being read, so one chunk-sized temporary is all it needs."""
    written = 0
    for start in range(0, len(distance), chunk):
        keep = status[start : start + chunk] == KEPT
        values = distance[start : start + chunk][keep]
        distance[written : written + len(values)] = values
        written += len(values)
    return written


def histogram_chunked(values: np.ndarray, settings: Histogram, *, signed: bool, on_surface: float = 0.0,
                      chunk: int = CHUNK) -> dict:
    """:func:`services.stats.histogram` of ``values`` counted a chunk at a time (the same edges, the same
    binning rule, the same counts)."""
    if settings.range is not None:
        low, high = settings.range
    elif len(values) == 0:
        low, high = (-1.0, 1.0) if signed else (0.0, 1.0)
    else:
        extent = max(float(np.max(np.abs(snap_to_surface(values[s : s + chunk], on_surface))))
                     for s in range(0, len(values), chunk))
        extent = extent or 1.0
        low, high = (-extent, extent) if signed else (0.0, extent)
    edges = np.histogram_bin_edges(values[:0], bins=settings.bins, range=(low, high))
    counts = np.zeros(settings.bins, dtype=np.int64)
    for start in range(0, len(values), chunk):
        index = bin_index(edges, snap_to_surface(values[start : start + chunk], on_surface))
        counts += np.bincount(index[(index >= 0) & (index < settings.bins)], minlength=settings.bins)
    outside = int(len(values) - counts.sum())
    return {"edges": edges.tolist(), "counts": counts.tolist(), "signed": signed, "outside_range": outside}


class VerdictTally:
    """:func:`services.stats.verdict` counted chunk by chunk: shares, the worst deviation and where it is. A
    sample outside the band by no more than ``deflection`` (a CAD nominal's tessellation) decides nothing."""

    def __init__(self, tolerance: Tolerance, *, signed: bool, on_surface: float, deflection: float = 0.0):
        self.tolerance, self.signed, self.on_surface, self.deflection = tolerance, signed, on_surface, deflection
        self.count = self.inside = 0
        self.worst_excess = -np.inf
        self.worst: tuple[float, list[float]] | None = None

    def add(self, distance: np.ndarray, status: np.ndarray, points: np.ndarray) -> None:
        """One chunk: (n,) distances, (n,) status, (n, 3) the samples' positions."""
        keep = status == KEPT
        values = distance[keep]
        if not len(values):
            return
        t = self.tolerance
        deviation = snap_to_surface(values if self.signed else np.abs(values), self.on_surface)
        self.count += len(values)
        self.inside += int(np.count_nonzero((deviation >= t.lower) & (deviation <= t.upper)))
        excess = np.maximum(deviation - t.upper, t.lower - deviation)
        worst = int(np.argmax(excess))
        if excess[worst] > self.worst_excess:  # strictly: the first of equal ones, as argmax over all takes
            self.worst_excess = float(excess[worst])
            self.worst = (float(deviation[worst]), [float(c) for c in points[keep][worst]])

    def verdict(self, bounds: dict | None, confidence: float) -> dict:
        """The summary's ``verdict``. Cloud points carry no area weight (as in ``verdict``'s ``area_weighted``:
        only samples drawn on faces do), so the share's interval has no samples."""
        t = self.tolerance
        if self.worst is None:
            return verdict(np.zeros(0), np.zeros(0, np.uint8), np.zeros((0, 3)), t, signed=self.signed,
                           on_surface=self.on_surface, bounds=bounds, confidence=confidence,
                           deflection=self.deflection)
        share = float(self.inside / self.count)
        certainty = outcome(t, signed=self.signed, bounds=bounds, sampled_out=self.worst_excess > self.deflection,
                            inside=0, count=0, confidence=confidence)
        return {
            **certainty,
            "pass": bool(share >= t.min_share),
            "share_in_tolerance": share,
            "worst_deviation": self.worst[0],
            "worst_location": self.worst[1],
            "lower": t.lower,
            "upper": t.upper,
            "min_share": t.min_share,
        }
