"""The compiled checks of loading (services.surface.repair_kernels, chained by services.surface.check_kernels)
against the numpy implementation they replaced, kept here verbatim as the reference: the same merged vertices
and faces in the same order, the same counts, topology, bounding box, area and volume, on the shared meshes
and on hostile cases."""

from __future__ import annotations

import numpy as np
import pytest

from services.surface import check_kernels, repair, repair_kernels
from services.surface.formats import READERS
from services.surface.load import load_surface

# ------------------------------------------------------------------ the numpy implementation (reference)


def ref_drop_unused(vertices, faces):
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True
    if used.all():
        return vertices, faces, 0
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], int(len(vertices) - used.sum())


def ref_clean_mesh(vertices, faces):
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    vertices, faces, unreferenced = ref_drop_unused(vertices, faces)
    with np.errstate(invalid="ignore"):  # (a signalling NaN is quieted)
        first, group = ref_first_occurrences(vertices + 0.0)
    merged = len(vertices) - len(first)
    if merged:
        vertices, faces = vertices[first], group[faces]
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    with np.errstate(invalid="ignore", over="ignore"):
        cross = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
        longest = np.max([np.einsum("ij,ij->i", e, e) for e in (v1 - v0, v2 - v1, v0 - v2)], axis=0)
        degenerate = repeated | (cross <= repair.DEGENERATE_RATIO * longest)
    faces = faces[~degenerate]
    kept = np.flatnonzero(~degenerate)
    first, _ = ref_first_occurrences(np.sort(faces, axis=1))
    duplicate = len(faces) - len(first)
    faces, kept = faces[first], kept[first]
    vertices, faces, orphaned = ref_drop_unused(vertices, faces)
    removed = {"degenerate_faces": int(degenerate.sum()), "duplicate_faces": int(duplicate),
               "unreferenced_vertices": int(unreferenced + orphaned), "merged_vertices": int(merged)}
    return vertices, faces, removed, kept


def ref_signed_volume(vertices, faces):
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    centre = vertices.mean(axis=0)
    return float(np.einsum("ij,ij->i", v0 - centre, np.cross(v1 - centre, v2 - centre)).sum() / 6.0)


def ref_first_occurrences(rows):
    rows = np.ascontiguousarray(rows)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    bits = rows.view(np.uint64).reshape(len(rows), 3)
    _, start, inverse = np.unique(bits, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(start), dtype=np.int64)
    rank[np.argsort(start)] = np.arange(len(start))
    return np.sort(start), rank[inverse.reshape(-1)]


def ref_mesh_topology(faces):
    n = int(faces.max()) + 1
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a, b = directed[:, 0], directed[:, 1]
    undirected = np.sort(np.minimum(a, b) * n + np.maximum(a, b))
    starts = np.flatnonzero(np.concatenate([[True], undirected[1:] != undirected[:-1]]))
    keys, counts = undirected[starts], np.diff(np.append(starts, len(undirected)))
    forward = np.sort(a * n + b)
    twice = forward[1:][forward[1:] == forward[:-1]]
    twice_key = np.minimum(twice // n, twice % n) * n + np.maximum(twice // n, twice % n)
    boundary, non_manifold = int(np.sum(counts == 1)), int(np.sum(counts > 2))
    return {"boundary_edges": boundary, "non_manifold_edges": non_manifold,
            "watertight": boundary == 0 and non_manifold == 0,
            "consistently_oriented": not bool(np.any(counts[np.searchsorted(keys, twice_key)] == 2))}


# ------------------------------------------------------------------------------------------- helpers


def assert_same_clean(vertices, faces):
    got, expected = repair.clean_mesh(vertices, faces), ref_clean_mesh(vertices, faces)
    np.testing.assert_array_equal(got[0].view(np.uint64), expected[0].view(np.uint64))  # bit for bit
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2] == expected[2]
    np.testing.assert_array_equal(got[3], expected[3])
    if len(got[1]):
        assert repair.mesh_topology(got[1]) == ref_mesh_topology(expected[1])
    return got


def bits(x):
    return np.asarray(x, dtype=np.float64).view(np.uint64)


def assert_same_check(vertices, faces):
    """check_mesh (one compiled call) gives what the numpy steps give one after another, bit for bit."""
    got = repair.check_mesh(vertices, faces)
    v, f, removed, kept = ref_clean_mesh(vertices, faces)
    assert got.problem is None
    np.testing.assert_array_equal(bits(got.vertices), bits(v))
    np.testing.assert_array_equal(got.faces, f)
    np.testing.assert_array_equal(got.kept, kept)
    assert got.removed == removed
    topology = ref_mesh_topology(f)
    assert got.topology == topology
    assert got.low.tolist() == v.min(axis=0).tolist() and got.high.tolist() == v.max(axis=0).tolist()
    v0 = v[f[:, 0]]
    area = float((0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v0, v[f[:, 2]] - v0), axis=1)).sum())
    assert bits(got.area) == bits(area)
    if topology["watertight"] and topology["consistently_oriented"]:
        assert got.volume is not None and bits(got.volume) == bits(ref_signed_volume(v, f))
    else:
        assert got.volume is None
    return got


def unwelded(vertices, faces):
    """Every face with corners of its own (as STL stores them), shuffled face order."""
    order = np.random.default_rng(0).permutation(len(faces))
    return vertices[faces[order]].reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3)


# ------------------------------------------------------------------------------------- shared meshes


@pytest.fixture(scope="module")
def shared(meshes_dir):
    out = []
    for path in sorted(meshes_dir.glob("*.obj")):
        raw = READERS["obj"](path, path.read_bytes(), None)
        out.append((path.stem, raw.vertices, raw.faces))
    assert len(out) >= 5
    return out


def test_shared_meshes_clean_as_the_numpy_implementation(shared):
    for _, vertices, faces in shared:
        assert_same_clean(vertices, faces)


def test_shared_meshes_checked_in_one_call_as_by_the_numpy_steps(shared):
    closed = 0
    for _, vertices, faces in shared:
        closed += assert_same_check(vertices, faces).volume is not None
        assert_same_check(*unwelded(vertices, faces))
        flipped = assert_same_check(vertices, faces[:, ::-1])
        assert flipped.volume is None or flipped.volume < 0
    assert closed >= 2  # the volume is compared, not only skipped


def test_signed_volume_bit_for_bit_as_numpy(shared):
    rng = np.random.default_rng(8)
    cases = [(v, f) for _, v, f in shared]
    cases += [(v + 1e6, f) for _, v, f in shared]  # far from the origin: the centroid matters
    cases.append((rng.normal(size=(3000, 3)) * 10.0 ** rng.integers(-8, 9, size=(3000, 1)),
                  rng.integers(0, 3000, size=(20_000, 3))))
    for vertices, faces in cases:
        assert bits(repair.signed_volume(vertices, faces)) == bits(ref_signed_volume(vertices, faces))


def test_check_mesh_refuses_indices_out_of_range_non_finite_and_all_degenerate():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert repair.check_mesh(vertices, np.array([[0, 1, 3]])).problem == "out of range"
    assert repair.check_mesh(vertices, np.array([[0, -1, 2]])).problem == "out of range"
    infinite = vertices.copy()
    infinite[1, 2] = np.inf
    assert repair.check_mesh(infinite, np.array([[0, 1, 2]])).problem == "not finite"
    nan_unused = np.vstack([vertices, [[np.nan, 0, 0]]])  # every vertex is checked, used or not
    assert repair.check_mesh(nan_unused, np.array([[0, 1, 2]])).problem == "not finite"
    # out of range is told before the coordinates are looked at, as the loader did
    assert repair.check_mesh(infinite, np.array([[0, 1, 5]])).problem == "out of range"
    collinear = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    degenerate = repair.check_mesh(collinear, np.array([[0, 1, 2], [1, 1, 2]]))
    assert degenerate.problem == "no faces" and degenerate.removed["degenerate_faces"] == 2
    assert repair.check_mesh(vertices, np.array([[0, 1, 2]])).problem is None


def test_shared_meshes_unwelded_merge_back_as_the_numpy_implementation(shared):
    for _, vertices, faces in shared:
        v, f = unwelded(vertices, faces)
        got = assert_same_clean(v, f)
        assert got[2]["merged_vertices"] > 0


def test_shared_meshes_with_duplicated_and_permuted_faces(shared):
    rng = np.random.default_rng(1)
    for _, vertices, faces in shared:
        pick = rng.choice(len(faces), len(faces) // 5, replace=False)
        copies = faces[pick][:, rng.permutation(3)]  # the same corners in another order (either winding)
        mixed = np.concatenate([faces, copies])[rng.permutation(len(faces) + len(pick))]
        got = assert_same_clean(vertices, mixed)
        # every copy is a duplicate, except copies of a face that is itself degenerate (dropped as such)
        assert got[2]["duplicate_faces"] + got[2]["degenerate_faces"] >= len(np.unique(np.sort(faces[pick], axis=1),
                                                                                      axis=0))


# ---------------------------------------------------------------------------------------- hostile cases


def test_minus_zero_merges_with_zero_and_nan_rows_merge_only_bit_for_bit():
    nan_a = np.float64(np.nan)
    nan_b = np.frombuffer(np.uint64(0x7FF8000000000001).tobytes(), dtype=np.float64)[0]  # another NaN payload
    # a signalling NaN: numpy's + 0.0 quiets it (the quiet bit set); the kernel reads it through the same addition
    snan = np.frombuffer(np.uint64(0x7FF0000000000001).tobytes(), dtype=np.float64)[0]
    quieted = np.frombuffer(np.uint64(0x7FF8000000000001).tobytes(), dtype=np.float64)[0]
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, -0.0], [nan_a, 0, 0], [nan_a, 0, 0],
                         [nan_b, 0, 0], [0, 0, 1], [snan, 1, 1], [quieted, 1, 1]])
    faces = np.array([[0, 1, 2], [3, 1, 7], [4, 5, 6], [4, 1, 2], [5, 2, 7], [6, 7, 1], [8, 9, 1]])
    assert vertices[8].view(np.uint64)[0] == 0x7FF0000000000001  # still signalling in the input
    got = assert_same_clean(vertices, faces)
    # -0.0 with 0.0, the two identical NaN rows (not the other payload), the signalling NaN with its quiet twin
    assert got[2]["merged_vertices"] == 3


def test_degenerate_faces_repeated_corners_collinear_and_at_the_threshold():
    rng = np.random.default_rng(2)
    n = 20_000
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    t = rng.random((n, 1))
    scale = 10.0 ** rng.uniform(-20, 0, size=(n, 1))  # from exactly collinear to far from the threshold
    offset = rng.normal(size=(n, 3)) * scale * np.linalg.norm(b - a, axis=1, keepdims=True)
    c = a + t * (b - a) + offset
    c[::7] = a[::7] + t[::7] * (b[::7] - a[::7])  # on the line up to rounding
    vertices = np.stack([a, b, c], axis=1).reshape(-1, 3) * 10.0 ** rng.integers(-6, 7, size=(3 * n, 1))
    faces = np.arange(3 * n).reshape(-1, 3)
    faces[::11, 2] = faces[::11, 0]  # a repeated corner
    got = assert_same_clean(vertices, faces)
    removed = got[2]["degenerate_faces"]
    assert n // 11 < removed < n  # some on each side of the threshold


def test_overflowing_coordinates_decide_as_numpy_does():
    big = 1e308
    vertices = np.array([[0.0, 0, 0], [big, 0, 0], [0, big, 0], [-big, -big, 0], [big, big, 1], [1, 2, 3]])
    faces = np.array([[0, 1, 2], [3, 4, 5], [1, 2, 3], [0, 4, 5]])
    assert_same_clean(vertices, faces)


def test_duplicate_faces_in_a_large_fan_bucket_keep_the_first():
    # a fan of 200 triangles around vertex 0 (one bucket, past the insertion-sort size), each repeated
    # with its corners rotated or reversed, the copies placed before some originals
    k = 200
    angle = np.linspace(0, 2 * np.pi, k, endpoint=False)
    vertices = np.vstack([[0.0, 0, 1], np.column_stack([np.cos(angle), np.sin(angle), np.zeros(k)])])
    fan = np.column_stack([np.zeros(k, dtype=np.int64), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k])
    copies = np.concatenate([fan[::2][:, [1, 2, 0]], fan[1::2][:, ::-1]])
    mixed = np.concatenate([fan[:50], copies, fan[50:]])
    got = assert_same_clean(vertices, mixed)
    assert got[2]["duplicate_faces"] == k


def test_topology_of_non_manifold_inconsistent_and_random_soups():
    rng = np.random.default_rng(3)
    for vertices_count, faces_count in ((6, 10), (30, 200), (400, 3000), (50, 5000)):
        faces = rng.integers(0, vertices_count, size=(faces_count, 3))
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        assert repair.mesh_topology(faces) == ref_mesh_topology(faces)
        with_loops = rng.integers(0, vertices_count, size=(faces_count, 3))  # corners repeated too
        assert repair.mesh_topology(with_loops) == ref_mesh_topology(with_loops)


def test_topology_of_a_closed_mesh_flipped_face_and_a_fin():
    tetra = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert repair.mesh_topology(tetra) == ref_mesh_topology(tetra) == {
        "boundary_edges": 0, "non_manifold_edges": 0, "watertight": True, "consistently_oriented": True}
    flipped = tetra.copy()
    flipped[0] = flipped[0, ::-1]
    assert repair.mesh_topology(flipped)["consistently_oriented"] is False
    assert repair.mesh_topology(flipped) == ref_mesh_topology(flipped)
    fin = np.vstack([tetra, [[0, 1, 4]]])  # a third face on edge 0-1
    assert repair.mesh_topology(fin) == ref_mesh_topology(fin)
    assert repair.mesh_topology(fin)["non_manifold_edges"] == 1


def test_empty_and_single_face_meshes():
    empty = repair.clean_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    reference = ref_clean_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    assert empty[0].shape == reference[0].shape == (0, 3) and empty[1].shape == (0, 3) and empty[2] == reference[2]
    unused = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    assert_same_clean(unused, np.array([[0, 1, 2]]))
    only_degenerate = repair.clean_mesh(unused, np.array([[0, 0, 1]]))
    assert only_degenerate[1].shape == (0, 3) and only_degenerate[2] == ref_clean_mesh(unused, [[0, 0, 1]])[2]


def test_first_occurrences_of_integer_and_float_rows_with_many_repeats():
    rng = np.random.default_rng(4)
    for rows in (rng.integers(-3, 3, size=(5000, 3)), rng.integers(0, 2, size=(50_000, 3)).astype(np.float64),
                 np.zeros((10, 3)), rng.normal(size=(1000, 3))):
        got, expected = repair.first_occurrences(rows), ref_first_occurrences(rows)
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])
    frozen = rng.integers(0, 4, size=(100, 3))
    frozen.flags.writeable = False  # as the loader hands out arrays
    np.testing.assert_array_equal(repair.first_occurrences(frozen)[1], ref_first_occurrences(frozen)[1])


def splitmix(x):
    """The kernels' row hash step (splitmix64's finaliser), in numpy."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def test_rows_whose_hashes_collide_exactly_are_still_told_apart():
    # the kernel hashes a row as mix(mix(mix(b0) ^ b1) ^ b2): choosing each row's last word makes every
    # row's 64-bit hash the same, so only the comparison of the rows themselves can group them
    rng = np.random.default_rng(6)
    heads = rng.integers(0, 2**62, size=(300, 2)).astype(np.uint64)
    inner = splitmix(splitmix(heads[:, 0]) ^ heads[:, 1])
    target = np.uint64(0x0123456789ABCDEF)
    last = inner ^ target  # then inner ^ last == target for every row: one hash for all
    rows = np.column_stack([heads, last])
    hashes = splitmix(splitmix(splitmix(rows[:, 0]) ^ rows[:, 1]) ^ rows[:, 2])
    assert len(np.unique(hashes)) == 1 and len(np.unique(rows, axis=0)) == 300
    repeated = rows[rng.integers(0, 300, size=900)]  # each distinct row several times, shuffled
    got, expected = repair.first_occurrences(repeated.view(np.int64)), ref_first_occurrences(repeated.view(np.int64))
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])


# ------------------------------------------------------------------------------------------ compilation


def test_kernels_are_cached_and_warm_up_compiles_the_types_loading_uses(tmp_path):
    kernels = [check_kernels.check, check_kernels.clean, check_kernels.volume_terms,
               repair_kernels.first_rows, repair_kernels.degenerate_faces, repair_kernels.duplicate_faces,
               repair_kernels.edge_counts, repair_kernels.triangle_areas, repair_kernels.bounds]
    assert all(k._cache.__class__.__name__ != "NullCache" for k in kernels)  # njit(cache=True)
    repair_kernels.warm_up()
    check_kernels.warm_up()
    compiled = [len(k.signatures) for k in kernels]
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -0 0 0\nf 1 2 3\nf 5 3 4\nf 2 3 1\n")
    surface = load_surface(path)
    assert surface.report["removed"]["merged_vertices"] == 1 and surface.report["removed"]["duplicate_faces"] == 1
    assert [len(k.signatures) for k in kernels] == compiled  # nothing compiled beyond the warm-up's types


def test_triangle_areas_bit_for_bit_as_numpy(shared):
    rng = np.random.default_rng(5)
    cases = [(v, f) for _, v, f in shared]
    cases.append((rng.normal(size=(3000, 3)) * 10.0 ** rng.integers(-8, 9, size=(3000, 1)),
                  rng.integers(0, 3000, size=(20_000, 3))))
    for vertices, faces in cases:
        v0 = vertices[faces[:, 0]]
        expected = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - v0, vertices[faces[:, 2]] - v0), axis=1)
        np.testing.assert_array_equal(repair.triangle_areas(vertices, faces).view(np.uint64), expected.view(np.uint64))


def test_bounds_are_numpys_min_and_max(shared):
    rng = np.random.default_rng(7)
    signed_zeros = np.array([[0.0, -0.0, 1], [-0.0, 0.0, -1], [0.0, 0.0, -0.0]])
    for points in [v for _, v, _ in shared] + [rng.normal(size=(5000, 3)) * 1e300, signed_zeros, np.ones((1, 3))]:
        low, high = repair.bounds(points)
        assert low.tolist() == points.min(axis=0).tolist() and high.tolist() == points.max(axis=0).tolist()
