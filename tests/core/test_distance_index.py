"""An index cache: each mesh's index built once, also when built ahead in a background thread."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import trimesh

from services.distance import index as distance
from services.distance.engine import surface_distances
from services.distance.index import IndexCache


@pytest.fixture
def builds(monkeypatch):
    """Counts the BVH builds; each call of the real builder is recorded."""
    calls = []
    real = distance.build_bvh

    def counting(vertices, faces):
        calls.append(threading.current_thread().name)
        return real(vertices, faces)

    monkeypatch.setattr(distance, "build_bvh", counting)
    return calls


@pytest.fixture
def cache():
    return IndexCache()


def sphere(subdivisions=4):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def queries(n=5000, seed=3):
    return np.random.default_rng(seed).normal(size=(n, 3))


def test_an_index_built_ahead_in_the_background_is_the_one_the_query_uses(builds, cache):
    vertices, faces = sphere()
    fresh = surface_distances(queries(), vertices, faces, signed=True)
    assert builds == ["MainThread"]
    cache.build_in_background(vertices, faces, signed=True).result(timeout=60)
    result = surface_distances(queries(), vertices, faces, signed=True, index=cache)
    assert len(builds) == 2 and builds[1].startswith("abstand-index")  # not built again by the query
    for field in ("distance", "closest", "index"):
        assert np.array_equal(getattr(result, field), getattr(fresh, field))


def test_a_query_waits_for_the_build_in_flight_instead_of_building_again(monkeypatch, builds, cache):
    vertices, faces = sphere()
    started, counting = threading.Event(), distance.build_bvh

    def slow(v, f):
        started.set()
        time.sleep(0.3)  # the query arrives while this build runs
        return counting(v, f)

    monkeypatch.setattr(distance, "build_bvh", slow)
    ahead = cache.build_in_background(vertices, faces)
    assert started.wait(30)
    result = surface_distances(queries(), vertices, faces, index=cache)
    assert ahead.done() and len(builds) == 1 and builds[0].startswith("abstand-index")
    assert np.isfinite(result.distance).all()


def test_threads_asking_for_one_new_mesh_at_once_build_it_once(builds, cache):
    vertices, faces = sphere(5)
    results = [None] * 4

    def ask(i):
        results[i] = surface_distances(queries(2000, seed=i), vertices, faces, index=cache)

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1
    assert all(np.isfinite(r.distance).all() for r in results)


def test_a_failed_background_build_is_built_again_by_the_query(monkeypatch, builds, cache):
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
        cache.build_in_background(vertices, faces).result()
    result = surface_distances(queries(), vertices, faces, index=cache)
    assert np.isfinite(result.distance).all()


FORKED = """
import os, sys, trimesh
from services.distance.index import IndexCache
cache = IndexCache()
first = trimesh.creation.icosphere(subdivisions=2)
cache.build_in_background(first.vertices, first.faces).result(timeout=60)  # the parent's thread now exists
pid = os.fork()
if pid == 0:
    second = trimesh.creation.icosphere(subdivisions=3)
    try:
        cache.build_in_background(second.vertices, second.faces).result(timeout=30)
        os._exit(0 if len(cache) == 2 else 3)
    except Exception:
        os._exit(4)
sys.exit(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
"""


def test_a_forked_child_builds_in_the_background_too():
    """Celery's pool children are forked from a parent that may have used the background thread.

    In a fresh interpreter that uses no parallel kernel: forking a process that has used GNU OpenMP (one of
    numba's threading layers; the test process may have) is unsafe whatever the cache does.
    """
    result = subprocess.run([sys.executable, "-c", FORKED], timeout=180, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_mesh_without_faces_needs_no_index_and_its_future_is_done_at_once(builds, cache):
    vertices, _ = sphere(1)
    assert cache.build_in_background(vertices, np.empty((0, 3), dtype=np.int64)).result(timeout=1) is None
    assert builds == []


def test_a_query_without_a_cache_keeps_nothing_and_gives_the_same_rows(builds, cache):
    vertices, faces = sphere()
    alone = surface_distances(queries(), vertices, faces)
    kept = surface_distances(queries(), vertices, faces, index=cache)
    again = surface_distances(queries(), vertices, faces, index=cache)
    assert len(builds) == 2 and len(cache) == 1  # the cache-less call built its own, the second kept one
    for field in ("distance", "closest", "index"):
        assert np.array_equal(getattr(alone, field), getattr(kept, field))
        assert np.array_equal(getattr(kept, field), getattr(again, field))


def _frozen(a):
    a = np.array(a)
    a.flags.writeable = False
    return a


def test_a_read_only_mesh_is_hashed_once_a_writeable_one_every_query(monkeypatch, builds, cache):
    """The index is found by content; a loaded (read-only) mesh's digest is remembered, a writeable one's is
    not, so that a writeable mesh changed in place gets an index of its own."""
    hashed = []
    real = distance.content_digest
    monkeypatch.setattr(distance, "content_digest", lambda a: hashed.append(a.shape) or real(a))
    v, f = sphere(2)
    frozen_v, frozen_f = _frozen(v), _frozen(f)
    assert distance.immutable(frozen_v) and not distance.immutable(v)
    assert distance.immutable(frozen_v[:5])  # a view of it, read-only too
    writeable_view = np.array(v)[:]
    writeable_view.flags.writeable = False  # read-only, but its base can still be written through
    assert not distance.immutable(writeable_view)
    fresh = surface_distances(queries(), v, f)
    for _ in range(3):
        result = surface_distances(queries(), frozen_v, frozen_f, index=cache)
        assert np.array_equal(result.distance, fresh.distance)
    assert len(hashed) == 2 and len(builds) == 2  # one build for the call without a cache, one for the cache
    moved = np.array(v)
    surface_distances(queries(), moved, f, index=cache)  # same content: the frozen mesh's index
    assert len(builds) == 2 and len(hashed) == 4
    moved += 0.5  # the same array, changed: hashed again, so another index
    shifted = surface_distances(queries(), moved, f, index=cache)
    assert len(builds) == 3
    assert np.array_equal(shifted.distance, surface_distances(queries(), v + 0.5, f).distance)


def test_a_remembered_digest_is_forgotten_with_its_array(cache):
    v, f = sphere(1)
    frozen_v, frozen_f = _frozen(v), _frozen(f)
    cache.tree(frozen_v, frozen_f, False)
    assert len(cache._digests) == 2
    del frozen_v
    assert len(cache._digests) == 1  # an id numpy may give another array next is not kept
