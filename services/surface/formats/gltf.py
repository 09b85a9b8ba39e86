"""glTF and GLB: the declared byte layout held to the bytes, then read through trimesh (scenes flattened
with their node transforms)."""

from __future__ import annotations

import base64
import gc
import io
import json
import struct
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from services.errors import MeshError
from services.surface.formats.raw import RawSurface


def _read_gltf(path: Path, data: bytes, max_elements: int | None) -> RawSurface:
    fmt = path.suffix.lower().lstrip(".")
    declared, ignored_lines = _check_gltf_layout(path, data, fmt)
    raw, read = _read_trimesh(path, data, fmt)
    if raw.faces is None or len(raw.faces) == 0:
        raise MeshError(path, "the glTF file has no triangle meshes")
    if read != declared:  # trimesh leaves out a primitive it fails to decode, without a word
        raise MeshError(path, f"the glTF file's triangle primitives hold {declared:,} triangles but {read:,} could "
                              "be read (damaged, or compressed with an extension that is not read)")
    if ignored_lines:
        raw.warnings.append(f"{ignored_lines} line-strip or line-loop primitives in the file were ignored")
    return raw


def _check_gltf_layout(path: Path, data: bytes, fmt: str) -> tuple[int, int]:
    """The byte layout a glTF declares, held to its bytes: the GLB's length and chunks, each buffer's size,
    every buffer view and accessor inside its buffer.

    Returns
    -------
    triangles : int, what the triangle and triangle-strip primitives declare (each mesh once, not per node)
    line_primitives : int, line strips and loops (which trimesh skips without a word)
    """
    binary = None
    if fmt == "glb":
        if len(data) < 12 or data[:4] != b"glTF":
            raise MeshError(path, "not a GLB file (it does not start with 'glTF')")
        length = struct.unpack_from("<I", data, 8)[0]
        if length != len(data):
            raise MeshError(path, f"the GLB header declares a length of {length:,} bytes but the file has "
                                  f"{len(data):,} (truncated, or bytes after its end)")
        chunks, position = [], 12
        while position < len(data):
            if position + 8 > len(data):
                raise MeshError(path, "the GLB file is truncated inside a chunk header")
            size, kind = struct.unpack_from("<I4s", data, position)
            if position + 8 + size > len(data):
                raise MeshError(path, f"a GLB chunk declares {size:,} bytes but only {len(data) - position - 8:,} "
                                      "remain (truncated)")
            chunks.append((kind, data[position + 8: position + 8 + size]))
            position += 8 + size
        if not chunks or chunks[0][0] != b"JSON":
            raise MeshError(path, "the GLB file does not begin with a JSON chunk")
        document = chunks[0][1]
        binary = next((chunk for kind, chunk in chunks[1:] if kind == b"BIN\0"), None)
    else:
        document = data
    try:
        gltf = json.loads(document.decode("utf-8").rstrip(" \0"))
    except (UnicodeDecodeError, ValueError):
        raise MeshError(path, "the glTF JSON is not valid JSON") from None
    if not isinstance(gltf, dict):
        raise MeshError(path, "the glTF JSON is not an object")
    sizes = []
    for i, buffer in enumerate(gltf.get("buffers", [])):
        declared = int(buffer.get("byteLength", 0))
        uri = buffer.get("uri")
        if uri is None:
            have = len(binary) if binary is not None else 0
        elif uri.startswith("data:"):
            have = len(base64.b64decode(uri.split(",", 1)[-1])) if ";base64," in uri else len(unquote(uri))
        else:
            file = path.parent / unquote(uri)
            have = file.stat().st_size if file.is_file() else -1
            if have < 0:
                raise MeshError(path, f"buffer {i} names the file {uri!r}, which does not exist beside it")
        if have < declared:
            raise MeshError(path, f"buffer {i} holds {have:,} bytes but the glTF declares {declared:,} "
                                  "(truncated?)")
        sizes.append(declared)
    views = gltf.get("bufferViews", [])
    for i, view in enumerate(views):
        buffer = view.get("buffer", -1)
        end = int(view.get("byteOffset", 0)) + int(view.get("byteLength", 0))
        if not 0 <= buffer < len(sizes) or end > sizes[buffer]:
            raise MeshError(path, f"buffer view {i} reaches byte {end:,}, past the end of its buffer")
    components = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
    widths = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
    for i, accessor in enumerate(gltf.get("accessors", [])):
        if "bufferView" not in accessor or not accessor.get("count"):
            continue
        view_index = accessor["bufferView"]
        if not 0 <= view_index < len(views):
            raise MeshError(path, f"accessor {i} names buffer view {view_index}, which does not exist")
        view = views[view_index]
        element = components.get(accessor.get("componentType"), 0) * widths.get(accessor.get("type"), 0)
        stride = int(view.get("byteStride", element)) or element
        end = int(accessor.get("byteOffset", 0)) + (int(accessor["count"]) - 1) * stride + element
        if element == 0 or end > int(view.get("byteLength", 0)):
            raise MeshError(path, f"accessor {i} ({accessor['count']:,} elements) reaches past the end of its "
                                  "buffer view (truncated or damaged)")
    accessors = gltf.get("accessors", [])
    triangles = line_primitives = 0
    for mesh in gltf.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            mode = primitive.get("mode", 4)
            if mode == 6:
                raise MeshError(path, "a glTF primitive is a triangle fan (mode 6), which is not read")
            if mode in (2, 3):
                line_primitives += 1
            if mode not in (4, 5):  # points and lines: not a surface (reported as ignored)
                continue
            source = primitive.get("indices", primitive.get("attributes", {}).get("POSITION"))
            if not isinstance(source, int) or not 0 <= source < len(accessors):
                raise MeshError(path, "a glTF triangle primitive names an accessor that does not exist")
            count = int(accessors[source].get("count", 0))
            if mode == 4 and count % 3:
                raise MeshError(path, f"a glTF triangle primitive has {count:,} corners, not a multiple of 3")
            triangles += count // 3 if mode == 4 else max(count - 2, 0)
    return triangles, line_primitives



# ------------------------------------------------------------------------------------ glTF through trimesh


def _read_trimesh(path: Path, data: bytes, fmt: str) -> tuple[RawSurface, int]:
    """Any trimesh-readable mesh; a scene is flattened with its transforms.

    Returns the surface and how many triangles its meshes have (each mesh once, however many nodes use it).
    """
    import trimesh

    if fmt == "gltf":  # a .gltf points at sibling buffer files: let trimesh resolve them from the path
        scene = trimesh.load_scene(str(path), process=False)
    else:
        scene = trimesh.load_scene(io.BytesIO(data), file_type=fmt, process=False)
    read = sum(len(g.faces) for g in scene.geometry.values() if isinstance(g, trimesh.Trimesh))
    vertices, faces, offset, skipped = [], [], 0, 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if not isinstance(geometry, trimesh.Trimesh):
            skipped += 1
            continue
        v = np.asarray(geometry.vertices, dtype=np.float64)
        if not np.array_equal(transform, np.eye(4)):
            v = trimesh.transform_points(v, transform)
        f = np.asarray(geometry.faces, dtype=np.int64).reshape(-1, 3)
        if np.linalg.det(transform[:3, :3]) < 0:  # a mirroring transform turns the winding inside out
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    units = "meters" if fmt in ("glb", "gltf") else scene.units  # glTF is metres by specification
    raw = RawSurface(
        np.concatenate(vertices) if vertices else np.zeros((0, 3)),
        np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
        units=units,
    )
    del scene, vertices, faces
    gc.collect()  # trimesh's scene graph holds reference cycles: free its copies of the arrays now
    if skipped:
        raw.warnings.append(f"{skipped} non-mesh geometries (lines or points) in the file were ignored")
    return raw, read
