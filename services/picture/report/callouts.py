"""Callouts: the worst deviations (one per spot) and the named reference points, and where their labels go.

The worst callouts are chosen greedily: the counted sample of largest ``|distance|`` over every direction,
then the largest among those farther than ``radius`` from every callout chosen so far, and so on. So two
callouts never mark the same spot, and every counted sample worse than the k-th callout lies within
``radius`` of one of the first k - 1 (the property ``tests/picture/test_report.py`` checks on the npz).

Labels are placed by trying candidate boxes around each anchor, nearest first (eight directions on rings
of growing radius), and taking the first that overlaps no label placed before it and no part of the
silhouette; failing that, the free one overlapping the silhouette least. A label never overlaps another.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from services.results import DirectionResult

# Unit directions of the candidate offsets, in the order tried: the four diagonals first (a leader line
# off to the side reads best), then the four sides. Image coordinates: x right, y down.
DIRECTIONS = ((1, -1), (-1, -1), (1, 1), (-1, 1), (1, 0), (-1, 0), (0, -1), (0, 1))
RINGS = (1.0, 2.0, 3.5, 5.0, 7.0, 9.5, 12.5, 16.0)  # multiples of the gap


@dataclass(frozen=True)
class Callout:
    """One label's anchor and value.

    Attributes
    ----------
    number : 1-based, as printed on the label and in the table
    kind : "worst" or "reference_point"
    name : the reference point's name, or "worst <k>"
    direction : the direction whose sample carries the value
    sample : index of that sample in ``samples_<direction>.npz``
    point, normal : (3,) the sample's position (reference frame, units of the inputs) and unit normal
    value : the sample's distance (signed when the preset's distances are)
    offset : for a reference point, its distance to the sample (0 for a worst callout)
    """

    number: int
    kind: str
    name: str
    direction: str
    sample: int
    point: tuple[float, float, float]
    normal: tuple[float, float, float] | None  # None: the sample has none (a streamed or bare cloud)
    value: float
    offset: float = 0.0

    @property
    def text(self) -> str:
        """The label: its number and signed value (four significant digits)."""
        return f"{self.number}  {format_value(self.value)}"

    def as_dict(self) -> dict:
        """As JSON holds it (lists for the triples), so a summary equals its file."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def format_value(value: float) -> str:
    """A callout's value as printed in every view and table: signed, four significant digits."""
    return f"{value:+.4g}"


def worst_callouts(results: dict[str, DirectionResult], count: int, radius: float) -> list[Callout]:
    """The ``count`` worst counted samples over all directions, none within ``radius`` of a worse one.

    Parameters
    ----------
    results : the comparison's directions
    count : how many at most (fewer when every counted sample is within ``radius`` of a chosen one)
    radius : float, in the inputs' units
    """
    names: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    points: list[np.ndarray] = []
    normals: list[np.ndarray] = []
    values: list[np.ndarray] = []
    for r in results.values():
        kept = np.flatnonzero(r.kept)
        names.append(np.full(len(kept), len(names)))
        rows.append(kept)
        points.append(r.samples.points[kept])
        normals.append(r.samples.normals[kept])
        values.append(r.result.distance[kept])
    if not rows or not sum(len(k) for k in rows):
        return []
    which, row = np.concatenate(names), np.concatenate(rows)
    point, normal, value = np.concatenate(points), np.concatenate(normals), np.concatenate(values)
    badness = np.abs(value)
    free = np.ones(len(value), dtype=bool)
    direction_names = list(results)
    chosen: list[Callout] = []
    while len(chosen) < count and free.any():
        best = int(np.flatnonzero(free)[np.argmax(badness[free])])
        chosen.append(Callout(len(chosen) + 1, "worst", f"worst {len(chosen) + 1}", direction_names[which[best]],
                              int(row[best]), _triple(point[best]), _unit(normal[best]), float(value[best])))
        free &= np.einsum("ij,ij->i", point - point[best], point - point[best]) > radius * radius
    return chosen


def reference_point_callouts(results: dict[str, DirectionResult], points: list, first_number: int) -> list[Callout]:
    """One callout per named reference point: the value of the counted sample nearest its nominal position.

    ``points`` are the preset's ``alignment.reference_points`` (``name``, ``reference``).
    """
    out: list[Callout] = []
    candidates = [(name, r) for name, r in results.items() if r.kept.any()]
    if not candidates:
        return out
    for i, ref in enumerate(points):
        target = np.asarray(ref.reference, dtype=float)
        best = None
        for name, r in candidates:
            kept = np.flatnonzero(r.kept)
            gap = np.linalg.norm(r.samples.points[kept] - target, axis=1)
            k = int(np.argmin(gap))
            if best is None or gap[k] < best[0]:
                best = (float(gap[k]), name, int(kept[k]), r)
        assert best is not None
        offset, name, row, r = best
        out.append(Callout(first_number + i, "reference_point", ref.name, name, row, _triple(target),
                           _unit(r.samples.normals[row]), float(r.result.distance[row]), offset))
    return out


def _triple(v) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _unit(v) -> tuple[float, float, float] | None:
    return _triple(v) if np.all(np.isfinite(v)) else None


def overlaps(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    """Whether two boxes (x0, y0, x1, y1) share interior area (touching edges do not overlap)."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def place_labels(anchors: np.ndarray, sizes: np.ndarray, canvas: tuple[int, int],
                 blocked: np.ndarray | None = None, gap: float = 14.0) -> list[tuple[float, float, float, float]]:
    """Boxes for labels of ``sizes`` near their ``anchors``, pairwise without overlap, inside the canvas.

    Parameters
    ----------
    anchors : (N, 2) float, pixels (x right, y down)
    sizes : (N, 2) float, each label's width and height in pixels
    canvas : (width, height) in pixels
    blocked : (height, width) bool, optional
        The silhouette: pixels a label should not cover where it can avoid it.
    gap : the first ring's distance from the anchor to the box, pixels

    Returns
    -------
    list of (x0, y0, x1, y1), one per anchor in order. Labels are placed in order, so an earlier one
    (a worse deviation) gets the nearer place. A label with no free place on any ring goes below the
    canvas and every label placed before it (the caller makes the canvas that much taller).
    """
    width, height = canvas
    coverage = None
    if blocked is not None:  # summed-area table: a box's silhouette pixels in four look-ups
        coverage = np.zeros((blocked.shape[0] + 1, blocked.shape[1] + 1))
        coverage[1:, 1:] = np.cumsum(np.cumsum(blocked, axis=0), axis=1)
    placed: list[tuple[float, float, float, float]] = []
    for (ax, ay), (w, h) in zip(np.asarray(anchors, float), np.asarray(sizes, float), strict=True):
        best, best_cover = None, np.inf
        for box in _candidates(ax, ay, w, h, gap):
            if box[0] < 0 or box[1] < 0 or box[2] > width or box[3] > height:
                continue
            if any(overlaps(box, other) for other in placed):
                continue
            cover = _covered(coverage, box) if coverage is not None else 0.0
            if cover < best_cover:
                best, best_cover = box, cover
            if cover == 0:
                break
        if best is None:  # no free place on any ring: below the lowest label (the caller's canvas grows)
            bottom = max(max((b[3] for b in placed), default=0.0), height)
            x0 = min(max(ax - w / 2, 0.0), max(width - w, 0.0))
            best = (x0, bottom, x0 + w, bottom + h)
        placed.append(best)
    return placed


def _candidates(ax: float, ay: float, w: float, h: float, gap: float):
    for ring in RINGS:
        for dx, dy in DIRECTIONS:
            yield _candidate(ax, ay, w, h, dx * ring * gap, dy * ring * gap)


def _candidate(ax: float, ay: float, w: float, h: float, ox: float, oy: float) -> tuple[float, float, float, float]:
    """The box whose side or corner nearest the anchor sits at ``anchor + (ox, oy)``."""
    x = ax + ox
    y = ay + oy
    x0 = x if ox > 0 else x - w if ox < 0 else x - w / 2
    y0 = y if oy > 0 else y - h if oy < 0 else y - h / 2
    return (x0, y0, x0 + w, y0 + h)


def _covered(coverage: np.ndarray, box: tuple[float, float, float, float]) -> float:
    rows, cols = coverage.shape[0] - 1, coverage.shape[1] - 1
    x0, y0 = int(np.clip(np.floor(box[0]), 0, cols)), int(np.clip(np.floor(box[1]), 0, rows))
    x1, y1 = int(np.clip(np.ceil(box[2]), 0, cols)), int(np.clip(np.ceil(box[3]), 0, rows))
    return float(coverage[y1, x1] - coverage[y0, x1] - coverage[y1, x0] + coverage[y0, x0])
