"""Wavefront OBJ + MTL in the subset every importer reads: no vertex colours, one material per colour step
and opacity, faces grouped (``g``) by role and histogram bin and, where the surface has regions (CAD faces,
OBJ groups, a PLY face property), by region too, the legend built from the same materials."""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path

import numpy as np

from services.picture.legend import LegendGeometry
from services.picture.plan import Picture
from services.picture.transparency import edge_quads

CAPTION_MATERIAL = "legend_captions"


def material_name(step: int, alpha: float, prefix: str = "step") -> str:
    """``step003_a100``: colour step and opacity in percent; ``single_a015`` for single-colour geometry."""
    head = "single" if step < 0 else f"{prefix}{step:03d}"
    return f"{head}_a{int(round(alpha * 100)):03d}"


class _Writer:
    """Collects vertices and faces (1-based OBJ indices) by group and material."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.count = 0
        self.polygons: dict[str, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
        self.triangles = 0

    def add_vertices(self, points: np.ndarray) -> int:
        offset = self.count
        self.vertices.append(np.asarray(points, dtype=float))
        self.count += len(points)
        return offset + 1

    def add_faces(self, group: str, material: str, faces: np.ndarray) -> None:
        if len(faces):
            self.polygons[group][material].append(faces)
            self.triangles += len(faces) * (faces.shape[1] - 2)


def write_obj(out_dir: Path, picture: Picture, legend: LegendGeometry, caption_png: str,
              mode: str, stem: str = "scene") -> dict:
    """Write ``stem.obj`` and ``stem.mtl``; return counts as written (for the summary and the tests).

    ``mode`` is the OBJ's transparency: "alpha" (materials with d/Tr), "wireframe" (edge quads, opaque
    materials) or "none".
    """
    w = _Writer()
    materials: dict[str, tuple[np.ndarray, float]] = {}

    def material(step: int, alpha: float, colors: np.ndarray, prefix: str = "step") -> str:
        name = material_name(step, alpha, prefix)
        materials[name] = (picture.single if step < 0 else colors[step], alpha)
        return name

    for part in picture.surfaces:
        if part.faces is None or not len(part.faces):
            continue
        base = w.add_vertices(part.vertices)
        alpha = np.ones(len(part.faces)) if mode == "none" else part.face_alpha
        translucent = (alpha > 0) & (alpha < 1)
        for g, group_name in _face_groups(part):
            in_group = g
            for step in np.unique(part.face_step[in_group]):
                for a in np.unique(alpha[in_group & (part.face_step == step)]):
                    chosen = in_group & (part.face_step == step) & (alpha == a)
                    if a <= 0:
                        continue
                    if mode == "wireframe" and translucent[chosen].all():
                        quad_vertices, quads, _ = edge_quads(part.vertices, part.faces[chosen], alpha[chosen])
                        name = material(int(step), 1.0, picture.scale.colors)
                        w.add_faces(group_name, name, quads + w.add_vertices(quad_vertices))
                    else:
                        name = material(int(step), float(a), picture.scale.colors)
                        w.add_faces(group_name, name, part.faces[chosen] + base)

    glyphs = picture.glyphs
    if len(glyphs.start):
        vertices, faces = glyphs.mesh()
        base = w.add_vertices(vertices)
        per = len(faces) // len(glyphs.start)
        same = picture.glyph_scale.name == picture.scale.name
        for g in np.unique(glyphs.group):
            for step in np.unique(glyphs.step[glyphs.group == g]):
                rows = np.flatnonzero((glyphs.group == g) & (glyphs.step == step))
                face_rows = (rows[:, None] * per + np.arange(per)).ravel()
                name = material(int(step), 1.0, picture.glyph_scale.colors, "step" if same else "glyph")
                w.add_faces(glyphs.groups[g], name, faces[face_rows] + base)

    base = w.add_vertices(legend.bar_vertices)
    for k, quad in enumerate(legend.bar_quads):
        w.add_faces("legend", material(k, 1.0, picture.scale.colors), quad[None] + base)
    if legend.swatch_vertices is not None:
        base = w.add_vertices(legend.swatch_vertices)
        w.add_faces("legend", material(-1, 1.0, picture.scale.colors), np.arange(4)[None] + base)
    caption_base = w.add_vertices(legend.caption_vertices)
    w.triangles += 2

    obj, mtl = out_dir / f"{stem}.obj", out_dir / f"{stem}.mtl"
    with open(obj, "w") as f:
        f.write("# Abstand distance scene: groups by role and histogram bin, one material per colour step\n")
        f.write(f"mtllib {mtl.name}\n")
        _write_rows(f, "v %.9g %.9g %.9g\n", np.vstack(w.vertices))
        _write_rows(f, "vt %.6g %.6g\n", legend.caption_uv)
        counts: dict[str, dict[str, int]] = {}  # polygons as written, by group and material
        triangles: dict[str, int] = defaultdict(int)  # what an importer makes of them, by material
        for group, by_material in w.polygons.items():
            f.write(f"g {group}\n")
            counts[group] = {}
            for name, chunks in by_material.items():
                for faces in chunks:
                    f.write(f"usemtl {name}\n")
                    _write_rows(f, "f" + " %d" * faces.shape[1] + "\n", faces)
                    triangles[name] += len(faces) * (faces.shape[1] - 2)
                counts[group][name] = sum(len(c) for c in chunks)
        f.write(f"g legend_captions\nusemtl {CAPTION_MATERIAL}\n")
        f.write("f " + " ".join(f"{caption_base + i}/{i + 1}" for i in range(4)) + "\n")
        counts["legend_captions"] = {CAPTION_MATERIAL: 1}
        triangles[CAPTION_MATERIAL] += 2
    _write_mtl(mtl, materials, caption_png)
    return {"groups": counts, "material_triangles": dict(triangles),
            "materials": sorted(materials) + [CAPTION_MATERIAL], "triangles": w.triangles,
            "vertices": w.count, "transparency": mode}


def _face_groups(part) -> list[tuple[np.ndarray, str]]:
    """(F,) bool of each group's faces and its ``g`` names: the role and histogram bin, and with regions the
    region too (``g actual_bin03 region_top``: a face in both groups, as OBJ allows)."""
    if part.face_region is None:
        return [(part.face_group == g, part.groups[g]) for g in np.unique(part.face_group)]
    count = len(part.regions)
    key = part.face_group * count + part.face_region
    return [(key == k, f"{part.groups[k // count]} region_{part.regions[k % count]}") for k in np.unique(key)]


def _write_rows(f, row: str, array: np.ndarray) -> None:
    """One ``row`` template per row of ``array``; one formatting call (np.savetxt formats row by row, 3x slower)."""
    f.write((row * len(array)) % tuple(np.asarray(array).ravel().tolist()))


def _write_mtl(path: Path, materials: dict[str, tuple[np.ndarray, float]], caption_png: str) -> None:
    text = io.StringIO()
    text.write("# Abstand materials: Kd = colour step, d = opacity (Tr = 1 - d for importers that read Tr)\n")
    for name, (rgb, alpha) in sorted(materials.items()):
        text.write(f"\nnewmtl {name}\nKa 0 0 0\nKd {rgb[0]:.6f} {rgb[1]:.6f} {rgb[2]:.6f}\nKs 0 0 0\n"
                   f"d {alpha:.4f}\nTr {1 - alpha:.4f}\nillum 1\n")
    text.write(f"\nnewmtl {CAPTION_MATERIAL}\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nd 1\nTr 0\nillum 1\nmap_Kd {caption_png}\n")
    path.write_text(text.getvalue())
