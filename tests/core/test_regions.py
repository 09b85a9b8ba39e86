"""Regions of a mesh: OBJ groups and objects, a PLY face property; kept aligned through the repairs; the
summary's figures per region."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest

from services.pipeline import run_comparison
from services.presets import resolve
from services.surface.load import load_surface
from tests.core.conftest import CUBE_FACES, CUBE_VERTICES

SIDES = ["bottom", "top", "front", "back", "right", "left"]  # CUBE_FACES: two triangles each, in this order


def _grouped_obj(keyword: str = "g", degenerate: bool = False) -> str:
    lines = [f"v {x} {y} {z}" for x, y, z in CUBE_VERTICES.tolist()] + ["v 0.5 0.5 1"]
    for k, side in enumerate(SIDES):
        lines.append(f"{keyword} {side}")
        if degenerate and side == "front":  # a zero-area face (collinear corners) the loader drops
            lines.append("f 5 9 7")
        lines += ["f " + " ".join(str(i + 1) for i in face) for face in CUBE_FACES[2 * k: 2 * k + 2].tolist()]
    return "\n".join(lines) + "\n"


def _side_of(vertices: np.ndarray, faces: np.ndarray) -> list[str]:
    """Each triangle's side of the unit cube, from its geometry."""
    centre = vertices[faces].mean(axis=1)
    names = {(2, 0): "bottom", (2, 1): "top", (1, 0): "front", (1, 1): "back", (0, 1): "right", (0, 0): "left"}
    out = []
    for c in centre:
        axis = int(np.argmax(np.abs(c - 0.5)))
        out.append(names[(axis, int(c[axis] > 0.5))])
    return out


@pytest.mark.parametrize("keyword", ["g", "o"])
def test_obj_groups_and_objects_are_regions(tmp_path, keyword):
    path = tmp_path / "cube.obj"
    path.write_text(_grouped_obj(keyword))
    surface = load_surface(path)
    assert surface.region_names == SIDES and surface.report["regions"] == 6
    assert [surface.region_names[k] for k in surface.regions] == _side_of(surface.vertices, surface.faces)


def test_regions_stay_aligned_when_repairs_drop_faces(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text("g\n" + _grouped_obj(degenerate=True).replace("\ng top", "\ng top\nf 1 2 3\nf 3 2 1"))
    surface = load_surface(path)
    removed = surface.report["removed"]
    assert removed["degenerate_faces"] == 1 and removed["duplicate_faces"] >= 1
    assert len(surface.regions) == len(surface.faces)
    named = [surface.region_names[k] for k in surface.regions]
    sides = _side_of(surface.vertices, surface.faces)
    # the duplicates of a bottom triangle, written under 'top', are dropped: the first one (bottom) is kept
    assert named == sides and named.count("top") == 2


def test_faces_before_any_group_are_in_default(tmp_path):
    text = _grouped_obj().replace("g bottom\n", "")
    path = tmp_path / "cube.obj"
    path.write_text(text)
    surface = load_surface(path)
    assert surface.region_names == SIDES[1:] + ["default"]
    assert [surface.region_names[k] for k in surface.regions][:2] == ["default", "default"]


def test_a_plain_obj_has_no_regions(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(_grouped_obj().replace("g ", "# "))
    surface = load_surface(path)
    assert surface.regions is None and surface.report["regions"] is None


def test_ply_face_property_region(tmp_path):
    vertex = np.array([tuple(v) for v in CUBE_VERTICES], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    face = np.empty(len(CUBE_FACES), dtype=[("vertex_indices", "i4", (3,)), ("region", "i2")])
    face["vertex_indices"] = CUBE_FACES
    face["region"] = np.repeat([7, 3, 3, 9, 9, 7], 2)
    for text in (True, False):
        path = tmp_path / f"cube-{text}.ply"
        plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")],
                        text=text).write(str(path))
        surface = load_surface(path)
        assert surface.region_names == ["region-3", "region-7", "region-9"]
        assert [surface.region_names[k] for k in surface.regions] == [f"region-{v}" for v in face["region"]]


def _cloud_on_cube(raise_top: float, n: int = 600, seed: int = 3) -> np.ndarray:
    """Points on the unit cube's sides, ``n`` per side strictly inside it, the top side's moved up."""
    rng = np.random.default_rng(seed)
    points = []
    for axis in range(3):
        for high in (0, 1):
            p = rng.uniform(0.05, 0.95, (n, 3))
            p[:, axis] = high + (raise_top if (axis == 2 and high) else 0.0)
            points.append(p)
    return np.vstack(points)


def test_summary_regions_of_an_obj_reference(tmp_path):
    reference = tmp_path / "cube.obj"
    reference.write_text(_grouped_obj())
    cloud = tmp_path / "scan.xyz"
    np.savetxt(cloud, _cloud_on_cube(0.1))
    preset = resolve("tolerance", {"distance": {"signed": True}, "directions": "both",
                                   "tolerance": {"lower": -0.05, "upper": 0.05}, "sampling": {"count": 4000},
                                   "export": {"samples": False}})
    summary = run_comparison(reference, cloud, preset, tmp_path / "out")
    regions = {r["name"]: r for r in summary["regions"]}
    assert list(regions) == SIDES
    top = regions["top"]
    assert top["count"] == 600 and top["area"] == pytest.approx(1.0)
    assert top["min"] == pytest.approx(0.1, abs=1e-12) and top["max"] == pytest.approx(0.1, abs=1e-12)
    assert top["rms"] == pytest.approx(0.1, abs=1e-12) and top["share_in_tolerance"] == 0.0
    assert top["verdict"] == {"pass": False, "outcome": "fail", "basis": "samples"}
    for name in SIDES[:1] + SIDES[2:]:
        r = regions[name]
        assert r["count"] == 600 and max(abs(r["min"]), abs(r["max"])) < 1e-12 and r["share_in_tolerance"] == 1.0
        assert r["verdict"]["pass"] and r["verdict"]["outcome"] == "indeterminate"  # no bounds per region
    back = {name: r["reference_to_actual"]["count"] for name, r in regions.items()}
    assert sum(back.values()) == summary["directions"]["reference_to_actual"]["count"]
