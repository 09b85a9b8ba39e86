"""The readers read every file exactly as written, or refuse it (issues 11 and 16).

Every file here is written by hand (or by a few lines of code in the test) into tmp_path, so what it
holds is known without any reader. Structure tests look at the reader's raw result: a vertex numbered n
(1-based, in file order) sits at x = n, so the triangles a reader gives can be written as file vertex
numbers whatever renumbering the reader does. Polygons are triangulated as a fan from their first corner:
(a b c d e) gives (a b c), (a c d), (a d e).
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from services.errors import MeshError
from services.surface.load import load_surface
from services.surface.readers import read_surface

WORKTREE = Path(__file__).resolve().parents[2]


def raw_triangles(path: Path) -> list[list[int]]:
    """The reader's triangles as the file's 1-based vertex numbers (vertex n sits at x = n)."""
    fmt = path.suffix.lstrip(".")
    raw = read_surface(path, path.read_bytes(), fmt)
    return np.rint(raw.vertices[raw.faces][..., 0]).astype(int).tolist()


def numbered_vertices(first: int, last: int, keyword: str = "v ") -> str:
    """Vertex lines n = first..last at (n, n*n mod 7, n mod 3): x names the vertex, no two coincide."""
    return "".join(f"{keyword}{n} {n * n % 7} {n % 3}\n" for n in range(first, last + 1))


def refusal(path: Path) -> str:
    """Load ``path`` expecting a one-line MeshError naming it; return the problem."""
    with pytest.raises(MeshError) as caught:
        load_surface(path)
    error = caught.value
    assert str(error).startswith(f"{path}: ") and "\n" not in str(error), str(error)
    assert error.__cause__ is None and (error.__context__ is None or error.__suppress_context__)
    return error.problem


# ------------------------------------------------------------------------------------------------- OBJ


def test_obj_relative_indices_count_back_from_the_vertices_defined_so_far(write):
    text = (
        "o first\n" + numbered_vertices(1, 4)
        + "f -4 -3 -2 -1\n"  # the quad 1 2 3 4
        + "o second\n" + numbered_vertices(5, 7)
        + "f -3 -2 -1\n"  # 5 6 7
        + "f 1 -1 -2\n"  # absolute and relative mixed: 1 7 6
        + "o third\n" + numbered_vertices(8, 12)
        + "f -5 -4 -3 -2 -1\n"  # the pentagon 8 9 10 11 12
        + "f -12 2 -6\n"  # 12 defined so far: 1 2 7
    )
    assert raw_triangles(write("objects.obj", text)) == [
        [1, 2, 3], [1, 3, 4],
        [5, 6, 7],
        [1, 7, 6],
        [8, 9, 10], [8, 10, 11], [8, 11, 12],
        [1, 2, 7],
    ]


def test_obj_corner_forms_v_vt_vn_and_their_relative_indices(write):
    text = (
        numbered_vertices(1, 3) + "vt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
        + "f 1/1 2/2 3/3\n"
        + "f 1/1/1 2/2/1 3/3/1\n"
        + "f 1//1 2//1 3//1\n"
        + numbered_vertices(4, 6) + "vt 1 1\n"
        + "f -3/-1 -2/-2 -1/-3\n"  # 4 5 6, texture 4 3 2
        + "f -3/-1/-1 -2/-1/-1 -1/-1/-1\n"  # 4 5 6
        + "f -6//-1 5//1 -1//1\n"  # 1 5 6
        + "f\t4/4/1  5/4/1\t 6/4/1 1/1/1  \n"  # tabs and runs of spaces: the quad 4 5 6 1
    )
    assert raw_triangles(write("forms.obj", text)) == [
        [1, 2, 3], [1, 2, 3], [1, 2, 3], [4, 5, 6], [4, 5, 6], [1, 5, 6], [4, 5, 6], [4, 6, 1],
    ]


def test_obj_quads_and_ngons_are_fully_fan_triangulated(write):
    text = numbered_vertices(1, 9) + "f 1 2 3 4\nf 5 6 7 8 9 1\nf 9 8 7\n"
    assert raw_triangles(write("polygons.obj", text)) == [
        [1, 2, 3], [1, 3, 4], [5, 6, 7], [5, 7, 8], [5, 8, 9], [5, 9, 1], [9, 8, 7],
    ]


def test_obj_positive_indices_may_point_forward_but_relative_ones_only_back(write):
    assert raw_triangles(write("forward.obj", "f 1 2 3\n" + numbered_vertices(1, 3))) == [[1, 2, 3]]
    # -3 at the face line: only two vertices exist yet (the third comes later, which -3 cannot mean)
    problem = refusal(write("early.obj", numbered_vertices(1, 2) + "f -2 -1 -3\n" + numbered_vertices(3, 3)))
    assert "line 3" in problem and "-3" in problem


def test_obj_relative_texture_index_before_any_texture_coordinate_is_refused(write):
    text = numbered_vertices(1, 3) + "f 1/-1 2/-1 3/-1\nvt 0 0\n"
    assert "texture" in refusal(write("vt.obj", text))


@pytest.mark.parametrize("face, words", [
    ("f 1 2\n", ["line 5", "2 corners"]),
    ("f 1 2 0\n", ["line 5", "0"]),
    ("f 1 2 x\n", ["line 5"]),
    ("f 1 2 5\n", ["line 5", "index 5", "outside the 4 vertices"]),
    ("f 1/9 2/9 3/9\n", ["texture"]),
    ("f 1//2 2//2 3//2\n", ["normal"]),
    ("f 1/ 2/ 3/\n", ["line 5"]),
])
def test_obj_bad_face_lines_are_refused_naming_the_line(write, face, words):
    problem = refusal(write("bad.obj", numbered_vertices(1, 4) + face + "f 1 2 3\n"))
    assert all(word in problem for word in words), problem


def test_obj_vertex_line_with_two_coordinates_among_good_ones_is_refused(write):
    text = numbered_vertices(1, 2) + "v 3 1\n" + numbered_vertices(4, 4) + "f 1 2 4\n"
    problem = refusal(write("short.obj", text))
    assert "line 3" in problem and "2 coordinates" in problem


def test_obj_without_a_final_line_end_warns_that_it_may_be_cut_short(write):
    text = numbered_vertices(1, 4) + "f 1 2 3\nf 1 3 4"  # (OBJ declares no counts to hold the body to)
    report = load_surface(write("cut.obj", text)).report
    assert any("cut short" in warning for warning in report["warnings"])
    assert not any("cut short" in w for w in load_surface(write("whole.obj", text + "\n")).report["warnings"])


def test_obj_cut_inside_its_last_face_line_is_refused(write):
    text = numbered_vertices(1, 4) + "f 1 2 3\nf 1 3 4\n"
    problem = refusal(write("cut.obj", text[:-3]))  # "f 1 3"
    assert "line 6" in problem and "2 corners" in problem


# ------------------------------------------------------------------------------------------------- PLY

PLY_HEADER = (
    "ply\nformat {format} 1.0\ncomment written by hand\n"
    "element vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\n"
    "{elements}end_header\n"
)
FACE_ELEMENT = "element face {count}\nproperty list uchar int vertex_indices\n"
STRIP_ELEMENT = "element tristrips {count}\nproperty list int int vertex_indices\n"

# 0-based corner lists (PLY and OFF are 0-based); vertex n (1-based) is at x = n
STRIPS = [[0, 1, 2, 3, -1, 4, 5, 6], [6, 5, 7]]
POLYGONS = [[0, 1, 2, 3], [2, 3, 4, 5, 6], [7, 8, 9]]
STRIP_TRIANGLES = [[1, 2, 3], [3, 2, 4], [5, 6, 7], [7, 6, 8]]  # every second strip triangle reversed
POLYGON_TRIANGLES = [[1, 2, 3], [1, 3, 4], [3, 4, 5], [3, 5, 6], [3, 6, 7], [8, 9, 10]]


def ply_vertices(n: int) -> np.ndarray:
    k = np.arange(1, n + 1)
    return np.column_stack([k, k * k % 7, k % 3]).astype(np.float32)


def ascii_ply(vertices: int, faces=(), strips=()) -> str:
    elements = (STRIP_ELEMENT.format(count=len(strips)) if strips else "") + (
        FACE_ELEMENT.format(count=len(faces)) if faces else "")
    text = PLY_HEADER.format(format="ascii", vertices=vertices, elements=elements)
    text += "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in ply_vertices(vertices).tolist())
    text += "".join(f"{len(s)} " + " ".join(map(str, s)) + "\n" for s in strips)
    text += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces)
    return text


def binary_ply(vertices: int, faces=(), strips=()) -> bytes:
    elements = (STRIP_ELEMENT.format(count=len(strips)) if strips else "") + (
        FACE_ELEMENT.format(count=len(faces)) if faces else "")
    data = PLY_HEADER.format(format="binary_little_endian", vertices=vertices, elements=elements).encode()
    data += ply_vertices(vertices).astype("<f4").tobytes()
    data += b"".join(struct.pack(f"<i{len(s)}i", len(s), *s) for s in strips)
    data += b"".join(struct.pack(f"<B{len(f)}i", len(f), *f) for f in faces)
    return data


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_with_strips_and_polygons_gives_every_triangle_of_both(write, encoding):
    make = ascii_ply if encoding == "ascii" else binary_ply
    path = write("both.ply", make(10, POLYGONS, STRIPS))
    assert raw_triangles(path) == STRIP_TRIANGLES + POLYGON_TRIANGLES


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_polygons_of_mixed_sizes_are_each_fully_triangulated(write, encoding):
    make = ascii_ply if encoding == "ascii" else binary_ply
    assert raw_triangles(write("polygons.ply", make(10, POLYGONS))) == POLYGON_TRIANGLES
    assert raw_triangles(write("reversed.ply", make(10, POLYGONS[::-1]))) == POLYGON_TRIANGLES[::-1][:1] + [
        [3, 4, 5], [3, 5, 6], [3, 6, 7], [1, 2, 3], [1, 3, 4]]


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
@pytest.mark.parametrize("corners", [2, 1, 0])
def test_ply_face_of_fewer_than_three_corners_is_refused_naming_it(write, encoding, corners):
    make = ascii_ply if encoding == "ascii" else binary_ply
    problem = refusal(write("short-face.ply", make(10, POLYGONS[:2] + [[7, 8, 9][:corners]])))
    assert problem == f"face 2 has {corners} corners (at least 3)", problem


def test_ply_with_extra_elements_and_properties_reads_only_the_surface(write):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty uchar red\nproperty float y\n"
        "property float z\nelement face 2\nproperty uchar flags\nproperty list uchar int vertex_index\n"
        "property list uchar float texcoord\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n"
        "end_header\n1 255 0 0\n2 0 1 0\n3 9 0 1\n4 0 1 1\n"
        "7 3 0 1 2 6 0 0 1 0 0 1\n0 3 0 2 3 0\n0 1\n"
    )
    assert raw_triangles(write("extras.ply", text)) == [[1, 2, 3], [1, 3, 4]]


def cut_points(data: bytes) -> dict[str, int]:
    """Where a file is cut: at 10, 50 and 90 % of its bytes, and one byte short of its last line."""
    return {"10%": len(data) // 10, "50%": len(data) // 2, "90%": len(data) * 9 // 10,
            "last byte of the last line": len(data) - 2}


def sphere_text(fmt: str) -> str:
    """An icosphere as ASCII PLY or OFF, written here; its last face line ends in a one-digit index."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    faces = np.asarray(sphere.faces)
    faces = faces[np.argsort(-faces.max(axis=1), kind="stable")]  # the face of smallest indices last
    vertices = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in sphere.vertices.tolist())
    face_lines = "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist())
    assert face_lines.rstrip().split()[-1].isdigit() and len(face_lines.rstrip().split()[-1]) == 1
    if fmt == "off":
        return f"OFF\n{len(sphere.vertices)} {len(faces)} 0\n" + vertices + face_lines
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(sphere.vertices)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header + vertices + face_lines


@pytest.mark.parametrize("fmt", ["ply", "off"])
def test_a_whole_ascii_file_loads_with_all_its_faces(write, fmt):
    report = load_surface(write(f"whole.{fmt}", sphere_text(fmt))).report
    assert (report["vertices"], report["faces"], report["watertight"]) == (162, 320, True)


@pytest.mark.parametrize("fmt", ["ply", "off"])
@pytest.mark.parametrize("where", ["10%", "50%", "90%", "last byte of the last line"])
def test_an_ascii_file_cut_short_is_refused(write, fmt, where):
    data = sphere_text(fmt).encode()
    path = write(f"cut.{fmt}", data[: cut_points(data)[where]])
    problem = refusal(path)
    assert any(word in problem for word in ("cut short", "declares", "fewer")), problem


def test_the_cli_refuses_a_cut_ply_with_exit_2_and_one_line(write, tmp_path):
    data = sphere_text("ply").encode()
    reference = write("ref.ply", data)
    cut = write("cut.ply", data[: len(data) // 2])
    result = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", str(reference), str(cut), "--out", str(tmp_path / "out")],
        cwd=WORKTREE, capture_output=True, text=True, timeout=300, check=False,
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(cut) in lines[0] and "Traceback" not in result.stderr, result.stderr


def ply_with_body(body: str, vertices=3, faces=1) -> str:
    return PLY_HEADER.format(format="ascii", vertices=vertices, elements=FACE_ELEMENT.format(count=faces)) + body


PLY_MISMATCHES = {
    "a face row more than declared": ("0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n", ["more"]),
    "a vertex row more than declared": ("0 0 0\n1 0 0\n0 1 0\n1 1 1\n3 0 1 2\n", ["more"]),
    "a face row with fewer indices than its count": ("0 0 0\n1 0 0\n0 1 0\n3 0 1\n", ["line 14"]),
    "a face row with more indices than its count": ("0 0 0\n1 0 0\n0 1 0\n3 0 1 2 2\n", ["line 14"]),
    "a vertex row with two coordinates": ("0 0 0\n1 0\n0 1 0\n3 0 1 2\n", ["line 12"]),
    "a vertex row with four coordinates": ("0 0 0\n1 0 0 0\n0 1 0\n3 0 1 2\n", ["line 12"]),
    "trailing words": ("0 0 0\n1 0 0\n0 1 0\n3 0 1 2\nthe end\n", ["more"]),
    "a fractional index": ("0 0 0\n1 0 0\n0 1 0\n3 0 1 1.5\n", ["line 14"]),
    "a negative list count": ("0 0 0\n1 0 0\n0 1 0\n-3 0 1 2\n", ["line 14"]),
    "not a number": ("0 0 0\n1 0 zero\n0 1 0\n3 0 1 2\n", ["line 12"]),
}


@pytest.mark.parametrize("case", sorted(PLY_MISMATCHES))
def test_ascii_ply_rows_must_match_the_header(write, case):
    body, words = PLY_MISMATCHES[case]
    problem = refusal(write("mismatch.ply", ply_with_body(body)))
    assert all(word in problem for word in words), problem


def test_binary_ply_with_bytes_after_its_last_element_is_refused(write):
    data = binary_ply(10, POLYGONS)
    assert load_surface(write("exact.ply", data)).report["faces"] == 6
    assert "more" in refusal(write("long.ply", data + struct.pack("<B3i", 3, 0, 1, 2)))


def test_binary_ply_cut_inside_its_polygons_is_refused(write):
    data = binary_ply(10, POLYGONS)
    for cut in (len(data) - 1, len(data) - 13, len(data) - 30):
        assert any(word in refusal(write("cut.ply", data[:cut])) for word in ("cut short", "truncated")), cut


def test_binary_ply_list_count_of_billions_is_refused_as_cut_short(write):
    header = PLY_HEADER.format(format="binary_little_endian", vertices=3,
                               elements="element face 1\nproperty list uint int vertex_indices\n")
    data = header.encode() + ply_vertices(3).astype("<f4").tobytes() + struct.pack("<I3i", 2**31, 0, 1, 2)
    assert "cut short" in refusal(write("huge.ply", data))


def test_binary_ply_face_index_past_the_vertices_is_refused(write):
    assert "outside" in refusal(write("far.ply", binary_ply(10, [[0, 1, 10]])))


OFF_MISMATCHES = {
    "a face row more than declared": ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n", ["more"]),
    "a face row with fewer indices than its count": ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", ["line 6"]),
    "a vertex row with two coordinates": ("OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", ["line 4"]),
    "fewer vertex rows than declared": ("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", ["declares"]),
    "a face row with two colour values": ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 1 1\n", ["line 6"]),
    "no counts": ("OFF\n", ["counts"]),
    "binary OFF": ("OFF BINARY\n3 1 0\n", ["binary"]),
}


@pytest.mark.parametrize("case", sorted(OFF_MISMATCHES))
def test_off_rows_must_match_the_counts_line(write, case):
    text, words = OFF_MISMATCHES[case]
    problem = refusal(write("mismatch.off", text))
    assert all(word in problem for word in words), problem


def test_off_polygons_colours_comments_and_counts_on_the_keyword_line_are_read(write):
    text = (
        "COFF 10 3 0 # counts beside the keyword\n"
        + "".join(f"{x:g} {y:g} {z:g} 0.5 0.5 0.5 1\n" for x, y, z in ply_vertices(10).tolist())
        + "# the faces\n\n4 0 1 2 3 255 0 0\n5 2 3 4 5 6 1\n3 7 8 9\n"
    )
    assert raw_triangles(write("colours.off", text)) == POLYGON_TRIANGLES


@pytest.mark.parametrize("keyword, extras", [("STOFF", " 0.25 0.75"), ("STNOFF", " 0 0 1 0.25 0.75"),
                                             ("CNOFF", " 0 0 1 0.5 0.5 0.5")])
def test_off_vertex_rows_carry_what_the_keyword_announces(write, keyword, extras):
    # Geomview's OFF: x y z, then [N] a normal (3), [C] a colour (3 or 4), [ST] texture coordinates (2)
    text = (f"{keyword}\n10 3 0\n" + "".join(f"{x:g} {y:g} {z:g}{extras}\n" for x, y, z in ply_vertices(10).tolist())
            + "4 0 1 2 3\n5 2 3 4 5 6\n3 7 8 9\n")
    assert raw_triangles(write("extras.off", text)) == POLYGON_TRIANGLES


@pytest.mark.parametrize("suffix", ["obj", "off"])
def test_old_mac_line_ends_read_like_unix_ones(write, suffix):
    unix = (numbered_vertices(1, 10) + "f 1 2 3 4\nf 3 4 5 6 7\nf 8 9 10\n" if suffix == "obj" else
            "OFF\n10 3 0\n" + "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in ply_vertices(10).tolist())
            + "4 0 1 2 3\n5 2 3 4 5 6\n3 7 8 9\n")
    assert raw_triangles(write(f"unix.{suffix}", unix)) == POLYGON_TRIANGLES
    assert raw_triangles(write(f"mac.{suffix}", unix.replace("\n", "\r"))) == POLYGON_TRIANGLES


# ------------------------------------------------------------------------------------------ STL, glTF


def stl_ascii(facets: int) -> str:
    triangles = [[[n, 0, 0], [n, 1, 0], [n, 0, 1]] for n in range(1, facets + 1)]
    body = "".join(
        "  facet normal 1 0 0\n    outer loop\n" + "".join(f"      vertex {x} {y} {z}\n" for x, y, z in t)
        + "    endloop\n  endfacet\n" for t in triangles
    )
    return "solid hand\n" + body + "endsolid hand\n"


def test_ascii_stl_reads_every_facet(write):
    assert len(raw_triangles(write("whole.stl", stl_ascii(5)))) == 5


@pytest.mark.parametrize("cut", ["after the third facet", "inside a facet", "without endsolid"])
def test_ascii_stl_cut_short_is_refused(write, cut):
    text = stl_ascii(5)
    if cut == "after the third facet":
        text = text[: [i for i in range(len(text)) if text.startswith("endfacet\n", i)][2] + len("endfacet\n")]
    elif cut == "inside a facet":
        text = text[: text.rindex("vertex")]
    else:
        text = text[: text.rindex("endsolid")]
    assert "cut short" in refusal(write("cut.stl", text))


def test_ascii_stl_facet_with_four_vertices_is_refused(write):
    text = stl_ascii(2).replace("    endloop", "      vertex 0 0 0\n    endloop", 1)
    assert "facet" in refusal(write("four.stl", text))


def test_ascii_stl_of_two_solids_in_either_case_reads_every_facet(write):
    first = stl_ascii(2).replace("solid hand", "solid left part")
    second = stl_ascii(3).upper().replace("SOLID HAND", "solid right")
    assert len(raw_triangles(write("two.stl", first + second))) == 5


def test_ascii_stl_with_a_misspelt_keyword_is_refused_naming_its_line(write):
    text = stl_ascii(3)
    at = [i for i in range(len(text)) if text.startswith("vertex", i)][4]  # the second facet's, on line 12
    problem = refusal(write("typo.stl", text[:at] + "vertx" + text[at + 6:]))
    assert "line 9" in problem and "facet" in problem  # the line where the broken facet begins


def test_binary_stl_whose_header_starts_with_solid_and_names_facets_is_read_as_binary(tmp_path, write):
    path = tmp_path / "box.stl"
    trimesh.creation.box().export(path)
    data = b"solid box, every facet exported".ljust(80, b" ") + path.read_bytes()[80:]
    assert load_surface(write("solid.stl", data)).report["faces"] == 12


def test_glb_with_bytes_past_its_declared_length_is_refused(tmp_path, write):
    path = tmp_path / "box.glb"
    trimesh.creation.box().export(path)
    data = path.read_bytes()
    assert struct.unpack("<I", data[8:12])[0] == len(data)
    assert "bytes" in refusal(write("long.glb", data + b"\0" * 8))


def two_part_glb(tmp_path: Path, change) -> Path:
    """A GLB of a box and a sphere whose JSON ``change(gltf)`` edits (the binary chunk kept as it is)."""
    scene = trimesh.Scene([trimesh.creation.box(), trimesh.creation.icosphere(subdivisions=1)])
    data = scene.export(file_type="glb")
    size = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20: 20 + size])
    change(gltf)
    document = json.dumps(gltf).encode()
    document += b" " * (-len(document) % 4)
    rest = data[20 + size:]
    glb = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(document) + len(rest))
    path = tmp_path / "parts.glb"
    path.write_bytes(glb + struct.pack("<I4s", len(document), b"JSON") + document + rest)
    return path


def test_glb_of_two_parts_reads_both(tmp_path):
    assert load_surface(two_part_glb(tmp_path, lambda gltf: None)).report["faces"] == 12 + 80


def test_glb_primitive_trimesh_cannot_decode_is_refused_not_left_out(tmp_path):
    def cut_indices(gltf):  # the sphere's index accessor one short of whole triangles
        sphere = max(gltf["meshes"], key=lambda m: gltf["accessors"][m["primitives"][0]["indices"]]["count"])
        gltf["accessors"][sphere["primitives"][0]["indices"]]["count"] -= 1

    assert "multiple of 3" in refusal(two_part_glb(tmp_path, cut_indices))


def test_glb_triangle_fan_primitive_is_refused_not_left_out(tmp_path):
    def fan(gltf):
        gltf["meshes"][1]["primitives"][0]["mode"] = 6

    assert "triangle fan" in refusal(two_part_glb(tmp_path, fan))


def test_gltf_whose_buffer_file_is_cut_short_is_refused(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=1)
    for name, blob in sphere.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(blob)
    gltf = json.loads((tmp_path / "model.gltf").read_text())
    buffer = tmp_path / gltf["buffers"][0]["uri"]
    buffer.write_bytes(buffer.read_bytes()[:-100])
    assert "bytes" in refusal(tmp_path / "model.gltf")


# ------------------------------------------------------------------------------------------ XYZ, NPY


def test_xyz_row_with_two_numbers_is_refused(write):
    assert refusal(write("short.xyz", "0 0 0\n1 0 0\n0 1\n0 0 1\n"))


def test_xyz_without_a_final_line_end_warns_that_it_may_be_cut_short(write):
    text = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 1 1"
    assert any("cut short" in w for w in load_surface(write("cut.xyz", text)).report["warnings"])
    assert not any("cut short" in w for w in load_surface(write("whole.xyz", text + "\n")).report["warnings"])


def test_npy_cut_short_or_with_trailing_bytes_is_refused(tmp_path, write):
    np.save(tmp_path / "cloud.npy", np.random.default_rng(2).random((40, 3)))
    data = (tmp_path / "cloud.npy").read_bytes()
    assert load_surface(tmp_path / "cloud.npy").report["vertices"] == 40
    assert "bytes" in refusal(write("cut.npy", data[:-8]))
    assert "bytes" in refusal(write("long.npy", data + b"\0" * 8))


# ------------------------------------------------------------------------------------- more of the rules


def fan_of(polygon: list[int]) -> list[list[int]]:
    """The fan convention, written out: (a b c d ..) -> (a b c), (a c d), ..; 0-based in, 1-based out."""
    return [[polygon[0] + 1, polygon[i] + 1, polygon[i + 1] + 1] for i in range(1, len(polygon) - 1)]


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_ply_with_polygon_sizes_changing_at_every_row_is_read_row_for_row(write, encoding):
    # 300 rows alternating quad, triangle, pentagon: far more layout changes than the strided runs take
    polygons = [[(7 * r + j) % 40 for j in range(3 + r % 3)] for r in range(300)]
    make = ascii_ply if encoding == "ascii" else binary_ply
    expected = [t for p in polygons for t in fan_of(p)]
    assert raw_triangles(write("changing.ply", make(40, polygons))) == expected


def test_big_endian_binary_ply_reads_like_little_endian(write):
    header = PLY_HEADER.format(format="binary_big_endian", vertices=10, elements=FACE_ELEMENT.format(count=3))
    data = header.encode() + ply_vertices(10).astype(">f4").tobytes()
    data += b"".join(struct.pack(f">B{len(f)}i", len(f), *f) for f in POLYGONS)
    assert raw_triangles(write("big.ply", data)) == POLYGON_TRIANGLES


def test_off_line_numbers_count_comment_and_blank_lines(write):
    text = "OFF\n# a comment\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n# faces\n\n3 0 1 x\n"
    assert "line 9" in refusal(write("word.off", text))


def test_off_fractional_face_colours_are_read_and_ignored(write):
    text = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 0.5 0.25 1\n"
    assert load_surface(write("colour.off", text)).report["faces"] == 1


def test_obj_corner_forms_may_differ_between_faces(write):
    text = numbered_vertices(1, 4) + "vt 0 0\nvn 0 0 1\nf 1 2 3\nf 1/1 3/1 4/1\nf 2//1 3//-1 4//1 1//1\n"
    assert raw_triangles(write("mixed.obj", text)) == [[1, 2, 3], [1, 3, 4], [2, 3, 4], [2, 4, 1]]


def test_obj_crlf_and_continuation_lines_are_read(write):
    text = numbered_vertices(1, 4).replace("\n", "\r\n") + "f 1 2 \\\r\n 3 4\r\n"
    assert raw_triangles(write("crlf.obj", text)) == [[1, 2, 3], [1, 3, 4]]


def test_obj_line_elements_are_ignored_with_a_warning_and_unknown_statements_refused(write):
    report = load_surface(write("lines.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n")).report
    assert "1 line elements in the file were ignored (only polygons are read)" in report["warnings"]
    problem = refusal(write("odd.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvertex 1 2 3\nf 1 2 3\n"))
    assert "line 4" in problem and "'vertex'" in problem


def test_npy_with_a_damaged_header_is_refused_in_one_line(tmp_path, write):
    np.save(tmp_path / "cloud.npy", np.zeros((5, 3)))
    data = (tmp_path / "cloud.npy").read_bytes().replace(b"'descr'", b"'dexcr'")
    assert "NPY header" in refusal(write("damaged.npy", data))
