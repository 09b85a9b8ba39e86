"""A comparison whose actual is a point cloud too large to hold: read, measured and counted a chunk at a time.

The reference is loaded and indexed once (``services.pipeline``, the engine's ``IndexCache``); the scan is
read in chunks of ``streaming.chunk_size`` points (``services.surface.streamed``); each chunk's points are
the samples of the actual -> reference direction, measured through ``Comparison.measure_points`` (the one
dispatcher of the engine) and given their status by the same rules. What is kept across chunks is one
float64 distance and one status byte per measured point (0.9 GB for 100 million), the verdict's tallies,
the extremes the certified bounds need, a uniform subsample for the pictures and the nominal's per-vertex
colours; the statistics are then those of the normal run, bit for bit (``statistics.py``).

The summary has the keys of the normal run for the direction measured, and ``streaming``: ``streamed``,
``chunk_size``, ``chunks``, ``points`` (in the file), ``measured``, ``exported_points``,
``nominal_vertices_coloured``, ``peak_rss_bytes`` (the process's peak resident memory) and
``points_per_second`` (file to summary).

A reference with regions gives ``regions`` from per-region running sums (``services.regions.RegionTally``:
a few numbers per region, none per sample), and a CAD nominal's tessellation deflection widens the bounds
and the verdict, both as in the normal run.

Refused in one line (``AbstandInputError``) where a streamed run would not be exact: the reference ->
actual direction (it needs an index over every point of the scan), a normal cone (it needs the cloud's
normals, estimated from neighbours over the whole scan), an alignment (its fit needs the whole scan).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.alignment.align import block
from services.alignment.rigid import identity
from services.boundaries import on_surface_tolerance
from services.certify import direction_bounds, plain_reason, widened
from services.distance.engine import DistanceResult
from services.distance.intersections import self_intersections
from services.distance.morton import bounds
from services.errors import AbstandInputError
from services.media import content_type
from services.picture.export import LEGEND
from services.pipeline import (
    Caches,
    Comparison,
    _status,
    _versions,
    _warm_up,
    deflection,
    region_areas,
    run_comparison,
    tessellation,
)
from services.presets import Preset
from services.regions import RegionTally, region_entries
from services.results import KEPT
from services.stages import Progress, no_progress
from services.stats import relative
from services.streaming.picture import Decimation, NominalColours, export_points, write_nominal_ply
from services.streaming.policy import NAME, refusal, wants_streaming
from services.streaming.statistics import VerdictTally, direction_statistics_in_place
from services.surface.load import Surface, cloud_report, load_surface
from services.surface.sampling import Samples, sample_surface
from services.surface.stream import PointSource
from services.surface.streamed import open_stream
from services.surface.units import convert_units


def compare(reference: str | Path, actual: str | Path, preset: Preset, out_dir: str | Path,
            progress: Progress | None = None, **options) -> dict:
    """:func:`services.pipeline.run_comparison`, or :func:`run_streamed` where :func:`wants_streaming`."""
    if wants_streaming(actual, preset):
        return run_streamed(reference, actual, preset, out_dir, progress, caches=options.get("caches"),
                            max_bytes=options.get("max_bytes"), on_artifact=options.get("on_artifact"))
    return run_comparison(reference, actual, preset, out_dir, progress, **options)


def _units(reference: Surface, source: PointSource, preset: Preset, corners: np.ndarray) -> tuple[float, dict, list]:
    """What the streamed points are multiplied by to be in the reference's unit, the summary's ``units`` and
    the likely-unit-mistake warning, as ``convert_units`` gives them for a cloud spanning ``corners``."""
    proxy = Surface(source.path, corners, None, None, {"units": source.units})
    _, units, warnings = convert_units({"reference": reference, "actual": proxy}, preset.units.reference,
                                       preset.units.actual)
    return float(units["scale_applied"]), units, warnings


def run_streamed(reference: str | Path, actual: str | Path, preset: Preset, out_dir: str | Path,
                 progress: Progress | None = None, *, caches: Caches | None = None, max_bytes: int | None = None,
                 on_artifact: Callable[[Path], None] | None = None) -> dict:
    """Compare a streamed point-cloud ``actual`` against ``reference``; writes ``summary.json``,
    ``samples_actual_to_reference.npz`` (``distance`` and ``status`` per measured point in file order, and
    ``row``, its row in the file, when ``sampling.count`` chose a subset) and the preset's exports of the
    subsample and the coloured nominal. Returns the summary."""
    report = progress or no_progress
    started = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    caches = Caches() if caches is None else caches
    source = open_stream(actual)
    why = refusal(preset, source.count)
    if why:
        raise AbstandInputError(f"{actual}: streamed scan: {why}")
    timings = {"compile": _warm_up(preset)}
    clock = time.perf_counter()
    report("loading", 0.0)
    ref = load_surface(reference, max_bytes=max_bytes, cache=caches.surfaces, tessellation=tessellation(preset))
    factor, _, _ = _units(ref, source, preset, np.zeros((1, 3)))
    if preset.distance.mode == "surface" and ref.faces is not None:
        caches.indexes.build_in_background(ref.vertices, ref.faces, signed=preset.distance.signed)
    digest = _hash_in_background(source.path)
    timings["loading"] = time.perf_counter() - clock
    report("loading", 1.0)

    clock = time.perf_counter()
    report("sampling", 0.0)
    s, chunk_size = preset.sampling, preset.streaming.chunk_size
    if s.count is None:
        raise AbstandInputError(f"{source.path}: sampling.density needs an area but this is a point cloud; set "
                                "sampling.count")
    count = source.count if s.include_vertices or s.count >= source.count else s.count
    threshold, keys = _selection(source, count, s.seed, chunk_size)  # None: every point is a sample
    samples = {}  # in samples mode, the reference's samples are the partners (as the normal run draws them)
    if preset.distance.mode == "samples":
        samples["reference"] = sample_surface(ref, count=s.count, seed=s.seed, include_vertices=s.include_vertices)
    timings["sampling"] = time.perf_counter() - clock
    report("sampling", 1.0)
    warnings = [f"reference: {text}" for text in ref.report.get("warnings", [])]
    if preset.distance.signed and ref.faces is not None:  # includes waiting for the index, as in the normal run
        clock = time.perf_counter()
        found = self_intersections(ref.vertices, ref.faces, index=caches.indexes)
        ref.report["self_intersections"] = found.report()
        warnings += [found.warning("reference")] if found.count else []
        timings["self_intersections"] = time.perf_counter() - clock
    cloud = Surface(source.path, np.zeros((0, 3)), None, np.zeros((0, 3)), {})
    scale: dict[str, Any] = {"diagonal": ref.diagonal, "of": "reference"}
    if preset.scenario == "symmetric":
        low, high = _bbox(source, chunk_size)
        low, high = low * factor, high * factor
        points = np.vstack([ref.vertices.min(axis=0), ref.vertices.max(axis=0), low, high])
        scale = {"diagonal": float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))), "of": "both inputs"}
    comparison = Comparison(preset, {"reference": ref, "actual": cloud}, samples, [NAME], scale, warnings, caches)
    diagonal = float(scale["diagonal"])
    on_surface = on_surface_tolerance(diagonal)
    every = preset.statistics.certify and threshold is not None  # the bounds need every point's distance

    report("distances", 0.0)
    clock = time.perf_counter()
    lower, upper = preset.distance.absolute_bounds(diagonal)
    distance, status = np.empty(count), np.empty(count, dtype=np.uint8)
    rows = np.empty(count, dtype=np.int64) if threshold is not None else None
    # distances are exact to the facets: to a CAD nominal's surface, within its tessellation's deflection
    off_by = deflection(comparison.surfaces)
    tally = (VerdictTally(preset.tolerance, signed=preset.distance.signed, on_surface=on_surface,
                          deflection=off_by) if preset.tolerance is not None else None)
    areas = region_areas(ref, preset)
    regions = None if areas is None or ref.regions is None else RegionTally(
        ref.regions, len(areas), preset.tolerance, signed=preset.distance.signed, on_surface=on_surface)
    budget = export_points(count, preset.export.polygon_budget, 0 if ref.faces is None else len(ref.faces))
    shown = Decimation(count, budget if preset.export.formats else 0, s.seed)
    colours = NominalColours(ref)
    extremes: list[np.ndarray] = []
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    written = chunks = 0
    reading = 0.0
    normals_seen = False
    attributes: set[str] = set()
    tick = time.perf_counter()
    for first, chunk in _numbered(source.chunks(chunk_size)):
        reading += time.perf_counter() - tick
        chunks += 1
        if factor != 1.0:  # into the reference's unit, as convert_units scales a whole cloud
            chunk = dataclasses.replace(chunk, points=chunk.points * factor)
        low, high = _widened(low, high, chunk.points)
        normals_seen |= chunk.normals is not None
        attributes |= {name for name in ("colors", "intensity") if getattr(chunk, name) is not None}
        pick: slice | np.ndarray = slice(None)
        if keys is not None and threshold is not None:
            pick = np.flatnonzero(keys.random_raw(len(chunk.points)) <= threshold)
        points = chunk.points[pick]
        measured = comparison.measure_points(NAME, chunk.points if every else points, None)
        if every:
            whole = _status(measured.distance, lower, upper, False)
            extremes.append(_extremes(measured.distance[whole == KEPT]))
            measured = DistanceResult(measured.distance[pick], measured.closest[pick], measured.index[pick])
        state = _status(measured.distance, lower, upper, False)
        n = len(points)
        distance[written : written + n], status[written : written + n] = measured.distance, state
        if rows is not None:
            rows[written : written + n] = first + np.asarray(pick)
        if not every:
            extremes.append(_extremes(measured.distance[state == KEPT]))
        if tally is not None:
            tally.add(measured.distance, state, points)
        if regions is not None:  # partners are triangles in surface mode only, as the in-memory run has it
            regions.add(measured.distance, state, measured.index if preset.distance.mode == "surface" else None)
        normals = None if chunk.normals is None else chunk.normals[pick]
        shown.add(written, points, measured, state, normals, None if chunk.colors is None else chunk.colors[pick])
        if preset.distance.mode == "surface":
            colours.add(measured, state, written)
        written += n
        report("distances", min(1.0, (first + len(chunk.points)) / max(source.count, 1)))
        tick = time.perf_counter()
    if written != count:
        raise AbstandInputError(f"{source.path}: {written:,} samples were chosen where {count:,} were expected "
                                "(equal random keys: set another sampling.seed)")
    timings["distances"] = time.perf_counter() - clock
    timings["reading"] = reading
    report("distances", 1.0)

    actual_report = _cloud_report(source, digest(), low, high, normals_seen, attributes)
    if factor != 1.0:
        actual_report["scale_applied"] = factor
    _, units, unit_warnings = _units(ref, source, preset, np.vstack([low, high]))
    warnings = unit_warnings + warnings
    clock = time.perf_counter()
    everything = np.concatenate(extremes) if extremes else np.zeros(0)
    source_proxy = Surface(source.path, np.broadcast_to(np.zeros(3), (source.count, 3)), None, None, {})
    measured_proxy = Samples(np.broadcast_to(np.zeros(3), (source.count if every else count, 3)),
                             np.zeros((0, 3)), np.zeros(0, np.int64), count)
    p = preset
    bounds = direction_bounds(source_proxy, ref, measured_proxy, everything, np.zeros(len(everything), np.uint8),
                              lambda points: (np.zeros(0), np.zeros(0, np.int64)), signed=p.distance.signed,
                              diagonal=diagonal, reason=plain_reason(p.distance), certify=p.statistics.certify,
                              epsilon=p.statistics.certify_epsilon, band=p.tolerance)
    bounds = widened(bounds, off_by)
    if every:
        bounds["measured"] = source.count  # every point of the cloud, measured in the pass
    timings["certify"] = time.perf_counter() - clock

    done = on_artifact or (lambda path: None)
    artifacts = []
    if p.export.samples:  # before the statistics, which overwrite the distances
        clock = time.perf_counter()
        path = out_dir / f"samples_{NAME}.npz"
        if rows is None:
            np.savez(path, distance=distance, status=status)
        else:
            np.savez(path, distance=distance, status=status, row=rows)
        artifacts.append({"name": path.name, "size": path.stat().st_size, "content_type": "application/octet-stream"})
        done(path)
        timings["samples"] = time.perf_counter() - clock
    del rows
    clock = time.perf_counter()
    report("statistics", 0.0)
    stats = direction_statistics_in_place(distance, status, signed=p.distance.signed,
                                          percentiles=p.statistics.percentiles, histogram_settings=p.histogram,
                                          on_surface=on_surface)
    del distance, status
    stats["relative"] = relative(stats, diagonal)
    stats["bounds"] = bounds
    summary: dict = {
        "abstand": _versions()["abstand"],
        "scenario": p.scenario,
        "sign_convention": "positive outside the target surface (along its outward normals), negative inside",
        "directions": {NAME: stats},
        "scale": {**scale, "on_surface": on_surface},
    }
    if tally is not None:
        summary["verdict"] = tally.verdict(bounds, p.statistics.confidence)
    summary["inputs"] = {"reference": dict(ref.report, name=Path(ref.path).name),
                         "actual": dict(actual_report, name=Path(source.path).name)}
    summary["samples"] = {NAME: {"source": "actual", "requested": s.count, "actual": count}}
    summary["preset"] = p.model_dump(mode="json")
    summary["versions"] = _versions()
    summary["warnings"] = warnings
    summary["alignment"] = block("none", identity())
    summary["units"] = units
    summary["regions"] = None if regions is None or areas is None or ref.region_names is None else region_entries(
        ref.region_names, areas, {NAME: regions.sums}, signed=p.distance.signed, tolerance=p.tolerance,
        deflection=off_by, confidence=p.statistics.confidence, whole=summary.get("verdict"))
    timings["statistics"] = time.perf_counter() - clock
    report("statistics", 1.0)

    if p.export.formats:
        from services.picture.export import write_exports  # imported when needed: matplotlib is slow to import

        clock = time.perf_counter()
        report("exporting", 0.0)
        result = shown.result(NAME, s.count or count)
        decimated = shown.surface(source.path, summary["inputs"]["actual"])
        artifacts += write_exports(out_dir, summary, p, ref, decimated, {NAME: result},
                                   lambda role: shown.vertex_distances(), on_artifact=done)
        if "ply" in p.export.formats and ref.faces is not None:
            info = write_nominal_ply(out_dir / "reference.ply", summary, p, ref, decimated, result, colours, LEGEND)
            summary["picture"].setdefault("ply", {})["reference"] = info
            path = out_dir / "reference.ply"
            artifacts.append({"name": path.name, "size": path.stat().st_size, "content_type": content_type(path.name)})
            done(path)
        timings["exporting"] = time.perf_counter() - clock
        report("exporting", 1.0)
    timings["total"] = time.perf_counter() - started
    summary["streaming"] = {
        "streamed": True, "chunk_size": chunk_size, "chunks": chunks, "points": source.count, "measured": count,
        "exported_points": len(shown.rows), "nominal_vertices_coloured": colours.coloured,
        "peak_rss_bytes": peak_rss_bytes(),
        "points_per_second": source.count / timings["total"] if timings["total"] > 0 else None,
    }
    summary["timings"] = {key: round(value, 6) for key, value in timings.items()}
    summary["artifacts"] = artifacts + [{"name": "summary.json", "content_type": "application/json"}]
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


def peak_rss_bytes() -> int | None:
    """The process's peak resident memory: ``VmHWM`` (Linux; ``ru_maxrss`` can carry a parent's peak through
    exec), else ``ru_maxrss`` (kilobytes on Linux, bytes on macOS), None where neither is known."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    except (ImportError, OSError):
        return None
    return int(peak) if sys.platform == "darwin" else int(peak) * 1024


def _numbered(chunks):
    """(index of the chunk's first point, chunk) for each chunk."""
    first = 0
    for chunk in chunks:
        yield first, chunk
        first += len(chunk.points)


def _extremes(kept: np.ndarray) -> np.ndarray:
    """The kept distances the certified bounds look at: largest and smallest |d|, largest and smallest d."""
    if not len(kept):
        return np.zeros(0)
    magnitude = np.abs(kept)
    return kept[[int(np.argmax(magnitude)), int(np.argmin(magnitude)), int(np.argmax(kept)), int(np.argmin(kept))]]


def _geometry_key(source: PointSource, chunk_size: int) -> int:
    """``services.surface.sampling.surface_key`` of the cloud, a chunk at a time (the same digest)."""
    digest = hashlib.sha256()
    for chunk in source.chunks(chunk_size):
        digest.update(np.ascontiguousarray(chunk.points, dtype="<f8").data)
    return int.from_bytes(digest.digest()[:8], "little")


def _selection(source: PointSource, count: int, seed: int,
               chunk_size: int) -> tuple[int | None, np.random.PCG64 | None]:
    """(the largest random key of the ``count`` points ``sample_surface`` would pick, the generator that draws
    the keys again from the first) or (None, None) where it picks all points.

    ``sample_surface`` keeps the points with the ``count`` smallest of one uint64 key per point, drawn from
    the seed and the cloud's geometry; the keys are drawn once here (8 bytes a point, partitioned in place)
    and again chunk by chunk while measuring (the same sequence)."""
    if count >= source.count:
        return None, None
    key = _geometry_key(source, chunk_size)

    def generator() -> np.random.PCG64:
        return np.random.PCG64(np.random.SeedSequence([int(seed), key]))

    keys = generator().random_raw(source.count)
    keys.partition(count - 1)
    return int(keys[count - 1]), generator()


def _bbox(source: PointSource, chunk_size: int) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for chunk in source.chunks(chunk_size):
        low, high = _widened(low, high, chunk.points)
    return low, high


def _widened(low: np.ndarray, high: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box (low, high) widened to hold (N, 3) ``points``."""
    if not len(points):
        return low, high
    lo, hi = bounds(points)
    return np.minimum(low, lo), np.maximum(high, hi)


def _hash_in_background(path: str) -> Callable[[], str]:
    """Start the sha256 of the file's bytes in a thread (hashlib releases the GIL); returns its result's getter."""
    result: dict[str, str] = {}

    def work() -> None:
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            while block := f.read(1 << 24):
                digest.update(block)
        result["sha256"] = digest.hexdigest()

    thread = threading.Thread(target=work, name="abstand-sha256", daemon=True)
    thread.start()

    def get() -> str:
        thread.join()
        return result["sha256"]

    return get


def _cloud_report(source: PointSource, sha256: str, low: np.ndarray, high: np.ndarray, normals: bool,
                  attributes: set[str]) -> dict:
    """The input report ``load_surface`` gives a point cloud (``services.surface.load``), from the pass."""
    warnings = [] if normals else [
        "streamed: normals not estimated (they need the neighbours over the whole scan); only comparisons that "
        "need none (no cone, the actual -> reference direction) are run"]
    return {"path": source.path, "format": Path(source.path).suffix.lower().lstrip("."), "sha256": sha256,
            "bytes": Path(source.path).stat().st_size,
            **cloud_report(source.count, low, high, source.units, "file" if normals else "none", attributes,
                           warnings)}
