"""Mesh repairs that change no geometry, and the checks the loader reports: pure functions on arrays.

Vertex merging (exact duplicates, found by hashing rows), unreferenced vertices, degenerate and duplicate
faces; topology (boundary and non-manifold edges, orientation) and signed volume.
"""

from __future__ import annotations

import numpy as np

# |cross product| below this share of the longest edge squared is zero area up to float64 rounding.
DEGENERATE_RATIO = 64 * np.finfo(np.float64).eps


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 areas of the triangles ``vertices[faces]``."""
    v0 = vertices[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - v0, vertices[faces[:, 2]] - v0), axis=1)


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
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
    kept : (F',) int64, ascending: which input face each output face is (per-face data follows with it)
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
    kept = np.flatnonzero(~degenerate)
    first, _ = first_occurrences(np.sort(faces, axis=1))
    duplicate = len(faces) - len(first)
    faces, kept = faces[first], kept[first]
    vertices, faces, orphaned = _drop_unused(vertices, faces)
    removed = {
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate),
        "unreferenced_vertices": int(unreferenced + orphaned),
        "merged_vertices": int(merged),
    }
    return vertices, faces, removed, kept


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
