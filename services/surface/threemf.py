"""3MF (3D Manufacturing Format) meshes through lib3mf, the 3MF Consortium's reference library (BSD).

The build's items are what a 3MF file makes: each item's object (a mesh, or components naming other
objects with transforms of their own, nested) is placed by the item's transform; objects that no item
builds are not read. lib3mf checks the package (the ZIP's checksums: a cut file is refused) and the
model's XML (every triangle's corners among its mesh's vertices). 3MF declares its unit (``unit`` on the
model, millimetres where absent): it is reported as the file's unit. Transforms are 3MF's 4x3 matrices
acting on row vectors: ``p' = p @ M[:3] + M[3]``.
"""

from __future__ import annotations

import ctypes
import locale
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from services.errors import MeshError
from services.surface.formats import RawSurface, _check_declared
from services.surface.scanners import library, posed

_UNITS = {0: "micrometers", 1: "millimeters", 2: "centimeters", 3: "inches", 4: "feet", 5: "meters"}
_MAX_DEPTH = 32  # components nested deeper than this are a cycle (lib3mf refuses true cycles too)


@contextmanager
def _locale_kept() -> Iterator[None]:
    """lib3mf's reader sets the process's C locale to "C" and leaves it so; Python's ``open`` then decodes
    text as ASCII everywhere in the process (a UTF-8 file read later fails): put the locale back."""
    saved = locale.setlocale(locale.LC_ALL)
    try:
        yield
    finally:
        locale.setlocale(locale.LC_ALL, saved)


def read_3mf(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    with _locale_kept():
        return _read_3mf(path, data, max_elements)


def _read_3mf(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    lib3mf = library("lib3mf", path)
    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    try:
        model.QueryReader("3mf").ReadFromBuffer(bytearray(data))
    except Exception as exc:  # noqa: BLE001 - lib3mf's exception names the damage (ZIP, XML, indices)
        lines = str(exc).strip().splitlines()
        raise MeshError(path, f"not a readable 3MF file ({lines[0][:160] if lines else type(exc).__name__})") from None
    vertices: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    items = model.GetBuildItems()
    while items.MoveNext():
        item = items.GetCurrent()
        _place(path, model, item.GetObjectResource(), _matrix(item.GetObjectTransform()), vertices, faces,
               max_elements, 0)
    if not faces:
        raise MeshError(path, "the 3MF build holds no mesh with triangles")
    offsets = np.cumsum([0] + [len(v) for v in vertices[:-1]])
    return RawSurface(np.concatenate(vertices), np.concatenate([f + o for f, o in zip(faces, offsets, strict=True)]),
                      units=_UNITS.get(int(model.GetUnit())))


def _matrix(transform) -> np.ndarray:
    """(4, 4) matrix acting on column vectors of a lib3mf 4x3 row-vector transform."""
    m = np.eye(4)
    for row in range(4):
        for column in range(3):
            m[column, row] = transform.Fields[row][column]
    return m


def _place(path: Path, model, resource, placement: np.ndarray, vertices: list, faces: list,
           max_elements: int | None, depth: int) -> None:
    if depth > _MAX_DEPTH:
        raise MeshError(path, f"components nested deeper than {_MAX_DEPTH} levels")
    if resource.IsMeshObject():
        mesh = model.GetMeshObjectByID(resource.GetUniqueResourceID())
        v, f = _mesh_arrays(mesh)
        _check_declared(path, sum(len(a) for a in vertices + faces) + len(v) + len(f), max_elements)
        v = posed(v, placement[:3, :3], placement[:3, 3])
        if np.linalg.det(placement[:3, :3]) < 0:  # a mirroring placement turns the winding inside out
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f)
    elif resource.IsComponentsObject():
        components = model.GetComponentsObjectByID(resource.GetUniqueResourceID())
        for i in range(components.GetComponentCount()):
            component = components.GetComponent(i)
            _place(path, model, component.GetObjectResource(), placement @ _matrix(component.GetTransform()),
                   vertices, faces, max_elements, depth + 1)


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """A lib3mf mesh object's vertices (V, 3) float64 and triangles (F, 3) int64, copied in one call each
    (the binding's own getters build a Python object per vertex)."""
    import lib3mf

    lib, handle, check = mesh._wrapper.lib, mesh._handle, mesh._wrapper.checkError
    needed = ctypes.c_uint64(0)
    vertices = np.zeros((mesh.GetVertexCount(), 3), dtype=np.float32)  # lib3mf stores single precision
    check(mesh, lib.lib3mf_meshobject_getvertices(handle, ctypes.c_uint64(len(vertices)), needed,
                                                   vertices.ctypes.data_as(ctypes.POINTER(lib3mf.Position))))
    triangles = np.zeros((mesh.GetTriangleCount(), 3), dtype=np.uint32)
    check(mesh, lib.lib3mf_meshobject_gettriangleindices(handle, ctypes.c_uint64(len(triangles)), needed,
                                                          triangles.ctypes.data_as(ctypes.POINTER(lib3mf.Triangle))))
    return vertices.astype(np.float64), triangles.astype(np.int64)
