"""The report's three standard views of the coloured part (front, top, iso), with the callouts drawn in.

Rendered by the preview's software renderer (:func:`services.picture.render.render_view`), so the colours
are the legend's. A callout shows in a view where its sample faces the viewer (its normal has a positive
component towards the camera); the tables list every callout whatever the views show.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

from services.picture.plan import Picture
from services.picture.render import render_view
from services.picture.report.callouts import Callout, place_labels

# Scene -> view coordinates (x right, y up, z towards the viewer), as in a drawing's first-angle views.
FRONT = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # from -y, z up
TOP = np.eye(3)  # from +z, y up


def _iso() -> np.ndarray:
    """Isometric from (1, -1, 1): looking along -(1, -1, 1), z up."""
    towards = np.array([1.0, -1.0, 1.0]) / np.sqrt(3)
    right = np.cross([0.0, 0.0, 1.0], towards)
    right /= np.linalg.norm(right)
    return np.array([right, np.cross(towards, right), towards])


VIEWS = {"front": FRONT, "top": TOP, "iso": _iso()}
MARGIN = 170  # pixels left free around the render for the labels
LABEL_PAD = 5
FONT_PX = 26  # the views are printed about 9 cm wide: 2.5 mm letters
# the silhouette: pixels visibly darker than the white background
BACKGROUND_LEVEL = 245


@dataclass
class View:
    """One rendered view: its PNG, and where each shown callout's anchor and label box are (pixels)."""

    name: str
    png: bytes
    size: tuple[int, int]
    anchors: dict[int, tuple[float, float]]
    boxes: dict[int, tuple[float, float, float, float]]


def render_views(picture: Picture, callouts: list[Callout], size: tuple[int, int] = (720, 540)) -> list[View]:
    """The three standard views, ``size`` each for the render, plus ``MARGIN`` around it for the labels."""
    return [render_one(name, rotation, picture, callouts, size) for name, rotation in VIEWS.items()]


def render_one(name: str, rotation: np.ndarray, picture: Picture, callouts: list[Callout],
               size: tuple[int, int]) -> View:
    image, project = render_view(picture, size, rotation)
    canvas_size = (size[0] + 2 * MARGIN, size[1] + 2 * MARGIN)
    shown = [c for c in callouts if c.normal is None or float(np.dot(c.normal, rotation[2])) > 0]
    font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), FONT_PX)
    anchors = (project(np.array([c.point for c in shown]))[:, :2] + MARGIN if shown else np.empty((0, 2)))
    sizes = np.array([_text_size(font, c.text) for c in shown]).reshape(-1, 2) + 2 * LABEL_PAD
    silhouette = np.full((canvas_size[1], canvas_size[0]), False)
    silhouette[MARGIN:MARGIN + size[1], MARGIN:MARGIN + size[0]] = (np.asarray(image).min(axis=2)
                                                                   < BACKGROUND_LEVEL)
    boxes = place_labels(anchors, sizes, canvas_size, silhouette, gap=18.0)
    height = int(np.ceil(max([canvas_size[1]] + [b[3] for b in boxes])))
    canvas = Image.new("RGB", (canvas_size[0], height), "white")
    canvas.paste(image, (MARGIN, MARGIN))
    draw = ImageDraw.Draw(canvas)
    for callout, (ax, ay), box in zip(shown, anchors, boxes, strict=True):
        _draw_callout(draw, font, callout, (ax, ay), box)
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return View(name, buffer.getvalue(), canvas.size,
                {c.number: (float(a[0]), float(a[1])) for c, a in zip(shown, anchors, strict=True)},
                {c.number: (float(b[0]), float(b[1]), float(b[2]), float(b[3]))
                 for c, b in zip(shown, boxes, strict=True)})


def _text_size(font: ImageFont.FreeTypeFont, text: str) -> tuple[float, float]:
    left, top, right, bottom = font.getbbox(text)
    return (right - left, bottom - top)


def _draw_callout(draw: ImageDraw.ImageDraw, font: ImageFont.FreeTypeFont, callout: Callout,
                  anchor: tuple[float, float], box: tuple[float, float, float, float]) -> None:
    """A leader from the anchor to the box's nearest point, a ring at the anchor, the boxed label."""
    ax, ay = anchor
    nx, ny = min(max(ax, box[0]), box[2]), min(max(ay, box[1]), box[3])
    colour = (150, 0, 0) if callout.kind == "worst" else (0, 60, 160)
    draw.line([(ax, ay), (nx, ny)], fill=colour, width=3)
    draw.ellipse((ax - 7, ay - 7, ax + 7, ay + 7), outline=colour, width=3, fill="white")
    draw.rectangle(box, fill="white", outline=colour, width=3)
    left, top, _, _ = font.getbbox(callout.text)
    draw.text((box[0] + LABEL_PAD - left, box[1] + LABEL_PAD - top), callout.text, fill="black", font=font)
