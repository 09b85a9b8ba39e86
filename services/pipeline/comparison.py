"""A comparison loaded and sampled (:class:`Comparison`), what a process keeps between comparisons
(:class:`Caches`), and the rules that give every measured sample its status (:func:`_status`).

``Comparison.measure_points`` is the one dispatcher of the engine: the samples' figures and the picture's
colours both come from it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services import __version__
from services.distance.engine import BLOCK, DistanceResult, processing_order, sample_distances, surface_distances
from services.distance.index import DEFAULT_KEPT_BYTES, IndexCache
from services.presets import Preset
from services.results import ABOVE_UPPER_BOUND, BELOW_LOWER_BOUND, KEPT, NO_PARTNER_IN_CONE, ROLE_DIRECTION
from services.surface.load import DEFAULT_CACHE_BYTES, Surface, SurfaceCache
from services.surface.normals import vertex_normals
from services.surface.sampling import Samples


@dataclass
class Caches:
    """What a process keeps between comparisons: loaded surfaces and built indexes (a QA line's nominal
    is parsed, checked and indexed once). Whoever runs comparisons owns one: a CLI run makes its own, a
    worker's runtime one for the process; a comparison without one keeps nothing."""

    surfaces: SurfaceCache = field(default_factory=lambda: SurfaceCache(DEFAULT_CACHE_BYTES))
    indexes: IndexCache = field(default_factory=lambda: IndexCache(DEFAULT_KEPT_BYTES))


Part = tuple[str, int, int]
"""(direction, start, stop): rows ``start:stop`` of a direction's samples in the engine's processing order."""


@dataclass
class Comparison:
    """A comparison loaded and sampled: everything that measuring any part of it needs.

    Attributes
    ----------
    preset : Preset
    surfaces : {"reference", "actual"} -> Surface
    samples : role -> Samples, for every role that is measured from (or, in samples mode, to)
    directions : the directions measured, "actual_to_reference" first
    scale : {"diagonal", "of"}, the length relative figures are divided by
    warnings : list of str, for the summary
    caches : Caches, where the engine's indexes are kept
    alignment : the summary's ``alignment`` block (``surfaces["actual"]`` is already in the reference frame)
    units : the summary's ``units`` block (``surfaces["actual"]`` is already in the reference's unit)
    """

    preset: Preset
    surfaces: dict[str, Surface]
    samples: dict[str, Samples]
    directions: list[str]
    scale: dict
    warnings: list[str]
    caches: Caches = field(default_factory=Caches, repr=False)
    alignment: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    _orders: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def fingerprint(self) -> str:
        """Hex digest naming exactly what is measured: input bytes, resolved preset, engine version.

        Two processes that load the same job compute the same fingerprint, and then the same samples and
        the same per-sample results bit for bit, so parts measured by different workers fit together.
        """
        digest = hashlib.sha256(__version__.encode())
        for role in ("reference", "actual"):
            digest.update(str(self.surfaces[role].report.get("sha256")).encode())
        digest.update(json.dumps(self.preset.model_dump(mode="json"), sort_keys=True).encode())
        return digest.hexdigest()

    def order(self, direction: str) -> np.ndarray:
        """The engine's processing order of the direction's samples (computed once)."""
        if direction not in self._orders:
            self._orders[direction] = processing_order(self.samples[_roles(direction)[0]].points)
        return self._orders[direction]

    def parts(self, size: int) -> list[Part]:
        """Every direction cut into parts of ``size`` rows of its processing order (a multiple of ``BLOCK``)."""
        if size <= 0 or size % BLOCK:
            raise ValueError(f"part size must be a positive multiple of {BLOCK}, got {size}")
        out = []
        for name in self.directions:
            n = len(self.samples[_roles(name)[0]])
            out += [(name, start, min(start + size, n)) for start in range(0, max(n, 1), size)]
        return out

    def measure(self, part: Part, progress: Callable[[float], None] | None = None) -> DistanceResult:
        """Distances of one part's samples, row ``i`` for the sample at ``order(direction)[start + i]``."""
        name, start, stop = part
        return self._distances(name, self.order(name)[start:stop], progress)

    def measure_whole(self, direction: str, progress: Callable[[float], None] | None = None) -> DistanceResult:
        """Distances of all of a direction's samples, in sample order: its parts, placed, bit for bit."""
        return self._distances(direction, None, progress)

    def near_without_cone(self, direction: str, missing: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the ``missing`` samples (no partner in the cone within the upper bound) have some
        point of the target within the bound outside their cone: the cone, not the bound, excluded those.

        The same bounded search without the cone, on those samples only: fast, since the bound prunes it (an
        unbounded cone search, to find whether the cone meets the target at all, can visit most of the tree
        for every sample whose cone misses). The kept samples' results are those of the first search, untouched.
        """
        order = self.order(direction)
        rows = order[missing[order]]  # a subsequence of the processing order: measured in the order given
        found = np.zeros(len(missing), dtype=bool)
        if len(rows):
            found[rows] = ~np.isnan(self._distances(direction, rows, None, cone=False).distance)
        return found

    def _distances(self, direction: str, rows: np.ndarray | None, progress, cone: bool = True) -> DistanceResult:
        """The engine on the samples ``rows`` (in processing order), or on all (None; the engine orders them);
        without the preset's cone when ``cone`` is False."""
        queries = self.samples[_roles(direction)[0]]
        points = queries.points if rows is None else queries.points[rows]
        normals = queries.normals if rows is None else queries.normals[rows]
        return self.measure_points(direction, points, normals, ordered=rows is not None, progress=progress,
                                   cone=cone)

    def measure_points(self, direction: str, points: np.ndarray, normals: np.ndarray | None, *,
                       ordered: bool = False, progress=None, cone: bool = True) -> DistanceResult:
        """Distances of any points of the direction's source as the preset measures its samples (without
        its cone when ``cone`` is False).

        The one dispatcher of the engine: the samples' figures and the picture's colours both come
        from here, so the picture colours what the numbers measured, in every mode.
        """
        source, target = _roles(direction)
        d = self.preset.distance
        cone_angle = d.cone_angle if cone else None
        _, upper = d.absolute_bounds(self.scale["diagonal"])
        common = dict(signed=d.signed, cone_angle=cone_angle, max_distance=upper, progress=progress,
                      query_normals=None if cone_angle is None else normals, index=self.caches.indexes)
        surface = self.surfaces[target]
        if d.mode == "surface" and surface.faces is not None:
            return surface_distances(points, surface.vertices, surface.faces, ordered=ordered, **common)
        partners = self.samples.get(target) if d.mode == "samples" else None
        if partners is None:  # a cloud: its points are its samples (clouds always have normals, NaN or not)
            normals = surface.point_normals
            if normals is None:
                raise ValueError(f"{surface.path}: a point cloud without its normals array")
            partners = Samples(surface.vertices, normals, np.full(len(surface.vertices), -1), 0)
        return sample_distances(points, partners.points, metric=d.metric, target_normals=partners.normals, **common)

    def vertex_distances(self, role: str) -> np.ndarray:
        """(V,) distance of each vertex of ``role``'s surface, measured as its samples are; NaN where the
        samples' rules (bounds, cone) would exclude it. The picture colours vertices by these."""
        direction = ROLE_DIRECTION[role]
        surface = self.surfaces[role]
        normals = None
        if self.preset.distance.cone_angle is not None:
            normals = surface.point_normals if surface.faces is None else vertex_normals(surface.vertices,
                                                                                         surface.faces)
        distance = np.array(self.measure_points(direction, surface.vertices, normals).distance, dtype=float)
        lower, upper = self.preset.distance.absolute_bounds(self.scale["diagonal"])
        cone = self.preset.distance.cone_angle is not None
        unattributed = np.zeros(len(distance), dtype=bool)  # which rule excluded a vertex: not needed here
        distance[_status(distance, lower, upper, cone, unattributed) != KEPT] = np.nan
        return distance

    def empty_results(self) -> dict[str, DistanceResult]:
        """Result arrays for every direction, to :meth:`place` the parts in."""
        out = {}
        for name in self.directions:
            n = len(self.samples[_roles(name)[0]])
            out[name] = DistanceResult(np.full(n, np.nan), np.full((n, 3), np.nan), np.full(n, -1, np.int64))
        return out

    def place(self, results: dict[str, DistanceResult], part: Part, piece: DistanceResult) -> None:
        """Write one measured part into ``results`` at its samples' positions."""
        name, start, stop = part
        if len(piece.distance) != stop - start:
            raise ValueError(f"part {part} has {len(piece.distance)} rows, expected {stop - start}")
        rows = self.order(name)[start:stop]
        whole = results[name]
        whole.distance[rows], whole.closest[rows], whole.index[rows] = piece.distance, piece.closest, piece.index


Measure = Callable[[Comparison, Callable[[float], None]], dict[str, DistanceResult]]


def measure_here(comparison: Comparison, progress: Callable[[float], None]) -> dict[str, DistanceResult]:
    """Measure every direction in this process, whole."""
    names = comparison.directions

    def overall(i: int) -> Callable[[float], None]:
        return lambda fraction: progress((i + fraction) / len(names))

    return {name: comparison.measure_whole(name, overall(i)) for i, name in enumerate(names)}


def _roles(direction: str) -> tuple[str, str]:
    """(source, target) roles of a direction: samples of the source are measured against the target."""
    source, _, target = direction.partition("_to_")
    return source, target


def _status(distance: np.ndarray, lower: float | None, upper: float | None, cone: bool,
            near_without_cone: np.ndarray | None = None) -> np.ndarray:
    """Per-sample status: ``KEPT``, or the rule that excluded the sample (``services.results``).

    The engine returns NaN where it found no partner within its search. Without a cone only the upper bound
    can cause that; with a cone and no bound only the cone. With both, the bound excluded a sample that has no
    point of the target at all within it (whatever the cone), the cone one that has such points, all outside
    its cone: ``near_without_cone`` ((N,) bool, :meth:`Comparison.near_without_cone`) says which. Bounds are
    inclusive: ``|d| == lower`` and ``|d| == upper`` are kept.
    """
    status = np.full(len(distance), KEPT, dtype=np.uint8)
    magnitude = np.abs(distance)
    missing = np.isnan(distance)
    if missing.any():
        if cone and upper is not None:
            if near_without_cone is None:
                raise ValueError("with a cone and an upper bound, near_without_cone says which rule excluded a sample")
            status[missing] = np.where(near_without_cone[missing], NO_PARTNER_IN_CONE, ABOVE_UPPER_BOUND)
        elif cone or upper is not None:
            status[missing] = NO_PARTNER_IN_CONE if cone else ABOVE_UPPER_BOUND
        else:  # a loaded target always has a face or a point: the engine must have found a partner
            raise RuntimeError(f"no partner for {int(missing.sum()):,} samples although no rule restricts the search")
    if upper is not None:
        status[~missing & (magnitude > upper)] = ABOVE_UPPER_BOUND
    if lower is not None:
        status[~missing & (magnitude < lower)] = BELOW_LOWER_BOUND
    return status
