"""glTF 2.0 binary (``scene.glb``): vertex colours with proper alpha, the legend in the scene."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pygltflib as gl

from services.picture.colors import srgb_to_linear
from services.picture.legend import LegendGeometry
from services.picture.plan import Picture, rgba8, vertex_rgba


class _Glb:
    """Accumulates buffer views and accessors into one binary buffer."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator="Abstand"), scene=0)

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob += b"\0"
        self.gltf.bufferViews.append(gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data),
                                                   target=target))
        self.blob += data
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array: np.ndarray, kind: str, component: int, target: int | None,
                 normalized: bool = False, bounds: bool = False) -> int:
        view = self.view(np.ascontiguousarray(array).tobytes(), target)
        acc = gl.Accessor(bufferView=view, componentType=component, count=len(array), type=kind,
                          normalized=normalized or None)
        if bounds:
            acc.min, acc.max = array.min(axis=0).tolist(), array.max(axis=0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def material(self, name: str, blend: bool, texture: int | None = None) -> int:
        pbr = gl.PbrMetallicRoughness(baseColorFactor=[1, 1, 1, 1], metallicFactor=0.0, roughnessFactor=1.0)
        if texture is not None:
            pbr.baseColorTexture = gl.TextureInfo(index=texture)
        self.gltf.materials.append(gl.Material(name=name, pbrMetallicRoughness=pbr, doubleSided=True,
                                               alphaMode=gl.BLEND if blend else gl.OPAQUE))
        return len(self.gltf.materials) - 1

    def primitive(self, positions, rgba=None, indices=None, mode: int = gl.TRIANGLES, material=None,
                  extra: dict | None = None) -> gl.Primitive:
        attributes = gl.Attributes(POSITION=self.accessor(positions.astype(np.float32), gl.VEC3, gl.FLOAT,
                                                          gl.ARRAY_BUFFER, bounds=True))
        if rgba is not None:
            # glTF's COLOR_0 is linear RGB (PLY and MTL carry sRGB): convert, in float for dark tones.
            colour = rgba / 255.0
            colour[:, :3] = srgb_to_linear(colour[:, :3])
            attributes.COLOR_0 = self.accessor(colour.astype(np.float32), gl.VEC4, gl.FLOAT, gl.ARRAY_BUFFER)
        for key, (array, kind) in (extra or {}).items():
            setattr(attributes, key, self.accessor(array, kind, gl.FLOAT, gl.ARRAY_BUFFER))
        primitive = gl.Primitive(attributes=attributes, mode=mode, material=material)
        if indices is not None:
            primitive.indices = self.accessor(indices.astype(np.uint32).ravel(), gl.SCALAR, gl.UNSIGNED_INT,
                                              gl.ELEMENT_ARRAY_BUFFER)
        return primitive

    def mesh(self, name: str, positions, rgba=None, indices=None, mode: int = gl.TRIANGLES, material=None,
             extra: dict | None = None) -> None:
        self.node(name, [self.primitive(positions, rgba, indices, mode, material, extra)])

    def node(self, name: str, primitives: list[gl.Primitive]) -> None:
        self.gltf.meshes.append(gl.Mesh(name=name, primitives=primitives))
        self.gltf.nodes.append(gl.Node(name=name, mesh=len(self.gltf.meshes) - 1))

    def save(self, path: Path, extras: dict) -> None:
        self.gltf.scenes = [gl.Scene(nodes=list(range(len(self.gltf.nodes))))]
        self.gltf.asset.extras = extras
        self.gltf.buffers = [gl.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        self.gltf.save_binary(str(path))


def write_glb(path: Path, picture: Picture, legend: LegendGeometry, caption_png: Path, legend_name: str,
              callouts: Sequence = ()) -> dict:
    """One node per surface (a colour-coded one unwelded so each face keeps its colour step, as in the OBJ),
    the glyphs, and the legend (colour quads plus the caption texture). Custom attributes: ``_DISTANCE``
    (each vertex's distance), ``_FACE_DISTANCE`` (what its face is coloured by) and ``_EXCLUDED`` (1 where
    the vertex has no distance). Each of ``callouts`` (:class:`services.picture.report.callouts.Callout`)
    is an empty node ``callout_<number>`` at its point, its label, value and sample in the node's extras."""
    glb = _Glb()
    nodes = {}
    for part in picture.surfaces:
        rgb = picture.step_rgb(part.face_step)
        if part.faces is None:
            rgba = vertex_rgba(picture, part)
            material = glb.material(part.role, blend=bool((rgba[:, 3] < 255).any()))
            glb.mesh(part.role, part.vertices, rgba, mode=gl.POINTS, material=material)
        elif len(part.faces) and not part.coloured and len(np.unique(part.face_alpha)) == 1:
            # one colour and opacity for the whole surface: shared vertices, a third of the size
            rgba = np.repeat(rgba8(picture.single[None], part.face_alpha[:1]), len(part.vertices), axis=0)
            material = glb.material(part.role, blend=bool(part.face_alpha[0] < 1))
            glb.mesh(part.role, part.vertices, rgba, part.faces, material=material)
        elif len(part.faces):
            corners = part.faces.ravel()
            rgba = np.repeat(rgba8(rgb, part.face_alpha), 3, axis=0)
            material = glb.material(part.role, blend=bool((part.face_alpha < 1).any()))
            extra = {}
            if part.coloured:  # glTF forbids NaN: excluded vertices get 0 and _EXCLUDED = 1
                distance = part.vertex_distance[corners]
                extra = {"_DISTANCE": (np.nan_to_num(distance, nan=0.0).astype(np.float32), gl.SCALAR),
                         "_EXCLUDED": (np.isnan(distance).astype(np.float32), gl.SCALAR),
                         # the value the face is coloured by (see plan.face_distances)
                         "_FACE_DISTANCE": (np.repeat(np.nan_to_num(part.face_distance, nan=0.0), 3)
                                            .astype(np.float32), gl.SCALAR)}
            glb.mesh(part.role, part.vertices[corners], rgba, material=material, extra=extra)  # no index needed
        nodes[part.role] = len(glb.gltf.nodes) - 1
    glyphs = picture.glyphs
    if len(glyphs.start):
        vertices, faces = glyphs.mesh()
        per_glyph, per_face = len(vertices) // len(glyphs.start), len(faces) // len(glyphs.start)
        rgba = np.repeat(rgba8(picture.glyph_scale.colors[glyphs.step], np.ones(len(glyphs.step))), per_glyph, axis=0)
        # one primitive and material per histogram bin's group (named as the OBJ's groups), so a viewer can
        # show and hide a bin's glyphs by its material
        primitives = []
        for g in np.unique(glyphs.group):
            rows = np.flatnonzero(glyphs.group == g)
            corners = (rows[:, None] * per_glyph + np.arange(per_glyph)).ravel()
            local = faces[(rows[:, None] * per_face + np.arange(per_face)).ravel()]
            renumber = np.empty(len(vertices), dtype=np.int64)
            renumber[corners] = np.arange(len(corners))
            primitives.append(glb.primitive(vertices[corners], rgba[corners], renumber[local],
                                            material=glb.material(glyphs.groups[g], blend=False)))
        glb.node("glyphs", primitives)
    bar = np.repeat(rgba8(picture.scale.colors, np.ones(picture.scale.steps)), 4, axis=0)
    quad_blocks = [legend.bar_quads]
    vertex_blocks, colours = [legend.bar_vertices], [bar]
    if legend.swatch_vertices is not None:
        vertex_blocks.append(legend.swatch_vertices)
        colours.append(np.repeat(rgba8(picture.single[None], np.ones(1)), 4, axis=0))
        quad_blocks.append(np.arange(4)[None] + len(legend.bar_vertices))
    quads = np.vstack(quad_blocks)
    triangles = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    glb.mesh("legend", np.vstack(vertex_blocks), np.vstack(colours), triangles, material=glb.material("legend", False))
    image_view = glb.view(caption_png.read_bytes())
    glb.gltf.images.append(gl.Image(bufferView=image_view, mimeType="image/png"))
    glb.gltf.samplers.append(gl.Sampler(magFilter=gl.LINEAR, minFilter=gl.LINEAR))
    glb.gltf.textures.append(gl.Texture(source=0, sampler=0))
    uv = np.column_stack([legend.caption_uv[:, 0], 1 - legend.caption_uv[:, 1]]).astype(np.float32)  # glTF: v down
    glb.mesh("legend_captions", legend.caption_vertices, None, np.array([[0, 1, 2], [0, 2, 3]]),
             material=glb.material("legend_captions", False, texture=0), extra={"TEXCOORD_0": (uv, gl.VEC2)})
    for c in callouts:
        glb.gltf.nodes.append(gl.Node(name=f"callout_{c.number}", translation=list(c.point),
                                      extras={"label": c.text, "kind": c.kind, "name": c.name, "value": c.value,
                                              "direction": c.direction, "sample": c.sample,
                                              "normal": None if c.normal is None else list(c.normal)}))
    glb.save(path, {"legend": legend_name, "range": [picture.scale.low, picture.scale.high],
                    "units": picture.text.units, "title": picture.text.title})
    return {"nodes": [n.name for n in glb.gltf.nodes]}
