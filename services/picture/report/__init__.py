"""The inspection report (``export.formats`` "report"): ``report.html`` and ``report.pdf``.

:mod:`.callouts` chooses the callouts and places their labels, :mod:`.views` renders the three standard
views, :mod:`.sections` plots ``report.sections``, :mod:`.html` writes the document (both renderings),
:mod:`.pdf` lays the print rendering out.
"""

from __future__ import annotations

import datetime
import io
from pathlib import Path

from services.picture.plan import Picture
from services.picture.render import histogram_figure
from services.picture.report.callouts import Callout, reference_point_callouts, worst_callouts
from services.picture.report.html import Content, render_html
from services.picture.report.pdf import pdf_writer_missing, write_pdf
from services.picture.report.sections import section_plots
from services.picture.report.views import render_views
from services.presets import Preset
from services.results import DirectionResult

__all__ = ["Callout", "choose_callouts", "write_report"]

HTML_NAME, PDF_NAME = "report.html", "report.pdf"


def choose_callouts(results: dict[str, DirectionResult], preset: Preset, diagonal: float) -> list[Callout]:
    """The ``report.callouts`` worst deviations (numbered 1..N) and then the named reference points."""
    worst = worst_callouts(results, preset.report.callouts, preset.report.callout_spacing * diagonal)
    return worst + reference_point_callouts(results, list(preset.alignment.reference_points), len(worst) + 1)


def write_report(out_dir: Path, summary: dict, preset: Preset, picture: Picture, callouts: list[Callout],
                 legend_png: Path, glb: bytes | None, title: str, labels: dict[str, str] | None = None,
                 directions: list[str] | None = None, histogram_png: Path | None = None) -> tuple[list[Path], dict]:
    """Write ``report.html`` (with the live 3D view of ``glb``) and ``report.pdf`` (not where WeasyPrint is
    missing: a warning in ``summary`` says so).

    ``histogram_png`` is the histogram export of the same ``directions`` when it was written (the report
    shows that picture rather than drawing it again); otherwise the report draws it.

    Returns
    -------
    paths : the two files
    info : for ``summary["picture"]["report"]``: per view its image size and, per callout shown in it, the
        anchor and the label's box (x0, y0, x1, y1) in that image's pixels; per section the segments cut
    """
    if histogram_png is not None:
        histogram = histogram_png.read_bytes()
    else:
        buffer = io.BytesIO()
        histogram_figure(summary, picture, directions or list(summary.get("directions", {}))).savefig(
            buffer, format="png", dpi=130)
        histogram = buffer.getvalue()
    content = Content(summary=summary, title=title, labels=dict(labels or {}),
                      generated=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                      views=render_views(picture, callouts), legend_png=legend_png.read_bytes(),
                      histogram_png=histogram, callouts=callouts,
                      sections=section_plots(picture, list(preset.report.sections)), glb=glb)
    html_path, pdf_path = out_dir / HTML_NAME, out_dir / PDF_NAME
    html_path.write_text(render_html(content, interactive=True), encoding="utf-8")
    missing = pdf_writer_missing()
    if missing:  # the HTML report stands alone; the summary's warnings say why the PDF is not there
        summary.setdefault("warnings", []).append(missing)
    else:
        write_pdf(pdf_path, render_html(content, interactive=False))
    info = {"views": {v.name: {"size": list(v.size),
                               "labels": [{"number": n, "anchor": list(v.anchors[n]), "box": list(v.boxes[n])}
                                          for n in v.boxes]} for v in content.views},
            "sections": [{"origin": list(sec.origin), "normal": list(sec.normal), "segments": sec.segments}
                         for sec in content.sections]}
    return [html_path] + ([] if missing else [pdf_path]), info
