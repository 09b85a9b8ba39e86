"""One comparison, start to finish: load, sample, measure, summarise, export.

This is the single code path for a comparison: the CLI calls it with a local folder and a progress
bar, the worker with a temporary folder that it then uploads. Nothing here knows which one it is.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import __version__
from .distance import DistanceResult, sample_distances, surface_distances, warm_up
from .load import Surface, load_surface
from .presets import Preset
from .results import (
    ABOVE_UPPER_BOUND,
    BELOW_LOWER_BOUND,
    DIRECTIONS,
    KEPT,
    NO_PARTNER_IN_CONE,
    DirectionResult,
)
from .sampling import Samples, sample_surface
from .stats import direction_statistics, relative, symmetric_statistics, verdict

Progress = Callable[[str, float], None]
STAGES = ("loading", "sampling", "distances", "statistics", "exporting")


def _no_progress(stage: str, fraction: float) -> None:
    pass


def run_comparison(
    reference: str | Path,
    actual: str | Path,
    preset: Preset,
    out_dir: str | Path,
    progress: Progress | None = None,
    *,
    max_bytes: int | None = None,
    max_elements: int | None = None,
) -> dict:
    """Compare ``actual`` against ``reference`` as ``preset`` says and write the results to ``out_dir``.

    Writes ``summary.json`` and, per direction, ``samples_<direction>.npz`` (points, normals, distance,
    closest, index, face, status). Returns the summary dict (the same as the JSON).

    Parameters
    ----------
    reference, actual : path
        Input files (meshes; ``actual`` may be a point cloud).
    preset : Preset
        A resolved preset (``services.presets.resolve``).
    out_dir : path
        Created if missing; files in it with the names above are overwritten.
    progress : callable(stage, fraction), optional
        Called with the stage names of ``STAGES`` and a fraction in [0, 1] of that stage.
    max_bytes, max_elements : int, optional
        Refuse inputs over these sizes (``MeshError``).
    """
    report = progress or _no_progress
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    started = time.perf_counter()

    def stage(name: str):
        timings[name] = time.perf_counter()
        report(name, 0.0)

    def done(name: str):
        timings[name] = time.perf_counter() - timings[name]
        report(name, 1.0)

    stage("loading")
    surfaces = {
        "reference": load_surface(reference, max_bytes=max_bytes, max_elements=max_elements),
        "actual": load_surface(actual, max_bytes=max_bytes, max_elements=max_elements),
    }
    done("loading")
    warnings = _input_warnings(surfaces)
    scale = _scale(surfaces, preset)

    names = ["actual_to_reference"] + (["reference_to_actual"] if preset.directions == "both" else [])
    plan = {name: _roles(name) for name in names}
    stage("sampling")
    needed = {source for source, _ in plan.values()}
    if preset.distance.mode == "samples":
        needed |= {target for _, target in plan.values()}
    samples: dict[str, Samples] = {}
    for i, role in enumerate(sorted(needed)):
        s = preset.sampling
        samples[role] = sample_surface(
            surfaces[role], count=s.count, density=s.density, seed=s.seed, include_vertices=s.include_vertices
        )
        report("sampling", (i + 1) / len(needed))
    done("sampling")

    compile_started = time.perf_counter()
    warm_up()
    timings["compile"] = time.perf_counter() - compile_started
    stage("distances")
    lower, upper = preset.distance.absolute_bounds(scale["diagonal"])
    results: dict[str, DirectionResult] = {}
    for i, name in enumerate(names):
        source, target = plan[name]

        def direction_progress(fraction: float, i: int = i) -> None:
            report("distances", (i + fraction) / len(names))

        measured, fallback = _measure(samples[source], surfaces[target], samples.get(target), preset, upper,
                                      direction_progress)
        if fallback:
            warnings.append(fallback)
        status = _status(measured.distance, lower, upper, preset.distance.cone_angle is not None)
        results[name] = DirectionResult(name, samples[source], measured, status)
    done("distances")

    stage("statistics")
    summary = _summarise(results, surfaces, samples, preset, scale, warnings)
    done("statistics")

    artifacts = [_write_samples(out_dir, result) for result in results.values()]
    if preset.export.formats:
        from .export import write_exports  # imported when needed: matplotlib is slow to import

        stage("exporting")
        artifacts += write_exports(out_dir, summary, preset, surfaces["reference"], surfaces["actual"], results)
        done("exporting")
    timings["total"] = time.perf_counter() - started
    summary["timings"] = {key: round(value, 6) for key, value in timings.items()}
    summary["artifacts"] = artifacts + [{"name": "summary.json", "content_type": "application/json"}]
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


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


def _measure(
    queries: Samples,
    target: Surface,
    target_samples: Samples | None,
    preset: Preset,
    upper: float | None,
    progress: Callable[[float], None],
) -> tuple[DistanceResult, str | None]:
    """Distances of ``queries`` to ``target`` by the preset's mode; a point-cloud target uses its points."""
    d = preset.distance
    common = dict(
        signed=d.signed, query_normals=queries.normals, cone_angle=d.cone_angle, max_distance=upper, progress=progress
    )
    if d.mode == "surface" and not target.is_point_cloud:
        return surface_distances(queries.points, target.vertices, target.faces, **common), None
    fallback = None
    if target_samples is None or d.mode == "surface":
        target_samples = Samples(target.vertices, target.point_normals, np.full(len(target.vertices), -1), 0)
        if d.mode == "surface":
            fallback = f"{target.path} is a point cloud: distances to it are to its nearest point, not to a surface"
    result = sample_distances(
        queries.points, target_samples.points, metric=d.metric, target_normals=target_samples.normals, **common
    )
    return result, fallback


def _status(distance: np.ndarray, lower: float | None, upper: float | None, cone: bool) -> np.ndarray:
    """Per-sample status: why a sample does not count (the engine returns NaN where it found no partner)."""
    status = np.full(len(distance), KEPT, dtype=np.uint8)
    magnitude = np.abs(distance)
    missing = np.isnan(distance)
    # With a cone, a sample without a partner inside the cone (within the upper bound, if any) counts as
    # "cone"; without one, the engine only misses partners beyond the upper bound.
    status[missing] = NO_PARTNER_IN_CONE if cone else ABOVE_UPPER_BOUND
    if upper is not None:
        status[~missing & (magnitude > upper)] = ABOVE_UPPER_BOUND
    if lower is not None:
        status[~missing & (magnitude < lower)] = BELOW_LOWER_BOUND
    return status


def _input_warnings(surfaces: dict[str, Surface]) -> list[str]:
    return [f"{role}: {text}" for role, s in surfaces.items() for text in s.report.get("warnings", [])]


def _summarise(results, surfaces, samples, preset: Preset, scale: dict, warnings: list[str]) -> dict:
    directions = {}
    for name, r in results.items():
        stats = direction_statistics(
            r.result.distance,
            r.status,
            signed=preset.distance.signed,
            percentiles=preset.statistics.percentiles,
            histogram_settings=preset.histogram,
        )
        stats["relative"] = relative(stats, scale["diagonal"])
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
    if preset.tolerance is not None:
        r = results["actual_to_reference"]
        summary["verdict"] = verdict(
            r.result.distance, r.status, r.samples.points, preset.tolerance, signed=preset.distance.signed
        )
    summary["inputs"] = {role: s.report for role, s in surfaces.items()}
    summary["samples"] = {
        name: {"source": _roles(name)[0], "requested": r.samples.requested, "actual": len(r.samples)}
        for name, r in results.items()
    }
    summary["preset"] = preset.model_dump(mode="json")
    summary["versions"] = _versions()
    summary["warnings"] = warnings
    return summary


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
