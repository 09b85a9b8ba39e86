"""Load meshes and point clouds, check them, and refuse bad files clearly.

Meshes (OBJ, PLY, STL, OFF, glTF/GLB) are read through trimesh, PLY triangle strips through plyfile;
point clouds come from PLY files without faces, XYZ text or NPY arrays. Every problem a user can cause
surfaces as :class:`~services.errors.MeshError` naming the file: no parser traceback escapes.

Only repairs that change no geometry are made, each counted in ``report["removed"]``: unreferenced
vertices dropped, vertices at identical positions merged, degenerate and duplicate faces dropped.
Orientation is reported, not silently changed, with one exception: a closed, consistently oriented
mesh whose normals all point inward is flipped (and the report says so), so that outside is positive.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MeshError
from .formats import CLOUD_FORMATS, MESH_FORMATS, RawSurface, read_surface
from .normals import estimate_normals

# |cross product| below this share of the longest edge squared is zero area up to float64 rounding.
DEGENERATE_RATIO = 64 * np.finfo(np.float64).eps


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
    """

    path: str
    vertices: np.ndarray
    faces: np.ndarray | None
    point_normals: np.ndarray | None = None
    report: dict = field(default_factory=dict)

    @property
    def is_point_cloud(self) -> bool:
        return self.faces is None

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding box's diagonal."""
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))


def load_surface(path: str | Path, *, max_bytes: int | None = None, max_elements: int | None = None) -> Surface:
    """Read, check and minimally repair one surface file.

    Parameters
    ----------
    path : str or Path
        A mesh (.obj .ply .stl .off .glb .gltf) or a point cloud (.ply without faces, .xyz, .npy).
    max_bytes : int, optional
        Refuse files larger than this, before parsing.
    max_elements : int, optional
        Refuse files with more than this many vertices + faces.

    Returns
    -------
    Surface
        ``report`` holds: path, format, sha256, bytes, kind ("mesh" | "point_cloud"), vertices, faces,
        removed {degenerate_faces, duplicate_faces, unreferenced_vertices, merged_vertices},
        boundary_edges, non_manifold_edges, watertight, consistently_oriented, outward, flipped,
        bbox {min, max, diagonal}, area, units, normals (clouds: "file" | "estimated") and warnings.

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
    try:
        # a parser's runtime warnings on a bad file ("invalid value encountered in cast") say nothing
        # the checks below do not say better
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            raw = read_surface(path, data, fmt, max_elements)
    except MeshError:
        raise
    except MemoryError:  # typically a corrupt header declaring billions of elements
        raise MeshError(path, "not enough memory to read the file (are the sizes it declares corrupt?)") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file, told in one line
        raise MeshError(path, f"not a readable {fmt.upper()} file ({_one_line(exc)})") from None

    _check_elements(path, raw, max_elements)
    report = {
        "path": str(path),
        "format": fmt,
        "sha256": hashlib.sha256(data).hexdigest(),
        "bytes": len(data),
    }
    if raw.faces is None:
        return _finish_cloud(path, raw, report)
    return _finish_mesh(path, raw, report)


# ------------------------------------------------------------------------------------------------ the file


def _read_bytes(path: Path, max_bytes: int | None) -> bytes:
    if not path.exists():
        raise MeshError(path, "file not found")
    if not path.is_file():
        raise MeshError(path, "not a regular file")
    size = path.stat().st_size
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
    bad = int(np.count_nonzero(~np.isfinite(array).all(axis=1)))
    if bad:
        raise MeshError(path, f"{bad:,} of {len(array):,} {what} have NaN or infinite coordinates")


def _finish_mesh(path: Path, raw: RawSurface, report: dict) -> Surface:
    vertices, faces = raw.vertices, raw.faces
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshError(path, "not a mesh: no vertices or faces could be read")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(path, f"faces refer to vertices outside 0..{len(vertices) - 1}")
    _check_finite(path, vertices, "vertices")
    vertices, faces, removed = clean_mesh(vertices, faces)
    removed["unreferenced_vertices"] += raw.unreferenced
    if len(faces) == 0:
        raise MeshError(path, f"all {removed['degenerate_faces']:,} faces are degenerate (zero area)")
    topology = mesh_topology(faces)
    messages = list(raw.warnings)
    closed = topology["watertight"]
    outward, flipped, volume = None, False, None
    if closed and topology["consistently_oriented"]:
        volume = signed_volume(vertices, faces)
        if volume < 0:
            faces, flipped, volume = faces[:, ::-1].copy(), True, -volume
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
        bbox=_bbox(vertices),
        area=float(triangle_areas(vertices, faces).sum()),
        units=raw.units,
        normals=None,
        warnings=messages,
    )
    return Surface(str(path), vertices, faces, None, report)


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
    if normals is None:
        if len(points) < 3:
            raise MeshError(path, f"{len(points)} points are too few to estimate normals; give normals in the file")
        normals, source = estimate_normals(points), "estimated"
        messages.append(
            "normals estimated from the 16 nearest neighbours, oriented consistently and away from the "
            "centroid on average: on a flat or open scan which side is out is a guess"
        )
    report.update(
        kind="point_cloud",
        vertices=len(points),
        faces=0,
        removed={"degenerate_faces": 0, "duplicate_faces": 0, "unreferenced_vertices": 0, "merged_vertices": 0},
        boundary_edges=None,
        non_manifold_edges=None,
        watertight=None,
        consistently_oriented=None,
        outward=None,
        flipped=False,
        volume=None,
        bbox=_bbox(points),
        area=None,
        units=raw.units,
        normals=source,
        warnings=messages,
    )
    return Surface(str(path), points, None, normals, report)


def _bbox(points: np.ndarray) -> dict:
    low, high = points.min(axis=0), points.max(axis=0)
    return {"min": low.tolist(), "max": high.tolist(), "diagonal": float(np.linalg.norm(high - low))}


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles ``vertices[faces]``."""
    v0 = vertices[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - v0, vertices[faces[:, 2]] - v0), axis=1)


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Repairs that change no geometry.

    Drops vertices no face uses, merges vertices at identical positions, drops degenerate faces
    (a repeated vertex, or zero area up to float64 rounding) and duplicate faces (the same vertex set,
    whatever the winding; the first one is kept), then drops vertices left unused.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F', 3) int64, in the input's order
    removed : dict of counts: unreferenced_vertices, merged_vertices, degenerate_faces, duplicate_faces
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    vertices, faces, unreferenced = _drop_unused(vertices, faces)
    first, group = first_occurrences(vertices + 0.0)  # + 0.0 turns -0.0 into 0.0 so that both merge
    merged = len(vertices) - len(first)
    if merged:  # each merged vertex keeps the place where it first appeared
        vertices, faces = vertices[first], group[faces]
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    longest = np.max([np.einsum("ij,ij->i", e, e) for e in (v1 - v0, v2 - v1, v0 - v2)], axis=0)
    degenerate = repeated | (cross <= DEGENERATE_RATIO * longest)
    faces = faces[~degenerate]
    first, _ = first_occurrences(np.sort(faces, axis=1))
    duplicate = len(faces) - len(first)
    faces = faces[first]
    vertices, faces, orphaned = _drop_unused(vertices, faces)
    removed = {
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate),
        "unreferenced_vertices": int(unreferenced + orphaned),
        "merged_vertices": int(merged),
    }
    return vertices, faces, removed


def first_occurrences(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group identical rows, exactly, keeping the order of first appearance.

    ``np.unique(axis=0)`` sorts rows field by field (12 s for 6M float rows); this sorts a 64-bit hash of
    each row's bytes instead (0.5 s) and checks every group row by row, falling back to ``np.unique`` in
    the (never yet seen) case of a hash collision.

    Parameters
    ----------
    rows : (N, 3) array of an 8-byte dtype (float64 without NaN, or int64)

    Returns
    -------
    first : (U,) int64, ascending: the index of each distinct row's first appearance
    group : (N,) int64: for each row, the position in ``first`` of its distinct row
    """
    rows = np.ascontiguousarray(rows)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    bits = rows.view(np.uint64).reshape(len(rows), 3)
    digest = np.zeros(len(rows), dtype=np.uint64)
    for column in range(3):
        digest = _mix(digest ^ bits[:, column])
    order = np.argsort(digest, kind="stable")  # stable: within a group, the first appearance comes first
    digest, sorted_bits = digest[order], bits[order]
    same_hash = digest[1:] == digest[:-1]
    same_row = np.all(sorted_bits[1:] == sorted_bits[:-1], axis=1)
    del sorted_bits
    if np.any(same_hash & ~same_row):  # a collision: be exact the slow way
        _, start, inverse = np.unique(bits, axis=0, return_index=True, return_inverse=True)
        rank = np.empty(len(start), dtype=np.int64)
        rank[np.argsort(start)] = np.arange(len(start))
        return np.sort(start), rank[inverse.reshape(-1)]
    starts = np.concatenate([[True], ~same_row])
    run = np.cumsum(starts) - 1  # run number of each sorted row
    first_sorted = order[starts]  # first appearance of each run, runs in hash order
    rank = np.empty(len(first_sorted), dtype=np.int64)
    by_appearance = np.argsort(first_sorted)
    rank[by_appearance] = np.arange(len(first_sorted))
    group = np.empty(len(rows), dtype=np.int64)
    group[order] = rank[run]
    return first_sorted[by_appearance], group


def _mix(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser: a bijection of uint64 that spreads every input bit over the output."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _drop_unused(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    if used.all():
        return vertices, faces, 0
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], int(len(vertices) - used.sum())


def mesh_topology(faces: np.ndarray) -> dict:
    """Edge-based checks of a triangle mesh.

    Returns
    -------
    dict
        boundary_edges (edges of one face), non_manifold_edges (edges of three or more faces), watertight
        (neither), consistently_oriented (every edge of exactly two faces is traversed once each way).
    """
    n = int(faces.max()) + 1
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a, b = directed[:, 0], directed[:, 1]
    # plain sorts of int64 keys, no argsort: this runs on every load of meshes with millions of faces
    undirected = np.sort(np.minimum(a, b) * n + np.maximum(a, b))
    starts = np.flatnonzero(np.concatenate([[True], undirected[1:] != undirected[:-1]]))
    keys, counts = undirected[starts], np.diff(np.append(starts, len(undirected)))
    # an edge of two faces is inconsistently wound exactly when both traverse it the same way,
    # i.e. when its directed key appears twice
    forward = np.sort(a * n + b)
    twice = forward[1:][forward[1:] == forward[:-1]]
    twice_key = np.minimum(twice // n, twice % n) * n + np.maximum(twice // n, twice % n)
    boundary, non_manifold = int(np.sum(counts == 1)), int(np.sum(counts > 2))
    return {
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "watertight": boundary == 0 and non_manifold == 0,
        "consistently_oriented": not bool(np.any(counts[np.searchsorted(keys, twice_key)] == 2)),
    }


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed mesh, positive when its faces wind counter-clockwise seen from outside."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    centre = vertices.mean(axis=0)  # about the centroid: less cancellation far from the origin
    return float(np.einsum("ij,ij->i", v0 - centre, np.cross(v1 - centre, v2 - centre)).sum() / 6.0)
