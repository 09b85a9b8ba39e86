"""Self-intersections of a reference: which face pairs cross, how touching neighbours count, the cut-off,
and the summary's report and warning on a signed run (absent on an unsigned one). Open3D is the
independent source where pairs are many (``TriangleMesh.get_self_intersecting_triangles``: it skips every
pair that shares a vertex, so the comparisons leave those out)."""

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from services.distance.intersections import self_intersections
from services.pipeline import prepare, run_comparison
from services.presets import resolve
from services.surface.load import load_surface
from tests.core.conftest import CUBE_FACES, CUBE_VERTICES, obj_text

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _two_cubes(offset=(0.31, 0.23, 0.17)):
    """Two unit cubes in one mesh, the second shifted by a generic offset (no face merely touches another)."""
    return np.vstack([CUBE_VERTICES, CUBE_VERTICES + offset]), np.vstack([CUBE_FACES, CUBE_FACES + 8])


def _open3d_pairs(vertices, faces) -> set:
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    return {tuple(sorted(p)) for p in np.asarray(mesh.get_self_intersecting_triangles()).tolist()}


def _without_shared_vertices(pairs, faces) -> set:
    return {(i, j) for i, j in map(tuple, pairs) if not set(faces[i]) & set(faces[j])}


def test_two_overlapping_cubes_give_the_pairs_open3d_finds():
    v, f = _two_cubes()
    found = self_intersections(v, f)
    expected = _open3d_pairs(v, f)
    # The first cube's faces x=1, y=1, z=1 each cross two of the second's x=0, y=0, z=0 (not the parallel
    # one): 6 crossing squares, each giving at least one crossing pair of their triangles.
    assert len(expected) >= 6
    assert found.count == len(expected) and not found.capped
    assert set(map(tuple, found.pairs.tolist())) == expected
    assert all(i < 12 <= j for i, j in found.pairs)  # every pair is across the two cubes


def test_a_clean_watertight_mesh_has_none():
    assert self_intersections(CUBE_VERTICES, CUBE_FACES).count == 0
    sphere = trimesh.creation.icosphere(4)
    assert self_intersections(sphere.vertices, sphere.faces).count == 0


def test_the_example_flange_has_none():
    surface = load_surface(EXAMPLES / "flange.obj")
    found = self_intersections(surface.vertices, surface.faces)
    assert found.count == 0 and not found.capped
    assert found.tests > len(surface.faces)  # neighbours were tested, and told apart from crossings


def test_faces_sharing_one_vertex_count_only_where_they_meet_elsewhere():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, -0.2, 0.5], [-0.2, -1, 0.5],  # a fold at the origin
                  [0.2, 0.2, -1], [0.2, 0.2, 1]], dtype=float)  # a triangle through the first one
    touching = self_intersections(v, np.array([[0, 1, 2], [0, 3, 4]]))
    assert touching.count == 0
    piercing = self_intersections(v, np.array([[0, 1, 2], [0, 5, 6]]))
    assert piercing.count == 1 and piercing.pairs.tolist() == [[0, 1]]
    # The same corner at two vertex numbers (an unmerged seam) is still one shared corner.
    seam = self_intersections(np.vstack([v, v[:1]]), np.array([[0, 1, 2], [7, 3, 4]]))
    assert seam.count == 0


def test_faces_sharing_an_edge_count_only_when_folded_flat_onto_each_other():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.3, 0.5, 0], [0.5, 0.5, 0.7]], dtype=float)
    assert self_intersections(v, np.array([[0, 1, 2], [1, 0, 3]])).count == 0  # flat, on opposite sides
    assert self_intersections(v, np.array([[0, 1, 2], [1, 0, 5]])).count == 0  # a hinge
    assert self_intersections(v, np.array([[0, 1, 2], [1, 0, 4]])).count == 1  # folded flat: overlapping


def test_coplanar_triangles_that_overlap_count_and_those_apart_do_not():
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, 0], [3, 0.5, 0], [0.5, 3, 0],
                  [1.1, 1.1, 0], [3, 1.1, 0], [1.1, 3, 0], [1, 1, 0], [3, 1, 0], [1, 3, 0]], dtype=float)
    assert self_intersections(v, np.array([[0, 1, 2], [3, 4, 5]])).count == 1  # overlapping
    assert self_intersections(v, np.array([[0, 1, 2], [6, 7, 8]])).count == 0  # apart, boxes overlapping
    assert self_intersections(v, np.array([[0, 1, 2], [9, 10, 11]])).count == 1  # touching at (1, 1): closed
    inner = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.2, 0.2, 0], [0.6, 0.2, 0], [0.2, 0.6, 0]], dtype=float)
    assert self_intersections(inner, np.array([[0, 1, 2], [3, 4, 5]])).count == 1  # one inside the other


def test_the_count_stops_at_its_limit_and_says_so():
    sphere = trimesh.creation.icosphere(3)
    v = np.vstack([sphere.vertices, sphere.vertices + (0.37, 0.11, 0.05)])
    f = np.vstack([sphere.faces, sphere.faces + len(sphere.vertices)])
    whole = self_intersections(v, f)
    assert whole.count > 50 and not whole.capped
    cut = self_intersections(v, f, limit=10)
    assert cut.count == 10 and cut.capped
    assert set(map(tuple, cut.pairs.tolist())) <= set(map(tuple, whole.pairs.tolist()))
    assert cut.report() == {"count": 10, "capped": True, "examples": cut.pairs[:5].tolist()}
    assert "at least 10 pairs" in cut.warning("reference")
    short = self_intersections(v, f, max_tests=100)
    assert short.capped and short.tests <= 100 + 16 and short.count <= whole.count


def test_a_shared_mesh_and_a_shifted_copy_agree_with_open3d(meshes_dir):
    mesh = trimesh.load(meshes_dir / "fandisk.obj", process=False, force="mesh")
    v0, f0 = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    alone = self_intersections(v0, f0)
    assert _without_shared_vertices(alone.pairs, f0) == _open3d_pairs(v0, f0)
    shift = 0.137 * (v0.max(axis=0) - v0.min(axis=0))
    v, f = np.vstack([v0, v0 + shift]), np.vstack([f0, f0 + len(v0)])
    both = self_intersections(v, f)
    expected = _open3d_pairs(v, f)
    assert len(expected) > 100 and not both.capped
    assert _without_shared_vertices(both.pairs, f) == expected


def _self_intersecting_reference(tmp_path) -> Path:
    v, f = _two_cubes()
    path = tmp_path / "two-cubes.obj"
    path.write_text(obj_text(v, f))
    return path


def test_a_signed_run_reports_and_warns_self_intersections_of_the_reference(tmp_path):
    reference = _self_intersecting_reference(tmp_path)
    actual = tmp_path / "cube.obj"
    actual.write_text(obj_text(CUBE_VERTICES * 1.01, CUBE_FACES))
    preset = resolve("asymmetric", {"distance": {"signed": True}, "sampling": {"count": 2_000},
                                    "export": {"formats": [], "samples": False}})
    summary = run_comparison(reference, actual, preset, tmp_path / "out")
    report = summary["inputs"]["reference"]["self_intersections"]
    expected = self_intersections(*_two_cubes())
    assert report == expected.report() and report["count"] >= 6 and len(report["examples"]) == 5
    assert "self_intersections" not in summary["inputs"]["actual"]  # not a target here: signs do not come from it
    lines = [w for w in summary["warnings"] if "intersect each other" in w]
    assert len(lines) == 1 and lines[0].startswith(f"reference: {expected.count} pairs of faces") and "ambiguous" in lines[0]
    assert summary["timings"]["self_intersections"] >= 0


@pytest.mark.parametrize("signed", [False, True])
def test_unsigned_runs_do_not_look_and_clean_targets_do_not_warn(tmp_path, signed):
    reference = _self_intersecting_reference(tmp_path) if not signed else tmp_path / "cube.obj"
    if signed:
        reference.write_text(obj_text(CUBE_VERTICES, CUBE_FACES))
    preset = resolve("symmetric", {"distance": {"signed": signed}, "sampling": {"count": 1_000}})
    timings: dict = {}
    comparison = prepare(reference, reference, preset, timings=timings)
    reports = [comparison.surfaces[role].report.get("self_intersections") for role in ("reference", "actual")]
    if signed:  # both are targets in the symmetric scenario; a clean cube: count 0, no warning
        assert reports == [{"count": 0, "capped": False, "examples": []}] * 2
        assert "self_intersections" in timings
    else:
        assert reports == [None, None] and "self_intersections" not in timings
    assert not any("intersect each other" in w for w in comparison.warnings)


def test_an_index_cache_remembers_the_result_while_it_keeps_the_mesh_index(monkeypatch):
    """A worker checks one nominal job after job: with the same IndexCache the search runs once per mesh
    content and limits, and again once the index is dropped."""
    from services.distance import intersections
    from services.distance.index import IndexCache

    searches = []
    real = intersections._traverse
    monkeypatch.setattr(intersections, "_traverse", lambda *a: searches.append(1) or real(*a))
    v, f = _two_cubes()
    cache = IndexCache()
    first = self_intersections(v, f, index=cache)
    assert self_intersections(v.copy(), f.copy(), index=cache) is first and len(searches) == 1
    alone = self_intersections(v, f)  # the same as found without a cache
    assert (first.count, first.capped, first.tests) == (alone.count, alone.capped, alone.tests)
    assert np.array_equal(first.pairs, alone.pairs)
    capped = self_intersections(v, f, index=cache, limit=2)
    assert len(searches) == 3 and capped.capped and capped.count == 2  # other limits: another search
    cache.clear()
    assert self_intersections(v, f, index=cache).count == first.count and len(searches) == 4
    with pytest.raises(ValueError):
        first.pairs[0, 0] = 0  # shared between runs: read-only
