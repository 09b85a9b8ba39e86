"""Alignment: closed forms (RPS 3-2-1 on a box, locked rotations, free directions of a tube, a plane and a
sphere), the transform mode against a pre-transformed file, bad input, and the built-ins unchanged."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import plyfile
import pytest

from services.alignment.align import align, moved
from services.alignment.rigid import apply, pose, rotation_matrix, rotation_vector
from services.alignment.rps import reference_point_fit
from services.errors import AbstandInputError, PresetError
from services.pipeline import run_comparison
from services.presets import parse_set, resolve
from services.surface.load import Surface, load_surface
from tests.conftest import REPO

FLANGE, FLANGE_SCAN = REPO / "examples" / "flange.obj", REPO / "examples" / "flange-scan.ply"


def settings(**alignment):
    return resolve("asymmetric", {"alignment": alignment}).alignment


def mesh(vertices, faces, name="mesh") -> Surface:
    return Surface(name, np.asarray(vertices, float), np.asarray(faces, np.int64), None, {})


def tube(segments=256, rings=40, radius=1.0, length=4.0) -> Surface:
    """An open cylinder about the z axis (no caps), centred at the origin."""
    angle = np.arange(segments) * 2 * np.pi / segments
    z = np.linspace(-length / 2, length / 2, rings + 1)
    v = np.array([[radius * math.cos(a), radius * math.sin(a), h] for h in z for a in angle])
    f = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            f += [[a, b, b + segments], [a, b + segments, a + segments]]
    return mesh(v, f, "tube")


def grid_plane(n=60, size=2.0) -> Surface:
    x = np.linspace(-size / 2, size / 2, n + 1)
    v = np.array([[a, b, 0.0] for b in x for a in x])
    f = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            f += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return mesh(v, f, "plane")


def sphere() -> Surface:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    return mesh(s.vertices, s.faces, "sphere")


def angle_to(axis, expected) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(axis, expected))))))


# --------------------------------------------------------------------------------------------- RPS 3-2-1

BOX_POINTS = [  # on the box [0, 4] x [0, 2] x [0, 1]: three fix z (bottom), two y (front), one x (left)
    ("z1", [0.5, 0.5, 0.0], "z"), ("z2", [3.5, 0.5, 0.0], "z"), ("z3", [2.0, 1.5, 0.0], "z"),
    ("y1", [1.0, 0.0, 0.5], "y"), ("y2", [3.0, 0.0, 0.5], "y"), ("x1", [0.0, 1.0, 0.5], "x"),
]


def box_points(truth, slide=0.2):
    """RPS points of a box moved by ``truth`` (actual -> reference): each measured point lies on the same
    face as its nominal but slid within the face by ``slide`` (a probe never hits the nominal spot)."""
    inverse = np.linalg.inv(truth)
    points = []
    for k, (name, ref, axes) in enumerate(BOX_POINTS):
        offset = np.array([slide, -slide, slide]) * (1 + k % 3) / 3
        offset["xyz".index(axes)] = 0.0
        measured = apply(inverse, (np.array(ref) + offset)[None])[0]
        points.append({"name": name, "reference": ref, "actual": measured.tolist(), "axes": axes})
    return points


def test_rps_321_on_a_box_recovers_the_motion_exactly():
    truth = pose(rotation_matrix(np.radians(25.0) * np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])),
                 np.array([10.0, -3.0, 7.5]))
    fit = reference_point_fit(box_points(truth))
    assert fit["converged"]
    assert np.abs(fit["transform"] - truth).max() < 1e-12
    assert fit["rms"] < 1e-13


def test_rps_with_more_points_is_least_squares_and_still_exact_without_noise():
    truth = pose(rotation_matrix([0.1, 0.2, -0.3]), np.array([1.0, 2.0, 3.0]))
    points = box_points(truth) + [{"name": "z4", "reference": [3.5, 1.5, 0.0], "axes": "z",
                                   "actual": apply(np.linalg.inv(truth), np.array([[3.4, 1.4, 0.0]]))[0].tolist()}]
    fit = reference_point_fit(points)
    assert np.abs(fit["transform"] - truth).max() < 1e-12
    assert fit["sigma2"] is not None and fit["sigma2"] < 1e-24


def test_rps_that_leaves_the_pose_free_is_refused_naming_the_free_axes():
    points = box_points(np.eye(4))[:3]  # only the three z points: tx, ty and rz are free
    with pytest.raises(AbstandInputError, match=r"free tx, ty, rz"):
        reference_point_fit(points)
    with pytest.raises(PresetError, match=r"do not determine the pose: free tx, ty, rz"):
        settings(mode="reference_points", reference_points=points)


def test_rps_mode_moves_the_actual_by_the_solved_pose():
    truth = pose(rotation_matrix([0.05, -0.02, 0.3]), np.array([0.5, 0.25, -1.0]))
    box = mesh(*_box())
    actual = moved(box, np.linalg.inv(truth))
    out, block = align(box, actual, settings(mode="reference_points", reference_points=box_points(truth)))
    assert block["mode"] == "reference_points" and block["converged"]
    assert np.abs(out.vertices - box.vertices).max() < 1e-12


def _box():
    v = np.array([[x, y, z] for z in (0, 1) for y in (0, 2) for x in (0, 4)], float)
    f = [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],
         [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]]
    return v, f


# ----------------------------------------------------------------------------------- locked and free axes


def test_locked_rotations_return_the_identity_rotation():
    reference = load_surface(FLANGE)
    truth = pose(rotation_matrix(np.radians([2.0, -1.0, 3.0])), np.array([0.4, -0.3, 0.2]))
    actual = moved(reference, np.linalg.inv(truth))
    _, block = align(reference, actual, settings(mode="best_fit", locked=["rx", "ry", "rz"]))
    transform = np.array(block["transform"])
    assert np.array_equal(transform[:3, :3], np.eye(3))
    assert block["rotation_deg"] == [0.0, 0.0, 0.0]
    assert block["uncertainty"]["rotation_deg"] == [None, None, None]


def test_one_locked_rotation_stays_zero_and_locked_translations_stay_put():
    reference = load_surface(FLANGE)
    truth = pose(rotation_matrix(np.radians([2.0, -1.0, 0.0])), np.array([0.4, -0.3, 0.2]))
    actual = moved(reference, np.linalg.inv(truth))
    _, block = align(reference, actual, settings(mode="best_fit", locked=["rz", "tz"]))
    transform = np.array(block["transform"])
    assert abs(rotation_vector(transform[:3, :3])[2]) < 1e-12
    centre = np.array(block["centre"])  # tz: the rotation centre does not move along z
    assert abs(apply(transform, centre[None])[0, 2] - centre[2]) < 1e-12


def test_a_tube_names_its_axis_free_and_the_fit_does_not_move_along_or_about_it():
    reference = tube()
    # the scan covers the middle 3 of the tube's 4 (its ends would pin the axial position where they overhang)
    scan = tube(length=3.0, rings=30)
    truth = pose(rotation_matrix(np.radians([3.0, -2.0, 0.0])), np.array([0.05, -0.04, 0.0]))
    start = pose(np.eye(3), np.array([0.0, 0.0, 0.3]))  # a start 0.3 along the axis and 7 degrees about it
    start = pose(rotation_matrix([0.0, 0.0, np.radians(7.0)]), start[:3, 3])
    actual = moved(scan, np.linalg.inv(truth))
    _, block = align(reference, actual, settings(mode="best_fit", transform=start.tolist()))
    free = {item["kind"]: item["axis"] for item in block["unconstrained"]}
    assert len(block["unconstrained"]) == 2 and set(free) == {"rotation", "translation"}
    assert angle_to(free["rotation"], [0, 0, 1]) < 1.0 and angle_to(free["translation"], [0, 0, 1]) < 1.0
    fitted = np.array(block["transform"])
    relative = fitted @ np.linalg.inv(start)  # the fit's own motion from the start pose
    centre = np.array(block["centre"])
    assert abs(apply(relative, centre[None])[0, 2] - centre[2]) < 1e-9  # not moved along the axis
    # nor turned about it, but for the second-order turn that composing the tilts about x and y makes
    # (half their product: 3 x 2 degrees -> 0.05 degrees)
    assert abs(math.degrees(rotation_vector(relative[:3, :3])[2])) < 0.1
    # the determined part is found: the tube's axis lies on the reference's axis, to far below the facets'
    # sagitta (7.5e-5: the turned scan's facets do not lie on the reference's)
    ends = apply(fitted, apply(np.linalg.inv(truth), np.array([[0, 0, -1.0], [0, 0, 1.0]])))
    assert np.abs(ends[:, :2]).max() < 1e-6
    assert block["uncertainty"]["translation"][2] is None and block["uncertainty"]["rotation_deg"][2] is None


def test_a_plane_is_free_in_itself_and_a_sphere_about_its_centre():
    plane = grid_plane()
    truth = pose(rotation_matrix(np.radians([2.0, 1.0, 0.0])), np.array([0.0, 0.0, 0.03]))
    _, block = align(plane, moved(plane, np.linalg.inv(truth)), settings(mode="best_fit"))
    kinds = sorted(item["kind"] for item in block["unconstrained"])
    assert kinds == ["rotation", "translation", "translation"]
    for item in block["unconstrained"]:
        expected_angle = angle_to(item["axis"], [0, 0, 1])
        assert (expected_angle < 1.0) if item["kind"] == "rotation" else (abs(expected_angle - 90.0) < 1.0)
    ball = sphere()
    start = pose(rotation_matrix(np.radians([10.0, -20.0, 5.0])), np.array([0.02, 0.01, -0.03]))
    _, block = align(ball, ball, settings(mode="best_fit", transform=start.tolist()))
    assert [item["kind"] for item in block["unconstrained"]] == ["rotation"] * 3
    fitted = np.array(block["transform"])
    # the rotation is held, but for what the step's translation carries while the points are off-centre (the
    # free turn is then about the points' centre, not the rotation centre: a turn mixed with a slide)
    turned = math.degrees(np.linalg.norm(rotation_vector(fitted[:3, :3] @ start[:3, :3].T)))
    assert turned < 1e-3
    # the centre found, to far below the facets' sagitta (1.5e-4: the turned facets are not the reference's)
    assert np.abs(apply(fitted, np.zeros((1, 3)))).max() < 1e-5


# -------------------------------------------------------------------------------------------- transform


def test_transform_mode_equals_pre_transforming_the_file_bit_for_bit(tmp_path):
    matrix = pose(rotation_matrix([0.3, -0.2, 0.9]), np.array([12.5, -3.25, 40.0]))
    scan = plyfile.PlyData.read(str(FLANGE_SCAN))
    xyz = np.column_stack([scan["vertex"][k].astype(np.float64) for k in "xyz"])
    m = matrix.tolist()
    moved_rows = [[((m[i][0] * x + m[i][1] * y) + m[i][2] * z) + m[i][3] for i in range(3)] for x, y, z in xyz.tolist()]
    vertex = np.array([tuple(row) for row in moved_rows], dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    faces = np.empty(len(scan["face"]), dtype=[("vertex_indices", "O")])
    faces["vertex_indices"] = list(scan["face"]["vertex_indices"])
    pre = tmp_path / "pre.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex"),
                     plyfile.PlyElement.describe(faces, "face", val_types={"vertex_indices": "i4"})]).write(str(pre))
    overrides = {"export": {"formats": []}, "sampling": {"count": 20_000}}
    reference = tmp_path / "reference.obj"
    reference.write_text("\n".join(f"v {x!r} {y!r} {z!r}" for x, y, z in apply(matrix, load_surface(FLANGE).vertices).tolist())
                         + "\n" + "\n".join("f " + " ".join(str(i + 1) for i in f)
                                            for f in load_surface(FLANGE).faces.tolist()) + "\n")
    a = run_comparison(reference, FLANGE_SCAN, resolve("asymmetric", {**overrides, "alignment": {
        "mode": "transform", "transform": matrix.tolist()}}), tmp_path / "a")
    b = run_comparison(reference, pre, resolve("asymmetric", overrides), tmp_path / "b")
    assert a["alignment"]["transform"] == matrix.tolist() and b["alignment"]["mode"] == "none"
    assert a["directions"] == b["directions"]
    na, nb = np.load(tmp_path / "a" / "samples_actual_to_reference.npz"), np.load(tmp_path / "b" / "samples_actual_to_reference.npz")
    for key in ("points", "distance", "closest", "index", "status"):
        assert np.array_equal(na[key], nb[key]), key


# ------------------------------------------------------------------------------------------- bad input


def test_mode_none_turns_off_the_alignment_of_scan_to_cad():
    # the command for an already aligned scan: --preset scan-to-cad --set alignment.mode=none
    preset = resolve("scan-to-cad", parse_set(["alignment.mode=none"]))
    assert preset.alignment.mode == "none" and preset.tolerance is not None


@pytest.mark.parametrize("alignment, message", [
    ({"mode": "transform", "transform": np.diag([2.0, 1, 1, 1]).tolist()}, "scales or shears"),
    ({"mode": "transform", "transform": [[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "scales or shears"),
    ({"mode": "transform", "transform": [[float("nan"), 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "finite number"),
    ({"mode": "transform", "transform": np.diag([-1.0, 1, 1, 1]).tolist()}, "reflection"),
    ({"mode": "transform", "transform": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "4x4"),
    ({"mode": "transform"}, "set it"),
    ({"mode": "best_fit", "locked": ["tx", "ty", "tz", "rx", "ry", "rz"]}, "all six"),
    ({"mode": "best_fit", "locked": ["qx"]}, "locked"),
    ({"mode": "best_fit", "trim": 0.6}, "trim"),
    ({"mode": "best_fit", "initial": "global", "locked": ["tz"]}, "initial='none'"),
    ({"mode": "reference_points", "initial": "moments"}, "coarse pose of mode='best_fit'"),
    ({"mode": "best_fit", "scale": 2}, "alignment.scale: unknown key"),
    ({"mode": "reference_points"}, "needs alignment.reference_points"),
    ({"mode": "reference_points", "reference_points": [{"name": "a", "reference": [0, 0, 0], "actual": [0, 0, 0],
                                                         "axes": "xw"}]}, "subset of 'xyz'"),
])
def test_bad_alignment_is_refused_in_one_line(alignment, message):
    with pytest.raises(PresetError) as caught:
        settings(**alignment)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_cli_refuses_a_scaling_matrix_with_one_line_and_exit_2(tmp_path):
    scale = json.dumps(np.diag([1.001, 1, 1, 1]).tolist())
    done = subprocess.run([sys.executable, "-m", "services.cli", "compare", str(FLANGE), str(FLANGE_SCAN), "--out",
                           str(tmp_path), "--set", "alignment.mode=transform", "--set", f"alignment.transform={scale}"],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "alignment.transform" in done.stderr and "scales or shears" in done.stderr


def test_best_fit_against_a_point_cloud_reference_is_refused():
    cloud = Surface("cloud.xyz", np.random.default_rng(0).random((100, 3)), None, np.tile([0, 0, 1.0], (100, 1)), {})
    with pytest.raises(AbstandInputError, match="is a point cloud; a best fit needs a reference mesh"):
        align(cloud, cloud, settings(mode="best_fit"))


# ---------------------------------------------------------------------------------------- the built-ins


def test_built_ins_do_not_align_and_say_so():
    for name in ("asymmetric", "symmetric", "scan-alignment", "tolerance"):
        assert resolve(name).alignment.mode == "none"
    scan_to_cad = resolve("scan-to-cad")
    assert (scan_to_cad.alignment.mode, scan_to_cad.alignment.initial) == ("best_fit", "global")
    assert 0 < scan_to_cad.alignment.trim <= 0.5 and scan_to_cad.distance.signed and scan_to_cad.tolerance
    assert scan_to_cad.alignment.trim_mode == "adaptive"


def test_a_built_in_run_has_an_alignment_block_of_mode_none_and_no_alignment_timing(tmp_path):
    summary = run_comparison(FLANGE, FLANGE_SCAN, resolve("asymmetric", {"export": {"formats": []},
                                                                         "sampling": {"count": 5000}}), tmp_path)
    assert summary["alignment"]["mode"] == "none" and summary["alignment"]["transform"] == np.eye(4).tolist()
    assert "alignment" not in summary["timings"]
