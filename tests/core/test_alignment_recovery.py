"""Alignment recovers known rigid motions: exact copies from any start pose (initial = global), a partial
noisy scan with outliers, and the CLI's scan-to-cad run printing the pose.

bench/bench_alignment.py runs the same with 40 poses per mesh and Open3D beside it; here a few poses per
mesh keep the suite's time in bounds.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from services.alignment.align import align, moved
from services.alignment.rigid import apply, rotation_vector
from services.distance.engine import surface_distances
from services.presets import resolve
from services.surface.load import Surface, load_surface
from tests.conftest import REPO
from tests.core.scans import moved_partial_scan, random_pose

SHARED = ["fandisk.obj", "stanford-bunny.obj", "ogre.obj", "rocker-arm.obj", "spot.obj"]
POSES = 3  # random start poses per shared mesh here (the bench: 40)
GLOBAL = dict(mode="best_fit", initial="global")


def settings(**alignment):
    return resolve("asymmetric", {"alignment": alignment}).alignment


def errors(found: np.ndarray, truth: np.ndarray, at: np.ndarray, diagonal: float) -> tuple[float, float]:
    """(translation error at the point ``at`` / diagonal, rotation error in degrees) of ``found`` vs ``truth``."""
    error = found @ np.linalg.inv(truth)
    shift = apply(error, at[None])[0] - at
    return float(np.linalg.norm(shift)) / diagonal, math.degrees(float(np.linalg.norm(rotation_vector(error[:3, :3]))))


@pytest.mark.parametrize("name", SHARED)
def test_exact_copies_are_recovered_exactly_from_any_pose(meshes_dir, name):
    reference = load_surface(meshes_dir / name)
    rng = np.random.default_rng(sum(map(ord, name)))
    centre = reference.vertices.mean(axis=0)
    for _ in range(POSES):
        truth = random_pose(reference.diagonal, rng)  # up to 180 degrees about a random axis, up to a diagonal
        _, block = align(reference, moved(reference, np.linalg.inv(truth)), settings(**GLOBAL))
        shift, turn = errors(np.array(block["transform"]), truth, centre, reference.diagonal)
        assert shift < 1e-6 and turn < 1e-4, (name, shift, turn)
        assert block["converged"] and block["unconstrained"] == []


def test_the_flange_is_recovered_up_to_its_free_turn_about_its_axis():
    """A revolved part: the turn about its axis is determined only by the 96 facets (a 3.75 degree period),
    so it is named free and held; everything else is recovered exactly, from any pose."""
    reference = load_surface(REPO / "examples" / "flange.obj")
    rng = np.random.default_rng(12)
    for _ in range(POSES):
        truth = random_pose(reference.diagonal, rng)
        _, block = align(reference, moved(reference, np.linalg.inv(truth)), settings(**GLOBAL))
        assert [item["kind"] for item in block["unconstrained"]] == ["rotation"]
        assert math.degrees(math.acos(abs(block["unconstrained"][0]["axis"][2]))) < 1.0
        error = np.array(block["transform"]) @ np.linalg.inv(truth)  # a turn about the z axis, nothing else
        on_axis = apply(error, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 30.0]]))
        assert np.abs(on_axis - [[0, 0, 0], [0, 0, 30.0]]).max() < 1e-6 * reference.diagonal
        axis = rotation_vector(error[:3, :3])
        assert np.linalg.norm(axis[:2]) < math.radians(1e-4)


@pytest.mark.parametrize("name", ["fandisk.obj", "stanford-bunny.obj"])
def test_a_partial_noisy_scan_with_outliers_is_aligned_to_a_fraction_of_its_noise(meshes_dir, name):
    """40% of the surface missing, noise 1e-3 of the diagonal per axis, 2% outliers up to 5% of it; any pose."""
    reference = load_surface(meshes_dir / name)
    diagonal = reference.diagonal
    noise = 1e-3 * diagonal
    rng = np.random.default_rng(99)
    points, inlier, truth, seen = moved_partial_scan(reference.vertices, reference.faces, diagonal, count=100_000,
                                                     missing=0.4, noise=noise, outliers=0.02, reach=0.05 * diagonal,
                                                     rng=rng)
    scan = Surface("scan", seen, None, np.zeros_like(points), {})
    _, block = align(reference, scan, resolve("scan-to-cad").alignment)
    found = np.array(block["transform"])
    shift, turn = errors(found, truth, points[inlier].mean(axis=0), diagonal)
    assert shift * diagonal < 0.2 * noise and turn < 0.02, (shift, turn)
    kept = surface_distances(apply(found, scan.vertices[inlier]), reference.vertices, reference.faces).distance
    expected = noise * math.sqrt(2.0 / math.pi)  # E|N(0, noise)|: the distance to a plane of isotropic noise
    assert abs(np.abs(kept).mean() / expected - 1.0) < 0.1
    # scan-to-cad's adaptive trim: the outliers out (some lie near the surface and stay) and the noise's tails
    # beyond 3 sigma, far less than the 10% a fixed trim would leave out
    assert block["converged"] and 0.97 < block["inliers"] < 0.99, block["inliers"]
    assert all(s is not None and 0 < s < noise for s in block["uncertainty"]["translation"])


def test_cli_scan_to_cad_prints_the_pose_and_a_verdict(meshes_dir, tmp_path):
    reference = load_surface(meshes_dir / "fandisk.obj")
    rng = np.random.default_rng(5)
    _, _, truth, seen = moved_partial_scan(reference.vertices, reference.faces, reference.diagonal, count=50_000,
                                           missing=0.4, noise=1e-3 * reference.diagonal, outliers=0.0, reach=0.0,
                                           rng=rng)
    np.save(tmp_path / "scan.npy", seen)
    done = subprocess.run([sys.executable, "-m", "services.cli", "compare", str(meshes_dir / "fandisk.obj"),
                           str(tmp_path / "scan.npy"), "--preset", "scan-to-cad", "--set", "tolerance.lower=-0.05",
                           "--set", "tolerance.upper=0.05", "--set", "export.formats=[]", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    pose_lines = [line for line in done.stdout.splitlines() if line.startswith("pose (best_fit")]
    assert len(pose_lines) == 1 and "converged" in pose_lines[0]
    assert "verdict: PASS" in done.stdout
    assert "at the pose's uncertainty (2 sigma, points moved up to " in done.stdout and "): holds" in done.stdout
