"""One comparison, start to finish (:func:`run_comparison`): prepare, measure, certify, summarise, export."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.limits import Limits
from services.pipeline.comparison import Caches, Comparison, Measure, _roles, _status, measure_here
from services.pipeline.inputs import prepare
from services.pipeline.kernels import _warm_up, kernels_compiled
from services.pipeline.summary import _bounds, _summarise
from services.presets import Preset
from services.results import DirectionResult
from services.stages import Progress, no_progress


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
    measured = measure_comparison(reference, actual, preset, report, max_bytes=max_bytes, max_elements=max_elements,
                                  measure=measure, caches=caches, limits=limits)
    summary, timings = measured.summary, measured.timings
    artifacts = write_samples(measured, out_dir, on_artifact)
    artifacts += draw_exports(measured, summary, out_dir, report, on_artifact=on_artifact, labels=labels)
    timings["total"] = time.perf_counter() - measured.started
    summary["timings"] = {key: round(value, 6) for key, value in timings.items()}
    summary["artifacts"] = artifacts + [{"name": "summary.json", "content_type": "application/json"}]
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


@dataclass
class Measured:
    """A comparison measured and summarised, its exports not drawn yet (:func:`measure_comparison`).

    ``summary`` has no ``timings``, ``artifacts`` or ``picture`` yet; ``timings`` (s, by stage) holds the
    stages so far; ``started`` is the ``time.perf_counter()`` the comparison began at.
    """

    comparison: Comparison
    preset: Preset
    results: dict[str, DirectionResult]
    summary: dict
    timings: dict[str, float]
    started: float


def measure_comparison(reference: str | Path, actual: str | Path, preset: Preset, progress: Progress | None = None,
                       *, max_bytes: int | None = None, max_elements: int | None = None,
                       measure: Measure = measure_here, caches: Caches | None = None,
                       limits: Limits | None = None) -> Measured:
    """The numbers of :func:`run_comparison`: prepare, measure, certify, summarise; nothing written.

    The job service stores these (the summary, the verdict, the per-sample arrays) before it draws the
    exports (:func:`draw_exports`), so a job's numbers are reported without waiting for its pictures.
    The parameters are :func:`run_comparison`'s.
    """
    report = progress or no_progress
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
    return Measured(comparison, preset, results, summary, timings, started)


def sample_names(measured: Measured) -> list[str]:
    """The files :func:`write_samples` writes for ``measured``, in its order: one per direction, none when
    ``export.samples`` is off."""
    if not measured.preset.export.samples:
        return []
    return [_samples_name(result) for result in measured.results.values()]


def write_samples(measured: Measured, out_dir: Path, on_artifact: Callable[[Path], None] | None = None) -> list[dict]:
    """``samples_<direction>.npz`` per direction unless ``export.samples`` is off; [{name, size, content_type}]."""
    done = on_artifact or (lambda path: None)
    artifacts = []
    if measured.preset.export.samples:
        for result in measured.results.values():
            artifacts.append(_write_samples(out_dir, result))
            done(out_dir / artifacts[-1]["name"])
    return artifacts


def draw_exports(measured: Measured, summary: dict, out_dir: Path, progress: Progress | None = None, *,
                 on_artifact: Callable[[Path], None] | None = None, labels: dict[str, str] | None = None
                 ) -> list[dict]:
    """The preset's exports of ``measured`` (stage "exporting", timed in ``measured.timings``); [] without any.

    ``summary`` is the one the exports read and record themselves in (``summary["picture"]``, their
    warnings): ``measured.summary`` in a comparison, a copy in the job service, whose stored summary
    does not change once reported.
    """
    preset = measured.preset
    if not preset.export.formats:
        return []
    from services.picture.export import write_exports  # imported when needed: matplotlib is slow to import

    report = progress or no_progress
    clock = time.perf_counter()
    report("exporting", 0.0)
    surfaces = measured.comparison.surfaces
    artifacts = write_exports(out_dir, summary, preset, surfaces["reference"], surfaces["actual"], measured.results,
                              measured.comparison.vertex_distances, on_artifact=on_artifact, labels=labels)
    measured.timings["exporting"] = time.perf_counter() - clock
    report("exporting", 1.0)
    return artifacts


def _samples_name(r: DirectionResult) -> str:
    return f"samples_{r.name}.npz"


def _write_samples(out_dir: Path, r: DirectionResult) -> dict:
    path = out_dir / _samples_name(r)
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
