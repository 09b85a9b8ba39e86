"""Streamed scans (issue 13): chunked NPY/PLY sources, the streamed run against the in-memory run of the same
points (statistics bit for bit), chunk boundaries, refusals, and exports within the polygon budget.

Memory is measured by bench/bench_streaming.py, not asserted here (a timed or sized test on a shared
machine says more about the machine than the code)."""

from __future__ import annotations

import copy
import json

import numpy as np
import plyfile
import pytest
import trimesh

from services.cli import main
from services.errors import AbstandInputError, MeshError
from services.pipeline import run_comparison
from services.presets import Histogram, resolve
from services.results import KEPT
from services.stats import direction_statistics
from services.streaming import compare, run_streamed, wants_streaming
from services.streaming.picture import choose, export_points
from services.streaming.statistics import direction_statistics_in_place
from services.surface.streamed import NpySource, PlySource, declared_points, open_stream


def sphere(tmp_path, subdivisions=3):
    path = tmp_path / "sphere.obj"
    trimesh.creation.icosphere(subdivisions=subdivisions).export(path)
    return path


def cloud(n, seed=1, noise=0.01):
    """(n, 3) points near the unit sphere and their radial unit normals."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    return d * (1 + rng.normal(scale=noise, size=(n, 1))), d


def write_ply(path, points, normals=None, colors=None, dtype="f4", extra=b""):
    fields = [(a, dtype) for a in "xyz"] + ([(a, dtype) for a in ("nx", "ny", "nz")] if normals is not None else [])
    fields += [(a, "u1") for a in ("red", "green", "blue")] if colors is not None else []
    rows = np.empty(len(points), dtype=fields)
    for i, a in enumerate("xyz"):
        rows[a] = points[:, i]
    if normals is not None:
        for i, a in enumerate(("nx", "ny", "nz")):
            rows[a] = normals[:, i]
    if colors is not None:
        for i, a in enumerate(("red", "green", "blue")):
            rows[a] = colors[:, i]
    plyfile.PlyData([plyfile.PlyElement.describe(rows, "vertex")], text=False, byte_order="<").write(str(path))
    if extra:
        with open(path, "ab") as f:
            f.write(extra)
    return path


def comparable(summary):
    """What the streamed and the in-memory runs must share: every figure, the inputs, samples, bounds, verdict."""
    s = copy.deepcopy(summary)
    for key in ("timings", "versions", "artifacts", "picture", "streaming"):
        s.pop(key, None)
    return s


# ------------------------------------------------------------------------------------------------- sources


@pytest.mark.parametrize("columns", [3, 6])
def test_npy_chunks_at_every_boundary_give_the_array_exactly(tmp_path, columns):
    points, normals = cloud(10)
    table = np.hstack([points, normals])[:, :columns]
    np.save(tmp_path / "c.npy", table.astype(np.float32))
    source = open_stream(tmp_path / "c.npy")
    assert isinstance(source, NpySource) and source.count == 10 and declared_points(tmp_path / "c.npy") == 10
    for size in (10, 9, 1, 3, 11):
        chunks = list(source.chunks(size))
        assert [len(c.points) for c in chunks] == [min(size, 10 - s) for s in range(0, 10, size)]
        got = np.vstack([c.points for c in chunks])
        assert got.dtype == np.float64 and np.array_equal(got, table[:, :3].astype(np.float32).astype(np.float64))
        if columns == 6:
            n = np.vstack([c.normals for c in chunks])
            assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        else:
            assert all(c.normals is None for c in chunks)


def test_ply_chunks_carry_points_normals_and_colours(tmp_path):
    points, normals = cloud(7)
    colors = np.arange(21, dtype=np.uint8).reshape(7, 3)
    source = open_stream(write_ply(tmp_path / "c.ply", points, normals, colors))
    assert isinstance(source, PlySource) and source.count == 7
    for size in (7, 6, 1):
        chunks = list(source.chunks(size))
        assert np.array_equal(np.vstack([c.points for c in chunks]), points.astype(np.float32).astype(np.float64))
        assert np.array_equal(np.vstack([c.colors for c in chunks]), colors)


@pytest.mark.parametrize("cut", [1, 12, 23])
def test_a_truncated_npy_is_refused_in_one_line(tmp_path, cut):
    np.save(tmp_path / "c.npy", cloud(100)[0])
    data = (tmp_path / "c.npy").read_bytes()
    (tmp_path / "c.npy").write_bytes(data[:-cut])
    with pytest.raises(MeshError) as caught:
        NpySource(tmp_path / "c.npy")
    assert "\n" not in str(caught.value) and "(100, 3)" in str(caught.value) and f"{len(data) - cut:,}" in str(
        caught.value)


@pytest.mark.parametrize("change", ["truncated", "extra"])
def test_a_ply_whose_body_disagrees_with_its_count_is_refused_in_one_line(tmp_path, change):
    path = write_ply(tmp_path / "c.ply", cloud(50)[0], extra=b"\0" * 5 if change == "extra" else b"")
    if change == "truncated":
        path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(MeshError) as caught:
        PlySource(path)
    message = str(caught.value)
    assert "\n" not in message and "declares 50 vertices" in message


def test_what_is_not_a_streamable_cloud_is_left_to_the_in_memory_reader(tmp_path):
    mesh = tmp_path / "mesh.ply"
    trimesh.creation.icosphere(subdivisions=1).export(mesh)
    ascii_cloud = tmp_path / "a.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")]),
                                                 "vertex")], text=True).write(str(ascii_cloud))
    (tmp_path / "c.xyz").write_text("0 0 0\n")
    for path in (mesh, ascii_cloud, tmp_path / "c.xyz"):
        assert declared_points(path) is None
    with pytest.raises(MeshError, match="ASCII PLY is not read in chunks"):
        PlySource(ascii_cloud)
    with pytest.raises(MeshError, match="only vertex-only clouds"):
        PlySource(mesh)


def test_a_non_finite_point_is_refused_naming_it(tmp_path):
    points = cloud(20)[0]
    points[13, 1] = np.nan
    np.save(tmp_path / "c.npy", points)
    with pytest.raises(MeshError, match="point 13 "):
        list(NpySource(tmp_path / "c.npy").chunks(5))


# ------------------------------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("signed", [True, False])
@pytest.mark.parametrize("histogram", [Histogram(), Histogram(signed=False, bins=7), Histogram(range=(-0.01, 0.02))])
def test_the_in_place_statistics_are_those_of_stats_bit_for_bit(signed, histogram):
    rng = np.random.default_rng(5)
    distance = rng.normal(scale=0.01, size=100_003)
    distance[::17] = 0.0
    distance[::29] = 1e-14  # on the surface: binned as 0, above the edge at 0
    distance[::31] = -1e-14  # ... and so are these, below it
    status = np.where(rng.random(len(distance)) < 0.1, 3, KEPT).astype(np.uint8)
    distance[status == 3] = np.nan
    kwargs = dict(signed=signed, percentiles=[1, 99.9], histogram_settings=histogram, on_surface=1e-12)
    want = direction_statistics(distance if signed else np.abs(distance), status, **kwargs)
    for chunk in (7, 1 << 22):
        got = direction_statistics_in_place((distance if signed else np.abs(distance)).copy(), status, chunk=chunk,
                                            **kwargs)
        assert json.dumps(got) == json.dumps(want)  # keys, their order and every bit of every number


def test_the_in_place_statistics_of_nothing_kept():
    kwargs = dict(signed=True, percentiles=[5], histogram_settings=Histogram(), on_surface=0.0)
    status = np.full(4, 3, np.uint8)
    assert (direction_statistics_in_place(np.full(4, np.nan), status, **kwargs)
            == direction_statistics(np.full(4, np.nan), status, **kwargs))


def test_the_decimation_is_a_sorted_distinct_subset_of_the_size_asked():
    for population, size in ((1000, 999), (1000, 10), (10, 10), (5_000_000, 100_000)):
        rows = choose(population, size, seed=3)
        assert len(rows) == size and (np.diff(rows) > 0).all() and rows[0] >= 0 and rows[-1] < population
    # uniform: every row about equally often over many draws
    hits = np.bincount(np.concatenate([choose(20, 5, seed) for seed in range(4000)]), minlength=20)
    assert abs(hits / 4000 - 0.25).max() < 0.03
    assert export_points(10**8, 2_000_000, 1_000_000) == 1_000_000
    assert export_points(500, 2_000_000, 10) == 500
    assert export_points(10**8, 2_000_000, 3_000_000) == 200_000


# ------------------------------------------------------------------------------------------------- the run


def test_a_streamed_run_of_two_million_points_equals_the_in_memory_run(tmp_path):
    reference = sphere(tmp_path)
    points, normals = cloud(2_000_000)
    np.save(tmp_path / "scan.npy", np.hstack([points, normals]))
    overrides = {"sampling": {"count": 2_000_000}, "export": {"formats": [], "samples": False},
                 "tolerance": {"lower": -0.02, "upper": 0.02}, "statistics": {"percentiles": [99, 99.9]},
                 "streaming": {"chunk_size": 300_001}}
    preset = resolve("tolerance", overrides)
    memory = run_comparison(reference, tmp_path / "scan.npy", preset, tmp_path / "memory")
    streamed = compare(reference, tmp_path / "scan.npy", resolve("tolerance", {**overrides, "streaming": {
        "enabled": True, "chunk_size": 300_001}}), tmp_path / "streamed")
    assert streamed["streaming"]["streamed"] and streamed["streaming"]["chunks"] == 7
    want, got = comparable(memory), comparable(streamed)
    got["preset"].pop("streaming"), want["preset"].pop("streaming")
    assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True)
    assert streamed["streaming"]["peak_rss_bytes"] > 0 and "streaming" not in memory


@pytest.mark.parametrize("chunk", [997, 996, 1, 10_000])
def test_chunk_boundaries_change_nothing_with_a_subset_an_upper_bound_and_certified_bounds(tmp_path, chunk):
    reference = sphere(tmp_path, 2)
    points, normals = cloud(997, seed=chunk, noise=0.03)
    write_ply(tmp_path / "scan.ply", points, normals, dtype="f8")
    overrides = {"sampling": {"count": 600}, "export": {"formats": []}, "distance": {"upper_bound": 0.05},
                 "streaming": {"enabled": True, "chunk_size": chunk}}
    memory = run_comparison(reference, tmp_path / "scan.ply", resolve("asymmetric", overrides), tmp_path / "m")
    streamed = compare(reference, tmp_path / "scan.ply", resolve("asymmetric", overrides), tmp_path / "s")
    assert streamed["streaming"]["chunks"] == -(-997 // chunk)
    assert json.dumps(comparable(streamed), sort_keys=True) == json.dumps(comparable(memory), sort_keys=True)
    assert streamed["directions"]["actual_to_reference"]["excluded"]["upper_bound"] > 0
    with np.load(tmp_path / "s" / "samples_actual_to_reference.npz") as got, \
            np.load(tmp_path / "m" / "samples_actual_to_reference.npz") as want:
        rows = got["row"]  # the file rows sampled, in file order: the in-memory run's samples
        assert np.array_equal(points[rows], want["points"])
        assert np.array_equal(got["distance"], want["distance"], equal_nan=True)
        assert np.array_equal(got["status"], want["status"])
    certified = {**overrides, "distance": {}, "statistics": {"certify": True}}
    memory = run_comparison(reference, tmp_path / "scan.ply", resolve("asymmetric", certified), tmp_path / "m2")
    streamed = compare(reference, tmp_path / "scan.ply", resolve("asymmetric", certified), tmp_path / "s2")
    assert json.dumps(comparable(streamed), sort_keys=True) == json.dumps(comparable(memory), sort_keys=True)


def test_the_exports_keep_to_the_polygon_budget_and_colour_the_nominal(tmp_path):
    reference = sphere(tmp_path, 2)  # 320 faces, 162 vertices
    points, _ = cloud(20_000, noise=0.02)
    np.save(tmp_path / "scan.npy", points)
    preset = resolve("asymmetric", {"sampling": {"count": 20_000}, "export": {"polygon_budget": 1000},
                                    "streaming": {"enabled": True, "chunk_size": 3000}})
    summary = run_streamed(reference, tmp_path / "scan.npy", preset, tmp_path / "out")
    faces = 320
    shown = summary["streaming"]["exported_points"]
    assert shown == 1000 - faces and summary["picture"]["ply"]["actual"]["vertices"] == shown
    assert summary["picture"]["obj"]["surface_faces"] + summary["picture"]["obj"]["legend_faces"] <= 1000
    names = {a["name"] for a in summary["artifacts"]}
    assert {"actual.ply", "reference.ply", "scene.obj", "scene.glb", "preview.png", "legend.png"} <= names
    shown_points = plyfile.PlyData.read(str(tmp_path / "out" / "actual.ply"))["vertex"]
    assert len(shown_points.data) == shown
    nominal = plyfile.PlyData.read(str(tmp_path / "out" / "reference.ply"))
    assert len(nominal["face"].data) == faces
    coloured = nominal["vertex"]["distance"]
    assert np.isfinite(coloured).sum() == summary["streaming"]["nominal_vertices_coloured"] == 162
    # each vertex's value is that of the sample whose closest point on a face of the vertex is nearest it
    mesh = trimesh.load(reference, process=False)
    with np.load(tmp_path / "out" / "samples_actual_to_reference.npz") as arrays:
        distance = arrays["distance"]
    closest, _, triangle = trimesh.proximity.closest_point(mesh, points)
    v = 17
    on = np.flatnonzero((mesh.faces[triangle] == v).any(axis=1))
    nearest = on[np.argmin(np.linalg.norm(closest[on] - mesh.vertices[v], axis=1))]
    assert coloured[v] == pytest.approx(distance[nearest], abs=1e-6)  # the PLY's float32


def test_what_a_streamed_run_cannot_do_exactly_is_refused_in_one_line(tmp_path):
    reference = sphere(tmp_path, 1)
    np.save(tmp_path / "scan.npy", cloud(100)[0])
    for overrides, words in (({"directions": "both"}, "directions=both: the reference->actual distances need an "
                                                      "index over all 100 points"),
                             ({"distance": {"cone_angle": 30}}, "distance.cone_angle"),
                             ({"alignment": {"mode": "best_fit"}}, "alignment.mode=best_fit")):
        preset = resolve("asymmetric", {**overrides, "streaming": {"enabled": True}})
        with pytest.raises(AbstandInputError, match=words) as caught:
            compare(reference, tmp_path / "scan.npy", preset, tmp_path / "out")
        assert "\n" not in str(caught.value)
    code = main(["compare", str(reference), str(tmp_path / "scan.npy"), "--set", "streaming.enabled=true",
                 "--set", "directions=both", "--out", str(tmp_path / "cli"), "--quiet"])
    assert code == 2


def test_a_scan_in_metres_is_streamed_in_the_reference_unit(tmp_path):
    reference = sphere(tmp_path, 2)
    points = cloud(500, noise=0.02)[0]
    np.save(tmp_path / "mm.npy", points)
    np.save(tmp_path / "m.npy", points / 1000)
    base = {"streaming": {"enabled": True}, "export": {"formats": []}, "units": {"reference": "mm"}}
    same = compare(reference, tmp_path / "mm.npy", resolve("asymmetric", {**base, "units": {"reference": "mm",
                   "actual": "mm"}}), tmp_path / "a")
    metres = compare(reference, tmp_path / "m.npy", resolve("asymmetric", {**base, "units": {"reference": "mm",
                     "actual": "m"}}), tmp_path / "b")
    assert metres["units"]["scale_applied"] == 1000 and metres["units"]["figures"] == "mm"
    for key in ("mean", "max", "rms"):
        assert metres["directions"]["actual_to_reference"][key] == pytest.approx(
            same["directions"]["actual_to_reference"][key], rel=1e-9)


def test_when_a_scan_is_streamed(tmp_path):
    np.save(tmp_path / "scan.npy", cloud(100)[0])
    scan = tmp_path / "scan.npy"
    assert not wants_streaming(scan, resolve("asymmetric"))  # 100 points, under the default threshold
    assert wants_streaming(scan, resolve("asymmetric", {"streaming": {"threshold": 99}}))
    assert not wants_streaming(scan, resolve("asymmetric", {"streaming": {"threshold": 100}}))
    assert wants_streaming(scan, resolve("asymmetric", {"streaming": {"enabled": True}}))
    assert not wants_streaming(scan, resolve("asymmetric", {"streaming": {"enabled": False, "threshold": 1}}))
    assert resolve("asymmetric").streaming.threshold == 20_000_000


def test_the_cli_streams_a_large_cloud_and_prints_its_summary(tmp_path, capsys):
    reference = sphere(tmp_path, 1)
    points, normals = cloud(5000)
    write_ply(tmp_path / "scan.ply", points, normals)
    code = main(["compare", str(reference), str(tmp_path / "scan.ply"), "--set", "streaming.threshold=4999",
                 "--set", "streaming.chunk_size=1234", "--set", "export.formats=[]", "--out", str(tmp_path / "out")])
    assert code == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["streaming"]["streamed"] and summary["streaming"]["chunks"] == 5
    assert summary["samples"]["actual_to_reference"]["actual"] == 5000  # sampling.count 200,000: every point
    assert "actual_to_reference: 5,000 samples" in capsys.readouterr().out
