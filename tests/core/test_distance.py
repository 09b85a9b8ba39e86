"""surface_distances (exact, unsigned) and sample_distances, checked against brute force and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from services.distance.engine import sample_distances, surface_distances
from services.errors import AbstandInputError

# The unit cube [0, 1]^3, wound counter-clockwise seen from outside.
CUBE = (
    np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float),
    np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
              [2, 3, 7], [2, 7, 6], [1, 2, 6], [1, 6, 5], [0, 4, 7], [0, 7, 3]]),
)


@pytest.fixture
def cube():
    return CUBE


def _segment_distance(p, a, b):
    """(N, F) distances from points p (N, 3) to segments a-b (F, 3)."""
    d = b - a
    dd = np.einsum("fj,fj->f", d, d)
    s = np.einsum("nfj,fj->nf", p[:, None, :] - a[None], d) / np.where(dd > 0, dd, 1.0)
    s = np.clip(np.where(dd > 0, s, 0.0), 0.0, 1.0)
    x = a[None] + s[..., None] * d[None]
    return np.linalg.norm(p[:, None, :] - x, axis=2)


def brute_distances(p, vertices, faces):
    """All pairs: plane projection if it falls inside the triangle, else the nearest edge point."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    area2 = np.linalg.norm(n, axis=1)
    unit = n / np.where(area2 > 0, area2, 1.0)[:, None]
    h = np.einsum("nfj,fj->nf", p[:, None, :] - a[None], unit)
    x = p[:, None, :] - h[..., None] * unit[None]
    # inside test by the signs of the three sub-triangle normals
    inside = np.broadcast_to(area2[None] > 0, h.shape).copy()
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("nfj,fj->nf", np.cross(v[None] - u[None], x - u[None]), n) >= 0
    edges = np.minimum(np.minimum(_segment_distance(p, a, b), _segment_distance(p, b, c)), _segment_distance(p, c, a))
    return np.where(inside, np.abs(h), edges).min(axis=1)


def test_random_triangle_soup_matches_brute_force():
    rng = np.random.default_rng(1)
    vertices = rng.random((60, 3))
    faces = rng.integers(0, 60, (200, 3))
    queries = rng.random((700, 3)) * 1.6 - 0.3
    result = surface_distances(queries, vertices, faces)
    np.testing.assert_allclose(result.distance, brute_distances(queries, vertices, faces), rtol=0, atol=1e-12)
    # the reported point lies at the reported distance, on the reported triangle
    np.testing.assert_allclose(np.linalg.norm(result.closest - queries, axis=1), result.distance, atol=1e-12)
    on_face = [brute_distances(result.closest[i : i + 1], vertices, faces[result.index[i]][None])[0]
               for i in range(700)]
    assert max(on_face) < 1e-12


def test_degenerate_triangles_give_finite_exact_distances():
    rng = np.random.default_rng(2)
    vertices = np.vstack([rng.random((10, 3)), [[0, 0, 0], [1, 1, 1], [2, 2, 2], [0.5, 0.5, 0.5]]])
    faces = np.array([[10, 11, 12], [10, 10, 10], [11, 11, 13], [10, 13, 11], [0, 1, 2], [3, 4, 5], [6, 6, 7]])
    queries = rng.random((400, 3)) * 3 - 0.5
    result = surface_distances(queries, vertices, faces)
    assert np.isfinite(result.distance).all() and np.isfinite(result.closest).all()
    np.testing.assert_allclose(result.distance, brute_distances(queries, vertices, faces), atol=1e-12)


def test_only_degenerate_triangles():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    result = surface_distances(np.array([[1.0, 1, 0], [3, 0, 0], [-1, 0, 0]]), vertices, np.array([[0, 1, 2]]))
    np.testing.assert_allclose(result.distance, [1.0, 1.0, 1.0], atol=1e-15)


def test_points_above_a_plane_are_at_their_height():
    vertices = np.array([[-10.0, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(3)
    queries = np.column_stack([rng.uniform(-9, 9, (500, 2)), rng.uniform(-5, 5, 500)])
    result = surface_distances(queries, vertices, faces)
    np.testing.assert_allclose(result.distance, np.abs(queries[:, 2]), atol=1e-13)
    np.testing.assert_allclose(result.closest[:, :2], queries[:, :2], atol=1e-13)


def test_cube_distances_inside_outside_and_in_corner_regions(cube):
    vertices, faces = cube
    queries = np.array([
        [0.5, 0.5, 0.5],  # centre: 0.5 to every face
        [0.2, 0.5, 0.6],  # inside: nearest face x=0
        [1.3, 0.5, 0.5],  # outside a face
        [1.3, 1.4, 0.5],  # outside an edge: sqrt(0.3^2 + 0.4^2)
        [1.1, 1.2, -0.2],  # outside a corner: sqrt(0.1^2 + 0.2^2 + 0.2^2)
        [-0.3, -0.4, 1.0],  # outside an edge, level with the top face
    ])
    expected = [0.5, 0.2, 0.3, 0.5, 0.3, 0.5]
    np.testing.assert_allclose(surface_distances(queries, vertices, faces).distance, expected, atol=1e-15)


def test_max_distance_leaves_farther_queries_without_partner(cube):
    vertices, faces = cube
    queries = np.array([[0.5, 0.5, 1.2], [0.5, 0.5, 1.5], [0.5, 0.5, 2.0], [0.5, 0.5, 1.25]])
    result = surface_distances(queries, vertices, faces, max_distance=0.25)
    np.testing.assert_allclose(result.distance[[0, 3]], [0.2, 0.25], atol=1e-15)
    assert np.isnan(result.distance[[1, 2]]).all() and np.isnan(result.closest[[1, 2]]).all()
    assert result.index.tolist()[1:3] == [-1, -1] and (result.index[[0, 3]] >= 0).all()


def test_chunking_and_thread_count_give_identical_results():
    import numba

    rng = np.random.default_rng(4)
    vertices, faces = rng.random((80, 3)), rng.integers(0, 80, (300, 3))
    # many ties too: outside the cube's edges and corners several faces share the closest point
    vertices = np.vstack([vertices, CUBE[0] + 2.0])
    faces = np.vstack([faces, CUBE[1] + 80])
    queries = np.vstack([rng.random((3000, 3)), rng.uniform(1.5, 3.5, (3000, 3))])
    whole = surface_distances(queries, vertices, faces, signed=True)
    parts = surface_distances(queries, vertices, faces, signed=True, chunk_size=97)  # chunks of 256
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        single = surface_distances(queries, vertices, faces, signed=True, chunk_size=1000)
    finally:
        numba.set_num_threads(threads)
    for other in (parts, single):
        np.testing.assert_array_equal(whole.distance, other.distance)
        np.testing.assert_array_equal(whole.closest, other.closest)
        np.testing.assert_array_equal(whole.index, other.index)


def test_progress_is_reported_per_chunk_and_reaches_one(cube):
    seen = []
    surface_distances(np.random.default_rng(5).random((1000, 3)), *cube, progress=seen.append, chunk_size=256)
    assert seen == [256 / 1000, 512 / 1000, 768 / 1000, 1.0]


def test_no_queries_give_empty_results(cube):
    seen = []
    result = surface_distances(np.zeros((0, 3)), *cube, signed=True, progress=seen.append)
    assert result.distance.shape == (0,) and result.closest.shape == (0, 3) and result.index.shape == (0,)
    assert seen == [1.0]
    assert sample_distances(np.zeros((0, 3)), np.ones((4, 3))).distance.shape == (0,)


def test_bad_arrays_are_refused_with_the_argument_named(cube):
    vertices, faces = cube
    with pytest.raises(AbstandInputError, match="queries"):
        surface_distances(np.ones((3, 2)), vertices, faces)
    with pytest.raises(AbstandInputError, match="queries.*NaN"):
        surface_distances(np.array([[np.nan, 0, 0]]), vertices, faces)
    with pytest.raises(AbstandInputError, match="faces"):
        surface_distances(np.ones((3, 3)), vertices, faces + 8)
    with pytest.raises(AbstandInputError, match="query_normals"):
        surface_distances(np.ones((3, 3)), vertices, faces, cone_angle=30)


@pytest.mark.parametrize("metric, name", [("euclidean", "euclidean"), ("maximum", "chebyshev"), ("sum", "cityblock")])
def test_samples_mode_metrics_match_cdist(metric, name):
    rng = np.random.default_rng(6)
    queries, targets = rng.random((500, 3)), rng.random((800, 3))
    result = sample_distances(queries, targets, metric=metric, chunk_size=128)
    all_pairs = cdist(queries, targets, metric=name)
    np.testing.assert_allclose(result.distance, all_pairs.min(axis=1), atol=1e-14)
    np.testing.assert_allclose(all_pairs[np.arange(500), result.index], result.distance, atol=1e-14)
    np.testing.assert_array_equal(result.closest, targets[result.index])


def test_samples_mode_sign_and_max_distance():
    targets = np.array([[0.0, 0, 0], [10, 0, 0]])
    normals = np.array([[0.0, 0, 1], [0, 0, 1]])
    queries = np.array([[0.0, 0, 0.5], [10, 0, -2], [5, 0, 40]])
    result = sample_distances(queries, targets, signed=True, target_normals=normals, max_distance=2.0)
    np.testing.assert_allclose(result.distance[:2], [0.5, -2.0])
    assert np.isnan(result.distance[2]) and result.index.tolist() == [0, 1, -1]


def test_samples_mode_cone_finds_the_nearest_target_inside_the_cone():
    rng = np.random.default_rng(7)
    queries, targets = rng.random((300, 3)), rng.random((2000, 3))
    normals = rng.normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    result = sample_distances(queries, targets, query_normals=normals, cone_angle=10.0)
    w = targets[None] - queries[:, None]
    length = np.linalg.norm(w, axis=2)
    in_cone = np.abs(np.einsum("ntj,nj->nt", w, normals)) >= np.cos(np.radians(10.0)) * length
    expected = np.where(in_cone, length, np.inf).min(axis=1)
    expected[np.isinf(expected)] = np.nan
    np.testing.assert_allclose(result.distance, expected, atol=1e-14)
    assert np.isnan(expected).sum() < 30  # most queries find a partner: the search doubled k as needed


def test_real_mesh_matches_brute_force(meshes_dir):
    import trimesh

    mesh = trimesh.load(meshes_dir / "fandisk.obj", process=True)
    vertices, faces = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    rng = np.random.default_rng(8)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    queries = np.vstack([rng.uniform(lo, hi, (150, 3)), vertices[rng.integers(0, len(vertices), 150)] + 1e-3])
    result = surface_distances(queries, vertices, faces)
    expected = np.concatenate([brute_distances(part, vertices, faces) for part in np.array_split(queries, 10)])
    np.testing.assert_allclose(result.distance, expected, atol=1e-12 * mesh.scale)


def test_many_coincident_triangles_keep_the_tree_correct():
    rng = np.random.default_rng(9)
    base = rng.random((3, 3))
    vertices = np.vstack([np.tile(base, (500, 1)), rng.random((30, 3))])
    faces = np.vstack([np.arange(1500).reshape(-1, 3), 1500 + rng.integers(0, 30, (20, 3))])
    queries = rng.random((300, 3)) * 2 - 0.5
    result = surface_distances(queries, vertices, faces)
    np.testing.assert_allclose(result.distance, brute_distances(queries, vertices, faces), atol=1e-12)


def test_morton_order_is_a_permutation_that_keeps_neighbours_together():
    from services.distance.morton import morton_order

    points = np.random.default_rng(10).random((5000, 3))
    order = morton_order(points)
    np.testing.assert_array_equal(np.sort(order), np.arange(5000))
    step = np.linalg.norm(np.diff(points[order], axis=0), axis=1).mean()
    assert step < 0.3 * np.linalg.norm(np.diff(points, axis=0), axis=1).mean()


@pytest.mark.parametrize("n", [1, 2, 3, 1000, 70_000])
def test_morton_order_is_the_order_of_code_then_index_and_the_box_is_numpys(n):
    """The radix sort gives the permutation of the pairs (Z-order code, index) that a lexicographic sort
    gives, on points with many equal codes (rounded, repeated) and distinct ones; the compiled box is
    ``min``/``max`` along the rows."""
    from services.distance.morton import bounds, morton_codes, morton_order

    rng = np.random.default_rng(n)
    for points in (rng.normal(size=(n, 3)) * 100, np.round(rng.normal(size=(n, 3)), 1), np.ones((n, 3))):
        lo, hi = bounds(points)
        np.testing.assert_array_equal(lo, points.min(axis=0))
        np.testing.assert_array_equal(hi, points.max(axis=0))
        extent = float((hi - lo).max())
        codes = morton_codes(points, lo, 1023.0 / extent if extent > 0 else 0.0)
        assert codes.min() >= 0 and codes.max() < 2**30
        np.testing.assert_array_equal(morton_order(points), np.lexsort((np.arange(n), codes)))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), shift=st.floats(-1e3, 1e3))
def test_rigid_motion_of_mesh_and_queries_changes_no_distance(seed, shift):
    import trimesh
    from scipy.spatial.transform import Rotation

    mesh = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(seed)
    queries = rng.uniform(-1.5, 1.5, (200, 3))
    rotation = Rotation.random(random_state=seed).as_matrix()
    move = np.array([shift, -shift / 2, 3.0])
    before = surface_distances(queries, mesh.vertices, mesh.faces, signed=True)
    after = surface_distances(queries @ rotation.T + move, mesh.vertices @ rotation.T + move, mesh.faces, signed=True)
    np.testing.assert_allclose(after.distance, before.distance, atol=1e-9 * (1 + abs(shift)))
    assert (surface_distances(queries, mesh.vertices, mesh.faces).distance >= 0).all()


def test_samples_mode_chunking_gives_identical_results_and_reports_progress():
    rng = np.random.default_rng(11)
    queries, targets = rng.random((1000, 3)), rng.random((500, 3))
    normals = rng.normal(size=(1000, 3))
    seen = []
    parts = sample_distances(queries, targets, query_normals=normals, cone_angle=20, chunk_size=300,
                             progress=seen.append)
    whole = sample_distances(queries, targets, query_normals=normals, cone_angle=20)
    np.testing.assert_array_equal(parts.distance, whole.distance)
    np.testing.assert_array_equal(parts.index, whole.index)
    assert seen == [0.3, 0.6, 0.9, 1.0]
