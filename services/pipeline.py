"""One comparison, start to finish: load, sample, measure, summarise, export.

This is the single code path for a comparison: the CLI calls it with a local folder and a progress
bar, the worker with a temporary folder that it then uploads. Nothing here knows which one it is.
"""

from __future__ import annotations

import hashlib
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services import __version__
from services.alignment.align import align
from services.boundaries import on_surface_tolerance
from services.certify import direction_bounds, hausdorff_bounds, plain_reason, widened
from services.distance.engine import (
    BLOCK,
    DistanceResult,
    processing_order,
    sample_distances,
    surface_distances,
    warm_up,
)
from services.distance.index import DEFAULT_KEPT_BYTES, IndexCache
from services.distance.intersections import self_intersections
from services.distance.intersections import warm_up as warm_up_intersections
from services.errors import MeshError
from services.limits import Limits, check_comparison
from services.limits import current as current_limits
from services.presets import Preset, Tolerance
from services.results import (
    ABOVE_UPPER_BOUND,
    BELOW_LOWER_BOUND,
    DIRECTIONS,
    KEPT,
    NO_PARTNER_IN_CONE,
    ROLE_DIRECTION,
    DirectionResult,
)
from services.stages import Progress, no_progress
from services.stats import (
    direction_statistics,
    pose_robustness,
    pose_shift,
    region_statistics,
    relative,
    symmetric_statistics,
    verdict,
)
from services.surface.cad import Tessellation, band_deflection
from services.surface.load import DEFAULT_CACHE_BYTES, Surface, SurfaceCache, load_surface
from services.surface.normals import vertex_normals
from services.surface.repair import triangle_areas
from services.surface.sampling import Samples, planned_count, sample_surface
from services.surface.units import convert_units

POSE_SIGMA = 2.0  # standard deviations the pose is moved by for the verdict's pose_robust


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


def prepare(reference: str | Path, actual: str | Path, preset: Preset, progress: Progress | None = None, *,
            max_bytes: int | None = None, max_elements: int | None = None,
            timings: dict[str, float] | None = None, caches: Caches | None = None,
            limits: Limits | None = None) -> Comparison:
    """Load both inputs, align the actual into the reference frame (``preset.alignment``, between the stages
    "loading" and "sampling"; ``timings["alignment"]`` unless the mode is none) and sample them; see
    :func:`run_comparison`.

    Before any sample is drawn, the sample counts (``sampling.density`` times the area) and the job's
    memory estimate meet ``limits`` (default: :func:`services.limits.current`), refused as
    :class:`services.limits.OverLimit`.
    """
    report = progress or no_progress
    timings = {} if timings is None else timings
    caches = Caches() if caches is None else caches
    clock = time.perf_counter()
    report("loading", 0.0)
    names = ["actual_to_reference"] + (["reference_to_actual"] if preset.directions == "both" else [])
    plan = {name: _roles(name) for name in names}
    targets = {target for _, target in plan.values()}
    surfaces: dict[str, Surface] = {}
    aligning = preset.alignment.mode != "none"

    def index_in_background(role: str) -> None:
        surface = surfaces[role]
        if role in targets and preset.distance.mode == "surface" and surface.faces is not None:
            # the target's index is built in a thread while the other input loads and the samples are drawn
            caches.indexes.build_in_background(surface.vertices, surface.faces, signed=preset.distance.signed)

    for role, path in (("reference", reference), ("actual", actual)):
        surfaces[role] = load_surface(path, max_bytes=max_bytes, max_elements=max_elements, cache=caches.surfaces,
                                      tessellation=tessellation(preset))
        if role == "reference":  # the actual's index is built once it is in the reference's unit and frame
            index_in_background(role)
    surfaces, units, unit_warnings = convert_units(surfaces, preset.units.reference, preset.units.actual)
    if not aligning:
        index_in_background("actual")
    timings["loading"] = time.perf_counter() - clock
    report("loading", 1.0)
    _check_normals_available(surfaces, preset, sources={s for s, _ in plan.values()}, targets=targets)
    clock = time.perf_counter()
    if aligning:
        report("alignment", 0.0)
    surfaces["actual"], alignment = align(surfaces["reference"], surfaces["actual"], preset.alignment,
                                          index=caches.indexes, seed=preset.sampling.seed)
    if aligning:
        timings["alignment"] = time.perf_counter() - clock
        report("alignment", 1.0)
        index_in_background("actual")
    warnings = unit_warnings + _input_warnings(surfaces)
    clock = time.perf_counter()
    report("sampling", 0.0)
    needed = {source for source, _ in plan.values()}
    if preset.distance.mode == "samples":
        needed |= {target for _, target in plan.values()}
    s = preset.sampling
    counts = {role: planned_count(surfaces[role], s.count, s.density) for role in sorted(needed)}
    faces = sum(len(surface.faces) for surface in surfaces.values() if surface.faces is not None)
    vertices = sum(len(surfaces[role].vertices) for role in needed) if s.include_vertices else 0
    check_comparison(preset, counts, faces, vertices, current_limits() if limits is None else limits)
    samples: dict[str, Samples] = {}
    for i, role in enumerate(sorted(needed)):
        samples[role] = sample_surface(
            surfaces[role], count=s.count, density=s.density, seed=s.seed, include_vertices=s.include_vertices
        )
        report("sampling", (i + 1) / len(needed))
    timings["sampling"] = time.perf_counter() - clock
    report("sampling", 1.0)
    if preset.distance.signed:  # signs come from the targets: where one intersects itself, they are ambiguous
        clock = time.perf_counter()  # includes waiting for the target's index, which the distances then have
        for role in sorted(targets):
            target_faces = surfaces[role].faces
            if target_faces is not None:
                found = self_intersections(surfaces[role].vertices, target_faces, index=caches.indexes)
                surfaces[role].report["self_intersections"] = found.report()
                warnings += [found.warning(role)] if found.count else []
        timings["self_intersections"] = time.perf_counter() - clock
    for _, target in plan.values():
        if preset.distance.mode == "surface" and surfaces[target].is_point_cloud:
            warnings.append(f"{surfaces[target].path} is a point cloud: distances to it are to its nearest point, "
                            "not to a surface")
    return Comparison(preset, surfaces, samples, names, _scale(surfaces, preset), warnings, caches, alignment,
                      units)


def run_comparison(
    reference: str | Path,
    actual: str | Path,
    preset: Preset,
    out_dir: str | Path,
    progress: Progress | None = None,
    *,
    max_bytes: int | None = None,
    max_elements: int | None = None,
    measure: Measure = measure_here,
    on_artifact: Callable[[Path], None] | None = None,
    caches: Caches | None = None,
    limits: Limits | None = None,
    labels: dict[str, str] | None = None,
) -> dict:
    """Compare ``actual`` against ``reference`` as ``preset`` says and write the results to ``out_dir``.

    Writes ``summary.json`` and, per direction unless ``preset.export.samples`` is off,
    ``samples_<direction>.npz`` (points, normals, distance, closest, index, face, status), and the
    preset's exports. Returns the summary dict (the same as the JSON).

    Parameters
    ----------
    reference, actual : path
        Input files (meshes; ``actual`` may be a point cloud).
    preset : Preset
        A resolved preset (``services.presets.resolve``).
    out_dir : path
        Created if missing; files in it with the names above are overwritten.
    progress : callable(stage, fraction), optional
        Called with the stage names of ``COMPARISON_STAGES`` and a fraction in [0, 1] of that stage.
    max_bytes, max_elements : int, optional
        Refuse inputs over these sizes (``MeshError``).
    limits : services.limits.Limits, optional
        Work-size limits the sample counts and the memory estimate must keep, checked before sampling
        (``OverLimit``); default: the ``ABSTAND_MAX_*`` environment.
    measure : callable(comparison, progress) -> {direction: DistanceResult}
        Who measures the parts: this process (default), or the job service's workers together.
    on_artifact : callable(path), optional
        Called with each artifact file as soon as it is complete and will not change (all but
        ``summary.json``): the job service uploads the per-sample arrays while the exports are drawn.
    caches : Caches, optional
        Loaded surfaces and built indexes kept from earlier comparisons, and for later ones; default:
        new ones for this comparison alone.
    labels : dict, optional
        A job's labels (part number, serial), printed in the report's header.
    """
    report = progress or no_progress
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    started = time.perf_counter()
    # A first run compiles before its first stage, so that the time is timings["compile"] alone; later
    # runs load the kernels from numba's cache while the inputs load (the index is built in a thread).
    # a fit queries the engine before the comparison does: its kernels are loaded first, outside its timing
    if "report" in preset.export.formats:  # its PDF writer takes seconds to import: meanwhile, compare
        from services.picture.report.pdf import import_in_background

        import_in_background()
    compile_first = kernels_compiled() is False or preset.alignment.mode in ("best_fit", "reference_points")
    if compile_first:
        timings["compile"] = _warm_up(preset)
    comparison = prepare(reference, actual, preset, report, max_bytes=max_bytes, max_elements=max_elements,
                         timings=timings, caches=caches, limits=limits)
    if not compile_first:
        timings["compile"] = _warm_up(preset)
    clock = time.perf_counter()
    report("distances", 0.0)
    measured = measure(comparison, lambda fraction: report("distances", fraction))
    lower, upper = preset.distance.absolute_bounds(comparison.scale["diagonal"])
    results: dict[str, DirectionResult] = {}
    cone = preset.distance.cone_angle is not None
    for name in comparison.directions:
        source = comparison.samples[_roles(name)[0]]
        missing = np.isnan(measured[name].distance)
        near = (comparison.near_without_cone(name, missing) if cone and upper is not None and missing.any()
                else None)
        status = _status(measured[name].distance, lower, upper, cone, near)
        results[name] = DirectionResult(name, source, measured[name], status)
    timings["distances"] = time.perf_counter() - clock
    report("distances", 1.0)
    clock = time.perf_counter()
    bounds = {name: _bounds(comparison, results[name]) for name in comparison.directions}
    timings["certify"] = time.perf_counter() - clock

    clock = time.perf_counter()
    report("statistics", 0.0)
    summary = _summarise(results, comparison.surfaces, comparison.samples, preset, comparison.scale,
                         comparison.warnings, bounds, comparison.alignment)
    summary["alignment"] = comparison.alignment
    summary["units"] = comparison.units
    timings["statistics"] = time.perf_counter() - clock
    report("statistics", 1.0)

    done = on_artifact or (lambda path: None)
    artifacts = []
    if preset.export.samples:
        for result in results.values():
            artifacts.append(_write_samples(out_dir, result))
            done(out_dir / artifacts[-1]["name"])
    if preset.export.formats:
        from services.picture.export import write_exports  # imported when needed: matplotlib is slow to import

        clock = time.perf_counter()
        report("exporting", 0.0)
        surfaces = comparison.surfaces
        artifacts += write_exports(out_dir, summary, preset, surfaces["reference"], surfaces["actual"], results,
                                   comparison.vertex_distances, on_artifact=done, labels=labels)
        timings["exporting"] = time.perf_counter() - clock
        report("exporting", 1.0)
    timings["total"] = time.perf_counter() - started
    summary["timings"] = {key: round(value, 6) for key, value in timings.items()}
    summary["artifacts"] = artifacts + [{"name": "summary.json", "content_type": "application/json"}]
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


def _warm_up(preset: Preset) -> float:
    """Compile (or load from numba's cache) every kernel the run calls; returns the seconds it took."""
    clock = time.perf_counter()
    warm_up_kernels(signed=preset.distance.signed, pictures="png" in preset.export.formats)
    return time.perf_counter() - clock


def warm_up_kernels(*, signed: bool = True, pictures: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels a run calls: distances, sampling, the best fit's,
    certified bounds, and with ``signed`` the self-intersection check of a signed run's target, with ``pictures``
    the preview's rasteriser. A worker calls it with every part before it forks its pool children."""
    from services.alignment.kernels import warm_up as warm_up_alignment
    from services.certify import warm_up as warm_up_certify
    from services.surface.repair_kernels import warm_up as warm_up_repair
    from services.surface.sampling import warm_up as warm_up_sampling

    warm_up_repair()
    warm_up()
    warm_up_alignment()
    warm_up_sampling()
    warm_up_certify()
    if signed:
        warm_up_intersections()
    if pictures:
        from services.picture.raster import warm_up as warm_up_raster

        warm_up_raster()


def kernels_compiled() -> bool | None:
    """Whether numba's cache holds the distance engine's kernels (None: numba's cache cannot be read).

    Looks at the index files numba reads before it compiles; an index is stale after its source file
    changes (an edit, an upgrade). A module counts as compiled when any of its cached kernels has an entry:
    kernels only ever called from other kernels (or only for point clouds) never get one of their own.
    This reads numba internals, hence the guard.
    """
    try:
        from numba.core.caching import FunctionCache
        from numba.core.registry import CPUDispatcher

        from services.distance import bvh, morton, pseudonormals, triangle
        from services.surface import sampling

        for module in (bvh, morton, pseudonormals, sampling, triangle):
            kernels = [kernel for kernel in vars(module).values() if isinstance(kernel, CPUDispatcher)]
            caches = [cache for cache in (getattr(kernel, "_cache", None) for kernel in kernels)
                      if isinstance(cache, FunctionCache)]
            if caches and not any(cache._cache_file._load_index() for cache in caches):
                return False
        return True
    except Exception:  # noqa: BLE001 - an unknown numba: say nothing rather than something wrong
        return None


def tessellation(preset: Preset) -> Tessellation:
    """How a CAD input is meshed under ``preset``: ``cad.deflection``, else a tenth of the tolerance band's
    narrower side (``services.surface.cad.band_deflection``), else from the part's size."""
    c = preset.cad
    if c.deflection is not None:
        return Tessellation(c.deflection, c.angular_deflection, "cad.deflection")
    if preset.tolerance is not None:
        band = band_deflection(preset.tolerance.lower, preset.tolerance.upper)
        return Tessellation(band, c.angular_deflection, "tolerance")
    return Tessellation(None, c.angular_deflection, "size")


def deflection(surfaces: dict[str, Surface]) -> float:
    """How far the distances may be from those to and from the CAD surfaces: the sum of the inputs'
    tessellation deflections (0 without a CAD input)."""
    return float(sum(s.report.get("cad", {}).get("deflection", 0.0) for s in surfaces.values()))


def _roles(direction: str) -> tuple[str, str]:
    """(source, target) roles of a direction: samples of the source are measured against the target."""
    source, _, target = direction.partition("_to_")
    return source, target


def _scale(surfaces: dict[str, Surface], preset: Preset) -> dict:
    """The length that relative figures are divided by.

    The reference's bbox diagonal for the asymmetric scenario (as Metro reports); the diagonal of both
    inputs' joint bbox for the symmetric one, so that swapping the inputs changes nothing.
    """
    if preset.scenario == "symmetric":
        points = np.vstack([s.vertices for s in surfaces.values()])
        of = "both inputs"
    else:
        points, of = surfaces["reference"].vertices, "reference"
    return {"diagonal": float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))), "of": of}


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


def _check_normals_available(surfaces: dict[str, Surface], preset: Preset, sources: set[str],
                             targets: set[str]) -> None:
    """Refuse a point cloud without normals (too few points to estimate them) where the preset uses them:
    a cone needs the normals of the points it measures from, a signed distance those of the cloud it is
    measured to."""
    for role, surface in surfaces.items():
        if not surface.is_point_cloud or surface.report["normals"] != "none":
            continue
        uses = []
        if preset.distance.cone_angle is not None and role in sources:
            uses.append("a cone (distance.cone_angle)")
        if preset.distance.signed and role in targets:
            uses.append("signed distances to it (distance.signed)")
        if uses:
            raise MeshError(surface.path, f"{len(surface.vertices)} points are too few to estimate normals, which "
                            f"{' and '.join(uses)} need; give normals in the file")


def _input_warnings(surfaces: dict[str, Surface]) -> list[str]:
    return [f"{role}: {text}" for role, s in surfaces.items() for text in s.report.get("warnings", [])]


def _bounds(comparison: Comparison, r: DirectionResult) -> dict:
    """The direction's ``bounds`` (``services.certify``): the engine measures the extra points as the samples."""
    source, target = _roles(r.name)

    def measure(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        found = comparison.measure_points(r.name, points, None)
        return found.distance, found.index

    p = comparison.preset
    found = direction_bounds(comparison.surfaces[source], comparison.surfaces[target], r.samples, r.result.distance,
                             r.status, measure, signed=p.distance.signed, diagonal=comparison.scale["diagonal"],
                             reason=plain_reason(p.distance), certify=p.statistics.certify,
                             epsilon=p.statistics.certify_epsilon,
                             band=p.tolerance if r.name == "actual_to_reference" else None)
    # distances are exact to the facets: to a CAD surface, within its tessellation's deflection
    return widened(found, deflection(comparison.surfaces))


def _pose_robust(r: DirectionResult, surfaces: dict[str, Surface], tolerance: Tolerance, signed: bool,
                 alignment: dict, nominal: dict, options: dict) -> dict | None:
    """The verdict's ``pose_robust``: whether its outcome holds with the pose moved by ``POSE_SIGMA`` standard
    deviations along its weakest direction (``services.stats.pose_robustness``); None without an uncertainty."""
    spread = alignment.get("uncertainty")
    if not spread or "covariance" not in spread:
        return None
    actual, reference = surfaces["actual"], surfaces["reference"]
    # the actual's surface lies in the convex hull of its vertices: the farthest vertex is its farthest point
    radius = float(np.sqrt(((actual.vertices - np.asarray(spread["centre"])) ** 2).sum(axis=1).max()))
    shift = pose_shift(spread["covariance"], radius, POSE_SIGMA)
    closed = reference.faces is not None and bool(reference.report.get("watertight")) and bool(
        reference.report.get("consistently_oriented"))
    return pose_robustness(r.result.distance, r.status, r.samples.points, tolerance, signed=signed, shift=shift,
                           sigma=POSE_SIGMA, lipschitz=closed or not signed, nominal=nominal["outcome"], **options)


def _summarise(results, surfaces, samples, preset: Preset, scale: dict, warnings: list[str],
               bounds: dict | None = None, alignment: dict | None = None) -> dict:
    # |d| up to this is on the surface (services.boundaries): in the signed shares, the histogram, the verdict
    scale = {**scale, "on_surface": on_surface_tolerance(scale["diagonal"])}
    directions = {}
    for name, r in results.items():
        stats = direction_statistics(
            r.result.distance,
            r.status,
            signed=preset.distance.signed,
            percentiles=preset.statistics.percentiles,
            histogram_settings=preset.histogram,
            on_surface=scale["on_surface"],
        )
        stats["relative"] = relative(stats, scale["diagonal"])
        if bounds is not None:
            stats["bounds"] = bounds[name]
        directions[name] = stats
    summary: dict = {
        "abstand": __version__,
        "scenario": preset.scenario,
        "sign_convention": "positive outside the target surface (along its outward normals), negative inside",
        "directions": directions,
        "scale": scale,
    }
    if len(directions) == 2:
        symmetric = symmetric_statistics(*(directions[name] for name in DIRECTIONS))
        summary["symmetric"] = symmetric
        summary["hausdorff"] = symmetric["max"]
        summary["relative"] = relative(symmetric, scale["diagonal"])
        if bounds is not None:
            summary["hausdorff_bounds"] = hausdorff_bounds(*(bounds[name] for name in DIRECTIONS))
    if preset.tolerance is not None:
        r = results["actual_to_reference"]
        options = dict(on_surface=scale["on_surface"], bounds=None if bounds is None else bounds[r.name],
                       area_weighted=r.samples.face >= 0, confidence=preset.statistics.confidence,
                       deflection=deflection(surfaces))
        summary["verdict"] = verdict(r.result.distance, r.status, r.samples.points, preset.tolerance,
                                     signed=preset.distance.signed, **options)
        if alignment is not None and alignment.get("mode", "none") != "none":
            summary["verdict"]["pose_robust"] = _pose_robust(r, surfaces, preset.tolerance, preset.distance.signed,
                                                             alignment, summary["verdict"], options)
    summary["regions"] = _regions(results, surfaces, preset, scale, summary.get("verdict"))
    # "name": the file as its user knows it (the service names its local copies after the uploaded files)
    summary["inputs"] = {role: dict(s.report, name=Path(s.path).name) for role, s in surfaces.items()}
    summary["samples"] = {
        name: {"source": _roles(name)[0], "requested": r.samples.requested, "actual": len(r.samples)}
        for name, r in results.items()
    }
    summary["preset"] = preset.model_dump(mode="json")
    summary["versions"] = _versions()
    summary["warnings"] = warnings
    return summary


def _regions(results: dict[str, DirectionResult], surfaces: dict[str, Surface], preset: Preset, scale: dict,
             whole: dict | None) -> list[dict] | None:
    """The summary's ``regions`` (``services.stats.region_statistics``), None without regions of the reference
    (or with ``regions: false``). A sample of actual_to_reference is in the region of its partner triangle
    (its closest point on the reference), one of reference_to_actual in that of the triangle it lies on."""
    reference = surfaces["reference"]
    if not preset.regions or reference.regions is None or reference.region_names is None or reference.faces is None:
        return None
    names = reference.region_names
    areas = np.bincount(reference.regions, weights=triangle_areas(reference.vertices, reference.faces),
                        minlength=len(names))
    region, distance, status = {}, {}, {}
    for name, r in results.items():
        triangle = r.result.index if name == "actual_to_reference" else r.samples.face
        if name == "actual_to_reference" and preset.distance.mode != "surface":
            triangle = np.full(len(r.status), -1)  # partners are samples, not triangles: no region to name
        region[name] = np.where(triangle >= 0, reference.regions[np.maximum(triangle, 0)], -1)
        distance[name], status[name] = r.result.distance, r.status
    return region_statistics(names, areas, region, distance, status, signed=preset.distance.signed,
                             tolerance=preset.tolerance, on_surface=scale["on_surface"],
                             deflection=deflection(surfaces),
                             confidence=preset.statistics.confidence, whole=whole)


def _write_samples(out_dir: Path, r: DirectionResult) -> dict:
    path = out_dir / f"samples_{r.name}.npz"
    np.savez(
        path,
        points=r.samples.points,
        normals=r.samples.normals.astype(np.float32),
        face=r.samples.face,
        distance=r.result.distance,
        closest=r.result.closest,
        index=r.result.index,
        status=r.status,
    )
    return {"name": path.name, "size": path.stat().st_size, "content_type": "application/octet-stream"}


def _versions() -> dict:
    import numba
    import scipy
    import trimesh

    return {
        "abstand": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "trimesh": trimesh.__version__,
        "numba": numba.__version__,
    }
