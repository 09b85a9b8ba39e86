"""A comparison's summary (:func:`_summarise`): per-direction statistics, the certified bounds
(:func:`_bounds`), the verdict and whether it holds as the pose moves (:func:`_pose_robust`), the regions
(:func:`_regions`), the inputs and the versions."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np

from services import __version__
from services.boundaries import on_surface_tolerance
from services.certify import direction_bounds, hausdorff_bounds, plain_reason, widened
from services.pipeline.comparison import Comparison, _roles
from services.presets import Preset, Tolerance
from services.regions import region_statistics
from services.results import DIRECTIONS, DirectionResult
from services.stats import (
    direction_statistics,
    pose_robustness,
    pose_shift,
    relative,
    symmetric_statistics,
    verdict,
)
from services.surface.load import Surface
from services.surface.repair import triangle_areas

POSE_SIGMA = 2.0  # standard deviations the pose is moved by for the verdict's pose_robust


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
    """The summary's ``regions`` (``services.regions.region_statistics``), None without regions of the reference
    (or with ``regions: false``). A sample of actual_to_reference is in the region of its partner triangle
    (its closest point on the reference), one of reference_to_actual in that of the triangle it lies on."""
    reference = surfaces["reference"]
    areas = region_areas(reference, preset)
    if areas is None or reference.regions is None or reference.region_names is None:
        return None
    names = reference.region_names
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


def region_areas(reference: Surface, preset: Preset) -> np.ndarray | None:
    """(R,) the area of each region of ``reference``, None where the summary has no ``regions`` (none defined,
    no faces, or ``regions: false``)."""
    if not preset.regions or reference.regions is None or reference.region_names is None or reference.faces is None:
        return None
    return np.bincount(reference.regions, weights=triangle_areas(reference.vertices, reference.faces),
                       minlength=len(reference.region_names))


def deflection(surfaces: dict[str, Surface]) -> float:
    """How far the distances may be from those to and from the CAD surfaces: the sum of the inputs'
    tessellation deflections (0 without a CAD input)."""
    return float(sum(s.report.get("cad", {}).get("deflection", 0.0) for s in surfaces.values()))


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
