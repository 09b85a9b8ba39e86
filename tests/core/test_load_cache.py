"""The cache of loaded surfaces: same bytes are parsed once, within a byte budget, and nobody can change them."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from services.errors import AbstandInputError, MeshError
from services.surface import load
from services.surface.load import SurfaceCache, load_surface


@pytest.fixture
def parses(monkeypatch):
    """The paths the parser was called for, in order (the real parser still runs)."""
    seen = []
    real = load.read_surface

    def counting(path, data, fmt, max_elements=None, tessellation=None):
        seen.append(path.name)
        return real(path, data, fmt, max_elements, tessellation)

    monkeypatch.setattr(load, "read_surface", counting)
    return seen


@pytest.fixture
def copies(tmp_path, meshes_dir):
    """copies(name, *new_names) -> Paths: copies of a shared mesh under other names (same bytes)."""

    def _copies(name: str, *new_names: str):
        paths = []
        for new in new_names:
            paths.append(tmp_path / new)
            shutil.copyfile(meshes_dir / name, paths[-1])
        return paths

    return _copies


def test_the_same_bytes_under_another_path_are_not_parsed_again(copies, parses):
    first_path, second_path = copies("fandisk.obj", "nominal.obj", "renamed-nominal.obj")
    cache = SurfaceCache(1 << 30)
    first = load_surface(first_path, cache=cache)
    second = load_surface(second_path, cache=cache)
    assert parses == ["nominal.obj"]
    assert (cache.hits, cache.misses, len(cache)) == (1, 1, 1)
    np.testing.assert_array_equal(second.vertices, first.vertices)
    np.testing.assert_array_equal(second.faces, first.faces)
    assert second.path == second.report["path"] == str(second_path)
    assert first.path == first.report["path"] == str(first_path)
    assert {k: v for k, v in second.report.items() if k != "path"} == {
        k: v for k, v in first.report.items() if k != "path"}


def test_a_cached_surface_equals_a_fresh_parse(copies):
    (path,) = copies("stanford-bunny.obj", "bunny.obj")
    cache = SurfaceCache(1 << 30)
    load_surface(path, cache=cache)
    cached = load_surface(path, cache=cache)
    fresh = load_surface(path, cache=SurfaceCache(0))
    assert cache.hits == 1
    for name in ("vertices", "faces"):
        a, b = getattr(cached, name), getattr(fresh, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    assert cached.report == fresh.report
    assert cached.report["removed"]["unreferenced_vertices"] == 1113


def test_changed_bytes_are_parsed_again(write, parses):
    cache = SurfaceCache(1 << 30)
    path = write("part.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    load_surface(path, cache=cache)
    path.write_text("v 0 0 0\nv 2 0 0\nv 0 2 0\nf 1 2 3\n")
    again = load_surface(path, cache=cache)
    assert parses == ["part.obj", "part.obj"]
    assert again.vertices.max() == 2.0


def test_returned_arrays_cannot_be_changed(copies):
    (path,) = copies("fandisk.obj", "a.obj")
    cache = SurfaceCache(1 << 30)
    for surface in (load_surface(path, cache=cache), load_surface(path, cache=cache)):  # a miss, then a hit
        with pytest.raises(ValueError, match="read-only"):
            surface.vertices[0, 0] = 1.0
        with pytest.raises(ValueError, match="read-only"):
            surface.faces[0] = (0, 0, 0)
        with pytest.raises(ValueError):  # nor made writable again
            surface.vertices.flags.writeable = True
    assert cache.hits == 1


def test_a_point_cloud_is_cached_with_read_only_normals(write, parses):
    rng = np.random.default_rng(5)
    points = rng.normal(size=(50, 3))
    table = np.hstack([points, points / np.linalg.norm(points, axis=1, keepdims=True)])
    path, other = write("cloud.npy", b""), write("other.npy", b"")
    np.save(path, table)
    shutil.copyfile(path, other)
    cache = SurfaceCache(1 << 30)
    first, second = load_surface(path, cache=cache), load_surface(other, cache=cache)
    assert parses == ["cloud.npy"]
    np.testing.assert_array_equal(second.point_normals, first.point_normals)
    with pytest.raises(ValueError, match="read-only"):
        second.point_normals[0] = 0.0


def test_changing_a_returned_report_does_not_change_the_next_one(copies):
    (path,) = copies("fandisk.obj", "a.obj")
    cache = SurfaceCache(1 << 30)
    first = load_surface(path, cache=cache)
    first.report["warnings"].append("mine")
    first.report["path"] = "s3://elsewhere/a.obj"
    second = load_surface(path, cache=cache)
    assert "mine" not in second.report["warnings"] and second.report["path"] == str(path)


def test_the_least_recently_used_surface_leaves_first_within_the_budget(copies, parses):
    a, b, c = (copies(name, name)[0] for name in ("fandisk.obj", "rocker-arm.obj", "spot.obj"))
    sizes = {}
    for path in (a, b, c):
        s = load_surface(path, cache=SurfaceCache(0))
        sizes[path.name] = s.vertices.nbytes + s.faces.nbytes
    budget = sizes["fandisk.obj"] + sizes["rocker-arm.obj"] + sizes["spot.obj"] - 1  # not all three
    cache = SurfaceCache(budget)
    parses.clear()
    load_surface(a, cache=cache)
    load_surface(b, cache=cache)
    load_surface(a, cache=cache)  # a is now the most recently used
    load_surface(c, cache=cache)  # does not fit with both: b leaves
    assert cache.nbytes <= budget
    assert cache.nbytes == sizes["fandisk.obj"] + sizes["spot.obj"]
    load_surface(a, cache=cache)
    load_surface(b, cache=cache)
    assert parses == ["fandisk.obj", "rocker-arm.obj", "spot.obj", "rocker-arm.obj"]
    assert cache.nbytes <= budget


def test_a_surface_over_the_budget_is_not_kept(copies, parses):
    (path,) = copies("fandisk.obj", "a.obj")
    size = load_surface(path, cache=SurfaceCache(0)).vertices.nbytes
    cache = SurfaceCache(size)  # the vertices alone fill it; the faces do not fit besides
    load_surface(path, cache=cache)
    load_surface(path, cache=cache)
    assert (len(cache), cache.nbytes) == (0, 0)
    assert parses == ["a.obj"] * 3


def test_a_zero_budget_keeps_nothing(copies, parses):
    (path,) = copies("fandisk.obj", "a.obj")
    cache = SurfaceCache(0)
    load_surface(path, cache=cache)
    load_surface(path, cache=cache)
    assert parses == ["a.obj", "a.obj"] and len(cache) == 0


def test_max_elements_is_enforced_on_a_cached_surface_as_on_a_fresh_one(write):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nf 1 2 3\n"  # 4 vertices listed, 3 used, 1 face
    path = write("small.obj", text)
    cache = SurfaceCache(1 << 30)
    load_surface(path, cache=cache)
    with pytest.raises(MeshError, match="declares at least 5 elements, over the limit of 4"):
        load_surface(path, cache=cache, max_elements=4)
    assert load_surface(path, cache=cache, max_elements=5).report["faces"] == 1


def test_max_bytes_is_enforced_on_a_cached_surface(copies):
    (path,) = copies("fandisk.obj", "a.obj")
    cache = SurfaceCache(1 << 30)
    load_surface(path, cache=cache)
    with pytest.raises(MeshError, match="over the limit of 1,000 bytes"):
        load_surface(path, cache=cache, max_bytes=1000)


def test_a_gltf_is_parsed_every_time_because_its_buffers_live_in_other_files(tmp_path, meshes_dir, parses):
    import trimesh

    mesh = trimesh.load_mesh(meshes_dir / "fandisk.obj", process=False)
    path = tmp_path / "part.gltf"
    for name, data in trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh)).items():
        (tmp_path / ("part.gltf" if name == "model.gltf" else name)).write_bytes(data)
    cache = SurfaceCache(1 << 30)
    load_surface(path, cache=cache)
    load_surface(path, cache=cache)
    assert parses == ["part.gltf", "part.gltf"] and len(cache) == 0


def test_a_workers_surface_cache_has_the_services_budget_and_lives_as_long_as_its_runtime():
    from services.jobs.runtime import Runtime
    from services.jobs.settings import Settings

    runtime = Runtime(Settings(surface_cache_bytes=12345))
    assert runtime.caches.surfaces.budget == 12345
    assert runtime.caches is runtime.caches
    assert Runtime(Settings()).caches.surfaces.budget == load.DEFAULT_CACHE_BYTES


@pytest.mark.parametrize("value", ["lots", "-1", "1.5"])
def test_a_bad_cache_budget_is_refused_naming_the_variable(monkeypatch, value):
    from services.jobs.settings import get_settings

    monkeypatch.setenv("ABSTAND_SURFACE_CACHE_BYTES", value)
    get_settings.cache_clear()
    try:
        with pytest.raises(AbstandInputError, match="ABSTAND_SURFACE_CACHE_BYTES"):
            get_settings()
    finally:
        get_settings.cache_clear()


def test_load_surface_keeps_nothing_without_a_cache(copies, parses):
    a, b = copies("fandisk.obj", "a.obj", "b.obj")
    load_surface(a)
    load_surface(b)
    assert parses == ["a.obj", "b.obj"]


def test_comparisons_sharing_caches_parse_the_nominal_once(copies, parses, tmp_path):
    from services.pipeline import Caches, prepare
    from services.presets import resolve

    a, b = copies("fandisk.obj", "a.obj", "b.obj")
    caches, preset = Caches(), resolve("asymmetric", {"sampling": {"count": 1000}})
    prepare(a, b, preset, caches=caches)
    prepare(a, b, preset, caches=caches)
    assert parses == ["a.obj"] and caches.surfaces.hits == 3
