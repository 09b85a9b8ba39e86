"""The engine's kept indexes: built once per mesh, also when built ahead in a background thread."""

from __future__ import annotations

import multiprocessing
import threading

import numpy as np
import pytest
import trimesh

from services import distance
from services.distance import forget_indexes, index_in_background, surface_distances


@pytest.fixture
def builds(monkeypatch):
    """Counts the BVH builds; each call of the real builder is recorded."""
    calls = []
    real = distance.build_bvh

    def counting(vertices, faces):
        calls.append(threading.current_thread().name)
        return real(vertices, faces)

    monkeypatch.setattr(distance, "build_bvh", counting)
    forget_indexes()
    yield calls
    forget_indexes()


def sphere(subdivisions=4):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def queries(n=5000, seed=3):
    return np.random.default_rng(seed).normal(size=(n, 3))


def test_an_index_built_ahead_in_the_background_is_the_one_the_query_uses(builds):
    vertices, faces = sphere()
    fresh = surface_distances(queries(), vertices, faces, signed=True)
    assert builds == ["MainThread"]
    forget_indexes()
    ahead = index_in_background(vertices, faces, signed=True)
    result = surface_distances(queries(), vertices, faces, signed=True)  # waits for it if need be
    ahead.result()
    assert len(builds) == 2 and builds[1].startswith("abstand-index")
    for field in ("distance", "closest", "index"):
        assert np.array_equal(getattr(result, field), getattr(fresh, field))


def test_threads_asking_for_one_new_mesh_at_once_build_it_once(builds):
    vertices, faces = sphere(5)
    results = [None] * 4

    def ask(i):
        results[i] = surface_distances(queries(2000, seed=i), vertices, faces)

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1
    assert all(np.isfinite(r.distance).all() for r in results)


def test_a_failed_background_build_is_built_again_by_the_query(monkeypatch, builds):
    vertices, faces = sphere()
    real = distance.build_bvh
    failures = []

    def fails_once(v, f):
        if not failures:
            failures.append(1)
            raise MemoryError("no room for the tree")
        return real(v, f)

    monkeypatch.setattr(distance, "build_bvh", fails_once)
    with pytest.raises(MemoryError):
        index_in_background(vertices, faces).result()
    result = surface_distances(queries(), vertices, faces)
    assert np.isfinite(result.distance).all()


def _child_measures(vertices, faces, out):
    index_in_background(vertices, faces).result()
    out.put(surface_distances(queries(100), vertices, faces).distance)


def test_a_forked_child_builds_in_the_background_too():
    """Celery's pool children are forked from a parent that may have used the engine."""
    vertices, faces = sphere(3)
    surface_distances(queries(10), vertices, faces)  # the parent's engine has been used
    index_in_background(*sphere(2)).result()  # and its background thread started
    context = multiprocessing.get_context("fork")
    out = context.Queue()
    child = context.Process(target=_child_measures, args=(vertices, faces, out))
    child.start()
    got = out.get(timeout=60)
    child.join(60)
    assert child.exitcode == 0
    assert np.array_equal(got, surface_distances(queries(100), vertices, faces).distance)
