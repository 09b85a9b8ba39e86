"""A test part made with Open CASCADE: a plate with two holes, a fillet and a chamfer; its faces' analytic
surfaces; STEP and IGES files of it; and a scan of it made analytically, with a known offset per face.

The plate is 100 x 60 x 10 (millimetres), with through holes of radius 8 at (30, 30) and (70, 30), the vertical
edge at (0, 0) filleted (radius 6) and the one at (100, 60) chamfered (5): ten faces, all planes and cylinders.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SIZE = (100.0, 60.0, 10.0)
HOLES = ((30.0, 30.0), (70.0, 30.0))
HOLE_RADIUS, FILLET, CHAMFER = 8.0, 6.0, 5.0


def _vertical_edge(shape, x: float, y: float):
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    explorer = TopExp_Explorer(shape, TopAbs_EDGE)
    while explorer.More():
        edge = TopoDS.Edge(explorer.Current())
        curve = BRepAdaptor_Curve(edge)
        ends = [curve.Value(curve.FirstParameter()), curve.Value(curve.LastParameter())]
        if all(abs(p.X() - x) < 1e-9 and abs(p.Y() - y) < 1e-9 for p in ends):
            return edge
        explorer.Next()
    raise AssertionError(f"no vertical edge at ({x}, {y})")


def plate():
    """The part as an Open CASCADE solid."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepFilletAPI import BRepFilletAPI_MakeChamfer, BRepFilletAPI_MakeFillet
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt

    shape = BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), *SIZE).Shape()
    for x, y in HOLES:
        tool = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(x, y, -1.0), gp_Dir(0, 0, 1)), HOLE_RADIUS, SIZE[2] + 2).Shape()
        shape = BRepAlgoAPI_Cut(shape, tool).Shape()
    fillet = BRepFilletAPI_MakeFillet(shape)
    fillet.Add(FILLET, _vertical_edge(shape, 0.0, 0.0))
    shape = fillet.Shape()
    chamfer = BRepFilletAPI_MakeChamfer(shape)
    chamfer.Add(CHAMFER, _vertical_edge(shape, SIZE[0], SIZE[1]))
    return chamfer.Shape()


def write_step(shape, path: Path, *, names: bool = True, unit: str = "MM") -> Path:
    """The shape as STEP (AP214) in ``unit``; with ``names`` every ADVANCED_FACE named ``f<k>`` in file order."""
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    Interface_Static.SetCVal_s("write.step.unit", unit)
    try:
        writer = STEPControl_Writer()
        writer.Transfer(shape, STEPControl_AsIs)
        writer.Write(str(path))
    finally:
        Interface_Static.SetCVal_s("write.step.unit", "MM")
    if names:
        counter = iter(range(10_000))
        text = re.sub(r"ADVANCED_FACE\(''", lambda m: f"ADVANCED_FACE('f{next(counter)}'", path.read_text())
        path.write_text(text)
    return path


def write_iges(shape, path: Path) -> Path:
    from OCP.IGESControl import IGESControl_Writer

    writer = IGESControl_Writer("MM", 1)  # 1: B-rep faces (not trimmed surfaces)
    writer.AddShape(shape)
    writer.ComputeModel()
    assert writer.Write(str(path))
    return path


@dataclass(frozen=True)
class Analytic:
    """One face's surface: a plane (``point``, unit ``normal``) or a cylinder (``point`` on its axis, unit
    ``axis``, ``radius``)."""

    kind: str
    point: np.ndarray
    direction: np.ndarray
    radius: float = 0.0

    def distance(self, p: np.ndarray) -> np.ndarray:
        """(N,) unsigned distance of the points (N, 3) to the (unbounded) surface."""
        return np.abs(self.offset(p))

    def offset(self, p: np.ndarray) -> np.ndarray:
        """(N,) signed: along the plane's normal, or radially outward from the cylinder's axis."""
        d = p - self.point
        if self.kind == "plane":
            return d @ self.direction
        radial = d - np.outer(d @ self.direction, self.direction)
        return np.linalg.norm(radial, axis=1) - self.radius

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The points' closest points on the surface, and the surface's unit normals there (the plane's normal,
        the cylinder's radial direction outward from the axis)."""
        d = p - self.point
        if self.kind == "plane":
            return p - np.outer(d @ self.direction, self.direction), np.tile(self.direction, (len(p), 1))
        along = np.outer(d @ self.direction, self.direction)
        radial = d - along
        unit = radial / np.linalg.norm(radial, axis=1)[:, None]
        return self.point + along + self.radius * unit, unit


def analytic_faces(shape) -> list[Analytic]:
    """Every face's analytic surface, read from the shape with Open CASCADE's adaptors."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder, GeomAbs_Plane
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    def vector(v) -> np.ndarray:
        return np.array([v.X(), v.Y(), v.Z()])

    out = []
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        surface = BRepAdaptor_Surface(TopoDS.Face(explorer.Current()))
        if surface.GetType() == GeomAbs_Plane:
            axis = surface.Plane().Axis()
            out.append(Analytic("plane", vector(axis.Location()), vector(axis.Direction())))
        elif surface.GetType() == GeomAbs_Cylinder:
            cylinder = surface.Cylinder()
            axis = cylinder.Axis()
            out.append(Analytic("cylinder", vector(axis.Location()), vector(axis.Direction()), cylinder.Radius()))
        else:
            raise AssertionError(f"unexpected surface type {surface.GetType()}")
        explorer.Next()
    return out


def match_regions(vertices: np.ndarray, faces: np.ndarray, regions: np.ndarray, surfaces: list[Analytic]) -> dict:
    """For each region, the analytic surface all its vertices lie on (the one nearest the farthest vertex),
    and that farthest vertex's distance: {region: (surface index, distance)}."""
    out = {}
    for k in np.unique(regions):
        corners = vertices[np.unique(faces[regions == k])]
        worst = [float(s.distance(corners).max()) for s in surfaces]
        best = int(np.argmin(worst))
        out[int(k)] = (best, worst[best])
    return out


def facet_points(vertices: np.ndarray, faces: np.ndarray, per_face: int, rng: np.random.Generator) -> np.ndarray:
    """(F * per_face, 3) uniform points in every facet, facet by facet."""
    u, v = rng.random((2, len(faces), per_face))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    a, b, c = (vertices[faces[:, i]][:, None, :] for i in range(3))
    return (a + u[..., None] * (b - a) + v[..., None] * (c - a)).reshape(-1, 3)


def analytic_scan(vertices, faces, regions, surfaces, match, offsets: dict[int, float], count: int,
                  seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A scan on the CAD surface itself: points drawn on the facets (by area), projected onto their region's
    analytic surface, then moved along its outward normal by the region's offset (0 where ``offsets`` has none).

    Returns points (N, 3), their outward normals (N, 3) and their regions (N,).
    """
    rng = np.random.default_rng(seed)
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    cross = np.cross(v1 - v0, v2 - v0)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random((2, count))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    on_facets = v0[chosen] + u[:, None] * (v1 - v0)[chosen] + v[:, None] * (v2 - v0)[chosen]
    points, normals = np.empty_like(on_facets), np.empty_like(on_facets)
    which = regions[chosen]
    for k in np.unique(which):
        rows = np.flatnonzero(which == k)
        projected, normal = surfaces[match[int(k)][0]].project(on_facets[rows])
        # outward: the side the (outward-wound) facets face
        outward = np.sign(np.einsum("ij,ij->i", normal, cross[chosen[rows]]))[:, None]
        normals[rows] = normal * outward
        points[rows] = projected + offsets.get(int(k), 0.0) * normals[rows]
    return points, normals, which


def write_cloud_ply(path: Path, points: np.ndarray, normals: np.ndarray) -> Path:
    import plyfile

    rows = np.empty(len(points), dtype=[(n, "f8") for n in ("x", "y", "z", "nx", "ny", "nz")])
    for i, name in enumerate("xyz"):
        rows[name], rows["n" + name] = points[:, i], normals[:, i]
    plyfile.PlyData([plyfile.PlyElement.describe(rows, "vertex")]).write(str(path))
    return path
