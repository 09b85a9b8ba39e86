"""Streamed scans against a reference with regions (OBJ groups, a STEP nominal's faces) and a CAD nominal's
tessellation deflection (issue 13): the streamed run's ``regions``, verdict and bounds against the in-memory
run of the same points (counts, extremes, shares and verdicts exactly, means and RMS to rtol 1e-12), and the
region sums against an exact summation (math.fsum) of the samples the in-memory run writes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from services.pipeline import run_comparison
from services.presets import resolve
from services.regions import RegionSums, region_entries
from services.results import KEPT
from services.streaming import compare
from services.surface.load import load_surface
from tests.cad.part import analytic_faces, analytic_scan, match_regions, plate, write_cloud_ply, write_step
from tests.core.test_streaming import cloud, comparable

EXACT = ("name", "area", "count", "min", "max", "share_in_tolerance", "verdict")


def grouped_sphere(tmp_path, groups=5):
    """An icosphere OBJ whose faces are in ``groups`` OBJ groups by their centre's longitude."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    centre = mesh.triangles_center
    which = ((np.arctan2(centre[:, 1], centre[:, 0]) + np.pi) / (2 * np.pi) * groups).astype(int) % groups
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in mesh.vertices.tolist()]
    for k in range(groups):
        lines += [f"g part{k}"] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces[which == k]]
    (tmp_path / "grouped.obj").write_text("\n".join(lines) + "\n")
    return tmp_path / "grouped.obj"


def assert_same_regions(streamed: dict, memory: dict) -> None:
    got, want = streamed["regions"], memory["regions"]
    assert want and len(got) == len(want)
    for g, w in zip(got, want):
        assert set(g) == set(w)
        for key in EXACT:
            if key in w:
                assert g[key] == w[key], (w["name"], key)
        for key in ("mean", "rms"):
            if w["count"]:
                assert g[key] == pytest.approx(w[key], rel=1e-12, abs=0), (w["name"], key)
            else:
                assert g[key] is None
    rest = [comparable(s) for s in (streamed, memory)]
    for s in rest:
        s.pop("regions")
        s["preset"].pop("streaming")
    assert json.dumps(rest[0], sort_keys=True) == json.dumps(rest[1], sort_keys=True)


def exact_figures(reference_path, samples_npz) -> dict:
    """Per region name: (count, fsum of d, fsum of d**2) of the kept samples, from their partner triangles."""
    reference = load_surface(reference_path)
    with np.load(samples_npz) as arrays:
        kept = arrays["status"] == KEPT
        distance, triangle = arrays["distance"][kept], arrays["index"][kept]
    region = reference.regions[triangle]
    return {name: (int(np.count_nonzero(region == k)), math.fsum(distance[region == k]),
                   math.fsum(distance[region == k] ** 2)) for k, name in enumerate(reference.region_names)}


@pytest.mark.parametrize("preset, chunk", [("tolerance", 20_011), ("tolerance", 200_000), ("asymmetric", 7_919)])
def test_streamed_regions_equal_the_in_memory_ones(tmp_path, preset, chunk):
    reference = grouped_sphere(tmp_path)
    points, normals = cloud(120_000, seed=3, noise=0.01)
    np.save(tmp_path / "scan.npy", np.hstack([points * 1.01, normals]))  # outside the facets: no cancellation
    overrides = {"sampling": {"count": 120_000}, "export": {"formats": []},
                 "statistics": {"percentiles": [99]}, "streaming": {"chunk_size": chunk}}
    if preset == "tolerance":
        overrides["tolerance"] = {"lower": -0.02, "upper": 0.025}
    memory = run_comparison(reference, tmp_path / "scan.npy", resolve(preset, overrides), tmp_path / "m")
    overrides["streaming"] = {"enabled": True, "chunk_size": chunk}
    streamed = compare(reference, tmp_path / "scan.npy", resolve(preset, overrides), tmp_path / "s")
    assert streamed["streaming"]["chunks"] == -(-120_000 // chunk)
    assert_same_regions(streamed, memory)
    regions = streamed["regions"]
    assert sum(r["count"] for r in regions) == streamed["directions"]["actual_to_reference"]["count"]
    if preset == "tolerance":  # the band cuts some regions' samples: shares strictly between 0 and 1
        assert any(0 < r["share_in_tolerance"] < 1 for r in regions)
    exact = exact_figures(reference, tmp_path / "m" / "samples_actual_to_reference.npz")
    for r in regions:
        n, total, squares = exact[r["name"]]
        assert r["count"] == n > 1000
        assert r["mean"] == pytest.approx(total / n, rel=1e-14, abs=0)
        assert r["rms"] == pytest.approx(math.sqrt(squares / n), rel=1e-14, abs=0)


def test_regions_false_in_a_streamed_run(tmp_path):
    reference = grouped_sphere(tmp_path, groups=2)
    np.save(tmp_path / "scan.npy", cloud(500)[0])
    on = resolve("asymmetric", {"streaming": {"enabled": True}, "export": {"formats": []}})
    assert [r["name"] for r in compare(reference, tmp_path / "scan.npy", on, tmp_path / "on")["regions"]] == [
        "part0", "part1"]
    off = resolve("asymmetric", {"streaming": {"enabled": True}, "export": {"formats": []}, "regions": False})
    summary = compare(reference, tmp_path / "scan.npy", off, tmp_path / "off")
    assert summary["streaming"]["streamed"] and summary["regions"] is None


def test_region_sums_merged_chunk_by_chunk_equal_one_pass():
    rng = np.random.default_rng(11)
    region = rng.integers(-1, 7, size=50_000)
    values = rng.normal(0.3, 0.1, size=50_000)
    one, merged = RegionSums.empty(7), RegionSums.empty(7)
    band = resolve("tolerance", {"tolerance": {"lower": 0.1, "upper": 0.5}}).tolerance
    one.add(region, values, band, signed=True, on_surface=0.0)
    for start in range(0, 50_000, 1234):
        merged.add(region[start:start + 1234], values[start:start + 1234], band, signed=True, on_surface=0.0)
    for name in ("count", "low", "high", "inside", "excess"):
        assert np.array_equal(getattr(one, name), getattr(merged, name)), name
    for k in range(7):
        chosen = values[region == k]
        assert one.count[k] == len(chosen) and one.low[k] == chosen.min() and one.high[k] == chosen.max()
        inside = np.count_nonzero((chosen >= 0.1) & (chosen <= 0.5))
        assert one.inside[k] == inside and 0 < inside < len(chosen)
        exact = math.fsum(chosen)
        assert merged.total[k] + merged.total_error[k] == pytest.approx(exact, rel=1e-15, abs=0)
    got = region_entries([f"r{k}" for k in range(7)], np.ones(7), {"actual_to_reference": merged}, signed=True,
                         tolerance=band)
    assert [r["count"] for r in got] == one.count.tolist()


# ------------------------------------------------------------------------------------------------- CAD

DEFLECTION = 1e-3
OFFSET = 0.05  # the front face (y = 0) is moved out by this; every other face by a smaller, distinct amount


@pytest.fixture(scope="module")
def step_scan(tmp_path_factory):
    """A STEP plate (written with OCP), its front region's index and a streamable PLY scan of it."""
    folder = tmp_path_factory.mktemp("cad-stream")
    shape = plate()
    step = write_step(shape, folder / "part.step")
    from services.surface.cad import Tessellation

    nominal = load_surface(step, tessellation=Tessellation(DEFLECTION, 20.0, "cad.deflection"))
    surfaces = analytic_faces(shape)
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    front = [k for k, (s, _) in match.items() if surfaces[s].kind == "plane"
             and abs(abs(surfaces[s].direction[1]) - 1) < 1e-12 and abs(surfaces[s].point[1]) < 1e-12]
    assert len(front) == 1
    offsets = {k: 0.002 * (k + 1) for k in match} | {front[0]: OFFSET}
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match, offsets,
                                       30_000)
    return step, front[0], write_cloud_ply(folder / "scan.ply", points, normals)


@pytest.mark.parametrize("upper, outcome", [(0.1, "pass"), (OFFSET + DEFLECTION / 2, "indeterminate"),
                                            (OFFSET - 2 * DEFLECTION, "fail")])
def test_a_streamed_scan_against_a_step_nominal_equals_the_in_memory_run(step_scan, tmp_path, upper, outcome):
    step, front, scan = step_scan
    overrides = {"sampling": {"count": 30_000}, "distance": {"signed": True},
                 "tolerance": {"lower": -0.1, "upper": upper}, "cad": {"deflection": DEFLECTION},
                 "export": {"formats": []}, "streaming": {"chunk_size": 4_001}}
    memory = run_comparison(step, scan, resolve("tolerance", overrides), tmp_path / "m")
    overrides["streaming"] = {"enabled": True, "chunk_size": 4_001}
    streamed = compare(step, scan, resolve("tolerance", overrides), tmp_path / "s")
    assert streamed["streaming"]["streamed"] and streamed["streaming"]["chunks"] == 8
    assert_same_regions(streamed, memory)
    deflection = streamed["inputs"]["reference"]["cad"]["deflection"]
    bounds = streamed["directions"]["actual_to_reference"]["bounds"]
    assert deflection >= DEFLECTION and bounds["deflection"] == deflection
    assert bounds["signed"]["max"]["upper"] == pytest.approx(OFFSET + deflection, abs=1e-9)
    assert streamed["verdict"]["outcome"] == outcome and streamed["verdict"]["pass"] == (OFFSET <= upper)
    moved = streamed["regions"][front]
    assert moved["mean"] == pytest.approx(OFFSET, abs=1e-9) and moved["verdict"]["outcome"] == outcome
    assert len(streamed["regions"]) == 10 and all(r["count"] > 100 for r in streamed["regions"])


# ------------------------------------------------------------------------------------------------- colours


@pytest.mark.parametrize("sweep", [False, True])
def test_the_nominal_colours_are_those_of_the_samples_in_file_order_whatever_the_chunks(tmp_path, sweep):
    """NominalColours visits a chunk's samples grouped by face where they come in no order of the surface; its
    result must be that of the plain rule in file order: per vertex, the first sample whose closest point on a
    face of the vertex is strictly nearest."""
    from services.distance.engine import DistanceResult, surface_distances
    from services.streaming.picture import BUCKET_SHIFT, NominalColours

    reference = load_surface(grouped_sphere(tmp_path, groups=1))
    once = surface_distances(cloud(3000, seed=8, noise=0.02)[0], reference.vertices, reference.faces)
    # every sample twice, the twin 1.0 further: equally near every corner, so only the tie-break tells them apart
    closest, index = np.vstack([once.closest] * 2), np.concatenate([once.index] * 2)
    distance = np.concatenate([once.distance, once.distance + 1.0])
    if sweep:  # the samples in the order of their faces, as a scanner's sweep has them (the kernel's other path)
        order = np.argsort(index, kind="stable")
        closest, index, distance = closest[order], index[order], distance[order]
    # and a tie across the kernel's face buckets: two samples exactly at vertex 0, the first in file order on a
    # face of a later bucket (the buckets' order alone would let the second win)
    around = np.flatnonzero((reference.faces == 0).any(axis=1))
    late, early = around.max(), around.min()
    assert late >> BUCKET_SHIFT != early >> BUCKET_SHIFT
    closest = np.vstack([closest, reference.vertices[[0, 0]]])
    index, distance = np.r_[index, late, early], np.r_[distance, 5.0, 6.0]
    status = np.where(np.random.default_rng(2).random(6002) < 0.1, 3, KEPT).astype(np.uint8)
    status[-2:] = KEPT
    want_d2, want = np.full(len(reference.vertices), np.inf), np.full(len(reference.vertices), np.nan)
    for i in np.flatnonzero(status == KEPT):  # the plain rule, in file order
        for v in reference.faces[index[i]]:
            d2 = 0.0
            for k in range(3):
                d2 += (closest[i, k] - reference.vertices[v, k]) ** 2
            if d2 < want_d2[v]:
                want_d2[v], want[v] = d2, distance[i]
    assert np.isfinite(want).all() and (want > 0.5).any() and (want < 0.5).any()  # twins won where first excluded
    assert want[0] == 5.0
    for chunk in (6002, 1001, 7):
        colours = NominalColours(reference)
        for first in range(0, 6002, chunk):
            part = slice(first, first + chunk)
            colours.add(DistanceResult(distance[part], closest[part], index[part]), status[part], first)
        assert np.array_equal(colours.best, want) and np.array_equal(colours.best_d2, want_d2), chunk
