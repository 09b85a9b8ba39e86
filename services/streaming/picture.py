"""What a streamed run keeps for its pictures: a uniform subsample of the measured points, and the nominal's
vertices coloured by the scan's deviations.

A 100-million-point cloud is not drawn: the exports get :class:`Decimation`'s points, a uniform random
subset (without replacement, chosen before the first chunk is read, since the number measured is known
from the header) of at most ``export.polygon_budget`` less the nominal's faces. :class:`NominalColours`
gives each vertex of the nominal the distance of the sample whose closest point, on a face of that
vertex, lies nearest to it, chunk by chunk; vertices of faces no sample came near stay NaN (uncoloured).
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from services.boundaries import snap_to_surface
from services.distance.engine import DistanceResult
from services.picture.plan import Picture, PictureSurface, face_distances, plan_picture
from services.picture.ply import write_ply
from services.results import KEPT, DirectionResult
from services.surface.load import Surface
from services.surface.sampling import Samples


def export_points(measured: int, budget: int, reference_faces: int) -> int:
    """How many measured points the exports show: the polygon budget less the nominal's faces (at least a
    tenth of the budget, so a nominal that fills the budget still has its scan shown), at most all."""
    return int(min(measured, max(budget - reference_faces, budget // 10)))


def choose(population: int, size: int, seed: int) -> np.ndarray:
    """(size,) sorted distinct int64 in [0, population), uniform over all such subsets, in O(size) memory.

    The distinct values of iid uniform draws are, given how many there are, a uniform subset; a uniform
    subset of that is one of the wanted size. Over half the population, the complement is drawn instead
    (the draws' yield of new values stays above a half, so a few rounds do)."""
    rng = np.random.default_rng([seed, population, size])
    if 2 * size > population:
        chosen = np.ones(population, dtype=bool)
        chosen[_distinct(rng, population, population - size)] = False
        return np.flatnonzero(chosen)
    return _distinct(rng, population, size)


def _distinct(rng: np.random.Generator, population: int, size: int) -> np.ndarray:
    found = np.zeros(0, dtype=np.int64)
    while len(found) < size:
        new = 1.0 - len(found) / population  # the share of a draw that is new
        extra = rng.integers(0, population, size=int((size - len(found)) / new * 1.1) + 16)
        found = np.sort(np.concatenate([found, extra]))
        found = found[np.concatenate([[True], found[1:] != found[:-1]])]  # np.unique's hashing is slower
    return np.sort(rng.choice(found, size, replace=False)) if len(found) > size else found


class Decimation:
    """The measured points the exports show, collected while streaming (rows in measuring order)."""

    def __init__(self, measured: int, size: int, seed: int):
        self.rows = choose(measured, size, seed) if size < measured else np.arange(measured, dtype=np.int64)
        n = len(self.rows)
        self.points, self.closest = np.empty((n, 3)), np.empty((n, 3))
        self.distance, self.index = np.empty(n), np.empty(n, dtype=np.int64)
        self.status = np.empty(n, dtype=np.uint8)
        self.normals = np.full((n, 3), np.nan)
        self.colors: np.ndarray | None = None

    def add(self, first: int, points: np.ndarray, result: DistanceResult, status: np.ndarray,
            normals: np.ndarray | None, colors: np.ndarray | None) -> None:
        """Measured rows ``first .. first + len(points)``: keep those chosen."""
        lo, hi = np.searchsorted(self.rows, [first, first + len(points)])
        at = self.rows[lo:hi] - first
        self.points[lo:hi], self.closest[lo:hi] = points[at], result.closest[at]
        self.distance[lo:hi], self.index[lo:hi], self.status[lo:hi] = result.distance[at], result.index[at], status[at]
        if normals is not None:
            self.normals[lo:hi] = normals[at]
        if colors is not None:
            if self.colors is None:
                self.colors = np.zeros((len(self.rows), 3), dtype=np.uint8)
            self.colors[lo:hi] = colors[at]

    def result(self, name: str, requested: int) -> DirectionResult:
        samples = Samples(self.points, self.normals, np.full(len(self.rows), -1, dtype=np.int64), requested)
        return DirectionResult(name, samples, DistanceResult(self.distance, self.closest, self.index), self.status)

    def surface(self, path: str, report: dict) -> Surface:
        """The subsample as the point cloud the exports draw."""
        return Surface(path, self.points, None, self.normals, report)

    def vertex_distances(self) -> np.ndarray:
        """(E,) each shown point's distance, NaN where it was excluded (as ``vertex_distances`` gives them)."""
        return np.where(self.status == KEPT, self.distance, np.nan)


BUCKET_SHIFT = 6  # samples are taken in buckets of 2**6 consecutive nominal faces (see _nearest_to_corners)


@numba.njit(cache=True, nogil=True)
def _nearest_to_corners(vertices, faces, index, closest, distance, kept, first, shift, best_d2, best,
                        best_row):  # pragma: no cover
    """For each kept sample (row ``first + i``) and each corner ``v`` of its partner face: keep its distance in
    ``best[v]`` where its closest point is nearer ``v`` than ``best_d2[v]``, or as near from an earlier row.

    Where consecutive samples mostly change buckets of faces (``index >> shift``: a scan whose file order does
    not follow the surface), they are visited grouped by bucket (a counting sort into packed copies), so that
    the nominal's faces, vertices and per-vertex arrays are read nearly in order instead of at random; else
    in file order. The (d2, row) order makes either the result of visiting them in file order, the first of
    equally near ones winning."""
    buckets = (faces.shape[0] >> shift) + 1
    start = np.zeros(buckets + 1, np.int64)
    changes, last = 0, -1
    for i in range(len(index)):
        if index[i] >= 0 and kept[i]:
            b = index[i] >> shift
            start[b + 1] += 1
            changes += b != last
            last = b
    if 4 * changes < len(index):  # mostly in order already: the grouping would cost more than it saves
        for i in range(len(index)):
            t = index[i]
            if t >= 0 and kept[i]:
                _corners(vertices, faces, t, closest[i, 0], closest[i, 1], closest[i, 2], distance[i], first + i,
                         best_d2, best, best_row)
        return
    for b in range(buckets):
        start[b + 1] += start[b]
    m = start[buckets]
    point, value = np.empty((m, 3)), np.empty(m)
    face, row = np.empty(m, np.int64), np.empty(m, np.int64)
    for i in range(len(index)):
        t = index[i]
        if t >= 0 and kept[i]:
            j = start[t >> shift]
            start[t >> shift] = j + 1
            point[j, 0], point[j, 1], point[j, 2] = closest[i, 0], closest[i, 1], closest[i, 2]
            value[j], face[j], row[j] = distance[i], t, first + i
    for j in range(m):
        _corners(vertices, faces, face[j], point[j, 0], point[j, 1], point[j, 2], value[j], row[j], best_d2, best,
                 best_row)


@numba.njit(cache=True, nogil=True, inline="always")
def _corners(vertices, faces, t, x, y, z, value, row, best_d2, best, best_row):  # pragma: no cover
    """One sample (closest point x y z on face t, its distance ``value``, its ``row``) against the face's corners."""
    for c in range(3):
        v = faces[t, c]
        d2 = 0.0
        d2 += (x - vertices[v, 0]) ** 2
        d2 += (y - vertices[v, 1]) ** 2
        d2 += (z - vertices[v, 2]) ** 2
        if d2 < best_d2[v] or (d2 == best_d2[v] and row < best_row[v]):
            best_d2[v] = d2
            best[v] = value
            best_row[v] = row


class NominalColours:
    """Per vertex of the nominal: the distance of the kept sample whose closest point, on a face of the vertex,
    is nearest to it (ties: the first in file order)."""

    def __init__(self, reference: Surface):
        self.reference = reference
        self.best_d2 = np.full(len(reference.vertices), np.inf)
        self.best = np.full(len(reference.vertices), np.nan)
        self.best_row = np.full(len(reference.vertices), np.iinfo(np.int64).max)

    def add(self, result: DistanceResult, status: np.ndarray, first: int) -> None:
        """One chunk's results (n,) and status (n,), its first sample's row ``first`` (rows grow chunk by chunk)."""
        faces = self.reference.faces
        if faces is None or not len(result.index):
            return
        _nearest_to_corners(self.reference.vertices, faces, result.index, result.closest, result.distance,
                            status == KEPT, first, BUCKET_SHIFT, self.best_d2, self.best, self.best_row)

    @property
    def coloured(self) -> int:
        return int(np.isfinite(self.best).sum())


def write_nominal_ply(path: Path, summary: dict, preset, reference: Surface, shown: Surface,
                      result: DirectionResult, colours: NominalColours, legend_name: str) -> dict:
    """``reference.ply``: the nominal with its vertices coloured by :class:`NominalColours`, on the colour scale
    of the other exports (the same plan: ``plan_picture`` of the shown subsample)."""
    picture: Picture = plan_picture(summary, preset, reference, shown, {result.name: result},
                                    lambda role: np.where(result.kept, result.result.distance, np.nan))
    on_surface = summary["scale"]["on_surface"]
    vertex = snap_to_surface(colours.best, on_surface)
    faces = reference.faces if reference.faces is not None else np.empty((0, 3), dtype=np.int64)
    nothing = DirectionResult(result.name, Samples(np.empty((0, 3)), np.empty((0, 3)), np.empty(0, np.int64), 0),
                              DistanceResult(np.empty(0), np.empty((0, 3)), np.empty(0, np.int64)),
                              np.empty(0, np.uint8))
    face = face_distances(faces, vertex, nothing) if len(faces) else np.empty(0)
    part = PictureSurface("reference", reference.vertices, reference.faces, True, vertex, face,
                          picture.scale.step(face), np.ones(len(faces)), np.zeros(len(faces), np.int64), ["reference"])
    return write_ply(path, picture, part, legend_name)
