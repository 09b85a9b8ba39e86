"""Load meshes and point clouds, check them, and refuse bad files clearly.

Meshes (OBJ, PLY, STL, OFF, glTF/GLB, 3MF; PLY triangle strips too) are read by the readers of
``readers.READERS``, exactly as written or refused (glTF through trimesh, its byte layout checked first);
point clouds come from PLY files without faces, XYZ/TXT or PTS text, NPY arrays, E57 and LAS/LAZ scans.
Every problem a user can cause surfaces as :class:`~services.errors.MeshError` naming the file: no parser
traceback escapes.

Only repairs that change no geometry are made, each counted in ``report["removed"]``: unreferenced
vertices dropped, vertices at identical positions merged, degenerate and duplicate faces dropped.
Orientation is reported, not silently changed, with one exception: a closed, consistently oriented
mesh whose normals all point inward is flipped (and the report says so), so that outside is positive.

Loaded surfaces are kept per process by the sha256 of the file's bytes (:class:`SurfaceCache`), so a QA
line's nominal is parsed once per worker, not once per job; their arrays are read-only.
"""

from __future__ import annotations

import hashlib
import os
import stat
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.cad import CAD_FORMATS, Tessellation
from services.surface.formats import CLOUD_FORMATS, MESH_FORMATS, RawSurface
from services.surface.normals import estimate_normals
from services.surface.readers import read_surface
from services.surface.repair import check_mesh


@dataclass
class Surface:
    """One input: a triangle mesh, or a point cloud (``faces is None``).

    Attributes
    ----------
    path : str
        Where it came from (for messages).
    vertices : (V, 3) float64
        Vertex positions (mesh: only vertices that a face uses; cloud: the points).
    faces : (F, 3) int64 or None
        Triangles, after removing degenerate and duplicate faces; None for a point cloud.
    point_normals : (V, 3) float64 or None
        Unit normals of a point cloud (from the file, else estimated); None for a mesh.
    report : dict
        JSON-serialisable checks and warnings (see ``load_surface``).
    regions : (F,) int64 or None
        A mesh's region of each face, into ``region_names`` (CAD faces, OBJ groups, a PLY face property);
        None: the file defines none.
    region_names : list of str or None
    point_attributes : dict
        Per point of a cloud, what the scan file carried besides positions and normals: "intensity" (V,)
        float32 as written, "colors" (V, 3) uint8 RGB; empty where the file has neither (and for meshes).
    """

    path: str
    vertices: np.ndarray
    faces: np.ndarray | None
    point_normals: np.ndarray | None = None
    report: dict = field(default_factory=dict)
    regions: np.ndarray | None = None
    region_names: list[str] | None = None
    point_attributes: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding box's diagonal."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))


# --------------------------------------------------------------------------------------- loaded surfaces

DEFAULT_CACHE_BYTES = 256 * 1024 * 1024
# a plane needs three points; fewer cannot carry a normal
MIN_POINTS_FOR_NORMALS = 3
UNCACHEABLE = ("gltf",)  # a .gltf names sibling buffer files: its own bytes do not fix the surface


@dataclass(frozen=True)
class _Kept:
    surface: Surface  # arrays read-only
    nbytes: int
    stored: bool = False  # in the cache, so shared with later loads of the same bytes

    def copy_for(self, path: Path) -> Surface:
        """The kept surface as loaded from ``path``: read-only views of its arrays, a report of its own (the
        surface itself when the cache did not store it: nobody else holds it)."""
        s = self.surface
        if not self.stored:
            return s
        report = _copied(s.report)
        report["path"] = str(path)
        faces = None if s.faces is None else s.faces.view()
        normals = None if s.point_normals is None else s.point_normals.view()
        regions = None if s.regions is None else s.regions.view()
        names = None if s.region_names is None else list(s.region_names)
        attributes = {name: a.view() for name, a in s.point_attributes.items()}
        return Surface(str(path), s.vertices.view(), faces, normals, report, regions, names, attributes)


class SurfaceCache:
    """Loaded surfaces by the sha256 of their file's bytes (and format), within a byte budget, LRU.

    A QA line compares each scan against the same nominal, and a worker process lives for many jobs: the
    nominal is parsed and checked once. Thread-safe; owned by whoever runs comparisons
    (:class:`services.pipeline.Caches`).

    Parameters
    ----------
    budget : int
        Bytes of arrays kept at most; 0 keeps nothing. A surface larger than the budget is not kept.
    """

    def __init__(self, budget: int):
        self.budget = int(budget)
        self.nbytes = 0
        self.hits = self.misses = 0
        self._kept: OrderedDict[tuple[str, str], _Kept] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._kept)

    def get(self, key: tuple[str, str] | None) -> _Kept | None:
        with self._lock:
            kept = self._kept.get(key) if key is not None else None
            if key is None or kept is None:
                self.misses += 1
                return None
            self._kept.move_to_end(key)
            self.hits += 1
            return kept

    def keep(self, key: tuple[str, str] | None, surface: Surface, *, private: bool = False) -> _Kept:
        """Freeze ``surface``'s arrays and keep it under ``key`` if it fits; return the frozen entry.

        ``private``: nothing but ``surface`` reaches its arrays' memory (``load_surface``'s own, fresh from the
        file), so they are frozen in place; otherwise an array that does not own its memory is copied first
        (its base could still be written through)."""
        def freeze(a: np.ndarray) -> np.ndarray:
            return _frozen(a, private)

        faces = None if surface.faces is None else freeze(surface.faces)
        normals = None if surface.point_normals is None else freeze(surface.point_normals)
        regions = None if surface.regions is None else freeze(surface.regions)
        attributes = {name: freeze(a) for name, a in surface.point_attributes.items()}
        frozen = Surface(surface.path, freeze(surface.vertices), faces, normals, surface.report, regions,
                         surface.region_names, attributes)
        arrays = (frozen.vertices, faces, normals, regions, *attributes.values())
        nbytes = sum(a.nbytes for a in arrays if a is not None)
        with self._lock:
            if key is None or nbytes > self.budget:
                return _Kept(frozen, nbytes)
            kept = _Kept(frozen, nbytes, stored=True)
            previous = self._kept.pop(key, None)
            self.nbytes += kept.nbytes - (previous.nbytes if previous else 0)
            self._kept[key] = kept
            while self.nbytes > self.budget:
                self.nbytes -= self._kept.popitem(last=False)[1].nbytes
        return kept

    def clear(self) -> None:
        with self._lock:
            self._kept.clear()
            self.nbytes = 0


def _copied(value):
    """A copy of a report (dicts and lists of JSON values, nested; tuples of them), like ``copy.deepcopy`` at a
    small part of its cost."""
    if isinstance(value, dict):
        return {key: _copied(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_copied(item) for item in value)
    return value


def _frozen(a: np.ndarray, private: bool = False) -> np.ndarray:
    """``a`` as a read-only array that owns its memory (a view's base could still be written through), or,
    ``private``, that nothing else reaches: then a contiguous view of no larger an array is frozen as it is
    (the cache counts the bytes it keeps)."""
    base = a.base
    owned = a.flags.owndata or (private and (not isinstance(base, np.ndarray) or base.nbytes <= a.nbytes))
    if not (type(a) is np.ndarray and owned and a.flags.c_contiguous):
        a = np.array(a, order="C")
    a.flags.writeable = False
    return a


def load_surface(path: str | Path, *, max_bytes: int | None = None, max_elements: int | None = None,
                 cache: SurfaceCache | None = None, tessellation: Tessellation | None = None) -> Surface:
    """Read, check and minimally repair one surface file, or take it from the cache of loaded surfaces.

    Parameters
    ----------
    path : str or Path
        A mesh (.obj .ply .stl .off .glb .gltf .3mf), a CAD nominal (.step .stp .iges .igs, tessellated) or a
        point cloud (.ply without faces, .xyz/.txt, .pts, .npy, .e57, .las, .laz).
    max_bytes : int, optional
        Refuse files larger than this, before parsing.
    max_elements : int, optional
        Refuse files with more than this many vertices + faces.
    cache : SurfaceCache, optional
        Where loaded surfaces are kept by the sha256 of the file's bytes; default: none (parsed every
        time). A file with the same bytes as one loaded before is not parsed again, except with
        ``max_elements`` (the readers refuse by the counts a file declares, as they parse it).
    tessellation : services.surface.cad.Tessellation, optional
        How a CAD nominal (.step .stp .iges .igs) is meshed; default: ``Tessellation()``.

    Returns
    -------
    Surface
        Its arrays are read-only (they may be shared with the cache and other callers).
        ``report`` holds: path, format, sha256, bytes, kind ("mesh" | "point_cloud"), vertices, faces,
        removed {degenerate_faces, duplicate_faces, unreferenced_vertices, merged_vertices},
        boundary_edges, non_manifold_edges, watertight, consistently_oriented, outward, flipped,
        bbox {min, max, diagonal}, area, units (as the file declares them, None where it does not), normals
        (clouds: "file" | "estimated" | "none": too few points to estimate them, NaN), point_attributes
        (clouds: the names in ``Surface.point_attributes``), regions (how many the file defines; None: none),
        a CAD nominal's ``cad`` (its tessellation: deflection, requested, from, angular_deflection, faces,
        triangles) and warnings.

    Raises
    ------
    MeshError
        Missing, empty, unreadable, too large, non-finite or faceless files.
    """
    path = Path(path)
    data = _read_bytes(path, max_bytes)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in MESH_FORMATS + CLOUD_FORMATS:
        raise MeshError(
            path,
            f"unknown file type {path.suffix or '(no extension)'!r}: expected one of "
            + ", ".join("." + f for f in MESH_FORMATS + CLOUD_FORMATS),
        )
    digest = hashlib.sha256(data).hexdigest()  # a small share of any parse (bench/README.md, "Loading")
    cache = SurfaceCache(0) if cache is None else cache
    key = (digest, fmt) if fmt not in UNCACHEABLE else None
    if key is not None and fmt in CAD_FORMATS:  # the same file meshed otherwise is another surface
        key = (digest, f"{fmt}:{(tessellation or Tessellation()).key}")
    # with max_elements the file is parsed: its readers refuse by the counts the file declares, before parsing
    kept = cache.get(key) if max_elements is None else None
    if kept is not None:
        return kept.copy_for(path)
    try:
        # a parser's runtime warnings on a bad file ("invalid value encountered in cast") say nothing
        # the checks below do not say better
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            raw = read_surface(path, data, fmt, max_elements, tessellation)
    except MeshError:
        raise
    except MemoryError:  # typically a corrupt header declaring billions of elements
        raise MeshError(path, "not enough memory to read the file (are the sizes it declares corrupt?)") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file, told in one line
        raise MeshError(path, f"not a readable {fmt.upper()} file ({_one_line(exc)})") from None

    _check_elements(path, raw, max_elements)
    report = {"path": str(path), "format": fmt, "sha256": digest, "bytes": len(data)}
    surface = _finish_cloud(path, raw, report) if raw.faces is None else _finish_mesh(path, raw, report)
    return cache.keep(key, surface, private=True).copy_for(path)  # (the readers' and the kernels' arrays)


# ------------------------------------------------------------------------------------------------ the file


def _read_bytes(path: Path, max_bytes: int | None) -> bytes:
    try:
        info = os.stat(path)  # (once: a small file's load is a few hundred microseconds)
    except (FileNotFoundError, NotADirectoryError):
        raise MeshError(path, "file not found") from None
    except OSError as exc:
        raise MeshError(path, f"cannot read the file ({_one_line(exc)})") from None
    if not stat.S_ISREG(info.st_mode):
        raise MeshError(path, "not a regular file")
    size = info.st_size
    if size == 0:
        raise MeshError(path, "the file is empty")
    if max_bytes is not None and size > max_bytes:
        raise MeshError(path, f"file is {size:,} bytes, over the limit of {max_bytes:,} bytes")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise MeshError(path, f"cannot read the file ({_one_line(exc)})") from None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    reason = text[0].encode("ascii", "backslashreplace").decode() if text else ""
    return f"{type(exc).__name__}: {reason}"[:200] if reason else type(exc).__name__


def _check_elements(path: Path, raw: RawSurface, max_elements: int | None) -> None:
    if max_elements is None:
        return
    count = len(raw.vertices) + (0 if raw.faces is None else len(raw.faces))
    if count > max_elements:
        raise MeshError(path, f"{count:,} vertices + faces, over the limit of {max_elements:,}")


# ------------------------------------------------------------------------------------- checks and repairs


def _check_finite(path: Path, array: np.ndarray, what: str) -> None:
    if np.isfinite(array).all():  # the usual case: one flat pass, the rows counted only when refused
        return
    bad = int(np.count_nonzero(~np.isfinite(array).all(axis=1)))
    if bad:
        raise MeshError(path, f"{bad:,} of {len(array):,} {what} have NaN or infinite coordinates")


def _finish_mesh(path: Path, raw: RawSurface, report: dict) -> Surface:
    vertices, faces = raw.vertices, raw.faces
    if faces is None or len(vertices) == 0 or len(faces) == 0:
        raise MeshError(path, "not a mesh: no vertices or faces could be read")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(path, f"vertices have {vertices.shape[-1]} coordinates each, expected 3 (x y z)")
    checked = check_mesh(vertices, faces)  # every check and repair, in one compiled call
    if checked.problem == "out of range":
        raise MeshError(path, f"faces refer to vertices outside 0..{len(vertices) - 1}")
    if checked.problem == "not finite":
        _check_finite(path, vertices, "vertices")
    removed, topology = checked.removed, checked.topology
    vertices, faces = checked.vertices, checked.faces
    regions = None if raw.regions is None else raw.regions[checked.kept]
    removed["unreferenced_vertices"] += raw.unreferenced
    if checked.problem == "no faces":
        raise MeshError(path, f"all {removed['degenerate_faces']:,} faces are degenerate (zero area)")
    messages = list(raw.warnings)
    outward, flipped, volume = None, False, checked.volume
    if volume is not None:  # closed and consistently oriented
        if volume < 0:
            faces, flipped, volume = faces[:, ::-1].copy(), True, -volume  # each face in its place
            messages.append(
                "inward-facing normals: the closed mesh was oriented inward (negative volume); its faces "
                "were flipped so that outside is positive"
            )
        outward = True
    if topology["boundary_edges"]:
        messages.append(
            f"open surface: {topology['boundary_edges']:,} boundary edges; signed distances near the holes "
            "follow the nearest face's orientation"
        )
    if topology["non_manifold_edges"]:
        messages.append(f"non-manifold: {topology['non_manifold_edges']:,} edges are shared by more than two faces")
    if not topology["consistently_oriented"]:
        messages.append("faces are not consistently oriented: signed distances are unreliable")
    if removed["degenerate_faces"] or removed["duplicate_faces"]:
        messages.append(
            f"removed {removed['degenerate_faces']:,} degenerate and {removed['duplicate_faces']:,} duplicate faces"
        )
    report.update(
        kind="mesh",
        vertices=len(vertices),
        faces=len(faces),
        removed=removed,
        **topology,
        outward=outward,
        flipped=flipped,
        volume=volume,
        bbox=_bbox(checked.low, checked.high),
        area=checked.area,
        units=raw.units,
        normals=None,
        regions=None if raw.region_names is None else len(raw.region_names),
        warnings=messages,
    )
    if raw.cad is not None:
        report["cad"] = raw.cad
    return Surface(str(path), vertices, faces, None, report, regions, raw.region_names)


def _finish_cloud(path: Path, raw: RawSurface, report: dict) -> Surface:
    points = raw.vertices
    if len(points) == 0:
        raise MeshError(path, "no points or faces in the file")
    _check_finite(path, points, "points")
    messages = list(raw.warnings)
    normals, source = raw.normals, "file"
    if normals is not None:
        _check_finite(path, normals, "normals")
        length = np.linalg.norm(normals, axis=1)
        if np.any(length == 0):
            normals = None
            zero = int(np.count_nonzero(length == 0))
            messages.append(f"{zero:,} of {len(length):,} normals in the file are zero: all normals re-estimated")
        else:
            normals = normals / length[:, None]
    if normals is None and len(points) < MIN_POINTS_FOR_NORMALS:
        # Unsigned distances from these points need no normals; a comparison that would use them is
        # refused by the pipeline (see services.pipeline.prepare), and NaN makes any other use visible.
        normals, source = np.full((len(points), 3), np.nan), "none"
        messages.append(f"{len(points)} points are too few to estimate normals: only comparisons that need "
                        "none (unsigned, without a cone) can use this cloud")
    elif normals is None:
        normals, source = estimate_normals(points), "estimated"
        messages.append(
            "normals estimated from the 16 nearest neighbours, oriented consistently and away from the "
            "centroid on average: on a flat or open scan which side is out is a guess"
        )
    low, high = points.min(axis=0), points.max(axis=0)
    report.update(cloud_report(len(points), low, high, raw.units, source, raw.point_attributes, messages))
    return Surface(str(path), points, None, normals, report, point_attributes=raw.point_attributes)


def cloud_report(count: int, low: np.ndarray, high: np.ndarray, units: str | None, normals: str,
                 attributes, warnings: list[str]) -> dict:
    """The checks of a point cloud's report (``load_surface``'s, and a streamed scan's, which never holds
    the points): ``count`` points within the box (3,) ``low`` .. ``high``; ``normals`` "file" | "estimated" |
    "none"; ``attributes`` the names of its per-point attributes."""
    return {
        "kind": "point_cloud", "vertices": count, "faces": 0,
        "removed": {"degenerate_faces": 0, "duplicate_faces": 0, "unreferenced_vertices": 0, "merged_vertices": 0},
        "boundary_edges": None, "non_manifold_edges": None, "watertight": None, "consistently_oriented": None,
        "outward": None, "flipped": False, "volume": None,
        "bbox": {"min": low.tolist(), "max": high.tolist(), "diagonal": float(np.linalg.norm(high - low))},
        "area": None, "units": units, "normals": normals, "regions": None,
        "point_attributes": sorted(attributes), "warnings": warnings,
    }


def _bbox(low: np.ndarray, high: np.ndarray) -> dict:
    return {"min": low.tolist(), "max": high.tolist(), "diagonal": float(np.linalg.norm(high - low))}
