"""Read surface files into raw arrays: one reader per format, each reading the file exactly as written.

OBJ, PLY (ASCII and binary, faces and triangle strips), STL (ASCII and binary) and OFF are parsed here in
whole-array passes; glTF/GLB scenes go through trimesh (flattened with their node transforms) after their
declared byte layout is checked; point clouds come from PLY files without faces, XYZ text or NPY arrays.
3MF (``threemf``), XYZ/TXT with columns and PTS (``textclouds``), E57 and LAS/LAZ (``scanners``) and STEP/IGES
(``cad``, tessellated through Open CASCADE) have modules of their own; ``readers.READERS`` is the one table of
every format's reader. Regions (a face's named set): OBJ ``g``/``o`` statements, a PLY face property
``region``, a CAD file's B-rep faces.
Every count a file declares is held to what follows it: a body with fewer or more elements than its
header says, a row with fewer or more values than its properties, a face with fewer corners than its
count, or bytes after the last element are refused, never read as far as they go (a file cut short would
otherwise be measured as a surface with holes). Polygons are triangulated as a fan from their first
corner: (a b c d) gives (a b c), (a c d).

A reader raises :class:`MeshError` for problems it recognises and lets anything else propagate:
``load_surface`` turns those into a one-line MeshError.

The readers live in one module per format (``obj``, ``ply``, ``stl``, ``off``, ``gltf``, ``npy``), on
``raw`` (:class:`RawSurface`, fans) and ``text`` (whole-array number parsing); this package's names are
what the rest of the project imports.
"""

from __future__ import annotations

from services.surface.cad import CAD_FORMATS
from services.surface.formats.gltf import _read_gltf
from services.surface.formats.npy import _read_npy, npy_header
from services.surface.formats.obj import _read_obj, plain_obj
from services.surface.formats.off import _read_off
from services.surface.formats.ply import _PLY_END, _PLY_ORDER, _ply_header, _read_ply, strips_to_triangles
from services.surface.formats.raw import RawSurface, _check_declared
from services.surface.formats.stl import _read_stl
from services.surface.formats.text import _count_words, _numbers, _text_lines

MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf", "3mf") + CAD_FORMATS
CLOUD_FORMATS = ("xyz", "txt", "pts", "npy", "e57", "las", "laz")  # every format: services.surface.readers

READERS = {
    "obj": _read_obj,
    "ply": _read_ply,
    "stl": _read_stl,
    "off": _read_off,
    "glb": _read_gltf,
    "gltf": _read_gltf,
    "npy": _read_npy,
}

__all__ = ["CLOUD_FORMATS", "MESH_FORMATS", "READERS", "RawSurface", "_PLY_END", "_PLY_ORDER", "_check_declared",
           "_count_words", "_numbers", "_ply_header", "_text_lines", "npy_header", "plain_obj", "strips_to_triangles"]
