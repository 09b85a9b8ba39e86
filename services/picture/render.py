"""Pictures without a GPU or display: the histogram (PNG + SVG) and a rendered preview with its legend.

The preview is rendered in software (``raster.py``: depth buffer for opaque faces, translucent ones blended
back to front, supersampled), so it needs neither OpenGL nor a display.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib import font_manager
from matplotlib.figure import Figure
from PIL import Image, ImageDraw, ImageFont

from services.picture.colors import AMBIENT
from services.picture.legend import agg_figure, format_tick
from services.picture.plan import Picture
from services.picture.raster import rasterise

SUPERSAMPLE = 2
# Two surfaces within this share of the scene's diagonal of each other count as lying on each other (an
# actual that approximates the reference): one is drawn wholly over the other there, by role (see
# render_image), instead of each in the specks where its tessellation pokes through the other's (a moire).
COPLANAR = 0.005
# The tolerance stamp's box: green for PASS, red for FAIL (white letters).
STAMP_RGB = {"PASS": (20, 130, 50), "FAIL": (200, 25, 25)}


def write_histograms(stem: Path, summary: dict, picture: Picture, directions: list[str]) -> list[Path]:
    """``stem.png`` and ``stem.svg``: one panel per direction, bars coloured with the surface's scale."""
    fig = histogram_figure(summary, picture, directions)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    fig.savefig(paths[0], dpi=150)
    fig.savefig(paths[1])
    return paths


def histogram_figure(summary: dict, picture: Picture, directions: list[str]) -> Figure:
    """The histogram picture: on the legend's range and ticks (``picture.info["histogram"]``), so a value
    sits at the same place in both; the samples beyond that range are counted in the panel's title."""
    # Bars are samples, not faces: the face-colouring note of the legend does not apply here.
    note = [part for part in picture.text.note.split("; ") if part and not part.startswith("a face")]
    caption = [picture.text.label] + _wrap(note, 72)
    height = 2.8 * len(directions) + 0.6 + 0.17 * (len(caption) - 1)
    fig = agg_figure((7, height))
    axes = fig.subplots(len(directions), 1, squeeze=False)
    # fixed margins in inches (room for tick labels, two title lines, the caption's lines): a layout
    # engine measuring every text would double the time of this picture
    # (the right margin holds half of the last tick's label: the axis ends on a tick, the legend's last)
    fig.subplots_adjust(left=0.8 / 7, right=1 - 0.45 / 7, top=1 - 0.5 / height,
                        bottom=(0.45 + 0.17 * len(caption)) / height, hspace=0.4)
    tol = summary.get("preset", {}).get("tolerance")
    axis_of = picture.info.get("histogram", {})
    for ax, name in zip(axes[:, 0], directions, strict=True):
        d = summary["directions"][name]
        edges = np.asarray(d["histogram"]["edges"], dtype=float)
        counts = np.asarray(d["histogram"]["counts"], dtype=float)
        centers = (edges[:-1] + edges[1:]) / 2
        colours = picture.scale.colors[picture.scale.step(centers)]
        ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color=colours, edgecolor="0.3", lw=0.4)
        axis = axis_of.get(name, {"range": [picture.scale.low, picture.scale.high], "below": 0, "above": 0})
        low, high = axis["range"]
        ax.set_xlim(low, high)
        ticks = np.unique(np.abs(picture.scale.ticks)) if low == 0 and picture.scale.low < 0 else picture.scale.ticks
        slack = 1e-9 * (high - low)
        ticks = ticks[(ticks >= low - slack) & (ticks <= high + slack)]
        ax.set_xticks(ticks, [format_tick(t, picture.scale.ticks) for t in ticks])
        ax.set_ylabel("samples")
        positive = counts[counts > 0]
        if len(positive) and positive.max() > 100 * positive.min():
            ax.set_yscale("log")  # tails (the worst deviations) stay visible beside the peak
            # limits of our own: the autoscaled ones can leave a decade's tick label above the axes
            ax.set_ylim(0.7, positive.max() * 1.6)
            ax.set_ylabel("samples (log)")
        ax.set_title(name.replace("_", " "), fontsize=10, loc="left")
        excluded = {k: v for k, v in d.get("excluded", {}).items() if v}
        text = (f"n = {d['count']:,}   mean {d['mean']:.4g}   rms {d['rms']:.4g}   max {d['max']:.4g}"
                if d["count"] else "n = 0")
        second = []
        if excluded:
            second.append("excluded: " + ", ".join(f"{k} {v:,}" for k, v in excluded.items()))
        if axis["below"] or axis["above"]:
            second.append(f"beyond the range: {axis['below']:,} below, {axis['above']:,} above")
        if second:
            text += "\n" + "   ".join(second)
        ax.set_title(text, fontsize=7.5, loc="right")
        if tol:
            ax.axvspan(tol["lower"], tol["upper"], color="0.5", alpha=0.12, lw=0,
                       label=f"tolerance band [{tol['lower']:g}, {tol['upper']:g}]")
            ax.legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("\n".join(caption))
    return fig


def _wrap(parts: list[str], width: int) -> list[str]:
    """Notes joined by "; " into lines of at most ``width`` characters (a note longer than that alone)."""
    lines: list[str] = []
    for part in parts:
        if lines and len(lines[-1]) + 2 + len(part) <= width:
            lines[-1] += "; " + part
        else:
            lines.append(part)
    return lines


def _three_quarter(points: np.ndarray) -> np.ndarray:
    """A 3/4 view: rotate 35 degrees about y, then 20 degrees about x (y up, looking down -z)."""
    a, b = np.radians(-35), np.radians(20)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return points @ (rx @ ry).T


def render_image(picture: Picture, size: tuple[int, int] = (1000, 800)) -> Image.Image:
    """The coloured scene (surfaces and glyphs) shaded, on white, as an RGB image (the 3/4 view)."""
    return render_view(picture, size)[0]


def render_view(picture: Picture, size: tuple[int, int] = (1000, 800), rotation: np.ndarray | None = None
                ) -> tuple[Image.Image, Callable[[np.ndarray], np.ndarray]]:
    """The scene seen along ``rotation`` and the map from scene points to the image's pixels.

    Parameters
    ----------
    rotation : (3, 3) float, optional
        Scene coordinates to view coordinates (x right, y up, z towards the viewer); default the 3/4 view.

    Returns
    -------
    image : RGB image of ``size``
    project : callable, (N, 3) scene points -> (N, 3) (x right, y down in pixels of the image, depth with
        larger nearer)
    """
    def _view(points: np.ndarray) -> np.ndarray:
        return points @ rotation.T if rotation is not None else _three_quarter(points)

    triangles: list[np.ndarray] = []
    colours: list[np.ndarray] = []
    surface: list[np.ndarray] = []
    offset_sign: list[np.ndarray] = []
    for part in picture.surfaces:
        if part.faces is None or not len(part.faces):
            continue
        step = part.face_step
        rgb = picture.step_rgb(step)
        triangles.append(_view(part.vertices)[part.faces])  # turned per vertex, not per corner (6x fewer)
        colours.append(np.column_stack([rgb, part.face_alpha]))
        surface.append(np.full(len(part.faces), len(surface)))
        # within COPLANAR of another surface: the actual's opaque faces over the reference's, a translucent
        # coloured face (the symmetric scenario's outer surface) over opaque ones, a translucent context
        # surface under them (the colours then read exactly as the legend's)
        opaque = part.face_alpha >= 1.0
        over = np.where(opaque, part.role == "actual", part.coloured)
        offset_sign.append(np.where(over, -1.0, 1.0))
    if len(picture.glyphs.start):
        vertices, faces = picture.glyphs.mesh()
        per = len(faces) // len(picture.glyphs.start)
        triangles.append(_view(vertices)[faces])
        colours.append(np.column_stack([np.repeat(picture.glyph_scale.colors[picture.glyphs.step], per, axis=0),
                                        np.ones(len(faces))]))
        surface.append(np.full(len(faces), len(surface)))
        offset_sign.append(np.zeros(len(faces)))  # glyphs: a plain depth test
    clouds = [p for p in picture.surfaces if p.faces is None]
    if not triangles and not clouds:
        return Image.new("RGB", size, "white"), lambda points: np.zeros((len(points), 3))
    tri = np.concatenate(triangles) if triangles else np.empty((0, 3, 3))
    rgba = np.concatenate(colours) if colours else np.empty((0, 4))
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    shade = AMBIENT + (1 - AMBIENT) * np.abs(normal @ light)  # two-sided: open scans show their back faces
    rgba[:, :3] = np.clip(rgba[:, :3] * shade[:, None], 0, 1)
    # two parallel surfaces a distance t apart differ by t / |n_z| in depth (clamped at grazing angles)
    diagonal = float(np.linalg.norm(np.ptp(tri.reshape(-1, 3), axis=0))) if len(tri) else 0.0
    depth_offset = COPLANAR * diagonal / np.maximum(np.abs(normal[:, 2]), 0.2)
    if offset_sign:
        depth_offset *= np.concatenate(offset_sign)
    # a point cloud's points are drawn as dots
    dots = np.concatenate([_view(p.vertices) for p in clouds]) if clouds else np.empty((0, 3))
    dot_rgb = (np.concatenate([picture.step_rgb(picture.scale.step(p.vertex_distance)) for p in clouds])
               if clouds else np.empty((0, 3)))
    w, h = size[0] * SUPERSAMPLE, size[1] * SUPERSAMPLE
    xy = np.concatenate([tri[..., :2].reshape(-1, 2), dots[:, :2]])
    low, high = xy.min(axis=0), xy.max(axis=0)
    scale = 0.9 * min(w / max(high[0] - low[0], 1e-300), h / max(high[1] - low[1], 1e-300))
    centre = (low + high) / 2

    def to_pixels(points):  # x right, y down; the view's z (larger = nearer) is the depth
        return np.concatenate([(points[..., :2] - centre) * scale * np.array([1, -1]) + np.array([w / 2, h / 2]),
                               points[..., 2:]], axis=-1)

    pixels = rasterise(to_pixels(tri), rgba, (w, h), dots=to_pixels(dots), dot_rgb=dot_rgb,
                       dot_radius=1.5 * SUPERSAMPLE, surface=np.concatenate(surface) if surface else None,
                       depth_offset=depth_offset)

    def project(points: np.ndarray) -> np.ndarray:
        scene = np.asarray(points, dtype=float).reshape(-1, 3)
        return to_pixels(_view(scene)) / np.array([SUPERSAMPLE, SUPERSAMPLE, 1])

    return Image.fromarray(pixels).resize(size, Image.Resampling.LANCZOS), project


def write_preview(path: Path, picture: Picture, title: str, legend_png: Path, verdict: dict | None = None) -> None:
    """The render with the legend beside it (``legend_png`` pasted as it is, so it keeps the scale's exact
    colours) and a title line; headless. With a tolerance ``verdict`` (the summary's), a PASS/FAIL stamp
    and the band it was judged by stand in the top right corner."""
    render = render_image(picture)
    legend = Image.open(legend_png).convert("RGB")
    top, gap = (64 if verdict else 40), 10
    canvas = Image.new("RGB", (render.width + gap + legend.width + gap, top + max(render.height, legend.height)),
                       "white")
    canvas.paste(render, (0, top))
    canvas.paste(legend, (render.width + gap, top + max(render.height - legend.height, 0) // 2))
    font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 18)  # matplotlib ships it
    draw = ImageDraw.Draw(canvas)
    draw.text((12, 10), title, fill="black", font=font)
    if verdict:
        _stamp(draw, canvas.width - 12, verdict)
    canvas.save(path)


def verdict_text(verdict: dict) -> tuple[str, list[str]]:
    """The stamp's word (PASS / FAIL) and the lines beside it: the band, and the share in it."""
    lines = [f"band [{verdict['lower']:g}, {verdict['upper']:g}]"]
    share = verdict.get("share_in_tolerance")
    if share is None:
        lines.append(verdict.get("reason", "no sample counted"))
    else:  # rounded down: a FAIL never reads as 100%
        lines.append(f"{np.floor(1000 * share) / 10:g}% in band, {100 * verdict['min_share']:g}% needed")
    return ("PASS" if verdict["pass"] else "FAIL"), lines


def _stamp(draw: ImageDraw.ImageDraw, right: int, verdict: dict) -> None:
    """PASS (green) or FAIL (red) in a box ending at x = ``right``, and the band and share beside it."""
    bold = ImageFont.truetype(font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans",
                                                                                weight="bold")), 30)
    small = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 15)
    word, lines = verdict_text(verdict)
    box = draw.textbbox((0, 0), word, font=bold)
    width, height, pad = box[2] - box[0], box[3] - box[1], 8
    x0, y0 = right - width - 2 * pad, 8
    draw.rectangle((x0, y0, right, y0 + height + 2 * pad), fill=STAMP_RGB[word])
    draw.text((x0 + pad - box[0], y0 + pad - box[1]), word, fill="white", font=bold)
    draw.multiline_text((x0 - 12, y0 + 2), "\n".join(lines), fill="black", font=small, anchor="ra", align="right")
