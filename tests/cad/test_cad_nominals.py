"""STEP and IGES nominals: read through Open CASCADE, tessellated within the deflection, faces as regions,
measured per region against a scan made analytically with known offsets per face."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.errors import MeshError
from services.pipeline import run_comparison
from services.presets import resolve
from services.surface.cad import SIZE_DEFLECTION, Tessellation
from services.surface.load import load_surface
from tests.cad.part import (
    HOLE_RADIUS,
    SIZE,
    analytic_faces,
    analytic_scan,
    facet_points,
    match_regions,
    plate,
    write_cloud_ply,
    write_iges,
    write_step,
)

REPO = Path(__file__).resolve().parents[2]
DEFLECTION = 1e-3
ON_PLANE = 1e-9  # float64 rounding of the tessellation's nodes on a plane or cylinder at this size
OFFSET = 0.05  # the front face (y = 0) of the scan is moved out by this


@pytest.fixture(scope="module")
def shape():
    return plate()


@pytest.fixture(scope="module")
def files(shape, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("cad")
    return {"step": write_step(shape, folder / "part.step"), "iges": write_iges(shape, folder / "part.igs"),
            "folder": folder}


@pytest.fixture(scope="module")
def nominal(files):
    return load_surface(files["step"], tessellation=Tessellation(DEFLECTION, 20.0, "cad.deflection"))


@pytest.fixture(scope="module")
def surfaces(shape):
    return analytic_faces(shape)


def _front(nominal, match, surfaces) -> int:
    """The region of the face y = 0 (plane with normal along y through the origin)."""
    found = [k for k, (s, _) in match.items() if surfaces[s].kind == "plane"
             and abs(abs(surfaces[s].direction[1]) - 1) < 1e-12 and abs(surfaces[s].point[1]) < 1e-12]
    assert len(found) == 1
    return found[0]


def test_step_read_in_millimetres_with_named_faces_watertight_and_outward(nominal, shape):
    r = nominal.report
    assert r["format"] == "step" and r["units"] == "millimeters"
    assert nominal.region_names == [f"f{k}" for k in range(10)]  # the names written into the file
    assert r["regions"] == 10 and r["cad"]["faces"] == 10
    assert r["watertight"] and r["consistently_oriented"] and r["outward"] and not r["flipped"]
    assert r["cad"]["requested"] == DEFLECTION and r["cad"]["from"] == "cad.deflection"
    assert r["cad"]["deflection"] >= DEFLECTION and r["cad"]["triangles"] == r["faces"]
    np.testing.assert_allclose(r["bbox"]["min"], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r["bbox"]["max"], SIZE, atol=1e-12)
    assert len(nominal.regions) == len(nominal.faces) and set(np.unique(nominal.regions)) == set(range(10))


def test_every_vertex_on_its_face_and_every_facet_within_the_deflection(nominal, surfaces):
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    assert sorted(s for s, _ in match.values()) == list(range(10))  # each region is one face of the part
    assert max(d for _, d in match.values()) < ON_PLANE
    kinds = sorted(surfaces[s].kind for s, _ in match.values())
    assert kinds == ["cylinder"] * 3 + ["plane"] * 7  # two holes, the fillet; six sides cut, the chamfer
    rng = np.random.default_rng(0)
    worst_cylinder = 0.0
    for k, (s, _) in match.items():
        facets = nominal.faces[nominal.regions == k]
        points = facet_points(nominal.vertices, facets, 20, rng)
        distance = surfaces[s].distance(points)
        assert distance.max() <= DEFLECTION * (1 + 1e-9), (k, distance.max())
        if surfaces[s].kind == "cylinder":
            worst_cylinder = max(worst_cylinder, distance.max())
    # a chord of a circle of radius r through angle a deviates r (1 - cos(a/2)): the mesher used the budget
    assert worst_cylinder > 0.2 * DEFLECTION


def test_areas_of_regions_against_closed_forms(nominal, surfaces, tmp_path, files):
    scan = tmp_path / "flat.ply"
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces,
                                       match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces),
                                       {}, 2000)
    write_cloud_ply(scan, points, normals)
    preset = resolve("asymmetric", {"sampling": {"count": 2000}, "cad": {"deflection": DEFLECTION},
                                    "export": {"samples": False}})
    summary = run_comparison(files["step"], scan, preset, tmp_path / "out")
    by_kind: dict[str, list[float]] = {}
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    for k, region in enumerate(summary["regions"]):
        by_kind.setdefault(surfaces[match[k][0]].kind, []).append(region["area"])
    # each hole's wall is 2 pi r h; the chords' polygon is short of it by at most the sagitta's share
    hole = 2 * np.pi * HOLE_RADIUS * SIZE[2]
    assert sum(np.isclose(by_kind["cylinder"], hole, rtol=DEFLECTION / HOLE_RADIUS)) == 2


def test_scan_with_one_face_moved_shows_it_in_its_region_and_zero_elsewhere(nominal, surfaces, files, tmp_path):
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    front = _front(nominal, match, surfaces)
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match,
                                       {front: OFFSET}, 60_000)
    scan = write_cloud_ply(tmp_path / "scan.ply", points, normals)
    preset = resolve("tolerance", {"sampling": {"count": 60_000}, "distance": {"signed": True},
                                   "cad": {"deflection": DEFLECTION}, "export": {"samples": False}})
    summary = run_comparison(files["step"], scan, preset, tmp_path / "out")
    regions = summary["regions"]
    assert [r["name"] for r in regions] == nominal.region_names
    assert sum(r["count"] for r in regions) == summary["directions"]["actual_to_reference"]["count"]
    moved = regions[front]
    assert moved["count"] > 1000
    for key in ("min", "mean", "max", "rms"):
        assert moved[key] == pytest.approx(OFFSET, abs=1e-9), key
    for k, region in enumerate(regions):
        if k != front:
            assert region["count"] > 0
            assert max(abs(region["min"]), abs(region["max"])) <= DEFLECTION * (1 + 1e-9), region
            assert region["share_in_tolerance"] == 1.0 and region["verdict"]["pass"]
    assert summary["inputs"]["reference"]["cad"]["deflection"] == pytest.approx(DEFLECTION)


@pytest.mark.parametrize("upper, outcome", [(0.1, "pass"), (OFFSET + DEFLECTION / 2, "indeterminate"),
                                            (OFFSET - DEFLECTION / 2, "indeterminate"),
                                            (OFFSET - 2 * DEFLECTION, "fail")])
def test_verdict_within_the_deflection_of_the_band_is_indeterminate(nominal, surfaces, files, tmp_path, upper,
                                                                    outcome):
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    front = _front(nominal, match, surfaces)
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match,
                                       {front: OFFSET}, 5000)
    scan = write_cloud_ply(tmp_path / "scan.ply", points, normals)
    preset = resolve("tolerance", {"sampling": {"count": 5000}, "distance": {"signed": True},
                                   "tolerance": {"lower": -0.1, "upper": upper},
                                   "cad": {"deflection": DEFLECTION}, "export": {"samples": False}})
    summary = run_comparison(files["step"], scan, preset, tmp_path / "out")
    verdict = summary["verdict"]
    bounds = summary["directions"]["actual_to_reference"]["bounds"]
    deflection = summary["inputs"]["reference"]["cad"]["deflection"]
    assert bounds["deflection"] == deflection
    # the cloud's points are all measured: its extremes are exact to the facets, then widened
    assert bounds["signed"]["max"]["upper"] == pytest.approx(OFFSET + deflection, abs=1e-9)
    assert verdict["outcome"] == outcome
    assert verdict["pass"] == (OFFSET <= upper)  # the samples' verdict, as before
    assert summary["regions"][front]["verdict"]["outcome"] == ("pass" if outcome == "pass" else outcome)


def test_default_deflection_from_the_band_else_from_the_size(files):
    from services.pipeline import tessellation

    band = tessellation(resolve("tolerance", {"tolerance": {"lower": -0.2, "upper": 0.05}}))
    assert (band.deflection, band.source) == (pytest.approx(0.005), "tolerance")
    size = load_surface(files["step"], tessellation=tessellation(resolve("asymmetric")))
    diagonal = float(np.linalg.norm(SIZE))
    assert size.report["cad"]["from"] == "size"
    # Open CASCADE's bounding box is enlarged by its tolerance (1e-7): the diagonal is the part's to 1e-6
    assert size.report["cad"]["requested"] == pytest.approx(SIZE_DEFLECTION * diagonal, rel=1e-6)


def test_iges_the_same_part(files, surfaces):
    iges = load_surface(files["iges"], tessellation=Tessellation(DEFLECTION))
    r = iges.report
    assert r["format"] == "igs" and r["units"] == "millimeters" and r["watertight"] and r["outward"]
    assert iges.region_names == [f"face-{n}" for n in range(1, 11)]  # IGES faces carry no names here
    match = match_regions(iges.vertices, iges.faces, iges.regions, surfaces)
    assert sorted(s for s, _ in match.values()) == list(range(10))
    assert max(d for _, d in match.values()) < ON_PLANE
    np.testing.assert_allclose(r["bbox"]["max"], SIZE, atol=1e-9)


def test_a_step_file_in_metres_is_read_in_millimetres(shape, tmp_path):
    path = write_step(shape, tmp_path / "metres.step", unit="M")
    assert "SI_UNIT($,.METRE.)" in path.read_text().replace(" ", "") or ".METRE." in path.read_text()
    surface = load_surface(path, tessellation=Tessellation(DEFLECTION))
    np.testing.assert_allclose(surface.report["bbox"]["max"], SIZE, atol=1e-9)
    assert surface.report["units"] == "millimeters"


def _vertex_only_step(path: Path) -> Path:
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.gp import gp_Pnt
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    writer = STEPControl_Writer()
    writer.Transfer(BRepBuilderAPI_MakeVertex(gp_Pnt(1, 2, 3)).Vertex(), STEPControl_AsIs)
    writer.Write(str(path))
    return path


def test_bad_cad_files_are_refused_in_one_line(files, tmp_path):
    step = files["step"].read_bytes()
    cut = tmp_path / "cut.step"
    cut.write_bytes(step[: len(step) // 2])
    iges = files["iges"].read_bytes()
    cut_iges = tmp_path / "cut.igs"
    cut_iges.write_bytes(iges[: len(iges) // 2])
    garbage = tmp_path / "garbage.stp"
    garbage.write_bytes(b"ISO-10303-21;\nthis is no STEP at all\nEND-ISO-10303-21;\n")
    cases = {
        _vertex_only_step(tmp_path / "point.step"): "no solid, shell or face",
        cut: "cut short",
        cut_iges: "cut short",
        garbage: "STEP",
        tmp_path / "text.step": "does not begin with ISO-10303-21",
    }
    (tmp_path / "text.step").write_text("solid nothing\n")
    for path, words in cases.items():
        with pytest.raises(MeshError) as caught:
            load_surface(path)
        text = str(caught.value)
        assert words in text and "\n" not in text and str(path) in text, text


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def test_cli_scan_to_cad_gives_per_region_figures_and_refuses_a_cut_step(nominal, surfaces, files, tmp_path):
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    front = _front(nominal, match, surfaces)
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match,
                                       {front: OFFSET}, 20_000)
    write_cloud_ply(tmp_path / "scan.ply", points, normals)
    (tmp_path / "part.step").write_bytes(files["step"].read_bytes())
    # the command for an aligned scan: mode=none alone turns scan-to-cad's alignment off
    done = _cli("compare", "part.step", "scan.ply", "--preset", "scan-to-cad", "--set", "alignment.mode=none",
                "--set", f"cad.deflection={DEFLECTION}",
                "--set", "export.formats=[\"obj\"]", "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["verdict"]["outcome"] == "pass" and summary["verdict"]["basis"] == "bounds"
    regions = summary["regions"]
    assert regions[front]["mean"] == pytest.approx(OFFSET, abs=1e-9)
    assert all(r["verdict"] == {"pass": True, "outcome": "pass", "basis": "bounds"} for r in regions)
    scene = (tmp_path / "out" / "scene.obj").read_text()
    for name in nominal.region_names:
        assert f" region_{name}\n" in scene
    data = files["step"].read_bytes()
    (tmp_path / "cut.step").write_bytes(data[: len(data) * 2 // 3])
    refused = _cli("compare", "cut.step", "scan.ply", "--out", "bad", cwd=tmp_path)
    assert refused.returncode == 2
    assert len(refused.stderr.strip().splitlines()) == 1 and "cut short" in refused.stderr


def test_regions_false_turns_them_off(files, tmp_path, nominal, surfaces):
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match, {}, 2000)
    scan = write_cloud_ply(tmp_path / "scan.ply", points, normals)
    preset = resolve("tolerance", {"regions": False, "cad": {"deflection": DEFLECTION}, "sampling": {"count": 2000},
                                   "export": {"formats": ["obj"], "samples": False}})
    summary = run_comparison(files["step"], scan, preset, tmp_path / "out")
    assert summary["regions"] is None
    assert "region_" not in (tmp_path / "out" / "scene.obj").read_text()


def test_an_upload_is_checked_without_open_cascade(files):
    """The API process checks an uploaded STEP file's completeness only; Open CASCADE loads in the job."""
    code = (
        "import io, sys\n"
        "from services.errors import MeshError\n"
        "from services.jobs.inputs import check_input_file\n"
        f"data = open({str(files['step'])!r}, 'rb').read()\n"
        "check_input_file(io.BytesIO(data), 'part.step')\n"
        "try:\n"
        "    check_input_file(io.BytesIO(data[:1000]), 'part.step')\n"
        "except MeshError as exc:\n"
        "    print(exc)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'OCP'))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    refused, modules = done.stdout.strip().splitlines()
    assert "part.step" in refused and "cut short" in refused and modules == "[]"


def test_the_cache_of_loaded_surfaces_keys_a_cad_file_on_its_tessellation_too(files):
    from services.surface.load import SurfaceCache

    cache = SurfaceCache(1 << 30)
    fine, coarse = Tessellation(DEFLECTION), Tessellation(10 * DEFLECTION)
    first = load_surface(files["step"], cache=cache, tessellation=fine)
    again = load_surface(files["step"], cache=cache, tessellation=fine)
    other = load_surface(files["step"], cache=cache, tessellation=coarse)
    assert (cache.hits, cache.misses) == (1, 2)
    assert np.array_equal(first.regions, again.regions) and again.region_names == first.region_names
    assert not again.regions.flags.writeable
    assert len(other.faces) < len(first.faces) and other.report["cad"]["requested"] == 10 * DEFLECTION
