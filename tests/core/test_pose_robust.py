"""The verdict at the pose's uncertainty (``verdict.pose_robust``): the pose moved by two standard deviations
along its weakest direction moves no point by more than ``max_shift``, and the verdict holds only when the
band is farther than that from every deviation that decides it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.alignment.rigid import about_centre, apply, rotation_matrix
from services.distance.engine import surface_distances
from services.pipeline import run_comparison
from services.presets import resolve
from services.results import KEPT
from services.stats import pose_robustness, pose_shift, verdict
from services.surface.load import load_surface
from tests.core.scans import moved_partial_scan


def test_pose_shift_closed_forms():
    """A translation's sd alone: 2 sd; a turn's alone: 2 sd times the radius; independent: the larger."""
    cov = np.zeros((6, 6))
    cov[4, 4] = 0.3**2
    assert pose_shift(cov, 10.0)["max_shift"] == pytest.approx(0.6, rel=1e-12)
    cov = np.zeros((6, 6))
    cov[2, 2] = 1e-3**2
    found = pose_shift(cov, 50.0)
    assert found["max_shift"] == pytest.approx(2 * 1e-3 * 50.0, rel=1e-12)
    assert abs(found["direction"]["rotation_deg"][2]) == pytest.approx(math.degrees(2e-3), rel=1e-12)
    cov[3, 3] = 0.05**2
    assert pose_shift(cov, 50.0)["max_shift"] == pytest.approx(0.1, rel=1e-12)
    # correlated: a turn about z and a slide along x moving together (sd 1 along (1, 1)/sqrt 2 in [r w, t])
    cov = np.zeros((6, 6))
    cov[np.ix_([2, 3], [2, 3])] = 0.5 * np.array([[1 / 4.0, 1 / 2.0], [1 / 2.0, 1.0]])  # radius 2
    assert pose_shift(cov, 2.0)["max_shift"] == pytest.approx(2 * (1 / math.sqrt(2) + 1 / math.sqrt(2)), rel=1e-9)


def _band_case(upper: float, min_share: float = 1.0):
    distance = np.linspace(-0.5, 0.5, 1001)
    status = np.full(len(distance), KEPT)
    points = np.zeros((len(distance), 3))
    tolerance = resolve("tolerance", {"tolerance": {"lower": -1.0, "upper": upper, "min_share": min_share}}).tolerance
    bounds = {"signed": {"max": {"lower": 0.5, "upper": 0.5}, "min": {"lower": -0.5, "upper": -0.5}},
              "max": {"lower": 0.5, "upper": 0.5}, "epsilon": 1e-6, "certified": True}
    options = dict(bounds=bounds, area_weighted=None, confidence=0.95)
    nominal = verdict(distance, status, points, tolerance, signed=True, **options)
    return distance, status, points, tolerance, options, nominal


@pytest.mark.parametrize("upper, holds", [(0.9, True), (0.55, False)])
def test_a_pass_holds_far_inside_the_band_and_not_within_the_shift_of_it(upper, holds):
    distance, status, points, tolerance, options, nominal = _band_case(upper)
    assert nominal["outcome"] == "pass" and nominal["basis"] == "bounds"
    shift = {"max_shift": 0.1, "direction": {"translation": [0.1, 0, 0], "rotation_deg": [0, 0, 0]}}
    found = pose_robustness(distance, status, points, tolerance, signed=True, shift=shift, sigma=2.0,
                            lipschitz=True, nominal="pass", **options)
    assert found["holds"] is holds and found["max_shift"] == 0.1 and found["sigma"] == 2.0
    assert found["outcome_at_shift"] == ("pass" if holds else "fail")  # a sample at 0.5 may move to 0.6
    assert found["outcomes"]["band_widened"] == "pass"


def test_a_fail_by_the_share_holds_only_beyond_the_shift():
    """min_share 0.9 with the top 15% out: fail; widened by a shift that takes most of them back in: not."""
    distance, status, points, tolerance, options, nominal = _band_case(0.35, min_share=0.9)
    assert nominal["outcome"] == "fail" and nominal["basis"] == "share_interval"
    for s, holds in ((0.01, True), (0.12, False)):
        shift = {"max_shift": s, "direction": {"translation": [s, 0, 0], "rotation_deg": [0, 0, 0]}}
        found = pose_robustness(distance, status, points, tolerance, signed=True, shift=shift, sigma=2.0,
                                lipschitz=True, nominal="fail", **options)
        assert found["holds"] is holds, (s, found)


@pytest.fixture(scope="module")
def scan_run(meshes_dir, tmp_path_factory):
    """scan-to-cad on fandisk and a moved partial noisy scan of it (a cloud: its points are its samples)."""
    reference = load_surface(meshes_dir / "fandisk.obj")
    rng = np.random.default_rng(31)
    _, _, truth, seen = moved_partial_scan(reference.vertices, reference.faces, reference.diagonal, count=30_000,
                                           missing=0.4, noise=1e-3 * reference.diagonal, outliers=0.0, reach=0.0,
                                           rng=rng)
    folder = tmp_path_factory.mktemp("pose")
    np.save(folder / "scan.npy", seen)

    def run(lower: float, upper: float) -> dict:
        preset = resolve("scan-to-cad", {"tolerance": {"lower": lower, "upper": upper},
                                         "export": {"formats": [], "samples": False}})
        return run_comparison(meshes_dir / "fandisk.obj", folder / "scan.npy", preset, folder / "out")

    return reference, run, folder / "scan.npy"


def test_the_verdict_at_the_pose_uncertainty_end_to_end(scan_run):
    reference, run, _ = scan_run
    summary = run(-1.0, 1.0)
    robust = summary["verdict"]["pose_robust"]
    assert summary["verdict"]["outcome"] == "pass" and robust["holds"] is True and robust["certified"] is True
    noise = 1e-3 * reference.diagonal
    assert 0.0 < robust["max_shift"] < noise  # 30,000 points pin the pose far below one point's noise
    top = summary["directions"]["actual_to_reference"]["bounds"]["signed"]["max"]["upper"]
    bottom = summary["directions"]["actual_to_reference"]["bounds"]["signed"]["min"]["lower"]
    tight = run(bottom - 10 * robust["max_shift"], top + 0.5 * robust["max_shift"])
    assert tight["verdict"]["outcome"] == "pass"
    assert tight["verdict"]["pose_robust"]["holds"] is False
    assert tight["verdict"]["pose_robust"]["outcome_at_shift"] != "pass"
    assert tight["alignment"]["transform"] == summary["alignment"]["transform"]  # the same fit both times


def test_max_shift_bounds_what_the_two_sigma_motion_does_to_the_distances(scan_run):
    """Move the aligned scan by the reported 2-sigma motion and measure again: no distance changes by more
    than max_shift (1-Lipschitz), and the largest change is a sizeable part of it (the bound is not loose)."""
    reference, run, scan = scan_run
    summary = run(-1.0, 1.0)
    robust = summary["verdict"]["pose_robust"]
    centre = np.asarray(summary["alignment"]["uncertainty"]["centre"])
    placed = apply(np.asarray(summary["alignment"]["transform"]), np.load(scan))
    w = np.radians(robust["direction"]["rotation_deg"])
    motion = about_centre(rotation_matrix(w), np.asarray(robust["direction"]["translation"]), centre)
    before = surface_distances(placed, reference.vertices, reference.faces, signed=True).distance
    after = surface_distances(apply(motion, placed), reference.vertices, reference.faces, signed=True).distance
    change = np.abs(after - before).max()
    assert change <= robust["max_shift"] * (1 + 1e-9)
    assert change > 0.2 * robust["max_shift"]
