"""Binary PLY read in one view when every row is laid out alike (services.surface.formats.ply:
``_ply_single_run``): the same arrays, bit for bit, as the walk over runs of rows it short-cuts, on the shared
meshes and on files written by plyfile with other layouts; and every count of the header still held to the
body: a file cut short, one with bytes past its last element, a header whose counts disagree with the
body, each refused in one line naming the file."""

from __future__ import annotations

import struct

import numpy as np
import plyfile
import pytest
import trimesh

from services.errors import MeshError
from services.surface.formats import ply
from services.surface.load import load_surface
from services.surface.readers import read_surface


def walked(monkeypatch, path):
    """The reader's raw surface with the one-view path turned off (every element walked run by run)."""
    with monkeypatch.context() as patch:
        patch.setattr(ply, "_ply_single_run", lambda *args: None)
        return read_surface(path, path.read_bytes(), "ply")


def assert_same_raw(a, b):
    for name in ("vertices", "faces", "normals", "regions"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and x.shape == y.shape, name
            np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=name)  # bit for bit
    assert a.region_names == b.region_names


def one_line_refusal(path) -> str:
    with pytest.raises(MeshError) as caught:
        load_surface(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    return caught.value.problem


def test_shared_meshes_in_one_view_as_walked(meshes_dir, tmp_path, monkeypatch):
    for source in sorted(meshes_dir.glob("*.obj")):
        path = tmp_path / f"{source.stem}.ply"
        trimesh.load(source, force="mesh", process=False).export(path)
        fast = read_surface(path, path.read_bytes(), "ply")
        assert_same_raw(fast, walked(monkeypatch, path))
        mesh = plyfile.PlyData.read(str(path))  # and as an independent reader sees the file
        np.testing.assert_array_equal(fast.vertices[:, 0], mesh["vertex"]["x"].astype(np.float64))
        np.testing.assert_array_equal(fast.faces, np.vstack(mesh["face"]["vertex_indices"]))


def plyfile_mesh(path, *, big_endian=False, coordinates="f8", index="u4", count="u1", region=False,
                 normals=False, faces=None):
    rng = np.random.default_rng(0)
    vertex_fields = [("x", coordinates), ("y", coordinates), ("z", coordinates)]
    if normals:
        vertex_fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    vertex = np.zeros(40, dtype=vertex_fields)
    for name in vertex.dtype.names:
        vertex[name] = rng.normal(size=40) * 100
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    if faces is not False:
        corners = rng.integers(0, 40, size=(60, 3)) if faces is None else faces
        face_fields = [("vertex_indices", "O")] + ([("region", "i4")] if region else [])
        face = np.empty(len(corners), dtype=face_fields)
        face["vertex_indices"] = [np.asarray(c, dtype=index) for c in corners]
        if region:
            face["region"] = rng.integers(0, 3, size=len(corners))
        elements.append(plyfile.PlyElement.describe(face, "face", len_types={"vertex_indices": count},
                                                    val_types={"vertex_indices": index}))
    plyfile.PlyData(elements, byte_order=">" if big_endian else "<").write(str(path))
    return path


@pytest.mark.parametrize("layout", [
    {}, {"big_endian": True}, {"coordinates": "f4", "index": "i4"}, {"coordinates": "i2"},
    {"region": True}, {"count": "u4", "index": "u2"}, {"faces": False, "normals": True},
    {"faces": [[0, 1, 2], [2, 3, 4, 5], [5, 6, 7]]},  # a quad among triangles: walked, not one view
])
def test_other_layouts_in_one_view_as_walked(tmp_path, monkeypatch, layout):
    path = plyfile_mesh(tmp_path / "m.ply", **layout)
    assert_same_raw(read_surface(path, path.read_bytes(), "ply"), walked(monkeypatch, path))


def triangles_ply(faces=6, *, declared_faces=None, declared_vertices=None) -> bytes:
    """8 vertices and ``faces`` triangles (uchar counts, int indices); the header may declare other counts."""
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {8 if declared_vertices is None else declared_vertices}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {faces if declared_faces is None else declared_faces}\n"
              "property list uchar int vertex_indices\nend_header\n")
    vertices = np.random.default_rng(1).normal(size=(8, 3)).astype("<f4").tobytes()
    return header.encode() + vertices + b"".join(struct.pack("<B3i", 3, i % 8, (i + 1) % 8, (i + 3) % 8)
                                                 for i in range(faces))


def test_a_whole_file_loads(write):
    assert load_surface(write("whole.ply", triangles_ply())).report["faces"] == 6


@pytest.mark.parametrize("cut", [1, 12, 13, 14, 6 * 13 - 1, 6 * 13, 6 * 13 + 5, 6 * 13 + 8 * 12 - 1])
def test_a_file_cut_short_anywhere_is_refused(write, cut):
    data = triangles_ply()
    problem = one_line_refusal(write("cut.ply", data[:-cut]))
    assert "cut short" in problem or "truncated" in problem or "more rows" in problem, problem


@pytest.mark.parametrize("extra", [b"\0", struct.pack("<B3i", 3, 0, 1, 2)])
def test_bytes_after_the_last_element_are_refused(write, extra):
    assert "more data than declared" in one_line_refusal(write("long.ply", triangles_ply() + extra))


@pytest.mark.parametrize("counts, words", [
    ({"declared_faces": 7}, ("cut short",)),  # one face more than the body holds
    ({"declared_faces": 5}, ("bytes after the last element",)),  # one fewer: the last face is left over
    ({"declared_vertices": 9}, ("cut short", "bytes after", "corners")),  # the faces read from a row later
    ({"declared_vertices": 7}, ("cut short", "bytes after", "corners", "outside")),
    ({"declared_faces": 10**12}, ("declares",)),  # a corrupt count, refused before anything is read
])
def test_a_header_whose_counts_disagree_with_the_body_is_refused(write, counts, words):
    problem = one_line_refusal(write("inconsistent.ply", triangles_ply(**counts)))
    assert any(word in problem for word in words), problem


def test_a_list_count_other_than_three_in_one_view_is_walked_and_refused_where_it_lies(write):
    data = bytearray(triangles_ply())
    body = len(data) - 6 * 13
    data[body + 3 * 13] = 2  # the fourth face says it has two corners: the rest no longer lines up
    problem = one_line_refusal(write("two.ply", bytes(data)))
    assert "cut short" in problem or "more data" in problem or "corners" in problem, problem


def test_an_element_of_no_rows_is_read_as_absent(write):
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
              "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    points = np.arange(12, dtype="<f4").reshape(4, 3)
    surface = load_surface(write("cloud.ply", header.encode() + points.tobytes()))
    assert surface.faces is None and surface.report["kind"] == "point_cloud"
    np.testing.assert_array_equal(surface.vertices, points.astype(np.float64))
