"""The report as one HTML document: every picture inside it as a data: URI, nothing fetched.

Two renderings of the same content: ``interactive`` (``report.html``) adds the live 3D view, the vendored
``@google/model-viewer`` inlined as a module script and the GLB as a data: URI, its callouts as hotspots;
the print rendering (the PDF's source) has the three rendered views only, since WeasyPrint runs no script.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from html import escape
from pathlib import Path

from services.picture.report.callouts import Callout, format_value
from services.picture.report.sections import Section
from services.picture.report.views import View

VIEWER = Path(__file__).resolve().parents[2] / "web" / "static" / "vendor" / "model-viewer.min.js"
SET_FUNCTIONS = (("d1", "min"), ("d2", "p50"), ("d3", "p75"), ("d4", "p90"), ("d5", "max"), ("d6", "mean"))
# A4 portrait for print; the screen rendering is the same page, centred
CSS = """
table.sign-off td { height: 9mm; } table.sign-off td:first-child { width: 45%; }
@page { size: A4; margin: 14mm 12mm 16mm 12mm;
        @bottom-left { content: string(title); font: 8pt sans-serif; color: #555; }
        @bottom-right { content: "page " counter(page) " of " counter(pages); font: 8pt sans-serif; color: #555; } }
body { font: 9.5pt/1.35 "DejaVu Sans", sans-serif; color: #111; max-width: 190mm; margin: 0 auto; }
h1 { font-size: 17pt; margin: 0 0 2mm 0; } h2 { font-size: 12pt; margin: 5mm 0 2mm 0; border-bottom: 1px solid #999; }
h3 { font-size: 10pt; margin: 3mm 0 1mm 0; }
p.title { string-set: title content(); font-size: 11pt; margin: 0 0 2mm 0; }
table { border-collapse: collapse; width: 100%; margin: 1mm 0 2mm 0; font-size: 8pt; }
td, th { border: 1px solid #bbb; padding: 1px 4px; text-align: left; vertical-align: top; }
th { background: #eee; } table.numbers td { font-variant-numeric: tabular-nums; }
table.meta td:first-child { width: 28mm; font-weight: bold; } code { font-size: 7pt; word-break: break-all; }
pre { margin: 0; font-size: 7.5pt; }
.stamp { display: inline-block; font-size: 20pt; font-weight: bold; color: white; padding: 1mm 4mm; }
.stamp.pass { background: #148232; } .stamp.fail { background: #c81919; } .stamp.indeterminate { background: #b07800; }
.verdict ul { display: inline-block; vertical-align: middle; margin: 0 0 0 4mm; }
.grid { display: flex; flex-wrap: wrap; gap: 2mm; }
figure { margin: 0; width: 49%; break-inside: avoid; } figure img { width: 100%; }
figure.legend { width: 30%; } figcaption { text-align: center; font-size: 8pt; }
.histogram img { width: 80%; } .sections figure { width: 80%; }
section { break-inside: auto; } h2 { break-after: avoid; }
model-viewer { width: 100%; height: 520px; background: #fafafa; border: 1px solid #ccc; }
.hotspot { background: white; border: 2px solid #960000; border-radius: 3px; padding: 1px 4px; font-size: 12px;
           white-space: nowrap; transform: translate(8px, calc(-50% + var(--shift, 0px))); }
.hotspot.reference_point { border-color: #003ca0; } .hotspot:not([data-visible]) { opacity: 0.25; }
.note { font-size: 8pt; color: #555; }
"""


@dataclass
class Content:
    """Everything the report shows, gathered once for both renderings."""

    summary: dict
    title: str
    labels: dict[str, str]
    generated: str
    views: list[View]
    legend_png: bytes
    histogram_png: bytes
    callouts: list[Callout]
    sections: list[Section] = field(default_factory=list)
    glb: bytes | None = None


def data_uri(blob: bytes, media: str) -> str:
    return f"data:{media};base64,{base64.b64encode(blob).decode('ascii')}"


def render_html(content: Content, interactive: bool) -> str:
    """The whole document as a string."""
    s = content.summary
    parts = [_header(content), _verdict(s)]
    if interactive and content.glb is not None:
        parts.append(_viewer(content))
    parts += [_callout_table(content.callouts), _views(content), _histogram(content), _statistics(s)]
    if s.get("regions"):
        parts.append(_regions(s["regions"]))
    alignment = s.get("alignment") or {}
    if alignment.get("mode", "none") != "none":
        parts.append(_alignment(alignment))
    if content.sections:
        parts.append(_sections(content.sections))
    parts.append(_sign_off())
    viewer = interactive and content.glb is not None
    script = _viewer_script() if viewer else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{escape(content.title)}</title><style>{CSS}</style>{script}</head>"
            f"<body>{''.join(parts)}{DECLUTTER if viewer else ''}</body></html>\n")


def _table(rows: list[list[str]], head: list[str] | None = None, cls: str = "") -> str:
    """Cells are HTML already (escape text before)."""
    out = [f'<table class="{cls}">' if cls else "<table>"]
    if head:
        out.append("<thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead>")
    out.append("<tbody>" + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
               + "</tbody></table>")
    return "".join(out)


def _number(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    return escape(str(value))


def _header(content: Content) -> str:
    s = content.summary
    labels = content.labels or {}
    label_text = ", ".join(f"{k} = {v}" for k, v in labels.items()) or "none"
    rows = [["part labels", escape(label_text)], ["preset", escape(s.get("preset", {}).get("name", ""))],
            ["scenario", escape(str(s.get("scenario", "")))], ["generated", escape(content.generated)],
            ["software", escape(", ".join(f"{k} {v}" for k, v in (s.get("versions") or {}).items()))]]
    if s.get("warnings"):  # what the run itself said about its inputs and outputs belongs on the signed page
        rows.append(["warnings", "<br>".join(escape(str(w)) for w in s["warnings"])])
    inputs = [[escape(role), escape(str(d.get("name") or Path(str(d.get("path", ""))).name)),
               f'<code>{escape(str(d.get("sha256", "")))}</code>', escape(str(d.get("format", ""))),
               _number(d.get("faces") or d.get("vertices"))]
              for role, d in (s.get("inputs") or {}).items()]
    return (f'<header><h1>Inspection report</h1><p class="title">{escape(content.title)}</p>'
            + _table(rows, cls="meta")
            + _table(inputs, ["input", "name", "sha256", "format", "faces / points"], cls="inputs")
            + "</header>")


def _verdict(s: dict) -> str:
    verdict = s.get("verdict")
    bounds = [[escape(name.replace("_", " ")), _number(d.get("max")),
               _number((d.get("bounds") or {}).get("max", {}).get("lower")),
               _number((d.get("bounds") or {}).get("max", {}).get("upper")),
               _number((d.get("bounds") or {}).get("certified"))]
              for name, d in (s.get("directions") or {}).items()]
    table = _table(bounds, ["direction", "max sampled", "bounds.max lower", "bounds.max upper", "certified"])
    if not verdict:
        return f'<section class="verdict"><h2>Verdict</h2><p>No tolerance band set: no verdict.</p>{table}</section>'
    outcome = str(verdict.get("outcome") or ("pass" if verdict.get("pass") else "fail"))
    share = verdict.get("share_in_tolerance")
    interval = verdict.get("share_interval") or {}
    lines = [f"band [{verdict['lower']:g}, {verdict['upper']:g}], at least {100 * verdict['min_share']:g}% of the "
             "samples in it",
             "share in band: " + ("–" if share is None else f"{100 * share:.3f}%")
             + (f" (interval {100 * interval['lower']:.3f}% to {100 * interval['upper']:.3f}% at "
                f"{100 * interval['confidence']:g}%)" if interval.get("lower") is not None else ""),
             f"basis: {verdict.get('basis', 'samples')}; worst deviation {_number(verdict.get('worst_deviation'))}"]
    return (f'<section class="verdict"><h2>Verdict</h2><div class="stamp {escape(outcome)}">{escape(outcome.upper())}'
            f'</div><ul>{"".join(f"<li>{escape(x)}</li>" for x in lines)}</ul>{table}</section>')


# The 3D view's labels kept apart as the camera turns: in callout order (the worst keeps its place), a label
# overlapping one placed before it moves down below that one, as often as it takes.
DECLUTTER = """<script>
(() => {
  const viewer = document.querySelector("model-viewer");
  const overlap = (a, b) => a.l < b.r && b.l < a.r && a.t < b.b && b.t < a.b;
  function declutter() {
    const spots = [...viewer.querySelectorAll(".hotspot")];
    spots.forEach(s => s.style.setProperty("--shift", "0px"));
    const rects = spots.map(s => s.getBoundingClientRect());
    const placed = [];
    spots.forEach((s, i) => {
      const r = rects[i];
      let shift = 0;
      for (let k = 0; k < placed.length + 1; k++) {
        const box = {l: r.left, r: r.right, t: r.top + shift, b: r.bottom + shift};
        const hit = placed.find(p => overlap(box, p));
        if (!hit) break;
        shift = hit.b - r.top + 2;
      }
      s.style.setProperty("--shift", shift + "px");
      placed.push({l: r.left, r: r.right, t: r.top + shift, b: r.bottom + shift});
    });
  }
  // model-viewer moves the hotspots in its own frame callback, which may run after ours: once the camera has
  // come to rest, place the labels again from their final positions
  let settle = 0;
  const soon = () => {
    requestAnimationFrame(declutter);
    clearTimeout(settle);
    settle = setTimeout(() => requestAnimationFrame(declutter), 150);
  };
  for (const event of ["load", "camera-change"]) viewer.addEventListener(event, soon);
  window.addEventListener("resize", soon);
})();
</script>"""


def _viewer(content: Content) -> str:
    hotspots = "".join(
        f'<button class="hotspot {c.kind}" slot="hotspot-{c.number}" data-position="{_xyz(c.point)}" '
        + (f'data-normal="{_xyz(c.normal)}" ' if c.normal is not None else "")
        + f'data-visibility-attribute="visible">{escape(c.text)}</button>'
        for c in content.callouts)
    return ('<section class="viewer"><h2>3D view</h2>'
            f'<model-viewer id="viewer" src="{data_uri(content.glb or b"", "model/gltf-binary")}" camera-controls '
            f'interaction-prompt="none" shadow-intensity="0" exposure="1" alt="{escape(content.title)}">'
            f"{hotspots}</model-viewer>"
            '<p class="note">Drag to orbit, scroll to zoom, double-click to reset; labels: the callouts.</p></section>')


def _xyz(v) -> str:
    return " ".join(f"{x:.9g}m" for x in v)


def _viewer_script() -> str:
    code = VIEWER.read_text(encoding="utf-8")
    if "</script" in code.lower() or "<script" in code.lower():  # would end or nest the inline element
        return f'<script type="module" src="{data_uri(code.encode(), "text/javascript")}"></script>'
    return f'<script type="module">{code}</script>'


def _views(content: Content) -> str:
    figures = "".join(f'<figure><img src="{data_uri(v.png, "image/png")}" alt="{escape(v.name)} view">'
                      f"<figcaption>{escape(v.name)}</figcaption></figure>" for v in content.views)
    legend = f'<figure class="legend"><img src="{data_uri(content.legend_png, "image/png")}" alt="legend"></figure>'
    seen = {n for v in content.views for n in v.boxes}
    unseen = [str(c.number) for c in content.callouts if c.number not in seen]
    note = (f'<p class="note">Callouts facing away from all three views (see the table): {", ".join(unseen)}.</p>'
            if unseen else "")
    return (f'<section class="views"><h2>Standard views</h2><div class="grid">{figures}{legend}</div>{note}'
            "</section>")


def _callout_table(callouts: list[Callout]) -> str:
    if not callouts:
        return ""
    rows = [[str(c.number), escape(c.name), escape(c.direction.replace("_", " ")),
             f"<b>{escape(format_value(c.value))}</b>", escape(", ".join(f"{x:.4f}" for x in c.point)),
             _number(c.offset) if c.kind == "reference_point" else ""] for c in callouts]
    return ('<section class="callouts"><h2>Callouts</h2>'
            + _table(rows, ["#", "what", "direction", "value", "position (x, y, z)", "point to sample"])
            + "</section>")


def _histogram(content: Content) -> str:
    return (f'<section class="histogram"><h2>Histogram</h2><img src="{data_uri(content.histogram_png, "image/png")}"'
            ' alt="histogram"></section>')


def _statistics(s: dict) -> str:
    head = ["direction", "n"] + [f"{d} ({k})" for d, k in SET_FUNCTIONS] + ["RMS", "std"]
    rows = [[escape(name.replace("_", " ")), _number(d.get("count"))] + [_number(d.get(k)) for _, k in SET_FUNCTIONS]
            + [_number(d.get("rms")), _number(d.get("std"))] for name, d in (s.get("directions") or {}).items()]
    symmetric = s.get("symmetric")
    if symmetric:
        rows.append(["both (D1..D6)", ""] + [_number(symmetric.get(k)) for _, k in SET_FUNCTIONS] + ["", ""])
    signed_rows = [[escape(name.replace("_", " "))] + [_number(d["signed"].get(k)) for k in
                                                      ("min", "max", "mean", "rms")]
                   + [f"{100 * d['signed'][k]:.2f}%" for k in ("inside", "on_surface", "outside")]
                   for name, d in (s.get("directions") or {}).items() if d.get("signed")]
    excluded = [[escape(name.replace("_", " ")), escape(", ".join(f"{k} {v:,}" for k, v in
                                                                 (d.get("excluded") or {}).items()) or "none")]
                for name, d in (s.get("directions") or {}).items()]
    out = '<section class="statistics"><h2>Statistics</h2>' + _table(rows, head, cls="numbers")
    if signed_rows:
        out += "<h3>Signed</h3>" + _table(signed_rows, ["direction", "min", "max", "mean", "RMS", "inside",
                                                        "on surface", "outside"], cls="numbers")
    return out + "<h3>Excluded samples</h3>" + _table(excluded, ["direction", "excluded"]) + "</section>"


def _cell(value) -> str:
    if isinstance(value, dict | list):
        return f"<code>{escape(json.dumps(value, allow_nan=False)[:200])}</code>"
    return _number(value)


REGION_COLUMNS = ("area", "count", "min", "mean", "max", "rms", "share_in_tolerance")


def _regions(regions: list[dict]) -> str:
    """The summary's ``regions`` (``services.regions.region_statistics``): one row per region of the reference."""
    with_verdict = any("verdict" in r for r in regions)
    head = ["region", *(k.replace("_", " ") for k in REGION_COLUMNS)] + (["verdict"] if with_verdict else [])
    rows = []
    for r in regions:
        row = [escape(str(r.get("name", "")))] + [_cell(r.get(k)) for k in REGION_COLUMNS]
        if with_verdict:
            row.append(escape(str((r.get("verdict") or {}).get("outcome", ""))))
        rows.append(row)
    return '<section class="regions"><h2>Regions</h2>' + _table(rows, head, cls="numbers") + "</section>"


def _sign_off() -> str:
    """Blank lines for the person who signs the report off (the PDF is printed and signed by hand)."""
    rows = [[escape(what), ""] for what in ("Inspected by", "Date", "Disposition (accept / reject / rework)",
                                            "Signature")]
    return '<section class="sign-off"><h2>Sign-off</h2>' + _table(rows, cls="sign-off") + "</section>"


def _alignment(a: dict) -> str:
    rows = [[escape(k.replace("_", " ")), _cell(a[k])] for k in
            ("mode", "rotation_deg", "angle_deg", "translation", "centre", "rms", "iterations", "converged", "inliers")
            if k in a]
    matrix = a.get("transform")
    if matrix:
        rows.append(["transform", "<pre>" + escape("\n".join("  ".join(f"{x:+.9f}" for x in row) for row in matrix))
                     + "</pre>"])
    return '<section class="alignment"><h2>Alignment pose</h2>' + _table(rows, cls="meta") + "</section>"


def _sections(sections: list[Section]) -> str:
    figures = "".join(f'<figure><img src="{data_uri(sec.png, "image/png")}" alt="section"></figure>'
                      for sec in sections)
    return f'<section class="sections"><h2>Sections</h2>{figures}</section>'
