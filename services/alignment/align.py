"""Bring the actual into the reference frame as the preset's ``alignment`` section says.

``mode``: ``none`` (the inputs already share a frame), ``transform`` (apply ``alignment.transform``),
``reference_points`` (RPS, :mod:`services.alignment.rps`), ``best_fit`` (a coarse pose by
``alignment.initial`` or the start ``alignment.transform``, then :func:`services.alignment.fit.best_fit`).
The result is the moved actual and the summary's ``alignment`` block.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from services.alignment.analysis import name_directions, uncertainty
from services.alignment.fit import PRECISION, Pinned, best_fit, face_normals
from services.alignment.initial import initial_pose, mesh_moments, point_moments
from services.alignment.kernels import moved_rows
from services.alignment.rigid import describe, identity, rigidity_problem
from services.alignment.rps import reference_point_fit
from services.distance.index import IndexCache
from services.errors import AbstandInputError
from services.surface.load import Surface
from services.surface.sampling import sample_surface

FIT_SAMPLES = 100_000  # points a mesh actual is sampled with for the fit (a cloud: all its points)


def block(mode: str, transform: np.ndarray, **fields) -> dict:
    """The summary's ``alignment`` block; unset figures are null."""
    out = {"mode": mode, "transform": np.asarray(transform, dtype=float).tolist(), **describe(transform),
           "iterations": 0, "converged": None, "rms": None, "inliers": None, "unconstrained": [],
           "uncertainty": None}
    out.update(fields)
    return out


def moved(surface: Surface, transform: np.ndarray) -> Surface:
    """A copy of ``surface`` in the reference frame: the numbers of :func:`services.alignment.rigid.apply` for
    the points and of ``rotate`` for the normals, in one parallel pass each."""
    matrix = np.ascontiguousarray(transform, dtype=float)

    def rows(values: np.ndarray, translate: bool) -> np.ndarray:
        values = np.ascontiguousarray(values, dtype=float)
        out = np.empty_like(values)
        moved_rows(values, matrix, translate, out)
        return out

    normals = None if surface.point_normals is None else rows(surface.point_normals, False)
    return dataclasses.replace(surface, vertices=rows(surface.vertices, True), point_normals=normals,
                               report=dict(surface.report))


def rotation_centre(reference: Surface) -> np.ndarray:
    """The rotation centre of the fit: the centre of the reference's bounding box."""
    return (reference.vertices.min(axis=0) + reference.vertices.max(axis=0)) / 2.0


def align(reference: Surface, actual: Surface, settings, *, index: IndexCache | None = None,
          seed: int = 0) -> tuple[Surface, dict]:
    """(the actual in the reference frame, the summary's ``alignment`` block).

    Parameters
    ----------
    reference, actual : Surface
    settings : the preset's ``alignment`` section (``services.presets.Alignment``)
    index : IndexCache, where the reference's BVH is kept (the comparison queries the same one)
    seed : the preset's sampling seed (a mesh actual's fit samples)
    """
    mode = settings.mode
    given = None if settings.transform is None else np.asarray(settings.transform, dtype=float)
    if given is not None:
        problem = rigidity_problem(given)
        if problem:
            raise AbstandInputError(f"alignment.transform: {problem}")
    if mode == "none":
        return actual, block("none", identity())
    if mode == "transform":
        if given is None:
            raise AbstandInputError("alignment.mode='transform' applies alignment.transform: set it")
        return moved(actual, given), block("transform", given)
    if mode == "reference_points":
        rps_points = [p.model_dump() if hasattr(p, "model_dump") else dict(p) for p in settings.reference_points]
        solved = reference_point_fit(rps_points)
        spread = None if solved["sigma2"] is None else uncertainty(solved["hessian"], solved["sigma2"],
                                                                   np.ones(6, bool), np.zeros((6, 0)), solved["scale"],
                                                                   solved["centre"])
        return moved(actual, solved["transform"]), block(
            "reference_points", solved["transform"], iterations=solved["iterations"], converged=solved["converged"],
            rms=solved["rms"], inliers=1.0, uncertainty=spread)
    if reference.faces is None:
        raise AbstandInputError(f"alignment.mode=best_fit: the reference {reference.path} is a point cloud; "
                                "a best fit needs a reference mesh")
    points = _fit_points(actual, seed)
    diagonal = reference.diagonal
    centre = rotation_centre(reference)
    normals = face_normals(reference.vertices, reference.faces)
    pinned = Pinned(reference.vertices, reference.faces, index)
    start = identity() if given is None else given
    if settings.initial != "none":
        moments = (mesh_moments(actual.vertices, actual.faces) if actual.faces is not None
                   else point_moments(actual.vertices))
        start = initial_pose(points, moments, reference.vertices, reference.faces, method=settings.initial,
                             diagonal=diagonal, centre=centre, trim=settings.trim, index=pinned)
    fit = best_fit(points, reference.vertices, reference.faces, start=start, centre=centre, diagonal=diagonal,
                   trim=settings.trim, locked=settings.locked, max_iterations=settings.max_iterations,
                   tolerance=settings.tolerance, index=pinned, normals=normals, seed=seed, precision=PRECISION,
                   trim_mode=settings.trim_mode)
    return moved(actual, fit.transform), block(
        "best_fit", fit.transform, iterations=fit.iterations, converged=fit.converged, rms=fit.rms,
        inliers=fit.inliers, unconstrained=name_directions(fit.weak),
        uncertainty=uncertainty(fit.hessian, fit.sigma2, fit.free, fit.weak, fit.scale, centre),
        centre=centre.tolist())


def _fit_points(actual: Surface, seed: int) -> np.ndarray:
    """The actual's points the fit moves: a cloud's points, or area-uniform samples of a mesh."""
    if actual.faces is None:
        return np.asarray(actual.vertices, dtype=float)
    return sample_surface(actual, count=FIT_SAMPLES, seed=seed).points
