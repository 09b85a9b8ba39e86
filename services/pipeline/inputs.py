"""A comparison's inputs made ready to measure (:func:`prepare`): loaded, in the reference's unit and frame,
checked against the work-size limits, sampled; how a CAD input is meshed under a preset (:func:`tessellation`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from services.alignment.align import align
from services.distance.intersections import self_intersections
from services.errors import MeshError
from services.limits import Limits, check_comparison
from services.limits import current as current_limits
from services.pipeline.comparison import Caches, Comparison, _roles
from services.presets import Preset
from services.stages import Progress, no_progress
from services.surface.cad import Tessellation, band_deflection
from services.surface.load import Surface, load_surface
from services.surface.sampling import Samples, planned_count, sample_surface
from services.surface.units import convert_units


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
