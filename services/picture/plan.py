"""The picture's plan, shared by every export: which surface gets which colour, opacity and group.

Per-vertex distances of a colour-coded surface are measured as the samples were
(:meth:`services.pipeline.Comparison.vertex_distances`, the one dispatcher of the engine); a face takes
the colour step of the largest deviation measured on it (:func:`face_distances`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.boundaries import on_surface_tolerance, snap_to_surface
from services.picture.colors import CONTEXT_MIN_DELTA_E, ColorScale, build_scale, light_levels, single_color
from services.picture.glyphs import auto_radius, choose_samples, faces_per_glyph, glyph_mesh, plan_glyphs
from services.picture.legend import LegendText
from services.picture.transparency import alpha_by_signed_distance, alpha_levels
from services.presets import Preset
from services.results import ROLE_DIRECTION, DirectionResult
from services.stats import histogram_bins
from services.surface.load import Surface


@dataclass
class PictureSurface:
    """One input surface as the picture draws it: its colours, opacities and groups.

    (Not :data:`services.pipeline.Part`, a slice of a comparison's samples measured apart.)

    role : "reference" | "actual"; coloured : colour-coded by distance (else the single colour)
    vertex_distance : (V,) float64, NaN where excluded or not coloured
    face_distance, face_alpha : (F,) float64; face_step : (F,) int64, -1 = single colour
    face_group : (F,) int64 into ``groups``
    face_region : (F,) int64 into ``regions`` (names without white space), or None: the OBJ groups by them too
    """

    role: str
    vertices: np.ndarray
    faces: np.ndarray | None
    coloured: bool
    vertex_distance: np.ndarray
    face_distance: np.ndarray
    face_step: np.ndarray
    face_alpha: np.ndarray
    face_group: np.ndarray
    groups: list[str]
    face_region: np.ndarray | None = None
    regions: list[str] | None = None


@dataclass
class PictureGlyphs:
    """All glyphs of the scene as the picture draws them: one closed prism per row of ``start``/``end``.

    (The preset's settings for them are :class:`services.presets.Glyphs`; their count and level of detail
    under the face budget, :class:`services.picture.glyphs.GlyphPlan`.)
    """

    start: np.ndarray
    end: np.ndarray
    distance: np.ndarray
    step: np.ndarray
    group: np.ndarray
    groups: list[str]
    sides: int
    radius: float

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        return glyph_mesh(self.start, self.end, self.radius, self.sides)

    @property
    def face_count(self) -> int:
        return len(self.start) * faces_per_glyph(self.sides)


@dataclass
class Picture:
    surfaces: list[PictureSurface]
    scale: ColorScale
    glyph_scale: ColorScale
    single: np.ndarray  # (3,) sRGB of single-colour geometry (context, excluded)
    glyphs: PictureGlyphs
    text: LegendText
    info: dict = field(default_factory=dict)

    @property
    def any_excluded(self) -> bool:
        return any(p.coloured and (p.face_step < 0).any() for p in self.surfaces)

    @property
    def bounds(self) -> np.ndarray:
        points = np.vstack([p.vertices for p in self.surfaces])
        return np.array([points.min(axis=0), points.max(axis=0)])

    @property
    def single_label(self) -> str:
        """What the single colour stands for, one line each: context surfaces, excluded samples."""
        labels = [f"{p.role} (context)" for p in self.surfaces if not p.coloured]
        if self.any_excluded:
            labels.append("excluded")
        return "\n".join(labels)

    def step_rgb(self, step: np.ndarray) -> np.ndarray:
        """(N, 3) sRGB of colour steps (N,); a step of -1 gets the single colour."""
        return np.where(step[:, None] >= 0, self.scale.colors[np.maximum(step, 0)], self.single)


def plan_picture(summary: dict, preset: Preset, reference: Surface, actual: Surface,
                 results: dict[str, DirectionResult], vertex_distances: Callable[[str], np.ndarray], *,
                 face_budget: int | None = None) -> Picture:
    """Decide colours, opacities, groups and glyphs for every export.

    ``vertex_distances(role)`` is the (V,) distance of each vertex of that role's surface as the
    comparison measured its samples, NaN where excluded (:meth:`services.pipeline.Comparison.vertex_distances`).
    """
    inputs = {"reference": reference, "actual": actual}
    # on the surface (services.boundaries): coloured, binned and grouped as 0, as the summary counts it
    on_surface = on_surface_tolerance(summary["scale"]["diagonal"])
    coloured_roles = ["actual"] + (["reference"] if preset.scenario == "symmetric" else [])
    coloured_roles = [r for r in coloured_roles if ROLE_DIRECTION[r] in results]
    distances = {}
    for role in coloured_roles:
        distances[role] = snap_to_surface(vertex_distances(role), on_surface)
    shown_dirs = [ROLE_DIRECTION[r] for r in coloured_roles]
    sample_values = [snap_to_surface(results[n].result.distance[results[n].kept], on_surface) for n in shown_dirs]
    scale = build_scale(
        preset.color.map, np.concatenate(list(distances.values()) + sample_values),
        range_=preset.color.range, steps=preset.color.steps, ticks=preset.legend.ticks, signed=preset.distance.signed,
        band=None if preset.tolerance is None else (preset.tolerance.lower, preset.tolerance.upper),
    )
    glyph_scale = scale.with_map(preset.color.glyph_map or preset.color.map)
    # far from every step as the preview shades them (a near-white step lit from the side is a grey),
    # and from the white background the context surface is seen against
    single = single_color(np.unique(np.vstack([scale.colors, glyph_scale.colors, [[1.0, 1.0, 1.0]]]), axis=0),
                          preset.color.neutral_map, CONTEXT_MIN_DELTA_E, light_levels())
    levels = alpha_levels(preset.transparency.levels, preset.transparency.outside_alpha)
    surfaces = []
    for role in ("reference", "actual"):
        surface = inputs[role]
        if role in distances:
            surfaces.append(_coloured_surface(role, surface, distances[role], scale, summary, preset, levels,
                                              results[ROLE_DIRECTION[role]], on_surface))
        else:
            surfaces.append(_context_surface(role, surface, preset))
        if preset.regions and surface.regions is not None and surface.region_names is not None:
            surfaces[-1].face_region = surface.regions
            surfaces[-1].regions = ["_".join(name.split()) or "unnamed" for name in surface.region_names]
    text = legend_text(summary, preset, scale, faces=any(p.coloured and p.faces is not None for p in surfaces))
    picture = Picture(surfaces, scale, glyph_scale, single, _no_glyphs(), text)
    picture.info["obj"] = obj_info = _obj_faces(picture, preset)
    if face_budget is None:
        face_budget = preset.export.polygon_budget - obj_info["surface_faces"] - obj_info["legend_faces"]
    picture.glyphs, picture.info["glyphs"] = _glyphs(summary, preset, results, shown_dirs, glyph_scale, picture,
                                                    face_budget, on_surface)
    picture.info["color"] = {"map": scale.name, "range": [scale.low, scale.high], "steps": scale.steps,
                             "clipped_below": scale.below, "clipped_above": scale.above,
                             "single_color": [round(float(c), 4) for c in single]}
    picture.info["histogram"] = {name: histogram_axis(scale, summary["directions"][name]["histogram"]["signed"],
                                                      values)
                                 for name, values in zip(shown_dirs, sample_values, strict=True)}
    return picture


def histogram_axis(scale: ColorScale, signed_bins: bool, values: np.ndarray) -> dict:
    """The histogram picture's x range: the legend's own, so both read the same for the same data
    (from 0 when the summary bins magnitudes of signed distances), and how many ``values`` lie beyond it."""
    low, high = scale.low, scale.high
    if not signed_bins:
        values = np.abs(values)
        if low < 0:
            low, high = 0.0, max(-low, high)
    return {"range": [low, high], "below": int((values < low).sum()), "above": int((values > high).sum())}


def _faces(surface: Surface) -> np.ndarray:
    return surface.faces if surface.faces is not None else np.empty((0, 3), dtype=np.int64)


def face_distances(faces: np.ndarray, vertex_distance: np.ndarray, result: DirectionResult) -> np.ndarray:
    """(F,) the distance of largest magnitude measured on each face: at its vertices and at its kept samples.

    A face's colour must show the worst deviation on it: a simplified surface has its vertices on the
    original, so their distances alone would paint every face as a perfect fit (NaN: nothing measured).
    """
    candidates = [vertex_distance[faces[:, i]] for i in range(3)]
    on_face = result.kept & (result.samples.face >= 0)
    face, value = result.samples.face[on_face], result.result.distance[on_face]
    largest = np.full(len(faces), -1.0)
    np.maximum.at(largest, face, np.abs(value))
    is_worst = np.abs(value) == largest[face]
    worst = np.full(len(faces), -np.inf)
    np.maximum.at(worst, face[is_worst], value[is_worst])  # of +d and -d on one face, +d (outside)
    worst[largest < 0] = np.nan
    candidates.append(worst)
    stacked = np.stack(candidates, axis=1)
    magnitude = np.where(np.isnan(stacked), -1.0, np.abs(stacked))
    pick = np.take_along_axis(stacked, np.argmax(magnitude, axis=1)[:, None], axis=1)[:, 0]
    return pick


def _coloured_surface(role, surface, dist, scale, summary, preset, levels, result, on_surface=0.0) -> PictureSurface:
    faces = _faces(surface)
    face_distance = face_distances(faces, dist, result) if len(faces) else np.empty(0)
    face_distance = snap_to_surface(face_distance, on_surface)  # its largest |d| on the surface: all are
    step = scale.step(face_distance)
    alpha = np.ones(len(faces))
    if preset.transparency.mode != "none" and preset.transparency.by_signed_distance:
        alpha = alpha_by_signed_distance(face_distance, levels, max(scale.high, 0.0))
    histogram = summary["directions"][ROLE_DIRECTION[role]]["histogram"]
    bins = len(histogram["edges"]) - 1
    index = histogram_bins(histogram, face_distance)  # as the summary binned its samples
    width = len(str(bins))
    groups = [f"{role}_bin{k:0{width}d}" for k in range(bins)] + [f"{role}_below_histogram",
                                                                    f"{role}_above_histogram", f"{role}_excluded"]
    group = np.where(index < 0, bins, np.where(index >= bins, bins + 1, index))
    group[np.isnan(face_distance)] = bins + 2
    return PictureSurface(role, surface.vertices, surface.faces, True, dist, face_distance, step, alpha, group, groups)


def _context_surface(role, surface, preset) -> PictureSurface:
    faces = _faces(surface)
    alpha = preset.transparency.reference_alpha if preset.transparency.mode != "none" else 1.0
    nan_v, nan_f = np.full(len(surface.vertices), np.nan), np.full(len(faces), np.nan)
    return PictureSurface(role, surface.vertices, surface.faces, False, nan_v, nan_f, np.full(len(faces), -1),
                np.full(len(faces), float(alpha)), np.zeros(len(faces), dtype=np.int64), [role])


def _no_glyphs() -> PictureGlyphs:
    empty = np.empty((0, 3))
    return PictureGlyphs(empty, empty, np.empty(0), np.empty(0, int), np.empty(0, int), [], 3, 0.0)


def surface_face_count(part: PictureSurface, mode: str) -> int:
    """Triangles a part costs in the OBJ scene (a translucent triangle costs three quads, six triangles)."""
    translucent = (part.face_alpha > 0) & (part.face_alpha < 1)
    if mode == "wireframe":
        return int((part.face_alpha >= 1).sum() + 6 * translucent.sum())
    return int((part.face_alpha > 0).sum())


def _obj_faces(picture: Picture, preset: Preset) -> dict:
    """The OBJ scene's transparency mode and face counts before glyphs: wireframe falls back to alpha
    when its quads don't fit the budget."""
    budget = preset.export.polygon_budget
    legend_faces = 2 * (picture.scale.steps + picture.any_excluded + 1)
    mode, reasons = preset.transparency.mode, []
    faces = sum(surface_face_count(p, mode) for p in picture.surfaces)
    if mode == "wireframe" and faces + legend_faces > budget:
        mode = "alpha"
        faces = sum(surface_face_count(p, mode) for p in picture.surfaces)
        reasons.append("transparency quads exceed export.polygon_budget: OBJ uses alpha (d/Tr) instead")
    for part in picture.surfaces:
        if part.faces is None:
            reasons.append(f"{part.role} is a point cloud: not in the OBJ (importers rarely show OBJ points); "
                           "its colours are in the PLY and the GLB")
    fits = faces + legend_faces <= budget
    if not fits:
        reasons.append(f"the surfaces alone need {faces + legend_faces} faces, over export.polygon_budget={budget}")
    return {"transparency": mode, "surface_faces": faces, "legend_faces": legend_faces, "fits": fits,
            "reasons": reasons}


def _glyphs(summary, preset, results, shown_dirs, glyph_scale, picture, face_budget, on_surface=0.0):
    g = preset.glyphs
    info = {"requested_per_direction": g.count, "directions": shown_dirs, "shape": g.shape, "written": 0, "reasons": []}
    if g.count == 0 or not shown_dirs:
        return _no_glyphs(), info
    candidates, lengths = {}, []
    for name in shown_dirs:
        r = results[name]
        length = np.linalg.norm(r.result.closest - r.samples.points, axis=1)
        candidates[name] = np.flatnonzero(r.kept & np.isfinite(length) & (length > on_surface))  # not on it
        lengths.append(length[candidates[name]])
    budget = face_budget
    plan = plan_glyphs(g.count * len(shown_dirs), sum(min(g.count, len(c)) for c in candidates.values()), g.sides,
                       budget)
    share = plan.count / max(sum(min(g.count, len(c)) for c in candidates.values()), 1)
    diagonal = float(np.linalg.norm(np.subtract(*picture.bounds)))
    lengths = np.concatenate(lengths)
    radius = g.radius or auto_radius(diagonal, float(np.median(lengths)) if len(lengths) else diagonal)
    start, end, dist, step, group, groups = [], [], [], [], [], []
    for name in shown_dirs:
        r = results[name]
        take = choose_samples(candidates[name], int(np.floor(min(g.count, len(candidates[name])) * share)),
                              preset.sampling.seed)
        histogram = summary["directions"][name]["histogram"]
        edges = np.asarray(histogram["edges"], dtype=float)
        d = r.result.distance[take]
        index = np.clip(histogram_bins(histogram, d), 0, len(edges) - 2)
        centers = (edges[index] + edges[index + 1]) / 2  # a glyph is coloured like its histogram bin
        if not histogram["signed"]:
            centers = np.copysign(centers, d)  # ... on the side of the surface it is on
        width = len(str(len(edges) - 1))
        names = [f"glyphs_{name}_bin{k:0{width}d}" for k in range(len(edges) - 1)]
        start.append(r.samples.points[take])
        end.append(r.result.closest[take])
        dist.append(d)
        step.append(glyph_scale.step(centers))
        group.append(index + len(groups))
        groups += names
    glyphs = PictureGlyphs(np.vstack(start), np.vstack(end), np.concatenate(dist), np.concatenate(step),
                           np.concatenate(group), groups, plan.sides, radius)
    info.update(written=len(glyphs.start), sides=plan.sides, radius=radius, reasons=plan.reasons,
                faces=glyphs.face_count)
    return glyphs, info


def legend_text(summary: dict, preset: Preset, scale: ColorScale, faces: bool = True) -> LegendText:
    """Title, units (the preset's, else the summary's figures' (``units.figures``), else the inputs' if they say,
    else 'input units') and sign convention."""
    units = preset.legend.units or (summary.get("units") or {}).get("figures")
    if not units:
        inputs = [v for v in summary.get("inputs", {}).values() if isinstance(v, dict)]
        declared = {str(v["units"]) for v in inputs if v.get("units")}
        units = declared.pop() if len(declared) == 1 else "input units"
    notes = ["a face shows the largest deviation measured on it"] if faces else []
    if preset.distance.signed:
        notes.append("+ outside, - inside the other surface")
    if preset.tolerance is not None and scale.kind == "tolerance":
        notes.append(f"grey: within [{preset.tolerance.lower:g}, {preset.tolerance.upper:g}]")
    if preset.transparency.mode != "none" and preset.transparency.by_signed_distance:
        notes.append("inside opaque, outside more transparent")
    if scale.below or scale.above:
        notes.append("values beyond the range in the end colours")
    return LegendText(preset.legend.title, units, "; ".join(notes))


def rgba8(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 colours from (N, 3) float RGB in [0, 1] and (N,) alpha."""
    return np.round(np.column_stack([rgb, alpha]) * 255).astype(np.uint8)


def vertex_rgba(picture: Picture, part: PictureSurface) -> np.ndarray:
    """(V, 4) uint8 per-vertex colour of a part: the step of the vertex's own distance (PLY)."""
    step = picture.scale.step(part.vertex_distance) if part.coloured else np.full(len(part.vertices), -1)
    rgb = picture.step_rgb(step)
    alpha = np.ones(len(part.vertices))
    if not part.coloured and len(part.face_alpha):
        alpha[:] = part.face_alpha[0]
    return rgba8(rgb, alpha)
