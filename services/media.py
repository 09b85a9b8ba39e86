"""Content types of the files Abstand reads and writes (mimetypes does not know most 3D formats)."""

from __future__ import annotations

import mimetypes
from pathlib import PurePosixPath

__all__ = ["CONTENT_TYPES", "content_type"]

# Types mimetypes does not know, or gets wrong for 3D data.
CONTENT_TYPES = {
    ".obj": "model/obj",
    ".mtl": "model/mtl",
    ".glb": "model/gltf-binary",
    ".gltf": "model/gltf+json",
    ".stl": "model/stl",
    ".ply": "application/x-ply",
    ".off": "application/octet-stream",
    ".step": "model/step",
    ".stp": "model/step",
    ".iges": "model/iges",
    ".igs": "model/iges",
    ".npz": "application/octet-stream",
    ".npy": "application/octet-stream",
    ".3mf": "model/3mf",
    ".e57": "model/e57",
    ".las": "application/vnd.las",
    ".laz": "application/vnd.laszip",
    ".pts": "text/plain",
    ".xyz": "text/plain",
    ".json": "application/json",
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".csv": "text/csv",
}


def content_type(name: str) -> str:
    """The content type stored with an object named ``name``."""
    suffix = PurePosixPath(name).suffix.lower()
    return CONTENT_TYPES.get(suffix) or mimetypes.guess_type(name)[0] or "application/octet-stream"
