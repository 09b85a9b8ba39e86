"""The best fit's candidates in lockstep (best_fits: bit for bit each one's best_fit, pruning), and the
adaptive trim (alignment.trim_mode): its rule in closed form, its bound, and a noisy partial scan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.alignment.align import align, rotation_centre
from services.alignment.fit import CUTOFF, MAD_SCALE, best_fit, best_fits, trimmed
from services.alignment.rigid import apply, pose, rotation_matrix, rotation_vector
from services.errors import PresetError
from services.presets import resolve
from services.surface.load import Surface, load_surface
from tests.conftest import REPO
from tests.core.scans import moved_partial_scan, partial_scan

FLANGE = REPO / "examples" / "flange.obj"


def nudged(truth: np.ndarray, degrees: float, shift: float, rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    return pose(rotation_matrix(axis / np.linalg.norm(axis) * math.radians(degrees)), rng.normal(size=3) * shift) @ truth


@pytest.fixture(scope="module")
def flange_case():
    reference = load_surface(FLANGE)
    rng = np.random.default_rng(31)
    points, inlier = partial_scan(reference.vertices, reference.faces, count=3000, missing=0.3,
                                  noise=1e-3 * reference.diagonal, outliers=0.02, reach=0.05 * reference.diagonal,
                                  rng=rng)
    return reference, points, inlier, rng


@pytest.mark.parametrize("count", [3000, 300])  # 300: fewer points than an engine block, so padded
def test_fits_in_lockstep_are_bit_for_bit_each_start_fitted_alone(flange_case, count):
    reference, points, _, rng = flange_case
    points = points[:count]
    common = dict(centre=rotation_centre(reference), diagonal=reference.diagonal, trim=0.1, max_iterations=40,
                  tolerance=1e-5, first=1024)
    starts = [nudged(np.eye(4), degrees, 0.01 * reference.diagonal * degrees, rng) for degrees in (1, 3, 8, 20)]
    together = best_fits(points, reference.vertices, reference.faces, starts=starts, **common)
    for start, fit in zip(starts, together):
        alone = best_fit(points, reference.vertices, reference.faces, start=start, **common)
        assert np.array_equal(fit.transform, alone.transform)
        assert (fit.iterations, fit.converged, fit.rms) == (alone.iterations, alone.converged, alone.rms)
    assert len({fit.iterations for fit in together}) > 1  # the starts ended at different iterations


def test_pruning_stops_a_stalled_far_worse_fit_then_the_best_left_alone(flange_case):
    reference, points, _, rng = flange_case
    common = dict(centre=rotation_centre(reference), diagonal=reference.diagonal, trim=0.1, max_iterations=30,
                  tolerance=1e-6, first=len(points))
    flipped = pose(rotation_matrix(np.array([math.pi, 0.0, 0.0])), np.zeros(3))  # upside down: a wrong basin
    starts = [nudged(np.eye(4), 2.0, 0.005 * reference.diagonal, rng), flipped]
    plain = best_fits(points, reference.vertices, reference.faces, starts=starts, **common)
    pruned = best_fits(points, reference.vertices, reference.faces, starts=starts, prune=4.0, **common)
    assert plain[1].rms > 4.0 * plain[0].rms  # far worse, with or without pruning
    assert pruned[1].iterations < plain[1].iterations and not pruned[1].converged
    # then the best is the one left running: the choice is made, it stops in the same iteration, where the
    # fit from its start alone stood then (bit for bit)
    assert pruned[0].iterations == pruned[1].iterations < plain[0].iterations and not pruned[0].converged
    common["max_iterations"] = pruned[0].iterations
    alone = best_fit(points, reference.vertices, reference.faces, start=starts[0], **common)
    assert np.array_equal(pruned[0].transform, alone.transform) and pruned[0].rms == alone.rms
    # one start alone is not a choice: it runs to its end
    single = best_fits(points, reference.vertices, reference.faces, starts=starts[:1], prune=4.0,
                       **{**common, "max_iterations": 30})
    assert np.array_equal(single[0].transform, plain[0].transform) and single[0].converged


def test_the_adaptive_trim_keeps_what_lies_within_three_robust_sigma():
    rng = np.random.default_rng(4)
    residual = rng.normal(scale=0.01, size=20_000)
    residual[:400] = rng.uniform(0.2, 1.0, 400) * rng.choice([-1.0, 1.0], 400)  # 2% outliers far out
    keep = trimmed(residual, 0.1, adaptive=True)
    cut = CUTOFF * MAD_SCALE * np.median(np.abs(residual))
    assert np.array_equal(np.sort(keep), np.flatnonzero(np.abs(residual) <= cut))
    assert abs(cut / (3.0 * 0.01) - 1.0) < 0.05  # the robust sigma is the noise's (outliers barely move it)
    assert not np.isin(np.arange(400), keep).any()  # every outlier out
    assert len(keep) / len(residual) > 0.975  # the noise's tails in: about 0.27% of it beyond 3 sigma
    fixed = trimmed(residual, 0.1)
    assert len(fixed) == 18_000


def test_the_adaptive_trim_never_leaves_out_more_than_the_trim_fraction():
    rng = np.random.default_rng(5)
    residual = rng.normal(scale=0.01, size=10_000)
    residual[:3000] = 5.0  # 30% beyond the cut, trim 0.1: the fixed rule's 10%, no more
    keep = trimmed(residual, 0.1, adaptive=True)
    assert np.array_equal(np.sort(keep), np.sort(trimmed(residual, 0.1)))
    assert len(keep) == 9000
    assert len(trimmed(residual, 0.0, adaptive=True)) == 10_000  # trim 0: nothing is ever left out


@pytest.mark.parametrize("name", ["fandisk.obj", "rocker-arm.obj"])
def test_an_adaptive_trim_aligns_a_partial_noisy_scan_and_keeps_the_inliers(meshes_dir, name):
    """40% missing, noise 1e-3 of the diagonal, 2% outliers up to 5% of it; a start 5 degrees off."""
    reference = load_surface(meshes_dir / name)
    diagonal = reference.diagonal
    noise = 1e-3 * diagonal
    rng = np.random.default_rng(77)
    points, inlier, truth, seen = moved_partial_scan(reference.vertices, reference.faces, diagonal, count=100_000,
                                                     missing=0.4, noise=noise, outliers=0.02, reach=0.05 * diagonal,
                                                     rng=rng)
    scan = Surface("scan", seen, None, np.zeros_like(points), {})
    start = nudged(truth, 5.0, 0.02 * diagonal / math.sqrt(3), rng)
    chosen = resolve("asymmetric", {"alignment": {"mode": "best_fit", "trim": 0.1, "trim_mode": "adaptive",
                                                  "transform": start.tolist()}}).alignment
    _, block = align(reference, scan, chosen)
    error = np.array(block["transform"]) @ np.linalg.inv(truth)
    at = points[inlier].mean(axis=0)
    shift = float(np.linalg.norm(apply(error, at[None])[0] - at))
    turn = math.degrees(float(np.linalg.norm(rotation_vector(error[:3, :3]))))
    assert shift < 0.2 * noise and turn < 0.02, (shift / noise, turn)
    assert block["converged"]
    # what is left out: about the outliers (some lie near the surface and stay) and the noise beyond 3 sigma
    assert 0.97 < block["inliers"] < 0.99, block["inliers"]


def test_an_unknown_trim_mode_is_refused():
    with pytest.raises(PresetError, match="trim_mode"):
        resolve("asymmetric", {"alignment": {"mode": "best_fit", "trim_mode": "mad"}})
