"""The indexes the engine queries (a BVH with pseudonormals per mesh, a kd-tree per point set), kept.

The same target is often queried again: the parts of a split job, a QA line's nominal job after job.
An :class:`IndexCache` keeps the newest index always and older ones while all together stay under a
byte budget. Whoever runs comparisons owns one (the worker's runtime, a CLI run) and passes it on.
"""

from __future__ import annotations

import hashlib
import os
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from services.distance.arrays import checked_mesh
from services.distance.bvh import BVH, build_bvh
from services.distance.pseudonormals import pseudonormals
from services.surface.repair import first_occurrences

DEFAULT_KEPT_BYTES = 512 * 2**20


class IndexCache:
    """Built indexes by the bytes they were built from, LRU within ``budget`` bytes beyond the newest.

    Thread-safe: while one thread builds an index (:meth:`build_in_background`), others that need it
    wait for that build instead of building it again. Safe across ``fork``: a child starts with the
    parent's finished indexes but none of its threads or builds in flight.
    """

    def __init__(self, budget: int = DEFAULT_KEPT_BYTES):
        self.budget = int(budget)
        self._kept: OrderedDict[bytes, Any] = OrderedDict()
        # digests of read-only arrays by identity: a streamed run queries one nominal chunk after chunk, and
        # hashing the nominal again for every query is a share of the queries' time (bench/README.md)
        self._digests: dict[int, tuple[weakref.ref, bytes]] = {}
        self._found: dict[bytes, dict[Any, Any]] = {}  # per kept mesh index: what was worked out from it
        self._reset_threads()
        alive = weakref.ref(self)

        def after_fork() -> None:
            cache = alive()
            if cache is not None:
                cache._reset_threads()

        os.register_at_fork(after_in_child=after_fork)

    def _reset_threads(self) -> None:
        self._lock = threading.Lock()
        self._building: dict[bytes, Future] = {}  # builds in flight: a second caller waits instead of building
        self._background: ThreadPoolExecutor | None = None

    def tree(self, vertices: np.ndarray, faces: np.ndarray, signed: bool) -> tuple[BVH, tuple | None]:
        """The BVH over ``vertices[faces]`` (checked arrays) and, when ``signed``, its pseudonormals."""

        return self._get(self._key(b"bvh", vertices, faces),
                         lambda previous: mesh_index(vertices, faces, signed, previous))

    def kd_tree(self, points: np.ndarray) -> cKDTree:
        """The kd-tree over ``points`` (a checked (M, 3) array)."""
        return self._get(self._key(b"kd", points), lambda previous: previous or cKDTree(points))

    def remembered(self, vertices: np.ndarray, faces: np.ndarray, name: Any, work: Callable[[], Any]) -> Any:
        """``work()``, or what it returned before for a mesh with this content: kept as long as the mesh's
        index is kept (a worker compares job after job against one nominal; the self-intersection check of
        a signed run's target is such work). ``name`` (hashable) says which work, with its parameters; the
        result is shared between callers, so it must not be changed."""
        key = self._key(b"bvh", vertices, faces)
        with self._lock:
            found = self._found.get(key, {})
            if name in found:
                return found[name]
        value = work()
        with self._lock:
            if key in self._kept:  # else the index is gone (evicted, or never built): so is what follows from it
                self._found.setdefault(key, {})[name] = value
        return value

    def build_in_background(self, vertices: ArrayLike, faces: ArrayLike, signed: bool = False) -> Future:
        """Start building a mesh's index in a thread; a later query against the mesh uses it, waiting if need be.

        The pipeline starts the reference's index as soon as the reference is loaded, so that it is built
        while the actual loads and is sampled (the compiled build runs without the GIL).
        """
        v, f = checked_mesh(vertices, faces)
        if not len(f):  # a mesh without faces has no index: queries against it need none
            nothing: Future = Future()
            nothing.set_result(None)
            return nothing
        with self._lock:
            if self._background is None:
                self._background = ThreadPoolExecutor(1, thread_name_prefix="abstand-index")
            return self._background.submit(self.tree, v, f, signed)

    def clear(self) -> None:
        """Drop every kept index (a benchmark that times the index build with the queries calls this first)."""
        with self._lock:
            self._kept.clear()
            self._found.clear()

    def __len__(self) -> int:
        return len(self._kept)

    def _key(self, kind: bytes, *arrays: np.ndarray) -> bytes:
        """What an index is kept by: its kind and the content (dtype, shape, bytes) of the arrays it is built from."""
        digest = hashlib.blake2b(kind, digest_size=16)
        for a in arrays:
            digest.update(self._digest(a))
        return digest.digest()

    def _digest(self, a: np.ndarray) -> bytes:
        """:func:`content_digest` of ``a``; remembered for an :func:`immutable` array while it lives (a
        writeable one is hashed every time: it may have changed since)."""
        if not immutable(a):
            return content_digest(a)
        kept = self._digests.get(id(a))
        if kept is not None and kept[0]() is a:
            return kept[1]
        value = content_digest(a)
        digests = self._digests

        def forget(_: weakref.ref, key: int = id(a)) -> None:  # before its id can be another array's
            digests.pop(key, None)

        digests[id(a)] = (weakref.ref(a, forget), value)
        return value

    def _get(self, key: bytes, build: Callable[[Any], Any]) -> Any:
        """``build(previous)`` for ``key``, where ``previous`` is what is kept for it (or None)."""
        while True:
            with self._lock:
                pending = self._building.get(key)
                if pending is None:
                    pending = self._building[key] = Future()
                    previous = self._kept.pop(key, None)
                    break
            try:
                pending.result()
            except BaseException:  # noqa: BLE001 - that build failed: build here, and meet its error first-hand
                pass
        try:
            value = build(previous)
        except BaseException as exc:
            with self._lock:
                del self._building[key]
                if previous is not None:
                    self._kept[key] = previous
            pending.set_exception(exc)
            raise
        with self._lock:
            self._kept[key] = value
            while len(self._kept) > 1 and sum(_nbytes(v) for v in self._kept.values()) > self.budget:
                self._found.pop(self._kept.popitem(last=False)[0], None)
            del self._building[key]
        pending.set_result(None)
        return value


def mesh_index(vertices: np.ndarray, faces: np.ndarray, signed: bool,
               previous: tuple[BVH, tuple | None] | None = None) -> tuple[BVH, tuple | None]:
    """The BVH over ``vertices[faces]`` and, when ``signed``, its pseudonormals (``previous``: what an
    earlier build made, reused)."""
    bvh, normals = previous or (build_bvh(vertices, faces), None)
    if signed and normals is None:  # seams merged; -0.0 == 0.0
        normals = pseudonormals(bvh.tri, first_occurrences(vertices + 0.0)[1][faces[bvh.order]])
    return bvh, normals


def _nbytes(value: Any) -> int:
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, (tuple, list)):
        return sum(_nbytes(v) for v in value)
    if isinstance(value, cKDTree):
        return value.data.nbytes * 2  # the points and the tree's own copy and nodes, roughly
    return sum(_nbytes(v) for v in vars(value).values()) if hasattr(value, "__dict__") else 0


def content_digest(a: np.ndarray) -> bytes:
    """A 16-byte blake2b digest of the array's dtype, shape and bytes (C order)."""
    digest = hashlib.blake2b(f"{a.dtype.str}{a.shape}".encode(), digest_size=16)
    digest.update(np.ascontiguousarray(a).data)
    return digest.digest()


def immutable(a: np.ndarray) -> bool:
    """Whether nothing can write to ``a``'s memory short of making it writeable again: it and every array
    it views are read-only, and the memory is numpy's own or an immutable ``bytes`` (loaded surfaces:
    ``services.surface.load``)."""
    base: object = a
    while isinstance(base, np.ndarray):
        if base.flags.writeable:
            return False
        base = base.base
    return base is None or isinstance(base, bytes)
