"""Scanner formats: files written here with the formats' own libraries (pye57, laspy with lazrs, lib3mf) or
as text (PTS, XYZ), read back and compared with what was written; damaged ones refused in one line."""

from __future__ import annotations

import locale
import struct
import sys
from pathlib import Path

import laspy
import lib3mf
import numpy as np
import pye57
import pytest
from laspy.vlrs.known import WktCoordinateSystemVlr
from pye57 import libe57
from scipy.spatial.transform import Rotation

from services.errors import MeshError
from services.jobs import check_input_file
from services.surface.load import load_surface
from services.surface.readers import read_surface
from services.surface.scanners import open_point_source

RNG = np.random.default_rng(13)


def refusal(path: Path) -> str:
    """Load ``path`` expecting a one-line MeshError naming it; return the problem."""
    with pytest.raises(MeshError) as caught:
        load_surface(path)
    assert str(caught.value).startswith(f"{path}: ") and "\n" not in str(caught.value), str(caught.value)
    return caught.value.problem


# ---------------------------------------------------------------------------------------------- E57

POSES = [  # (w, x, y, z) unit quaternion, translation: one scan turned about z, one about a slanted axis
    (np.array([np.cos(0.35), 0.0, 0.0, np.sin(0.35)]), np.array([1.5, -2.0, 0.25])),
    (np.r_[np.cos(0.6), np.sin(0.6) * np.array([1.0, 2.0, 2.0]) / 3.0], np.array([-4.0, 3.0, 10.0])),
]


def write_e57(path: Path, scans: list[dict], poses=POSES) -> Path:
    with pye57.E57(str(path), mode="w") as e57:
        for data, (rotation, translation) in zip(scans, poses, strict=True):
            e57.write_scan_raw(data, rotation=rotation, translation=translation)
    return path


def e57_scan(n: int, invalid: np.ndarray | None = None) -> dict:
    p = RNG.normal(size=(n, 3)) * [2.0, 1.0, 0.5]
    data = {"cartesianX": p[:, 0], "cartesianY": p[:, 1], "cartesianZ": p[:, 2],
            "intensity": RNG.random(n).astype(np.float32),
            "colorRed": RNG.integers(0, 256, n).astype(np.uint8),
            "colorGreen": RNG.integers(0, 256, n).astype(np.uint8),
            "colorBlue": RNG.integers(0, 256, n).astype(np.uint8)}
    if invalid is not None:
        data["cartesianInvalidState"] = invalid.astype(np.int8)
    return data


def in_world(data: dict, pose) -> np.ndarray:
    """The scan's points in the file's world frame, by scipy's quaternion (x, y, z, w order); pye57 writes
    coordinates in single precision."""
    (w, x, y, z), translation = pose
    local = np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]])
    local = local.astype(np.float32).astype(np.float64)
    return Rotation.from_quat([x, y, z, w]).apply(local) + translation


def test_e57_with_two_scans_reads_every_point_in_the_world_frame_with_intensity_and_colour(tmp_path):
    scans = [e57_scan(3000), e57_scan(2000)]
    path = write_e57(tmp_path / "two.e57", scans)
    cloud = load_surface(path)
    expected = np.vstack([in_world(data, pose) for data, pose in zip(scans, POSES, strict=True)])
    np.testing.assert_allclose(cloud.vertices, expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(cloud.point_attributes["intensity"],
                                  np.concatenate([s["intensity"] for s in scans]))
    colors = np.vstack([np.column_stack([s["colorRed"], s["colorGreen"], s["colorBlue"]]) for s in scans])
    np.testing.assert_array_equal(cloud.point_attributes["colors"], colors)
    assert cloud.report["units"] == "meters" and cloud.report["point_attributes"] == ["colors", "intensity"]


def test_e57_chunks_are_bounded_and_make_up_the_whole_file(tmp_path):
    scans = [e57_scan(2500), e57_scan(1100)]
    path = write_e57(tmp_path / "two.e57", scans)
    source = open_point_source(path)
    chunks = list(source.chunks(700))
    assert source.count == 3600 and source.units == "meters"
    assert all(0 < len(c.points) <= 700 for c in chunks)
    np.testing.assert_array_equal(np.vstack([c.points for c in chunks]), load_surface(path).vertices)


def test_e57_rows_flagged_invalid_are_left_out(tmp_path):
    invalid = np.zeros(1000, dtype=bool)
    invalid[::7] = True
    scans = [e57_scan(1000, invalid), e57_scan(500, np.zeros(500, dtype=bool))]
    cloud = load_surface(write_e57(tmp_path / "holes.e57", scans))
    expected = np.vstack([in_world(scans[0], POSES[0])[~invalid], in_world(scans[1], POSES[1])])
    np.testing.assert_allclose(cloud.vertices, expected, rtol=0, atol=1e-12)
    assert len(cloud.point_attributes["intensity"]) == len(expected)


def test_an_e57_scan_in_spherical_coordinates_is_read_as_cartesian(tmp_path):
    n = 400
    r, azimuth, elevation = RNG.uniform(1, 10, n), RNG.uniform(-3.1, 3.1, n), RNG.uniform(-1.5, 1.5, n)
    path = tmp_path / "spherical.e57"
    with pye57.E57(str(path), mode="w") as e57:  # pye57 writes Cartesian scans only: the nodes by hand
        imf = e57.image_file
        scan = libe57.StructureNode(imf)
        scan.set("guid", libe57.StringNode(imf, "{spherical-scan}"))
        prototype = libe57.StructureNode(imf)
        for name, (low, high) in (("sphericalRange", (0.0, 100.0)), ("sphericalAzimuth", (-np.pi, np.pi)),
                                  ("sphericalElevation", (-np.pi / 2, np.pi / 2))):
            prototype.set(name, libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE, low, high))
        points = libe57.CompressedVectorNode(imf, prototype, libe57.VectorNode(imf, True))
        scan.set("points", points)
        e57.data3d.append(scan)
        arrays, buffers = e57.make_buffers(["sphericalRange", "sphericalAzimuth", "sphericalElevation"], n)
        arrays["sphericalRange"][:], arrays["sphericalAzimuth"][:], arrays["sphericalElevation"][:] = (
            r, azimuth, elevation)
        writer = points.writer(buffers)
        writer.write(n)
        writer.close()
    xyz = load_surface(path).vertices
    np.testing.assert_allclose(np.linalg.norm(xyz, axis=1), r, rtol=1e-14)
    np.testing.assert_allclose(np.arctan2(xyz[:, 1], xyz[:, 0]), azimuth, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.arcsin(xyz[:, 2] / r), elevation, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cut", [8, 1024, 20_000])
def test_a_truncated_e57_is_refused(tmp_path, cut):
    data = write_e57(tmp_path / "whole.e57", [e57_scan(3000), e57_scan(3000)]).read_bytes()
    (tmp_path / "cut.e57").write_bytes(data[:-cut])
    assert "E57" in refusal(tmp_path / "cut.e57")


# ------------------------------------------------------------------------------------------ LAS, LAZ


def write_las(path: Path, n: int = 5000, *, vlrs=()) -> tuple[Path, np.ndarray, laspy.LasData]:
    """A LAS or LAZ (by suffix) of point format 2 (colour) with mm resolution; returns what it holds."""
    header = laspy.LasHeader(point_format=2, version="1.2")
    header.scales = [0.001, 0.001, 0.001]
    header.offsets = [1000.0, 2000.0, 0.0]
    header.vlrs.extend(vlrs)
    las = laspy.LasData(header)
    points = RNG.normal(size=(n, 3)) * 5 + [1000.0, 2000.0, 30.0]
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.intensity = RNG.integers(0, 65536, n).astype(np.uint16)
    for channel in ("red", "green", "blue"):
        las[channel] = RNG.integers(0, 65536, n).astype(np.uint16)
    las.return_number[:] = 1
    las.number_of_returns[:] = 1
    las.write(str(path))
    return path, points, las


@pytest.mark.parametrize("suffix", ["las", "laz"])
def test_las_and_laz_read_back_the_points_written_with_scale_and_offset_applied(tmp_path, suffix):
    path, points, las = write_las(tmp_path / f"scan.{suffix}")
    cloud = load_surface(path)
    on_grid = np.round((points - [1000.0, 2000.0, 0.0]) / 0.001) * 0.001 + [1000.0, 2000.0, 0.0]
    np.testing.assert_allclose(cloud.vertices, on_grid, rtol=0, atol=1e-9)
    assert np.abs(cloud.vertices - points).max() <= 0.0005 + 1e-9  # within half the file's resolution
    np.testing.assert_array_equal(cloud.point_attributes["intensity"], np.asarray(las.intensity, dtype=np.float32))
    rgb = np.column_stack([np.asarray(las[c]) for c in ("red", "green", "blue")])
    np.testing.assert_array_equal(cloud.point_attributes["colors"], np.round(rgb / 257.0).astype(np.uint8))
    assert cloud.report["units"] == "meters"
    source = open_point_source(path)
    chunks = list(source.chunks(1234))
    assert source.count == 5000 and all(len(c.points) <= 1234 for c in chunks)
    np.testing.assert_array_equal(np.vstack([c.points for c in chunks]), cloud.vertices)


def test_a_las_whose_geokeys_say_feet_is_read_in_feet(tmp_path):
    # GeoKeyDirectory: version 1.1.0, 2 keys; GTModelType = projected (1), ProjLinearUnits = foot (9002)
    keys = struct.pack("<12H", 1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, 9002)
    vlr = laspy.VLR(user_id="LASF_Projection", record_id=34735, record_data=keys)
    path, _, _ = write_las(tmp_path / "feet.las", 100, vlrs=[vlr])
    assert load_surface(path).report["units"] == "feet"
    geographic = laspy.VLR(user_id="LASF_Projection", record_id=34735,
                           record_data=struct.pack("<8H", 1, 1, 0, 1, 1024, 0, 1, 2))
    path, _, _ = write_las(tmp_path / "degrees.las", 100, vlrs=[geographic])
    assert "geographic" in refusal(path)


@pytest.mark.parametrize(("unit", "expected"), [('"foot",0.3048', "feet"), ('"metre",1', "meters"),
                                                ('"US survey foot",0.304800609601219', None)])
def test_a_las_whose_wkt_names_its_linear_unit_is_read_in_that_unit(tmp_path, unit, expected):
    wkt = f'PROJCS["plant grid",GEOGCS["WGS 84",UNIT["degree",0.0174532925199433]],UNIT[{unit}]]'
    path, _, _ = write_las(tmp_path / "wkt.las", 100, vlrs=[WktCoordinateSystemVlr(wkt)])
    if expected is None:
        assert "US survey foot" in refusal(path)
    else:
        assert load_surface(path).report["units"] == expected


@pytest.mark.parametrize("suffix", ["las", "laz"])
@pytest.mark.parametrize("cut", [7, 2000])
def test_a_truncated_las_or_laz_is_refused(tmp_path, suffix, cut):
    path, _, _ = write_las(tmp_path / f"whole.{suffix}", 20_000)
    (tmp_path / f"cut.{suffix}").write_bytes(path.read_bytes()[:-cut])
    assert "truncated" in refusal(tmp_path / f"cut.{suffix}")


@pytest.mark.parametrize("suffix", ["las", "laz"])
@pytest.mark.parametrize("delta", [-1, 1, -3000, 60_000])
def test_a_las_or_laz_whose_header_count_disagrees_with_its_body_is_refused(tmp_path, suffix, delta):
    path, _, _ = write_las(tmp_path / f"whole.{suffix}", 5000)
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, 107, 5000 + delta)  # LAS 1.2: the legacy point count, at byte 107
    (tmp_path / f"patched.{suffix}").write_bytes(bytes(data))
    problem = refusal(tmp_path / f"patched.{suffix}")
    assert f"{5000 + delta:,}" in problem


# --------------------------------------------------------------------------------------------- 3MF


def write_3mf(path: Path, vertices: np.ndarray, triangles: np.ndarray, placements: list[np.ndarray],
              unit=lib3mf.ModelUnit.CentiMeter) -> Path:
    """A 3MF holding one mesh object built once per placement ((4, 4), column vectors)."""
    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    model.SetUnit(unit)
    mesh = model.AddMeshObject()
    positions, faces = [], []
    for v in vertices:
        p = lib3mf.Position()
        p.Coordinates[0], p.Coordinates[1], p.Coordinates[2] = (float(c) for c in v)
        positions.append(p)
    for t in triangles:
        q = lib3mf.Triangle()
        q.Indices[0], q.Indices[1], q.Indices[2] = (int(i) for i in t)
        faces.append(q)
    mesh.SetGeometry(positions, faces)
    for placement in placements:
        transform = lib3mf.Transform()
        for row in range(4):
            for column in range(3):
                transform.Fields[row][column] = float(placement[column, row])
        model.AddBuildItem(mesh, transform)
    model.QueryWriter("3mf").WriteToFile(str(path))
    return path


TETRA = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 2.25, 0.0], [0.0, 0.0, 0.75]])
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_3mf_build_items_are_placed_by_their_transforms_and_its_unit_is_reported(tmp_path, locale_kept):
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix()
    turn[:3, 3] = [10.0, -5.0, 2.5]
    shift = np.eye(4)
    shift[:3, 3] = [-3.0, 0.0, 8.0]
    path = write_3mf(tmp_path / "part.3mf", TETRA, TETRA_FACES, [shift, turn])
    raw = read_surface(path, path.read_bytes(), "3mf")
    stored = TETRA.astype(np.float32).astype(np.float64)  # 3MF stores single precision
    placed = [stored @ m[:3, :3].T + m[:3, 3] for m in (shift, turn)]
    transforms32 = [m.astype(np.float32).astype(np.float64) for m in (shift, turn)]
    expected = np.vstack([stored @ m[:3, :3].T + m[:3, 3] for m in transforms32])
    np.testing.assert_allclose(raw.vertices, expected, rtol=0, atol=1e-5)
    np.testing.assert_allclose(raw.vertices, np.vstack(placed), rtol=0, atol=1e-5)
    np.testing.assert_array_equal(raw.faces, np.vstack([TETRA_FACES, TETRA_FACES + 4]))
    mesh = load_surface(path)
    assert mesh.report["units"] == "centimeters" and mesh.report["faces"] == 8
    assert mesh.report["volume"] == pytest.approx(2 * 1.5 * 2.25 * 0.75 / 6, rel=1e-6)


@pytest.fixture
def locale_kept():
    """lib3mf's writer, used by these tests, leaves the process's locale at "C": put it back after the test."""
    saved = locale.setlocale(locale.LC_ALL)
    yield saved
    locale.setlocale(locale.LC_ALL, saved)


def test_reading_a_3mf_leaves_the_process_locale_as_it_was(tmp_path, locale_kept):
    path = write_3mf(tmp_path / "part.3mf", TETRA, TETRA_FACES, [np.eye(4)])
    locale.setlocale(locale.LC_ALL, locale_kept)  # the writer's change undone: only the reader is judged
    encoding = locale.getpreferredencoding(False)
    read_surface(path, path.read_bytes(), "3mf")
    assert locale.setlocale(locale.LC_ALL) == locale_kept
    assert locale.getpreferredencoding(False) == encoding  # open() still decodes text as before


def test_3mf_components_are_placed_by_their_transforms_within_the_build_item(tmp_path, locale_kept):
    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    mesh = model.AddMeshObject()
    positions, faces = [], []
    for v in TETRA:
        p = lib3mf.Position()
        p.Coordinates[0], p.Coordinates[1], p.Coordinates[2] = (float(c) for c in v)
        positions.append(p)
    for t in TETRA_FACES:
        q = lib3mf.Triangle()
        q.Indices[0], q.Indices[1], q.Indices[2] = (int(i) for i in t)
        faces.append(q)
    mesh.SetGeometry(positions, faces)
    inner, outer = np.eye(4), np.eye(4)
    inner[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    outer[:3, 3] = [0.0, 0.0, 5.0]

    def transform(m: np.ndarray):
        t = lib3mf.Transform()
        for row in range(4):
            for column in range(3):
                t.Fields[row][column] = float(m[column, row])
        return t

    assembly = model.AddComponentsObject()
    assembly.AddComponent(mesh, transform(inner))
    model.AddBuildItem(assembly, transform(outer))
    path = tmp_path / "assembly.3mf"
    model.QueryWriter("3mf").WriteToFile(str(path))
    raw = read_surface(path, path.read_bytes(), "3mf")
    expected = np.column_stack([-TETRA[:, 1], TETRA[:, 0], TETRA[:, 2] + 5.0])  # z turned 90 degrees, then up 5
    np.testing.assert_allclose(raw.vertices, expected, rtol=0, atol=1e-6)
    assert raw.units == "millimeters"  # the 3MF default


def test_a_truncated_3mf_is_refused(tmp_path, locale_kept):
    data = write_3mf(tmp_path / "part.3mf", TETRA, TETRA_FACES, [np.eye(4)]).read_bytes()
    (tmp_path / "cut.3mf").write_bytes(data[: len(data) - 40])
    assert "3MF" in refusal(tmp_path / "cut.3mf")


# -------------------------------------------------------------------------------------------- PTS, XYZ


def pts_text(blocks: list[np.ndarray], count_delta: int = 0) -> str:
    lines = []
    for i, block in enumerate(blocks):
        lines.append(str(len(block) + (count_delta if i == len(blocks) - 1 else 0)))
        lines += [f"{x!r} {y!r} {z!r} {int(k)} {int(r)} {int(g)} {int(b)}" for x, y, z, k, r, g, b in block.tolist()]
    return "\n".join(lines) + "\n"


def pts_block(n: int) -> np.ndarray:
    return np.column_stack([RNG.normal(size=(n, 3)), RNG.integers(-2048, 2048, n), RNG.integers(0, 256, (n, 3))])


def test_pts_with_two_blocks_reads_points_intensity_and_colour_as_written(write):
    blocks = [pts_block(40), pts_block(25)]
    cloud = load_surface(write("scan.pts", pts_text(blocks)))
    table = np.vstack(blocks)
    np.testing.assert_array_equal(cloud.vertices, table[:, :3])
    np.testing.assert_array_equal(cloud.point_attributes["intensity"], table[:, 3].astype(np.float32))
    np.testing.assert_array_equal(cloud.point_attributes["colors"], table[:, 4:].astype(np.uint8))


@pytest.mark.parametrize("delta", [-1, 1, 30])
def test_a_pts_whose_count_line_disagrees_with_its_rows_is_refused(write, delta):
    problem = refusal(write("scan.pts", pts_text([pts_block(40), pts_block(25)], delta)))
    assert f"declares {25 + delta:,} points but 25 rows follow" in problem


def test_a_pts_row_with_another_layout_is_refused_naming_its_line(write):
    text = "3\n0 0 0 1 2 3 4\n1 0 0 1 2 3\n0 1 0 1 2 3 4\n"
    assert refusal(write("odd.pts", text)).startswith("line 3: 6 values")


def test_xyz_with_a_column_spec_reads_the_named_columns(write):
    table = np.column_stack([RNG.integers(0, 256, (30, 3)), RNG.normal(size=(30, 3)), RNG.random(30),
                             RNG.normal(size=(30, 3))])
    body = "\n".join(" ".join(repr(v) for v in row) for row in table.tolist())
    cloud = load_surface(write("scan.txt", "# columns: red green blue x y z _ nx ny nz\n" + body + "\n"))
    np.testing.assert_array_equal(cloud.vertices, table[:, 3:6])
    np.testing.assert_array_equal(cloud.point_attributes["colors"], table[:, :3].astype(np.uint8))
    normals = table[:, 7:10] / np.linalg.norm(table[:, 7:10], axis=1, keepdims=True)
    np.testing.assert_allclose(cloud.point_normals, normals, rtol=0, atol=1e-15)
    assert cloud.report["normals"] == "file"


def test_xyz_columns_that_disagree_with_the_spec_or_unknown_names_are_refused(write):
    assert "names 4 columns" in refusal(write("a.xyz", "# columns: x y z i\n0 0 0\n1 0 0\n0 1 0\n"))
    assert "'w'" in refusal(write("b.xyz", "# columns: x y z w\n0 0 0 1\n"))
    assert "found 4" in refusal(write("c.xyz", "0 0 0 1\n1 0 0 1\n0 1 0 1\n"))


# ------------------------------------------------------------------------------- the library, the upload


def test_a_scan_read_without_its_library_says_how_to_install_it(tmp_path, monkeypatch):
    path = write_e57(tmp_path / "two.e57", [e57_scan(10), e57_scan(10)])
    monkeypatch.setitem(sys.modules, "pye57", None)  # as if not installed: importing it raises ImportError
    assert "pip install 'abstand[scanners]'" in refusal(path)


def test_an_uploaded_scan_is_checked_from_its_bytes(tmp_path):
    path = write_e57(tmp_path / "two.e57", [e57_scan(100), e57_scan(50)])
    with path.open("rb") as upload:
        check_input_file(upload, "scan 17.e57")
    (tmp_path / "cut.las").write_bytes(write_las(tmp_path / "whole.las", 100)[0].read_bytes()[:-5])
    with (tmp_path / "cut.las").open("rb") as upload, pytest.raises(MeshError) as refused:
        check_input_file(upload, "scan 18.las")
    assert str(refused.value).startswith("scan 18.las: ") and "truncated" in str(refused.value)
