"""The best fit's passes over its points: the fit on all points stops after one pass when the contraction the
subsample before measured says the steps to come are within the pose's precision, and the pose it stops at
is within that precision of a fit run to the end; each subsample is placed by a kernel that gives rigid.apply's
numbers; the mesh moments the initial pose starts from, in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

import services.alignment.fit as fit_module
from services.alignment.align import moved, rotation_centre
from services.alignment.fit import PRECISION, best_fit
from services.alignment.initial import mesh_moments
from services.alignment.kernels import posed
from services.alignment.rigid import apply, pose, rotate, rotation_matrix, rotation_vector
from services.distance.index import IndexCache
from services.surface.load import Surface, load_surface
from tests.core.scans import partial_scan


def box(a: float, b: float, c: float) -> tuple[np.ndarray, np.ndarray]:
    """The surface of the box [0, a] x [0, b] x [0, c], two triangles a side, outward."""
    v = np.array([[x, y, z] for x in (0.0, a) for y in (0.0, b) for z in (0.0, c)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))]
    return v, np.array(faces)


def test_mesh_moments_of_a_moved_box_surface_are_the_closed_form():
    a, b, c = 1.0, 2.0, 3.0
    vertices, faces = box(a, b, c)
    area = 2.0 * (a * b + b * c + c * a)
    # x on the two faces normal to it is +-a/2 (area bc each); uniform on [-a/2, a/2] on the other four
    variance = [(s[0] ** 2 * s[1] * s[2] / 2.0 + s[0] ** 2 * s[0] * (s[1] + s[2]) / 6.0) / area
                for s in ((a, b, c), (b, c, a), (c, a, b))]
    turn = pose(rotation_matrix(np.array([0.3, -1.1, 0.7])), np.array([10.0, -4.0, 2.5]))
    centroid, covariance = mesh_moments(apply(turn, vertices), faces)
    r = turn[:3, :3]
    assert np.allclose(centroid, apply(turn, np.array([[a / 2, b / 2, c / 2]]))[0], rtol=0, atol=1e-12)
    assert np.allclose(covariance, r @ np.diag(variance) @ r.T, rtol=0, atol=1e-12)


def test_a_subsample_is_placed_with_the_numbers_of_rigid_apply():
    rng = np.random.default_rng(8)
    points = rng.normal(size=(5000, 3)) * 100.0
    index = rng.permutation(5000)[:3000]
    matrix = pose(rotation_matrix(rng.normal(size=3)), rng.normal(size=3) * 50.0)
    centre = np.array([1.0, -2.0, 3.0])
    base = np.empty((3000, 3))
    reach = posed(points, index, matrix, centre, base)
    expected = apply(matrix, points[index])
    assert np.array_equal(base, expected)  # bit for bit: the same order of sums
    assert reach == np.sqrt(((expected - centre) ** 2).sum(axis=1)).max()


def test_a_moved_surface_has_the_numbers_of_rigid_apply_and_rotate():
    rng = np.random.default_rng(9)
    points = rng.normal(size=(4000, 3)) * 30.0
    normals = rng.normal(size=(4000, 3))
    normals[:10] = 0.0  # zero normals (a cloud without them) stay zero, signs included
    matrix = pose(rotation_matrix(rng.normal(size=3)), rng.normal(size=3) * 5.0)
    out = moved(Surface("scan", points, None, normals, {}), matrix)
    assert np.array_equal(out.vertices, apply(matrix, points))
    assert np.array_equal(out.point_normals, rotate(matrix, normals))
    assert np.array_equal(np.signbit(out.point_normals), np.signbit(rotate(matrix, normals)))


@pytest.fixture(scope="module")
def noisy_scan(meshes_dir):
    reference = load_surface(meshes_dir / "rocker-arm.obj")
    diagonal = reference.diagonal
    rng = np.random.default_rng(41)
    points, _ = partial_scan(reference.vertices, reference.faces, count=100_000, missing=0.4, noise=1e-3 * diagonal,
                             outliers=0.02, reach=0.05 * diagonal, rng=rng)
    start = pose(rotation_matrix(np.array([1.0, 2.0, -1.0]) / math.sqrt(6) * math.radians(3.0)),
                 np.array([0.3, -0.2, 0.1]) * 0.01 * diagonal)
    return reference, points, start


def test_the_fit_on_all_points_ends_in_one_pass_within_its_precision_of_a_fit_run_to_the_end(noisy_scan,
                                                                                              monkeypatch):
    reference, points, start = noisy_scan
    centre = rotation_centre(reference)
    common = dict(start=start, centre=centre, diagonal=reference.diagonal, trim=0.1, trim_mode="adaptive",
                  index=IndexCache(), max_iterations=100)
    sizes = []
    measure = fit_module.surface_distances

    def counted(queries, *args, **kwargs):
        sizes.append(len(queries))
        return measure(queries, *args, **kwargs)

    monkeypatch.setattr(fit_module, "surface_distances", counted)
    stopped = best_fit(points, reference.vertices, reference.faces, precision=PRECISION, tolerance=1e-9, **common)
    assert stopped.converged
    assert sizes.count(len(points)) == 1, sizes  # one pass over all points
    assert sizes.count(32768) >= 2  # the subsample before measured its contraction: two steps or more
    sizes.clear()
    ended = best_fit(points, reference.vertices, reference.faces, precision=None, tolerance=1e-13, **common)
    assert sizes.count(len(points)) > 2, sizes
    # the two poses apart in standard deviations of the pose all points determine (the fit's coordinates)
    motion = stopped.transform @ np.linalg.inv(ended.transform)
    x = np.r_[rotation_vector(motion[:3, :3]) * ended.scale, apply(motion, centre[None])[0] - centre]
    apart = math.sqrt(float(x @ ended.hessian @ x) / ended.sigma2)
    assert apart <= PRECISION, apart
    assert apart > 0.0  # it did stop early: a pass more would have moved it
