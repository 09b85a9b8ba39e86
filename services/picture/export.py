"""The exports hook: every artifact the preset asks for, written next to ``summary.json``.

Every colour-coded artifact ships with ``legend.png``: it is written first, whenever any export is, and
the OBJ, GLB and preview carry the legend inside themselves as well.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.media import content_type
from services.picture.glb import write_glb
from services.picture.legend import LegendGeometry, legend_quads, write_caption_texture, write_legend_png
from services.picture.obj import write_obj
from services.picture.plan import Picture, plan_picture
from services.picture.ply import write_ply
from services.picture.render import write_histograms, write_preview
from services.picture.report import HTML_NAME, PDF_NAME, choose_callouts, write_report
from services.presets import Preset
from services.results import ROLE_DIRECTION, DirectionResult
from services.surface.load import Surface

LEGEND, CAPTIONS = "legend.png", "legend_captions.png"


def write_exports(out_dir: str | Path, summary: dict, preset: Preset, reference: Surface, actual: Surface,
                  results: dict[str, DirectionResult], vertex_distances: Callable[[str], np.ndarray],
                  on_artifact: Callable[[Path], None] | None = None, labels: dict[str, str] | None = None
                  ) -> list[dict]:
    """Write the formats in ``preset.export.formats``; record what was written in ``summary["picture"]``.

    ``on_artifact`` is called with each file as soon as it is complete (the job service uploads it then).
    ``labels`` (a job's) head the report. The callouts (``report.callouts``) go into the GLB and the report
    and are listed in ``summary["picture"]["callouts"]``.

    Returns
    -------
    list of {name, size, content_type}, one per file written
    """
    out_dir = Path(out_dir)
    formats = list(dict.fromkeys(preset.export.formats))
    if not formats:
        return []
    picture = plan_picture(summary, preset, reference, actual, results, vertex_distances)
    written: list[Path] = []
    done = on_artifact or (lambda path: None)

    def wrote(*paths: Path) -> None:
        written.extend(paths)
        for path in paths:
            done(path)

    write_legend_png(out_dir / LEGEND, picture.scale, picture.text,
                     (picture.single, picture.single_label) if picture.single_label else None)
    wrote(out_dir / LEGEND)
    legend = legend_quads(picture.scale, picture.bounds, with_swatch=picture.any_excluded)
    if "obj" in formats or "glb" in formats:
        write_caption_texture(out_dir / CAPTIONS, picture.scale, picture.text,
                              "excluded" if picture.any_excluded else None)
        wrote(out_dir / CAPTIONS)
    info = picture.info
    callouts = (choose_callouts(results, preset, float(summary["scale"]["diagonal"]))
                if {"glb", "report"} & set(formats) else [])
    if "obj" in formats:
        if info["obj"]["fits"]:
            info["obj"].update(write_obj(out_dir, picture, legend, CAPTIONS, info["obj"]["transparency"]))
            wrote(out_dir / "scene.obj", out_dir / "scene.mtl")
        else:
            info["obj"]["skipped"] = True
            summary.setdefault("warnings", []).append("OBJ not written: " + "; ".join(info["obj"]["reasons"]))
    if "ply" in formats:
        info["ply"] = {}
        for part in picture.surfaces:
            if part.coloured:
                info["ply"][part.role] = write_ply(out_dir / f"{part.role}.ply", picture, part, LEGEND)
                wrote(out_dir / f"{part.role}.ply")
    if "glb" in formats:
        info["glb"] = write_glb(out_dir / "scene.glb", picture, legend, out_dir / CAPTIONS, LEGEND, callouts)
        wrote(out_dir / "scene.glb")
    if "png" in formats:
        write_preview(out_dir / "preview.png", picture, _title(summary, preset), out_dir / LEGEND,
                      summary.get("verdict"))
        wrote(out_dir / "preview.png")
    if "histogram" in formats:
        wrote(*write_histograms(out_dir / "histogram", summary, picture, info["glyphs"]["directions"]
                                or list(results)))
    if "report" in formats:
        paths, info["report"] = _report(out_dir, summary, preset, picture, legend, callouts, labels,
                                        info["glyphs"]["directions"] or list(results))
        wrote(*paths)
    if callouts:
        info["callouts"] = [c.as_dict() for c in callouts]
    if info["glyphs"]["written"] < info["glyphs"]["requested_per_direction"] * len(info["glyphs"]["directions"]):
        summary.setdefault("warnings", []).append("fewer glyphs than asked: " + "; ".join(info["glyphs"]["reasons"]))
    info["legend"] = LEGEND
    summary["picture"] = info
    return [{"name": p.name, "size": p.stat().st_size, "content_type": content_type(p.name)} for p in written]


def export_names(preset: Preset, directions: list[str]) -> list[str]:
    """The files :func:`write_exports` is expected to write for ``preset`` and the measured ``directions``,
    sorted: what a job lists as still to come while it draws them. The written list can be shorter (an OBJ
    over its budget, a PDF without its writer: the summary's warnings say why), never longer."""
    formats = set(preset.export.formats)
    if not formats:
        return []
    names = {LEGEND}
    if {"obj", "glb"} & formats:
        names.add(CAPTIONS)
    if "obj" in formats:
        names |= {"scene.obj", "scene.mtl"}
    if "ply" in formats:
        roles = ["actual"] + (["reference"] if preset.scenario == "symmetric" else [])
        names |= {f"{role}.ply" for role in roles if ROLE_DIRECTION[role] in directions}
    if "glb" in formats:
        names.add("scene.glb")
    if "png" in formats:
        names.add("preview.png")
    if "histogram" in formats:
        names |= {"histogram.png", "histogram.svg"}
    if "report" in formats:
        names |= {HTML_NAME, PDF_NAME}
    return sorted(names)


def _report(out_dir: Path, summary: dict, preset: Preset, picture: Picture, legend: LegendGeometry,
            callouts: list, labels: dict[str, str] | None, directions: list[str]) -> tuple[list[Path], dict]:
    """report.html and report.pdf; the HTML's 3D view is scene.glb (written here apart when not exported)."""
    glb_path = out_dir / "scene.glb"
    if glb_path.is_file() and "glb" in preset.export.formats:
        glb = glb_path.read_bytes()
    else:
        with tempfile.TemporaryDirectory() as tmp:
            captions = Path(tmp, CAPTIONS)
            write_caption_texture(captions, picture.scale, picture.text, "excluded" if picture.any_excluded else None)
            write_glb(Path(tmp, "scene.glb"), picture, legend, captions, LEGEND, callouts)
            glb = Path(tmp, "scene.glb").read_bytes()
    histogram = out_dir / "histogram.png" if "histogram" in preset.export.formats else None
    return write_report(out_dir, summary, preset, picture, callouts, out_dir / LEGEND, glb, _title(summary, preset),
                        labels, directions, histogram)


def _title(summary: dict, preset: Preset) -> str:
    inputs = summary.get("inputs", {})
    # "name": the file as its user knows it (a service job's uploaded name), else the file read
    names = [inputs.get(r, {}).get("name") or Path(str(inputs.get(r, {}).get("path", r))).name
             for r in ("reference", "actual")]
    return f"{names[1]} against {names[0]}  ·  preset {preset.name}"
