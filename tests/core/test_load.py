"""load_surface: what it accepts, what it repairs, what it reports, and how it refuses."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import plyfile
import pytest
import trimesh

from services.errors import MeshError
from services.surface import formats
from services.surface.formats import plain_obj, strips_to_triangles
from services.surface.load import load_surface


def refusal(path, **kwargs) -> str:
    """Load ``path`` expecting a MeshError; return its message after checking it names the file."""
    with pytest.raises(MeshError) as caught:
        load_surface(path, **kwargs)
    error = caught.value
    assert str(error).startswith(f"{path}: "), str(error)
    assert error.path == str(path)
    # no parser exception rides along as the cause or context shown in a traceback
    assert error.__cause__ is None and (error.__context__ is None or error.__suppress_context__)
    return error.problem


# ------------------------------------------------------------------------------------------------ refusals


def test_a_missing_file_is_refused(tmp_path):
    assert "not found" in refusal(tmp_path / "nowhere.obj")


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb", "xyz", "npy"])
def test_an_empty_file_is_refused(write, ext):
    assert "empty" in refusal(write(f"empty.{ext}", b""))


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb", "xyz", "npy"])
def test_random_bytes_are_not_a_surface(write, ext):
    path = write(f"noise.{ext}", np.random.default_rng(7).bytes(4096))
    problem = refusal(path)
    assert problem  # any one-line reason, but from us


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb", "xyz", "npy"])
def test_a_text_file_with_a_mesh_extension_is_not_a_surface(write, ext):
    path = write(f"letter.{ext}", "Dear QA team,\nplease find the scan attached.\nRegards\n")
    assert refusal(path)


@pytest.mark.parametrize("ext", ["ply", "stl", "glb"])
def test_a_truncated_binary_file_is_refused(write, tmp_path, ext):
    full = tmp_path / f"full.{ext}"
    trimesh.creation.icosphere(subdivisions=1).export(full)
    data = full.read_bytes()
    problem = refusal(write(f"cut.{ext}", data[: len(data) - 37]))
    assert any(word in problem for word in ("truncated", "length", "unexpected"))


def test_a_truncated_binary_stl_says_what_the_header_promised(write, tmp_path):
    full = tmp_path / "full.stl"
    trimesh.creation.box().export(full)
    problem = refusal(write("cut.stl", full.read_bytes()[:-50]))
    assert "12 triangles" in problem and "truncated" in problem


def test_an_unknown_extension_is_refused_listing_the_known_ones(write):
    problem = refusal(write("part.dwg", "AC1032"))
    assert "'.dwg'" in problem and ".obj" in problem and ".npy" in problem


def test_nan_and_inf_coordinates_are_refused_with_their_count(write_obj, cube):
    vertices, faces = cube
    vertices[2, 0], vertices[5, 1] = np.nan, np.inf
    problem = refusal(write_obj("nan.obj", vertices, faces))
    assert "2 of 8 vertices" in problem and "NaN or infinite" in problem


@pytest.mark.parametrize("ext", ["xyz", "npy"])
def test_non_finite_cloud_points_are_refused_with_their_count(write, tmp_path, ext):
    points = np.random.default_rng(0).random((50, 3))
    points[[3, 9, 11], 2] = [np.nan, np.inf, -np.inf]
    path = tmp_path / f"cloud.{ext}"
    np.save(path, points) if ext == "npy" else np.savetxt(path, points)
    assert "3 of 50 points" in refusal(path)


def test_a_file_over_max_bytes_is_refused_before_parsing(write, cube_obj):
    # random bytes would fail to parse: the size message proves the parser never ran
    path = write("big.ply", np.random.default_rng(1).bytes(5000))
    problem = refusal(path, max_bytes=4999)
    assert "5,000 bytes" in problem and "4,999" in problem
    assert load_surface(cube_obj, max_bytes=cube_obj.stat().st_size).report["faces"] == 12


def test_a_mesh_over_max_elements_is_refused(cube_obj, cube, tmp_path):
    assert "at least 20 elements" in refusal(cube_obj, max_elements=19)
    assert load_surface(cube_obj, max_elements=20).report["faces"] == 12
    ply = tmp_path / "cube.ply"
    trimesh.Trimesh(*cube, process=False).export(ply)
    assert "declares at least 20 elements" in refusal(ply, max_elements=19)


def test_a_mesh_whose_faces_are_all_degenerate_is_refused(write):
    text = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\nf 1 1 2\n"
    assert "all 3 faces are degenerate" in refusal(write("line.obj", text))


def test_faces_pointing_past_the_vertex_list_are_refused(write):
    assert "outside the 3" in refusal(write("bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"))


def test_an_obj_with_vertices_only_is_refused_pointing_to_cloud_formats(write):
    assert ".xyz" in refusal(write("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"))


def test_a_ply_whose_declared_faces_cannot_be_read_is_refused(write):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n"
    )
    assert refusal(write("short.ply", text))


# ---------------------------------------------------------------------------------------------- formats


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_each_mesh_format_round_trips_to_the_same_counts(tmp_path, ext):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    path = tmp_path / f"sphere.{ext}"
    sphere.export(path)
    surface = load_surface(path)
    report = surface.report
    assert (report["kind"], report["format"]) == ("mesh", ext)
    assert (report["vertices"], report["faces"]) == (len(sphere.vertices), len(sphere.faces))
    assert report["watertight"] and report["consistently_oriented"] and report["outward"]
    assert report["bbox"]["diagonal"] == pytest.approx(np.linalg.norm(np.ptp(sphere.vertices, axis=0)), rel=1e-6)
    assert report["area"] == pytest.approx(sphere.area, rel=1e-6)
    assert report["units"] == ("meters" if ext == "glb" else None)


def test_ascii_stl_and_ascii_ply_load_like_binary(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    (tmp_path / "a.stl").write_bytes(trimesh.exchange.stl.export_stl_ascii(sphere).encode())
    (tmp_path / "a.ply").write_bytes(trimesh.exchange.ply.export_ply(sphere, encoding="ascii"))
    for name in ("a.stl", "a.ply"):
        report = load_surface(tmp_path / name).report
        assert (report["vertices"], report["faces"]) == (42, 80) and report["watertight"]


def test_a_scene_is_flattened_with_its_transforms_and_a_mirror_keeps_outside_out(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(
        trimesh.creation.box(), node_name="moved", transform=trimesh.transformations.translation_matrix([5, 0, 0])
    )
    scene.add_geometry(trimesh.creation.box(), node_name="mirrored", transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    surface = load_surface(path)
    report = surface.report
    assert (report["vertices"], report["faces"]) == (16, 24)
    assert report["bbox"]["min"] == pytest.approx([-0.5, -0.5, -0.5]) and report["bbox"]["max"] == pytest.approx(
        [5.5, 0.5, 0.5]
    )
    assert report["watertight"] and report["consistently_oriented"] and report["outward"] and not report["flipped"]


def test_strip_ply_is_decoded_into_triangles_with_alternating_winding(strip_ply):
    # three unit quads in z = 0: a strip restarted by -1, a second strip element, and a third whose
    # only triangle repeats a vertex (as stitched strips do)
    vertices = [[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0], [2, 1, 0], [3, 0, 0], [3, 1, 0]]
    strips = [[0, 1, 2, 3, -1, 2, 3, 4, 5], [4, 5, 6, 7], [6, 7, 7]]
    surface = load_surface(strip_ply("strips.ply", vertices, strips))
    expected = [[0, 1, 2], [2, 1, 3], [2, 3, 4], [4, 3, 5], [4, 5, 6], [6, 5, 7]]
    assert surface.faces.tolist() == expected
    report = surface.report
    assert report["removed"]["degenerate_faces"] == 1  # (6, 7, 7)
    assert report["area"] == pytest.approx(3.0)
    assert report["consistently_oriented"] and report["boundary_edges"] == 8


def test_strips_to_triangles_alternates_and_restarts():
    triangles = strips_to_triangles(np.array([10, 11, 12, 13, 14, -1, 20, 21, 22]))
    assert triangles.tolist() == [[10, 11, 12], [12, 11, 13], [12, 13, 14], [20, 21, 22]]
    assert strips_to_triangles(np.array([1, 2])).shape == (0, 3)


# ------------------------------------------------------------------------------------------ point clouds


def sphere_points(n=2000, seed=3):
    points = np.random.default_rng(seed).normal(size=(n, 3))
    return points / np.linalg.norm(points, axis=1, keepdims=True)


def test_an_xyz_cloud_without_normals_gets_estimated_outward_normals(tmp_path):
    points = sphere_points()
    np.savetxt(tmp_path / "scan.xyz", points)
    surface = load_surface(tmp_path / "scan.xyz")
    assert surface.is_point_cloud and surface.report["kind"] == "point_cloud"
    assert surface.report["normals"] == "estimated" and surface.report["vertices"] == 2000
    np.testing.assert_array_equal(surface.vertices, points)
    # on a unit sphere the true normal is the position itself
    alignment = np.einsum("ij,ij->i", surface.point_normals, points)
    assert alignment.min() > 0.97
    assert np.allclose(np.linalg.norm(surface.point_normals, axis=1), 1.0)


@pytest.mark.parametrize("ext", ["xyz", "npy", "ply"])
def test_cloud_normals_from_the_file_are_used_and_normalised(tmp_path, ext):
    points = sphere_points(500)
    normals = points * 3.0  # not unit in the file
    path = tmp_path / f"scan.{ext}"
    if ext == "xyz":
        np.savetxt(path, np.hstack([points, normals]), header="x y z nx ny nz")
    elif ext == "npy":
        np.save(path, np.hstack([points, normals]).astype(np.float32))
    else:
        names = ["x", "y", "z", "nx", "ny", "nz"]
        table = np.empty(len(points), dtype=[(n, "f8") for n in names])
        for i, name in enumerate(names):
            table[name] = np.hstack([points, normals])[:, i]
        plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")]).write(str(path))
    surface = load_surface(path)
    assert surface.faces is None and surface.report["normals"] == "file"
    np.testing.assert_allclose(surface.point_normals, points, atol=1e-6)


def test_a_cloud_table_with_the_wrong_width_is_refused(write, tmp_path):
    assert "found 4" in refusal(write("four.xyz", "1 2 3 4\n5 6 7 8\n"))
    np.save(tmp_path / "wide.npy", np.zeros((10, 5)))
    assert "found 5" in refusal(tmp_path / "wide.npy")


# --------------------------------------------------------------------------------- the shared-mesh traps


def test_stanford_bunny_reports_its_1113_unreferenced_vertices(meshes_dir):
    report = load_surface(meshes_dir / "stanford-bunny.obj").report
    assert report["removed"]["unreferenced_vertices"] == 1113
    assert (report["vertices"], report["faces"]) == (35947 - 1113, 69451)
    assert report["boundary_edges"] > 0 and not report["watertight"]
    assert any(w.startswith("open surface:") for w in report["warnings"])


def test_spot_is_watertight_with_its_texture_seams_read_as_the_vertices_the_file_lists(meshes_dir):
    # corners name the same 'v' with different 'vt' along the seams: one vertex each, nothing to merge
    report = load_surface(meshes_dir / "spot.obj").report
    assert report["removed"]["merged_vertices"] == 0
    assert report["vertices"] == 2930 and report["faces"] == 5856
    assert report["watertight"] and report["consistently_oriented"] and report["outward"]


# ---------------------------------------------------------------------------- repairs, topology, report


def test_degenerate_duplicate_and_unreferenced_elements_are_removed_and_counted(write_obj, cube):
    cube_vertices, cube_faces = cube
    vertices = np.vstack([cube_vertices, [[9, 9, 9], [1, 1, 1], [0.5, 0, 0]]])  # 8 unused, 9 = copy of 6, 10 on an edge
    faces = np.vstack(
        [
            cube_faces,
            [[4, 6, 5]],  # same vertex set as face 2, reversed: duplicate
            [[0, 1, 1]],  # repeated index: degenerate
            [[0, 10, 1]],  # collinear: zero area
            [[4, 5, 9]],  # vertex 9 sits where 6 is: after merging, a duplicate of face 2
        ]
    )
    surface = load_surface(write_obj("messy.obj", vertices, faces))
    removed = surface.report["removed"]
    assert removed == {"degenerate_faces": 2, "duplicate_faces": 2, "unreferenced_vertices": 2, "merged_vertices": 1}
    np.testing.assert_array_equal(surface.faces, cube_faces)
    np.testing.assert_array_equal(surface.vertices, cube_vertices)
    assert surface.report["watertight"]


def test_a_single_square_has_four_boundary_edges(write):
    square = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n"
    report = load_surface(write("square.obj", square)).report
    assert report["boundary_edges"] == 4 and report["non_manifold_edges"] == 0
    assert not report["watertight"] and report["consistently_oriented"] and report["outward"] is None
    assert "open surface: 4 boundary edges" in report["warnings"][0]


def test_three_faces_on_one_edge_are_non_manifold(write):
    fan = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n"
    report = load_surface(write("fin.obj", fan)).report
    assert report["non_manifold_edges"] == 1 and not report["watertight"]


def test_flipping_one_face_of_a_closed_cube_breaks_consistent_orientation(write_obj, cube):
    vertices, faces = cube
    faces[3] = faces[3, ::-1]
    surface = load_surface(write_obj("bad.obj", vertices, faces))
    report = surface.report
    assert report["watertight"] and not report["consistently_oriented"]
    assert report["outward"] is None and not report["flipped"]
    assert "faces are not consistently oriented: signed distances are unreliable" in report["warnings"]
    np.testing.assert_array_equal(surface.faces, faces)  # not silently reoriented


def test_an_inward_cube_is_flipped_outward_with_a_warning(write_obj, cube):
    vertices, faces = cube
    surface = load_surface(write_obj("inward.obj", vertices, faces[:, ::-1]))
    report = surface.report
    assert report["flipped"] and report["outward"] and report["volume"] == pytest.approx(1.0)
    assert any(w.startswith("inward-facing normals") for w in report["warnings"])
    assert {tuple(np.roll(f, -int(np.argmin(f)))) for f in surface.faces} == {
        tuple(np.roll(f, -int(np.argmin(f)))) for f in faces
    }


def test_an_outward_cube_is_left_alone(cube_obj, cube):
    surface = load_surface(cube_obj)
    assert not surface.report["flipped"] and surface.report["volume"] == pytest.approx(1.0)
    assert surface.report["warnings"] == []
    np.testing.assert_array_equal(surface.faces, cube[1])


def test_the_report_is_plain_json_with_the_file_hash(cube_obj):
    report = load_surface(cube_obj).report
    assert json.loads(json.dumps(report)) == report
    assert report["sha256"] == hashlib.sha256(cube_obj.read_bytes()).hexdigest()
    assert report["bytes"] == cube_obj.stat().st_size and report["path"] == str(cube_obj)
    assert report["bbox"] == {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0], "diagonal": pytest.approx(3**0.5)}
    assert report["area"] == pytest.approx(6.0)


def test_topology_checks_agree_with_trimesh_on_the_shared_meshes(meshes_dir):
    for name in ("stanford-bunny.obj", "spot.obj", "fandisk-20pct.obj"):
        surface = load_surface(meshes_dir / name)
        mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
        edge_use = np.bincount(mesh.edges_unique_inverse)
        assert surface.report["boundary_edges"] == int(np.sum(edge_use == 1)), name
        assert surface.report["non_manifold_edges"] == int(np.sum(edge_use > 2)), name
        assert surface.report["consistently_oriented"] == mesh.is_winding_consistent, name
        assert surface.report["watertight"] == mesh.is_watertight, name


def test_doubled_corners_merge_and_reversed_copies_drop_as_duplicates(write_obj, cube):
    # (rows whose hashes collide: tests/core/test_repair_kernels.py)
    vertices, faces = cube
    doubled = np.vstack([vertices, vertices])  # each corner twice: faces 0-11 use the first, 12-23 the copy
    surface = load_surface(write_obj("twice.obj", doubled, np.vstack([faces, faces[:, ::-1] + 8])))
    assert surface.report["removed"]["merged_vertices"] == 8
    assert surface.report["removed"]["duplicate_faces"] == 12
    np.testing.assert_array_equal(surface.vertices, vertices)
    np.testing.assert_array_equal(surface.faces, faces)


def test_obj_relative_and_indented_indices_count_unreferenced_vertices(write):
    text = " v 0 0 0\n v 1 0 0\n v 0 1 0\n v 7 7 7\nf -4 -3 -2\n"  # the fourth vertex is unused
    report = load_surface(write("relative.obj", text)).report
    assert (report["vertices"], report["faces"]) == (3, 1)
    assert report["removed"]["unreferenced_vertices"] == 1


def test_a_ply_with_an_empty_face_element_is_a_point_cloud(write):
    points = sphere_points(100)
    header = (
        "ply\nformat ascii 1.0\nelement vertex 100\nproperty double x\nproperty double y\nproperty double z\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    surface = load_surface(write("scan.ply", header + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.tolist())))
    assert surface.is_point_cloud and surface.report["normals"] == "estimated"
    np.testing.assert_array_equal(surface.vertices, points)


def test_comma_separated_xyz_is_read(write):
    surface = load_surface(write("scan.xyz", "# x,y,z\n0,0,0\n1,0,0\n0,1,0\n0,0,1\n"))
    assert surface.report["vertices"] == 4 and surface.is_point_cloud


def test_a_gltf_with_a_separate_buffer_file_loads(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    for name, blob in sphere.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(blob)
    report = load_surface(tmp_path / "model.gltf").report
    assert (report["vertices"], report["faces"]) == (42, 80) and report["units"] == "meters"


QUAD = {
    "obj": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
    "off": "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
    "ply": "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    "element face 1\nproperty list uchar int vertex_index\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
}


@pytest.mark.parametrize("ext", sorted(QUAD))
def test_polygon_faces_are_triangulated(write, ext):
    report = load_surface(write(f"quad.{ext}", QUAD[ext])).report
    assert (report["vertices"], report["faces"], report["boundary_edges"]) == (4, 2, 4)
    assert report["area"] == pytest.approx(1.0)


def test_a_binary_stl_over_max_elements_is_refused_from_its_header(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box().export(path)  # 12 facets of 3 vertices each, as stored
    assert "at least 48 elements" in refusal(path, max_elements=47)
    assert load_surface(path, max_elements=48).report["faces"] == 12


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_cut_or_corrupted_files_load_or_raise_mesh_error_never_anything_else(tmp_path, ext):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    good = tmp_path / f"good.{ext}"
    sphere.export(good)
    data = good.read_bytes()
    rng = np.random.default_rng(5)
    variants = [data[:cut] for cut in np.linspace(1, len(data) - 1, 12).astype(int).tolist()]
    for _ in range(12):
        corrupt = np.frombuffer(data, dtype=np.uint8).copy()
        corrupt[rng.integers(0, len(data), 8)] = rng.integers(0, 256, 8)
        variants.append(corrupt.tobytes())
    for i, variant in enumerate(variants):
        path = tmp_path / f"variant{i}.{ext}"
        path.write_bytes(variant)
        try:
            surface = load_surface(path)
        except MeshError as error:
            assert str(error).startswith(str(path))
        else:
            assert np.isfinite(surface.vertices).all() and len(surface.faces) > 0


def test_a_binary_stl_with_padding_after_its_triangles_loads(tmp_path, write):
    full = tmp_path / "box.stl"
    trimesh.creation.box().export(full)
    report = load_surface(write("padded.stl", full.read_bytes() + b"\0" * 17)).report
    assert (report["vertices"], report["faces"], report["watertight"]) == (8, 12, True)


def test_zero_normals_in_a_cloud_file_are_re_estimated_with_a_warning(tmp_path):
    points = sphere_points(300)
    table = np.hstack([points, points])
    table[7, 3:] = 0.0
    np.save(tmp_path / "scan.npy", table)
    surface = load_surface(tmp_path / "scan.npy")
    assert surface.report["normals"] == "estimated"
    assert any("1 of 300 normals in the file are zero" in w for w in surface.report["warnings"])
    assert np.einsum("ij,ij->i", surface.point_normals, points).min() > 0.9


def test_points_or_lines_in_a_scene_are_ignored_with_a_warning(tmp_path):
    scene = trimesh.Scene([trimesh.creation.box(), trimesh.PointCloud(sphere_points(20) * 3.0)])
    scene.export(tmp_path / "mixed.glb")
    report = load_surface(tmp_path / "mixed.glb").report
    assert report["faces"] == 12 and report["bbox"]["max"] == pytest.approx([0.5, 0.5, 0.5])
    assert "1 non-mesh geometries (lines or points) in the file were ignored" in report["warnings"]


# ------------------------------------------------------------------------------- the plain-OBJ fast path


def both_ways(path, monkeypatch):
    """(fast path's result, trimesh's result) for ``path``: a Surface each, or the MeshError message."""

    def attempt():
        try:
            return load_surface(path)
        except MeshError as error:
            return str(error)

    fast = attempt()
    with monkeypatch.context() as m:
        m.setattr(formats, "plain_obj", lambda data: None)
        slow = attempt()
    return fast, slow


def assert_identical(fast, slow) -> None:
    if isinstance(slow, str) or isinstance(fast, str):
        assert fast == slow
        return
    for name in ("vertices", "faces"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert (a.dtype, a.shape) == (b.dtype, b.shape), name
        assert np.array_equal(a, b), name  # exact, bit for bit (no NaN in loaded surfaces)
    assert fast.point_normals is None and slow.point_normals is None
    assert fast.report == slow.report


PLAIN_SHARED = {"fandisk.obj", "ogre.obj", "rocker-arm.obj", "stanford-bunny.obj"}


@pytest.mark.parametrize("name", ["bunny-10pct.obj", "fandisk-20pct.obj", "fandisk.obj", "ogre.obj",
                                  "rocker-arm.obj", "spot.obj", "stanford-bunny.obj"])
def test_the_plain_obj_path_loads_every_shared_mesh_exactly_as_trimesh(meshes_dir, monkeypatch, name):
    path = meshes_dir / name
    assert (plain_obj(path.read_bytes()) is not None) == (name in PLAIN_SHARED)  # vn/vt indices: trimesh's
    assert_identical(*both_ways(path, monkeypatch))


def _plain_variants(vertices: np.ndarray, faces: np.ndarray) -> dict[str, str]:
    v = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    f = [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces.tolist()]
    half, part = len(v) // 2, len(f) // 3
    return {
        "crlf": "\r\n".join(v + f) + "\r\n",
        "colours": "\n".join(line + " 0.5 0.25 1" for line in v) + "\n" + "\n".join(f) + "\n",
        "w coordinate": "\n".join(line + " 1.0" for line in v) + "\n" + "\n".join(f) + "\n",
        "no final newline": "\n".join(v + f),
        "comments and blank lines": "# made by hand\n\n" + "\n".join(v) + "\n# faces\n\n" + "\n".join(f) + "\n#",
        "interleaved": "\n".join(v[:half] + f[:part] + ["# more"] + v[half:] + f[part:]) + "\n",
        "runs of spaces": "\n".join(line.replace(" ", "   ") + "  " for line in v + f) + "\n",
        "exponents and signs": "\n".join(f"v {x:+.6e} {y:.9E} {z:+.17g}" for x, y, z in vertices.tolist())
        + "\n" + "\n".join(f) + "\n",
    }


@pytest.mark.parametrize("variant", ["crlf", "colours", "w coordinate", "no final newline", "comments and blank lines",
                                     "interleaved", "runs of spaces", "exponents and signs"])
def test_plain_obj_variants_take_the_fast_path_and_load_exactly_as_trimesh(meshes_dir, write, monkeypatch,
                                                                            variant):
    raw = trimesh.load_mesh(meshes_dir / "fandisk.obj", process=False)
    listed = np.vstack([raw.vertices, raw.vertices[:5] * 1.5])  # and five vertices no face uses
    path = write("variant.obj", _plain_variants(listed, np.asarray(raw.faces))[variant])
    assert plain_obj(path.read_bytes()) is not None
    fast, slow = both_ways(path, monkeypatch)
    assert_identical(fast, slow)
    assert fast.report["removed"]["unreferenced_vertices"] == 5


@pytest.mark.parametrize("text", [
    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",  # a quad
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",  # normal indices
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",  # texture indices
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n",  # relative indices
    "o part\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # an object name
    "v 0 0 0\nv 1 0 0\nv 0 1 0\ng a\nusemtl red\ns 1\nf 1 2 3\n",  # groups and materials
    "v\t0 0 0\nv 1\t0 0\nv 0 1 0\nf 1 2 3\n",  # tabs
    " v 0 0 0\n v 1 0 0\n v 0 1 0\nf 1 2 3\n",  # indentation
    "v 0 0 \\\n0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # a continuation line
    "# caf\u00e9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # not ASCII
    "v 0 0 0\nv 1 0 0 1\nv 0 1 0\nv 2 2\nf 1 2 3\n",  # differing numbers per line
    "v 0 0 0\nv 1 0 0\nv 0 1 0 0\nf 1 2 3\n",  # one line longer, one count off
    "v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n",  # two coordinates
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",  # an index past the vertices
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",  # index 0
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 f\n",  # the keyword inside a line
    "v 1.5-e3 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # trimesh rewrites '-e'
    "v 1-2 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # not a number
    "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",  # NaN
    "v 0 0 0\nv 1 0 0\nv 0 1 0\n",  # no faces
    "f 1 2 3\n",  # no vertices
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n",  # a line element
])
def test_anything_but_plain_obj_is_left_to_trimesh_with_the_same_result(write, monkeypatch, text):
    path = write("odd.obj", text)
    assert plain_obj(path.read_bytes()) is None
    assert_identical(*both_ways(path, monkeypatch))


def test_an_obj_with_two_coordinates_per_vertex_is_refused(write):
    assert "2 coordinates each, expected 3" in refusal(write("flat.obj", "v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n"))
