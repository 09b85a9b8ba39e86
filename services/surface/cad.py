"""CAD nominals: STEP and IGES read through Open CASCADE (OCP), tessellated, each B-rep face a region.

Open CASCADE (``cadquery-ocp``, the ``cad`` extra) is imported when a CAD file is read, never before: the
core imports and reads meshes without it. Its licence is the LGPL 2.1 with the Open CASCADE exception; we
link it dynamically and unmodified (a wheel from PyPI), so Abstand's own code keeps its own licence.

The solid (or shells, or faces) in the file is meshed by ``BRepMesh_IncrementalMesh`` with a linear
deflection (the largest distance between a facet and the CAD surface, in the file's length unit after
conversion, millimetres) and an angular deflection (degrees between neighbouring facet normals).
Distances are exact to the facets; to the CAD surface they are within the deflection, which the verdict's
bounds are widened by (``services.pipeline``). Every face's triangles are one region: the face's STEP name
where it has one, else ``face-<n>`` (n counts the faces from 1 in Open CASCADE's map order).

Open CASCADE converts lengths to millimetres as it reads (``xstep.cascade.unit``, set here to MM before
every read): the vertices are in millimetres, whatever unit the file declares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.errors import MeshError

STEP_FORMATS = ("step", "stp")
IGES_FORMATS = ("iges", "igs")
CAD_FORMATS = STEP_FORMATS + IGES_FORMATS
SIZE_DEFLECTION = 1e-4  # of the part's bounding-box diagonal: the deflection when nothing else sets one
DEFAULT_ANGULAR_DEFLECTION = 20.0  # degrees


@dataclass(frozen=True)
class Tessellation:
    """How a CAD nominal is meshed.

    Attributes
    ----------
    deflection : float or None
        Largest facet-to-surface distance, millimetres; None: ``SIZE_DEFLECTION`` of the part's diagonal.
    angular_deflection : float
        Degrees.
    source : str
        Where ``deflection`` came from, for the summary: "cad.deflection", "tolerance" (a tenth of the band's
        narrower side) or "size" (None: the part's diagonal).
    """

    deflection: float | None = None
    angular_deflection: float = DEFAULT_ANGULAR_DEFLECTION
    source: str = "size"

    @property
    def key(self) -> str:
        """What the loaded surface depends on beside the file's bytes (the cache of loaded surfaces' key)."""
        return f"{self.deflection!r}:{self.angular_deflection!r}"


@dataclass
class Tessellated:
    """A CAD nominal meshed: vertices (V, 3) float64 in millimetres, faces (F, 3) int64, regions (F,) int64 into
    region_names, ``cad`` (the summary's ``inputs.<role>.cad``) and warnings."""

    vertices: np.ndarray
    faces: np.ndarray
    regions: np.ndarray
    region_names: list[str]
    cad: dict
    warnings: list[str] = field(default_factory=list)


def band_deflection(lower: float, upper: float) -> float:
    """The default deflection under a tolerance band [lower, upper]: a tenth of its narrower side (of its width
    when both edges have one sign), so that the facets move no distance by more than a tenth of the band."""
    side = min(-lower, upper) if lower < 0 < upper else upper - lower
    return side / 10.0


def read_cad(path: Path, data: bytes, fmt: str, max_elements: int | None,
             tessellation: Tessellation | None) -> Tessellated:
    """Read a STEP or IGES file and tessellate it.

    Returns
    -------
    Tessellated
        vertices in millimetres (each face's own nodes; shared edges meet at identical positions, merged by
        the loader), faces wound with the face's orientation, a region per B-rep face, and ``cad``:
        {deflection (the largest a face's mesh achieved, or the requested one if larger), requested, from,
        angular_deflection, faces, triangles}.

    Raises
    ------
    MeshError
        A file cut short, one Open CASCADE cannot read, one with no solid, shell or face.
    """
    check_complete(path, data, fmt)  # before Open CASCADE is imported (seconds): a cut file is refused at once
    try:
        from OCP.IFSelect import IFSelect_RetDone
        from OCP.Interface import Interface_Static
    except ImportError:
        raise MeshError(path, f"reading {_kind(fmt)} needs Open CASCADE: pip install 'abstand[cad]' "
                              "(cadquery-ocp)") from None

    tessellation = tessellation or Tessellation()
    Interface_Static.SetCVal_s("xstep.cascade.unit", "MM")
    reader = _reader(fmt)
    if reader.ReadFile(str(path)) != IFSelect_RetDone:
        raise MeshError(path, f"not a readable {_kind(fmt)} file (Open CASCADE could not parse it)")
    reader.TransferRoots()
    shape = reader.OneShape()
    faces = _faces(shape)
    if not len(faces):
        raise MeshError(path, f"no solid, shell or face in the {_kind(fmt)} file: nothing to measure against")
    if max_elements is not None and len(faces) > max_elements:
        raise MeshError(path, f"{len(faces):,} CAD faces, over the limit of {max_elements:,} elements")
    requested = tessellation.deflection
    source = tessellation.source
    if requested is None:
        requested, source = SIZE_DEFLECTION * _diagonal(shape), "size"
    if not requested > 0:
        raise MeshError(path, "the part has no extent: its bounding box is a point")
    _mesh(shape, requested, tessellation.angular_deflection)
    names = _names(reader, fmt, faces)
    vertices, triangles, regions, achieved, missing = _triangles(faces)
    if max_elements is not None and len(vertices) + len(triangles) > max_elements:
        raise MeshError(path, f"the tessellation has {len(vertices) + len(triangles):,} vertices + faces, over "
                              f"the limit of {max_elements:,} (a larger cad.deflection makes fewer)")
    info = {"deflection": max(achieved, requested), "requested": requested, "from": source,
            "angular_deflection": tessellation.angular_deflection, "faces": len(faces), "triangles": len(triangles)}
    notes = [f"{missing:,} of {len(faces):,} CAD faces could not be tessellated and are missing"] if missing else []
    return Tessellated(vertices, triangles, regions, names, info, notes)


def _kind(fmt: str) -> str:
    return "STEP" if fmt in STEP_FORMATS else "IGES"


def check_complete(path: Path, data: bytes, fmt: str) -> None:
    """Refuse a file cut short: Open CASCADE reads what it can of one, and a part with faces missing would be
    measured as a part with holes."""
    tail = data[-4096:].rstrip()
    if fmt in STEP_FORMATS:
        if not data.lstrip()[:13].upper().startswith(b"ISO-10303-21;"):
            raise MeshError(path, "not a STEP file: it does not begin with ISO-10303-21;")
        if not tail.upper().endswith(b"END-ISO-10303-21;"):
            raise MeshError(path, "the STEP file is cut short: it does not end with END-ISO-10303-21;")
        return
    last = tail.splitlines()[-1] if tail else b""
    # the IGES terminate section: one 80-column line with "T" in column 73
    if len(last) < 73 or last[72:73] != b"T":
        raise MeshError(path, "the IGES file is cut short: its last line is not the terminate (T) section")


def _reader(fmt: str):
    if fmt in STEP_FORMATS:
        from OCP.STEPControl import STEPControl_Reader

        return STEPControl_Reader()
    from OCP.IGESControl import IGESControl_Reader

    return IGESControl_Reader()


def _faces(shape) -> list:
    """The shape's distinct faces, in Open CASCADE's map order (a face shared by two shells counts once)."""
    from OCP.collections import IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp
    from OCP.TopoDS import TopoDS

    if shape is None or shape.IsNull():
        return []
    found = IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher()
    TopExp.MapShapes_s(shape, TopAbs_FACE, found)
    return [TopoDS.Face(found.FindKey(i)) for i in range(1, found.Extent() + 1)]


def _diagonal(shape) -> float:
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box, False)  # the exact geometry, not an existing triangulation
    low, high = box.CornerMin(), box.CornerMax()
    return math.dist((low.X(), low.Y(), low.Z()), (high.X(), high.Y(), high.Z()))


def _mesh(shape, deflection: float, angular_degrees: float) -> None:
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.BRepTools import BRepTools

    BRepTools.Clean_s(shape)  # a triangulation stored in the file is not ours to trust: mesh afresh
    # absolute deflection (not relative to each edge's size); one thread: the same mesh on every run
    mesher = BRepMesh_IncrementalMesh(shape, deflection, False, math.radians(angular_degrees), False)
    mesher.Perform()


def _names(reader, fmt: str, faces: list) -> list[str]:
    """Each face's name in the file (a STEP ADVANCED_FACE's name), else ``face-<n>``; a name that several
    faces share is told apart by their numbers."""
    names = []
    transfer = reader.WS().TransferReader() if fmt in STEP_FORMATS else None
    for n, face in enumerate(faces, start=1):
        name = ""
        if transfer is not None:
            entity = transfer.EntityFromShapeResult(face, 1)
            if entity is not None and hasattr(entity, "Name") and entity.Name() is not None:
                name = entity.Name().ToCString().strip()
        names.append(name or f"face-{n}")
    seen: dict[str, int] = {}
    for name in names:
        seen[name] = seen.get(name, 0) + 1
    return [f"{name} (face-{n})" if seen[name] > 1 else name for n, name in enumerate(names, start=1)]


def _triangles(faces: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """Every face's triangulation in one mesh: vertices, triangles, their face (region), the largest
    deflection a face's mesh achieved, and how many faces had no triangulation."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_REVERSED
    from OCP.TopLoc import TopLoc_Location

    vertices, triangles, regions = [], [], []
    offset, achieved, missing = 0, 0.0, 0
    for k, face in enumerate(faces):
        location = TopLoc_Location()
        mesh = BRep_Tool.Triangulation_s(face, location)
        if mesh is None or mesh.NbTriangles() == 0:
            missing += 1
            continue
        moved = not location.IsIdentity()
        transform = location.Transformation()
        nodes = np.empty((mesh.NbNodes(), 3))
        for i in range(mesh.NbNodes()):
            p = mesh.Node(i + 1)
            if moved:
                p = p.Transformed(transform)
            nodes[i] = (p.X(), p.Y(), p.Z())
        corners = np.empty((mesh.NbTriangles(), 3), dtype=np.int64)
        for i in range(mesh.NbTriangles()):
            corners[i] = mesh.Triangle(i + 1).Get()
        corners -= 1
        if face.Orientation() == TopAbs_REVERSED:  # the face's normal is opposite its surface's
            corners = corners[:, ::-1]
        vertices.append(nodes)
        triangles.append(corners + offset)
        regions.append(np.full(len(corners), k, dtype=np.int64))
        offset += len(nodes)
        achieved = max(achieved, float(mesh.Deflection()))
    if not triangles:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64), achieved, missing
    return np.concatenate(vertices), np.concatenate(triangles), np.concatenate(regions), achieved, missing
