"""Units: a scan in metres against a nominal in millimetres measures as if both were in millimetres; the
units are reported, a preset key contradicting a file refused, a likely unit mistake warned about."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import laspy
import numpy as np
import pye57
import pytest

from services.cli import main
from services.errors import MeshError, PresetError
from services.lengthunits import ALIASES, MILLIMETRES
from services.picture.colors import build_scale
from services.picture.plan import legend_text
from services.pipeline import prepare, run_comparison
from services.presets import resolve
from services.surface.load import load_surface
from tests.core.conftest import CUBE_FACES, CUBE_VERTICES, obj_text

SIZE = np.array([100.0, 60.0, 40.0])  # the nominal box, millimetres
TOP, SIDE = 0.5, -0.3  # the scan's offsets (mm): above the top face, inside the face x = 100


def scan_mm() -> np.ndarray:
    """(N, 3) points in mm: a grid 0.5 above the top face and one 0.3 inside the side x = 100, off the edges."""
    u, v = np.meshgrid(np.linspace(20, 80, 25), np.linspace(10, 50, 17), indexing="ij")
    top = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, SIZE[2] + TOP)])
    v, w = np.meshgrid(np.linspace(10, 50, 15), np.linspace(10, 30, 9), indexing="ij")
    side = np.column_stack([np.full(v.size, SIZE[0] + SIDE), v.ravel(), w.ravel()])
    return np.vstack([top, side])


@pytest.fixture
def files(tmp_path) -> dict[str, Path]:
    nominal = tmp_path / "nominal.obj"
    nominal.write_text(obj_text(CUBE_VERTICES * SIZE, CUBE_FACES))
    e57 = tmp_path / "scan.e57"
    metres = scan_mm() / 1000.0
    with pye57.E57(str(e57), mode="w") as writer:
        writer.write_scan_raw({"cartesianX": metres[:, 0], "cartesianY": metres[:, 1], "cartesianZ": metres[:, 2]})
    as_read = load_surface(e57).vertices  # what the E57 holds (pye57 writes single precision)
    np.save(tmp_path / "scan_mm.npy", as_read * 1000.0)
    np.save(tmp_path / "scan_m.npy", as_read)
    return {"nominal": nominal, "e57": e57, "mm": tmp_path / "scan_mm.npy", "m": tmp_path / "scan_m.npy"}


def preset(**units):
    return resolve("asymmetric", {"alignment": {"mode": "none"}, "distance": {"signed": True},
                                  "sampling": {"count": 10_000}, "units": units})


def distances(reference: Path, actual: Path, p) -> np.ndarray:
    comparison = prepare(reference, actual, p)
    return comparison.measure_whole("actual_to_reference").distance, comparison


def test_a_scan_in_metres_measures_as_the_same_scan_in_millimetres(files):
    in_mm, plain = distances(files["nominal"], files["mm"], preset())
    converted, comparison = distances(files["nominal"], files["e57"], preset(reference="mm"))
    np.testing.assert_array_equal(converted, in_mm)
    np.testing.assert_allclose(np.sort(converted), np.sort(np.r_[np.full(425, TOP), np.full(135, SIDE)]),
                               rtol=0, atol=1e-4)  # closed form, to the E57's single precision
    assert comparison.units == {"reference": "mm", "actual": "m", "figures": "mm", "scale_applied": 1000.0,
                                "sources": {"reference": "preset", "actual": "file"}}
    assert plain.units["scale_applied"] == 1.0 and plain.units["figures"] is None
    # the same through a preset key where the file says nothing, in a long spelling
    by_key, _ = distances(files["nominal"], files["m"], preset(reference="millimetres", actual="meters"))
    np.testing.assert_array_equal(by_key, in_mm)


def test_the_summary_reports_the_units_of_its_figures(files, tmp_path):
    summary = run_comparison(files["nominal"], files["e57"], preset(reference="mm"), tmp_path / "out")
    assert summary["units"]["figures"] == "mm" and summary["units"]["scale_applied"] == 1000.0
    assert summary["directions"]["actual_to_reference"]["max"] == pytest.approx(TOP, abs=1e-4)
    assert summary["inputs"]["actual"]["bbox"]["diagonal"] == pytest.approx(
        np.linalg.norm(np.ptp(scan_mm(), axis=0)), rel=1e-6)
    assert not any("unit mistake" in w for w in summary["warnings"])


def test_a_preset_unit_contradicting_the_files_is_refused_naming_the_file(files):
    with pytest.raises(MeshError) as refused:
        prepare(files["nominal"], files["e57"], preset(actual="mm"))
    assert str(refused.value).startswith(f"{files['e57']}: ") and "units.actual" in str(refused.value)


def test_an_unknown_unit_is_refused_by_the_preset():
    with pytest.raises(PresetError, match="units.reference"):
        resolve("asymmetric", {"units": {"reference": "furlong"}})


def test_a_scan_1000_times_off_with_no_units_known_is_warned_about(files):
    comparison = prepare(files["nominal"], files["m"], preset())
    ratio = np.linalg.norm(np.ptp(scan_mm(), axis=0)) / 1000.0 / np.linalg.norm(SIZE)
    assert any("likely a unit mistake" in w and f"{ratio:.3g} times" in w for w in comparison.warnings), \
        comparison.warnings
    told = prepare(files["nominal"], files["m"], preset(reference="mm", actual="m"))
    assert not any("unit mistake" in w for w in told.warnings)
    same = prepare(files["nominal"], files["mm"], preset())
    assert not any("unit mistake" in w for w in same.warnings)


def test_every_spelling_names_a_unit_of_known_size():
    assert set(ALIASES.values()) == set(MILLIMETRES)
    assert MILLIMETRES["in"] == 25.4 and MILLIMETRES["ft"] == pytest.approx(12 * 25.4, rel=1e-15) and MILLIMETRES["m"] == 1000.0


def test_the_cli_compares_a_nominal_with_an_e57_scan(files, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["compare", str(files["nominal"]), str(files["e57"]), "--set", "alignment.mode=none",
                 "--set", "units.reference=mm", "--set", "sampling.count=5000", "--set", "export.formats=[]",
                 "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["units"]["actual"] == "m" and summary["inputs"]["actual"]["format"] == "e57"
    assert summary["directions"]["actual_to_reference"]["max"] == pytest.approx(TOP, abs=1e-4)


def test_the_cli_refuses_a_truncated_e57_with_exit_2_and_one_line(files, tmp_path, capsys):
    cut = tmp_path / "cut.e57"
    cut.write_bytes(files["e57"].read_bytes()[:-100])
    code = main(["compare", str(files["nominal"]), str(cut), "--set", "alignment.mode=none", "--out",
                 str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and str(cut) in err and "Traceback" not in err, err


def test_a_las_in_feet_measures_as_the_same_scan_in_millimetres(files, tmp_path):
    feet = scan_mm() / 304.8
    header = laspy.LasHeader(point_format=0, version="1.2")
    header.scales, header.offsets = [1e-7] * 3, [0.0] * 3
    keys = struct.pack("<12H", 1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, 9002)  # projected, linear unit: foot
    header.vlrs.append(laspy.VLR(user_id="LASF_Projection", record_id=34735, record_data=keys))
    las = laspy.LasData(header)
    las.x, las.y, las.z = feet[:, 0], feet[:, 1], feet[:, 2]
    las.write(str(tmp_path / "scan.las"))
    converted, comparison = distances(files["nominal"], tmp_path / "scan.las", preset(reference="mm"))
    np.save(tmp_path / "exact_mm.npy", scan_mm())
    in_mm, _ = distances(files["nominal"], tmp_path / "exact_mm.npy", preset())
    assert comparison.units["actual"] == "ft" and comparison.units["scale_applied"] == pytest.approx(304.8)
    np.testing.assert_allclose(converted, in_mm, rtol=0, atol=0.5e-7 * 304.8 * np.sqrt(3) + 1e-12)


def test_the_legend_names_the_figures_unit(files):
    p = preset(reference="mm")
    scale = build_scale("viridis", np.array([-0.3, 0.5]))
    summary = {"units": {"figures": "mm"}, "inputs": {"actual": {"units": "meters"}}}
    assert legend_text(summary, p, scale).units == "mm"
    assert legend_text({"inputs": {"actual": {"units": "meters"}}}, p, scale).units == "meters"
