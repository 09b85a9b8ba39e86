"""Every export is read back by an independent reader and says what the comparison found."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pygltflib
import pymeshlab
import pytest
import trimesh
from picture_helpers import REFERENCE, compare
from PIL import Image
from plyfile import PlyData

from services.picture.export import write_exports
from services.picture.glyphs import faces_per_glyph
from services.picture.legend import TEXTURE_PX
from services.presets import builtin_names, resolve

HERE = Path(__file__).parent
ALL_FILES = {"legend.png", "legend_captions.png", "scene.obj", "scene.mtl", "actual.ply", "scene.glb",
             "preview.png", "histogram.png", "histogram.svg"}


def read_mtl(path: Path) -> dict[str, dict]:
    """name -> {Kd: (3,), d: float, Tr: float, map_Kd: str}: a plain reading of the MTL."""
    materials, current = {}, None
    for line in path.read_text().splitlines():
        key, _, value = line.strip().partition(" ")
        if key == "newmtl":
            current = materials[value] = {}
        elif key == "Kd":
            current["Kd"] = np.array(value.split(), dtype=float)
        elif key in ("d", "Tr"):
            current[key] = float(value)
        elif key == "map_Kd":
            current["map_Kd"] = value
    return materials


def step_colour_lookup(run, materials: dict) -> tuple[np.ndarray, float, float]:
    """The scale's step colours as the MTL wrote them, with the range, to re-derive any colour."""
    color = run.summary["picture"]["color"]
    steps = color["steps"]
    kd = np.array([materials[f"step{k:03d}_a100"]["Kd"] for k in range(steps)])
    return kd, *color["range"]


def expected_step(distance: np.ndarray, low: float, high: float, steps: int) -> np.ndarray:
    return np.clip(np.floor((distance - low) / (high - low) * steps), 0, steps - 1).astype(int)


@pytest.mark.parametrize("preset", builtin_names())
def test_every_builtin_preset_writes_the_full_set_of_artifacts(runs, preset):
    run = runs[preset]
    artifacts = {a["name"]: a for a in run.summary["artifacts"]}
    expected = ALL_FILES | ({"reference.ply"} if run.preset.scenario == "symmetric" else set())
    assert expected <= set(artifacts)
    for name in expected:
        path = run.out / name
        assert artifacts[name]["size"] == path.stat().st_size > 0
    assert artifacts["scene.glb"]["content_type"] == "model/gltf-binary"
    assert artifacts["histogram.svg"]["content_type"] == "image/svg+xml"
    on_disk = json.loads((run.out / "summary.json").read_text())
    assert on_disk["picture"]["legend"] == "legend.png"


@pytest.mark.parametrize("preset", builtin_names())
def test_obj_materials_and_face_counts_read_back_by_trimesh_as_written(runs, preset):
    run = runs[preset]
    obj = run.summary["picture"]["obj"]
    scene = trimesh.load(run.out / "scene.obj", group_material=True, process=False)
    by_material = {name: len(g.faces) for name, g in scene.geometry.items()}
    assert by_material == obj["material_triangles"]
    assert sum(by_material.values()) == obj["triangles"] <= run.preset.export.polygon_budget
    materials = read_mtl(run.out / "scene.mtl")
    assert set(materials) == set(obj["materials"])
    for name, geometry in scene.geometry.items():
        if name != "legend_captions":
            kd = np.round(materials[name]["Kd"] * 255)
            assert np.allclose(geometry.visual.material.diffuse[:3], kd, atol=1)
            read = geometry.visual.material.kwargs  # trimesh keeps d and Tr as read
            assert np.isclose(float(read["d"][0]), materials[name]["d"]) and name.endswith(
                f"_a{round(100 * float(read['d'][0])):03d}")
            assert np.isclose(float(read["d"][0]) + float(read["tr"][0]), 1)


@pytest.mark.parametrize("preset", ["asymmetric", "symmetric"])
def test_obj_groups_by_role_and_histogram_bin_read_back_by_trimesh(runs, preset):
    run = runs[preset]
    groups = run.summary["picture"]["obj"]["groups"]
    scene = trimesh.load(run.out / "scene.obj", group_material=False, split_groups=True, process=False)
    text = (run.out / "scene.obj").read_text()
    polygon_sides = {}
    for match in re.finditer(r"^g (\S+)$", text, re.M):
        polygon_sides.setdefault(match.group(1), set())
    read = {name: len(g.faces) for name, g in scene.geometry.items()}
    for group, counts in groups.items():
        polygons = sum(counts.values())
        assert read[group] in (polygons, 2 * polygons)  # triangles, or quads split in two
    roles = {g.split("_bin")[0] for g in groups if "_bin" in g}
    expected_roles = {"actual", "glyphs_actual_to_reference"}
    if preset == "symmetric":
        expected_roles |= {"reference", "glyphs_reference_to_actual"}
    assert roles == expected_roles
    # a surface's faces are grouped by the histogram bin of the summary
    bins = len(run.summary["directions"]["actual_to_reference"]["histogram"]["counts"])
    for group in groups:
        if group.startswith("actual_bin"):
            assert 0 <= int(group.removeprefix("actual_bin")) < bins


@pytest.mark.parametrize("preset", ["asymmetric", "symmetric"])
def test_obj_read_back_by_pymeshlab_with_face_colours_from_the_materials(runs, preset):
    run = runs[preset]
    obj = run.summary["picture"]["obj"]
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(run.out / "scene.obj"))
    mesh = ms.current_mesh()
    assert mesh.face_number() == obj["triangles"]
    assert mesh.has_face_color() and mesh.has_wedge_tex_coord()
    colours = Counter(map(tuple, np.round(mesh.face_color_matrix()[:, :3] * 255).astype(int)))
    materials = read_mtl(run.out / "scene.mtl")
    expected = defaultdict(int)
    for name, triangles in obj["material_triangles"].items():  # MeshLab truncates Kd to 8 bits
        expected[tuple(np.floor(materials[name]["Kd"] * 255).astype(int))] += triangles
    assert colours == expected


def test_legend_bar_in_the_scene_uses_the_surface_materials(asymmetric):
    run = asymmetric
    groups = run.summary["picture"]["obj"]["groups"]
    steps = run.summary["picture"]["color"]["steps"]
    assert {m for m in groups["legend"] if m.startswith("step")} == {f"step{k:03d}_a100" for k in range(steps)}
    surface_materials = {m for g, c in groups.items() if g.startswith("actual_") for m in c}
    materials = read_mtl(run.out / "scene.mtl")
    legend_colours = {tuple(materials[m]["Kd"]) for m in groups["legend"]}
    assert all(tuple(materials[m]["Kd"]) in legend_colours for m in surface_materials)
    caption = materials["legend_captions"]["map_Kd"]
    assert Image.open(run.out / caption).size == TEXTURE_PX


def test_ply_read_by_plyfile_has_colours_of_the_scale_and_the_engines_distances(asymmetric):
    run = asymmetric
    ply = PlyData.read(str(run.out / "actual.ply"))
    vertex = ply["vertex"]
    names = {p.name for p in vertex.properties}
    assert {"x", "y", "z", "red", "green", "blue", "alpha", "distance"} <= names
    assert ply["face"].count == len(run.actual.faces) and vertex.count == len(run.actual.vertices)
    distance = np.asarray(vertex["distance"], dtype=float)
    # independent check of the distances: brute force over every reference triangle, and the sign by
    # trimesh's ray test (fandisk is closed)
    reference = trimesh.Trimesh(run.reference.vertices, run.reference.faces, process=False)
    some = np.random.default_rng(0).choice(len(distance), 300, replace=False)
    unsigned = brute_force_distance(run.actual.vertices[some], reference.triangles)
    diagonal = run.reference.diagonal
    assert np.allclose(np.abs(distance[some]), unsigned, atol=1e-6 * diagonal)  # float32 in the file
    clear = unsigned > 1e-5 * diagonal
    inside = reference.contains(run.actual.vertices[some][clear])
    assert clear.sum() > 30 and (np.sign(distance[some][clear]) == np.where(inside, -1, 1)).all()
    kd, low, high = step_colour_lookup(run, read_mtl(run.out / "scene.mtl"))
    rgb = np.column_stack([vertex["red"], vertex["green"], vertex["blue"]])
    expected = np.round(kd[expected_step(distance, low, high, len(kd))] * 255)
    assert np.abs(rgb - expected).max() <= 1


def brute_force_distance(points: np.ndarray, triangles: np.ndarray, chunk: int = 40) -> np.ndarray:
    """Exact distance from each point to the nearest of all triangles (every pair, Ericson's closest point)."""
    out = np.empty(len(points))
    for start in range(0, len(points), chunk):
        p = points[start:start + chunk]
        pairs = np.repeat(p, len(triangles), axis=0)
        closest = trimesh.triangles.closest_point(np.tile(triangles, (len(p), 1, 1)), pairs)
        out[start:start + chunk] = np.linalg.norm(closest - pairs, axis=1).reshape(len(p), -1).min(axis=1)
    return out


def test_legend_range_covers_every_distance_shown(runs):
    for name, run in runs.items():
        low, high = run.summary["picture"]["color"]["range"]
        for role in ("actual", "reference"):
            if (run.out / f"{role}.ply").exists():
                d = np.asarray(PlyData.read(str(run.out / f"{role}.ply"))["vertex"]["distance"], dtype=float)
                d = d[np.isfinite(d)]
                assert low <= d.min() and d.max() <= high, name
        for direction in run.summary["picture"]["glyphs"]["directions"]:
            z = np.load(run.out / f"samples_{direction}.npz")
            kept = z["distance"][z["status"] == 0]
            assert low <= kept.min() and kept.max() <= high, name


def decode(gltf: pygltflib.GLTF2, accessor_index: int) -> np.ndarray:
    accessor = gltf.accessors[accessor_index]
    view = gltf.bufferViews[accessor.bufferView]
    dtype = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_BYTE: np.uint8, pygltflib.UNSIGNED_INT: np.uint32}
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[accessor.type]
    blob = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    return np.frombuffer(blob, dtype=dtype[accessor.componentType]).reshape(-1, width)


@pytest.mark.parametrize("preset", ["asymmetric", "symmetric"])
def test_glb_read_by_pygltflib_has_vertex_colours_alpha_and_legend(runs, preset):
    run = runs[preset]
    gltf = pygltflib.GLTF2().load_binary(str(run.out / "scene.glb"))
    nodes = {n.name: gltf.meshes[n.mesh] for n in gltf.nodes if n.mesh is not None}  # callouts: empty nodes
    assert {"reference", "actual", "glyphs", "legend", "legend_captions"} <= set(nodes)
    actual = nodes["actual"].primitives[0]
    colours = decode(gltf, actual.attributes.COLOR_0)
    assert len(colours) == 3 * len(run.actual.faces)
    reference = nodes["reference"].primitives[0]
    ref_alpha = decode(gltf, reference.attributes.COLOR_0)[:, 3]  # float RGBA, linear RGB (the glTF spec)
    if preset == "asymmetric":
        assert gltf.materials[reference.material].alphaMode == "BLEND"
        assert np.allclose(ref_alpha, run.preset.transparency.reference_alpha, atol=1 / 255)
        assert (colours[:, 3] == 1.0).all() and gltf.materials[actual.material].alphaMode == "OPAQUE"
    else:  # inside opaque, outside transparent
        per_face = decode(gltf, reference.attributes._FACE_DISTANCE)[::3, 0]
        face_alpha = ref_alpha.reshape(-1, 3)[:, 0]
        assert (face_alpha[per_face < 0] == 1).all() and (face_alpha[per_face > 0] <= 1).all()
        assert (face_alpha < 1).any()
    kd, low, high = step_colour_lookup(run, read_mtl(run.out / "scene.mtl"))
    legend = decode(gltf, nodes["legend"].primitives[0].attributes.COLOR_0)[: 4 * len(kd), :3]
    # glTF vertex colours are linear: encoded back to sRGB (IEC 61966-2-1) they are the MTL's Kd bytes
    linear = legend.reshape(-1, 4, 3)[:, 0]
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    assert np.abs(srgb * 255 - np.round(kd * 255)).max() <= 1
    assert np.abs(linear - kd).max() > 0.01  # and they are not the sRGB values themselves
    assert gltf.asset.extras["legend"] == "legend.png"
    assert gltf.images[0].mimeType == "image/png"


@pytest.mark.parametrize("preset", ["asymmetric", "symmetric"])
def test_glb_glyphs_are_one_primitive_and_material_per_histogram_bin_as_the_obj_groups(runs, preset):
    # the web page shows and hides a bin's glyphs by its material: each group's triangles, as the OBJ has them
    run = runs[preset]
    gltf = pygltflib.GLTF2().load_binary(str(run.out / "scene.glb"))
    (glyphs,) = [gltf.meshes[n.mesh] for n in gltf.nodes if n.name == "glyphs"]
    in_glb = {gltf.materials[p.material].name: len(decode(gltf, p.indices)) // 3 for p in glyphs.primitives}
    in_obj = {name: sum(steps.values()) for name, steps in run.summary["picture"]["obj"]["groups"].items()
              if name.startswith("glyphs_")}
    assert in_glb == in_obj and len(in_glb) > 1
    assert sum(in_glb.values()) == run.summary["picture"]["glyphs"]["faces"]


def gltf_validator_path() -> str:
    return os.environ.get("ABSTAND_GLTF_VALIDATOR", str(HERE.parents[1] / ".ci" / "node" / "node_modules"))


@pytest.mark.parametrize("preset", ["asymmetric", "symmetric"])
def test_glb_passes_the_khronos_gltf_validator(runs, preset):
    node = shutil.which("node")
    modules = gltf_validator_path()
    assert node and Path(modules, "gltf-validator").is_dir(), (
        f"needs node and the npm package gltf-validator in {modules} "
        "(npm install --prefix .ci/node gltf-validator@2.0.0-dev.3.10, or set ABSTAND_GLTF_VALIDATOR)")
    result = subprocess.run([node, str(HERE / "gltf_validate.js"), str(runs[preset].out / "scene.glb")],
                            env={**os.environ, "NODE_PATH": modules}, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]


@pytest.mark.parametrize("preset", builtin_names())
def test_glyph_count_matches_the_request_or_the_summary_says_why(runs, preset):
    run = runs[preset]
    glyphs = run.summary["picture"]["glyphs"]
    asked = run.preset.glyphs.count * len(glyphs["directions"])
    assert glyphs["written"] == asked or glyphs["reasons"]
    groups = run.summary["picture"]["obj"]["groups"]
    triangles = sum(n for g, c in groups.items() if g.startswith("glyphs_") for n in c.values())
    assert triangles == glyphs["written"] * faces_per_glyph(glyphs["sides"])
    assert glyphs["directions"] == (["actual_to_reference", "reference_to_actual"]
                                    if run.preset.scenario == "symmetric" else ["actual_to_reference"])


@pytest.mark.parametrize("budget", [1000, 15_000, 16_500, 20_000, 60_000])
def test_polygon_budget_is_never_exceeded(asymmetric, tmp_path, budget):
    run = asymmetric
    preset = resolve("asymmetric", {"sampling": {"count": 20_000}, "glyphs": {"count": 2000, "sides": 12},
                                    "export": {"formats": ["obj"], "polygon_budget": budget}})
    summary = json.loads(json.dumps(run.summary))
    write_exports(tmp_path, summary, preset, run.reference, run.actual, run.results(), run.vertex_distances)
    info = summary["picture"]
    if (tmp_path / "scene.obj").exists():
        scene = trimesh.load(tmp_path / "scene.obj", group_material=True, process=False)
        assert sum(len(g.faces) for g in scene.geometry.values()) == info["obj"]["triangles"] <= budget
        if info["glyphs"]["written"] < 2000:
            assert info["glyphs"]["reasons"] and any("fewer glyphs" in w for w in summary["warnings"])
    else:
        assert info["obj"]["skipped"] and "polygon_budget" in " ".join(summary["warnings"])
        assert budget < len(run.reference.faces) + len(run.actual.faces)


def test_wireframe_transparency_turns_context_triangles_into_quads_covering_their_opacity(asymmetric, tmp_path):
    run = asymmetric
    preset = resolve("asymmetric", {"transparency": {"mode": "wireframe", "reference_alpha": 0.25},
                                    "export": {"formats": ["obj"]}})
    summary = json.loads(json.dumps(run.summary))
    write_exports(tmp_path, summary, preset, run.reference, run.actual, run.results(), run.vertex_distances)
    groups = summary["picture"]["obj"]["groups"]
    assert groups["reference"] == {"single_a100": 3 * len(run.reference.faces)}
    scene = trimesh.load(tmp_path / "scene.obj", group_material=False, split_groups=True, process=False)
    reference_area = trimesh.Trimesh(run.reference.vertices, run.reference.faces).area
    assert np.isclose(scene.geometry["reference"].area, 0.25 * reference_area, rtol=1e-6)
    assert "d 1.0000" in (tmp_path / "scene.mtl").read_text().split("newmtl single_a100")[1].split("newmtl")[0]


def colours_in(path: Path) -> set[tuple[int, int, int]]:
    """Every distinct RGB colour of an image."""
    rgb = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3).astype(np.uint32)
    packed = np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])
    return {(int(p >> 16), int(p >> 8 & 255), int(p & 255)) for p in packed}


@pytest.mark.parametrize("fmt", ["obj", "ply", "glb", "png"])
def test_no_colour_coded_export_without_its_legend(asymmetric, tmp_path, fmt):
    run = asymmetric
    preset = resolve("asymmetric", {"export": {"formats": [fmt]}})
    artifacts = write_exports(tmp_path, json.loads(json.dumps(run.summary)), preset, run.reference, run.actual,
                              run.results(), run.vertex_distances)
    names = {a["name"] for a in artifacts}
    assert "legend.png" in names and (tmp_path / "legend.png").stat().st_size > 0
    kd, _, _ = step_colour_lookup(run, read_mtl(run.out / "scene.mtl"))
    present = colours_in(tmp_path / "legend.png")
    assert all(tuple(np.round(c * 255).astype(int)) in present for c in kd)


def test_preview_is_a_render_with_the_legend_in_the_scale_colours(runs):
    for name, run in runs.items():
        image = np.asarray(Image.open(run.out / "preview.png").convert("RGB"))
        assert image.shape[0] > 500 and image.shape[1] > 800
        assert (image.reshape(-1, 3) < 245).any(axis=1).mean() > 0.05  # not blank
        kd, _, _ = step_colour_lookup(run, read_mtl(run.out / "scene.mtl"))
        present = colours_in(run.out / "preview.png")
        assert all(tuple(np.round(c * 255).astype(int)) in present for c in kd), name


def test_histogram_png_and_svg_open(asymmetric):
    assert Image.open(asymmetric.out / "histogram.png").size[0] > 500
    root = ET.parse(asymmetric.out / "histogram.svg").getroot()
    assert root.tag.endswith("svg")


def test_swapping_the_inputs_of_a_symmetric_comparison_gives_the_same_picture(runs, meshes_dir, tmp_path):
    run = runs["symmetric"]
    swapped = compare(meshes_dir, tmp_path, "symmetric", reference="fandisk-20pct.obj", actual=REFERENCE)
    a, b = run.summary["picture"], swapped.summary["picture"]
    assert a["color"] == b["color"]
    assert a["obj"]["material_triangles"] == b["obj"]["material_triangles"]
    assert a["glyphs"]["written"] == b["glyphs"]["written"]


def test_a_point_cloud_actual_is_coloured_in_the_ply_glb_and_preview_and_the_obj_says_so(meshes_dir, tmp_path):
    mesh = trimesh.load(meshes_dir / "spot.obj", process=False)
    points, _ = trimesh.sample.sample_surface(mesh, 3000, seed=1)
    np.savetxt(tmp_path / "cloud.xyz", points + 0.001)
    run = compare(meshes_dir, tmp_path / "out", "asymmetric", {"sampling": {"count": 5000}},
                  reference="spot.obj", actual=str(tmp_path / "cloud.xyz"))
    ply = PlyData.read(str(run.out / "actual.ply"))
    assert ply["vertex"].count == 3000 and "face" not in [e.name for e in ply.elements]
    assert np.isfinite(np.asarray(ply["vertex"]["distance"])).all()
    gltf = pygltflib.GLTF2().load_binary(str(run.out / "scene.glb"))
    (actual,) = [gltf.meshes[n.mesh] for n in gltf.nodes if n.name == "actual"]
    assert actual.primitives[0].mode == pygltflib.POINTS
    assert any("point cloud" in r for r in run.summary["picture"]["obj"]["reasons"])
    kd, _, _ = step_colour_lookup(run, read_mtl(run.out / "scene.mtl"))
    assert all(tuple(np.round(c * 255).astype(int)) in colours_in(run.out / "preview.png") for c in kd)


def test_transparency_none_makes_every_material_and_glb_node_opaque(runs, tmp_path):
    run = runs["symmetric"]
    preset = resolve("symmetric", {"transparency": {"mode": "none"}, "export": {"formats": ["obj", "glb"]}})
    summary = json.loads(json.dumps(run.summary))
    write_exports(tmp_path, summary, preset, run.reference, run.actual, run.results(), run.vertex_distances)
    assert all(m["d"] == 1 for m in read_mtl(tmp_path / "scene.mtl").values())
    gltf = pygltflib.GLTF2().load_binary(str(tmp_path / "scene.glb"))
    assert {m.alphaMode for m in gltf.materials} == {"OPAQUE"}
