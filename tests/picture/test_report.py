"""The inspection report (export format "report"): a job of the service writes report.html and report.pdf.

One job (fandisk against its 20% simplification, the ``tolerance`` preset, a part label, two section
planes) runs through ``services.jobs.run_job`` on a file store; the tests read its stored artifacts back:
the PDF's text (pypdf), the callouts against the per-sample arrays, the label boxes, the GLB's callout
nodes (trimesh's reader), and the HTML in Debian's Chromium with every network request refused.
"""

from __future__ import annotations

import io
import itertools
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from services import jobs
from services.jobs.kinds import artifact_kind
from services.jobs.storage import FileStorage
from services.picture.report.callouts import format_value, overlaps, place_labels
from services.presets import PresetError, builtin_names, json_schema, resolve

PART = "FL-100 rev C"
CHROMIUM = "/usr/bin/chromium"
RECTS = ("[...document.querySelectorAll('model-viewer .hotspot')].map(h => { const r = h.getBoundingClientRect(); "
         "return [r.left, r.top, r.right, r.bottom]; })")


def settled_rects(page, quiet_ms: int = 400, within_ms: int = 30_000) -> list:
    """The labels' boxes once the camera has come to rest: two reads ``quiet_ms`` apart that agree."""
    before = page.evaluate(RECTS)
    for _ in range(within_ms // quiet_ms):
        page.wait_for_timeout(quiet_ms)
        now = page.evaluate(RECTS)
        if now == before:
            return now
        before = now
    raise AssertionError(f"the 3D view's labels still moved after {within_ms} ms")


@pytest.fixture(scope="module")
def job_run(meshes_dir, tmp_path_factory) -> dict:
    """The job's manifest and its artifacts fetched from the store into a folder."""
    root = tmp_path_factory.mktemp("report-job")
    centre = trimesh.load(meshes_dir / "fandisk.obj").bounds.mean(axis=0).tolist()  # the planes cut the part
    store = FileStorage(root / "store")
    for name in ("fandisk.obj", "fandisk-20pct.obj"):
        store.put_file(f"tenant-a/meshes/{name}", meshes_dir / name)
    job = {"id": f"j{time.monotonic_ns()}", "tenant": "tenant-a", "created_at": jobs.now(),
           "spec": {"reference": "tenant-a/meshes/fandisk.obj", "actual": "tenant-a/meshes/fandisk-20pct.obj",
                    "preset": "tolerance", "labels": {"part": PART, "serial": "S-0042"},
                    "overrides": {"sampling": {"count": 20000}, "tolerance": {"lower": -0.002, "upper": 0.002},
                                  "report": {"callouts": 6, "sections": [
                                      {"origin": centre, "normal": [0.0, 0.0, 1.0]},
                                      {"origin": centre, "normal": [1.0, 0.0, 0.0]}]}}}}
    manifest = jobs.run_job(job, store)
    out = root / "out"
    out.mkdir()
    for artifact in manifest["artifacts"]:
        store.get_file(jobs.artifact_key("tenant-a", job["id"], artifact["name"]), out / artifact["name"])
    assert manifest["exports"] == "stored" and manifest["exports_pending"] == []
    # a job's summary is stored before its exports are drawn: what they drew is the manifest's "picture"
    return {"manifest": manifest, "out": out, "summary": dict(manifest["summary"], picture=manifest["picture"])}


def test_the_job_stores_both_reports_as_artifacts(job_run):
    artifacts = {a["name"]: a for a in job_run["manifest"]["artifacts"]}
    assert artifacts["report.html"]["content_type"] == "text/html"
    assert artifacts["report.pdf"]["content_type"] == "application/pdf"
    assert (job_run["out"] / "report.pdf").read_bytes().startswith(b"%PDF-")
    # kept as records (the summary's lifetime), not as exports: the signed-off document outlives the 3D files
    assert artifact_kind("report.pdf") == artifact_kind("report.html") == "records"
    html = (job_run["out"] / "report.html").read_text()
    assert "<model-viewer" in html and 'src="data:model/gltf-binary;base64,' in html
    # nothing is fetched: no http(s) reference in any src/href (the viewer's own code names URLs in strings)
    assert " src=\"http" not in html and " href=\"http" not in html


def test_report_is_on_in_the_tolerance_presets_and_selectable():
    for name in ("tolerance", "scan-to-cad"):
        assert "report" in resolve(name).export.formats
    assert "report" not in resolve("asymmetric").export.formats
    assert resolve("asymmetric", {"export": {"formats": ["report"]}}).export.formats == ["report"]
    assert set(builtin_names()) >= {"tolerance", "scan-to-cad"}


def test_the_report_section_refuses_unknown_keys_and_bad_planes():
    with pytest.raises(PresetError, match="report.colour: unknown key"):
        resolve("tolerance", {"report": {"colour": 1}})
    with pytest.raises(PresetError, match="report.sections.0.normal"):
        resolve("tolerance", {"report": {"sections": [{"origin": [0, 0, 0], "normal": [0, 0, 0]}]}})
    with pytest.raises(PresetError, match="report.sections.0.up: unknown key"):
        resolve("tolerance", {"report": {"sections": [{"origin": [0, 0, 0], "normal": [0, 0, 1], "up": 1}]}})
    with pytest.raises(PresetError, match="report.callouts"):
        resolve("tolerance", {"report": {"callouts": 2.0}})
    schema = json_schema()
    assert "report" in schema["properties"]
    assert "report" in schema["$defs"]["Export"]["properties"]["formats"]["items"]["enum"]


def _worst_signed(summary: dict) -> float:
    """The signed deviation of largest magnitude over the directions, from the summary alone."""
    values = [v for d in summary["directions"].values() for v in (d["signed"]["min"], d["signed"]["max"])]
    return max(values, key=abs)


def test_the_pdf_text_holds_the_verdict_the_part_and_the_worst_value(job_run):
    from pypdf import PdfReader

    summary = job_run["summary"]
    text = "\n".join(page.extract_text() for page in PdfReader(job_run["out"] / "report.pdf").pages)
    outcome = summary["verdict"]["outcome"]
    assert outcome in ("pass", "fail", "indeterminate")
    assert outcome.upper() in text
    assert PART in text and "S-0042" in text
    assert summary["inputs"]["reference"]["sha256"] in text.replace("\n", "")
    worst = _worst_signed(summary)
    assert abs(worst) == max(d["max"] for d in summary["directions"].values())
    assert format_value(worst) in text
    callouts = summary["picture"]["callouts"]
    assert callouts[0]["value"] == worst  # the first callout is the worst sample
    upper = summary["directions"]["actual_to_reference"]["bounds"]["max"]["upper"]
    assert f"{upper:.6g}" in text  # the verdict's bounds
    assert "Sign-off" in text and "Signature" in text  # a printed report is signed by hand


def test_the_callouts_are_at_the_worst_samples_one_per_spot(job_run):
    summary = job_run["summary"]
    callouts = summary["picture"]["callouts"]
    radius = resolve("tolerance").report.callout_spacing * summary["scale"]["diagonal"]
    assert len(callouts) == 6
    with np.load(job_run["out"] / "samples_actual_to_reference.npz") as npz:
        points, distance, kept = npz["points"], npz["distance"], npz["status"] == 0
    badness = np.where(kept, np.abs(distance), -np.inf)
    assert callouts[0]["sample"] == int(np.argmax(badness))
    for k, c in enumerate(callouts):
        assert c["direction"] == "actual_to_reference" and kept[c["sample"]]
        assert c["value"] == distance[c["sample"]] and np.array_equal(c["point"], points[c["sample"]])
        # every counted sample worse than this callout lies within the radius of an earlier (worse) one
        worse = np.flatnonzero(badness > abs(c["value"]))
        if k == 0:
            assert not len(worse)
            continue
        earlier = np.array([e["point"] for e in callouts[:k]])
        gaps = np.linalg.norm(points[worse][:, None] - earlier[None], axis=2).min(axis=1)
        assert (gaps <= radius).all()
        assert np.linalg.norm(earlier - points[c["sample"]], axis=1).min() > radius
    assert [abs(c["value"]) for c in callouts] == sorted((abs(c["value"]) for c in callouts), reverse=True)


def test_the_view_labels_do_not_overlap_and_point_at_their_callouts(job_run):
    views = job_run["summary"]["picture"]["report"]["views"]
    assert set(views) == {"front", "top", "iso"}
    shown = 0
    for view in views.values():
        boxes = [tuple(label["box"]) for label in view["labels"]]
        shown += len(boxes)
        for a, b in itertools.combinations(boxes, 2):
            assert not overlaps(a, b), (a, b)
        width, height = view["size"]
        for label in view["labels"]:
            x0, y0, x1, y1 = label["box"]
            assert 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height
            ax, ay = label["anchor"]
            assert not (x0 < ax < x1 and y0 < ay < y1)  # the label leaves its anchor visible
    assert shown >= 6  # each callout faces at least one of the three views on this closed part


def test_label_placement_keeps_crowded_labels_apart_and_off_the_silhouette():
    rng = np.random.default_rng(3)
    canvas = (800, 600)
    blocked = np.zeros((600, 800), dtype=bool)
    yy, xx = np.mgrid[:600, :800]
    blocked[(xx - 400) ** 2 + (yy - 300) ** 2 < 150 ** 2] = True  # a disc: the part
    angles = rng.uniform(0, 2 * np.pi, 12)
    anchors = np.column_stack([400 + 148 * np.cos(angles), 300 + 148 * np.sin(angles)])  # on its rim, crowded
    anchors[:4] = anchors[0] + rng.normal(0, 2, (4, 2))  # four on one spot
    sizes = np.tile([110.0, 30.0], (12, 1))
    boxes = place_labels(anchors, sizes, canvas, blocked)
    for a, b in itertools.combinations(boxes, 2):
        assert not overlaps(a, b)
    for x0, y0, x1, y1 in boxes:
        assert 0 <= x0 and x1 <= 800 and 0 <= y0 and y1 <= 600
        assert not blocked[int(np.ceil(y0)):int(y1), int(np.ceil(x0)):int(x1)].any()  # room outside the disc
    # with no room at all, labels still never overlap (they go below the canvas)
    tight = place_labels(np.full((5, 2), 20.0), np.tile([35.0, 30.0], (5, 1)), (40, 40))
    for a, b in itertools.combinations(tight, 2):
        assert not overlaps(a, b)


def test_the_glb_carries_the_callouts_as_nodes(job_run):
    callouts = job_run["summary"]["picture"]["callouts"]
    scene = trimesh.load(job_run["out"] / "scene.glb", force="scene")
    for c in callouts:
        transform, _ = scene.graph[f"callout_{c['number']}"]
        assert np.allclose(transform[:3, 3], c["point"], rtol=0, atol=1e-5)
    nodes = job_run["summary"]["picture"]["glb"]["nodes"]
    assert [n for n in nodes if n.startswith("callout_")] == [f"callout_{c['number']}" for c in callouts]


def test_the_sections_cut_both_outlines(job_run):
    sections = job_run["summary"]["picture"]["report"]["sections"]
    assert len(sections) == 2
    for section in sections:
        assert section["segments"]["reference"] > 10 and section["segments"]["actual"] > 10


def test_the_html_report_shows_its_3d_view_offline(job_run, tmp_path):
    from playwright.sync_api import sync_playwright

    def only_files(route):
        if route.request.url.startswith(("file://", "data:")):
            route.continue_()
        else:
            route.abort()

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-default-apps", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            page.route("**", only_files)
            page.goto((job_run["out"] / "report.html").as_uri())
            page.wait_for_function("document.querySelector('model-viewer').loaded === true", timeout=240_000)
            viewer = page.locator("model-viewer")
            viewer.scroll_into_view_if_needed()
            page.wait_for_timeout(1000)
            shot = np.asarray(Image.open(io.BytesIO(viewer.screenshot())).convert("RGB")).astype(int)
            hotspots = page.locator("model-viewer .hotspot").count()
            # the labels of the 3D view are kept apart too, also once the camera has turned
            rects = [settled_rects(page)]
            page.evaluate("document.querySelector('model-viewer').cameraOrbit = '120deg 60deg auto'")
            rects.append(settled_rects(page))
        finally:
            browser.close()
    Image.fromarray(shot.astype(np.uint8)).save(tmp_path / "viewer.png")
    # not blank: a good share of the pixels differ from the background (the commonest colour), and some are
    # in the scale's signal colours (the deviations beyond the band), far from any grey
    colours, counts = np.unique(shot.reshape(-1, 3), axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    drawn = np.abs(shot - background).max(axis=2) > 30
    assert drawn.mean() > 0.05, f"3D view blank? see {tmp_path / 'viewer.png'}"
    assert ((shot.max(axis=2) - shot.min(axis=2)) > 60).sum() > 200
    assert hotspots == len(job_run["summary"]["picture"]["callouts"])
    for boxes in rects:
        assert len(boxes) == hotspots and all(b[2] > b[0] and b[3] > b[1] for b in boxes)
        for a, b in itertools.combinations(boxes, 2):
            assert not overlaps(tuple(a), tuple(b)), (a, b)


def test_the_report_header_names_the_inputs_and_versions(job_run):
    html = (job_run["out"] / "report.html").read_text()
    summary = job_run["summary"]
    for side in ("reference", "actual"):
        assert summary["inputs"][side]["sha256"] in html
        assert summary["inputs"][side]["name"] in html
    assert f"numpy {summary['versions']['numpy']}" in html and "preset" in html and PART in html
    assert Path(job_run["out"] / "report.pdf").stat().st_size < 5_000_000


def test_report_alone_and_without_weasyprint_still_writes_the_html(meshes_dir, tmp_path, monkeypatch):
    """Only "report" asked (its GLB made apart), and no WeasyPrint: the HTML with its 3D view, and a warning."""
    import sys

    from services.pipeline import run_comparison

    monkeypatch.setitem(sys.modules, "weasyprint", None)  # import weasyprint now raises ImportError
    preset = resolve("tolerance", {"sampling": {"count": 3000}, "export": {"formats": ["report"]}})
    summary = run_comparison(meshes_dir / "fandisk.obj", meshes_dir / "fandisk-20pct.obj", preset, tmp_path)
    names = {a["name"] for a in summary["artifacts"]}
    assert "report.html" in names and "report.pdf" not in names and "scene.glb" not in names
    assert not (tmp_path / "report.pdf").exists() and not (tmp_path / "scene.glb").exists()
    assert any(w.startswith("report.pdf not written: WeasyPrint is not installed") for w in summary["warnings"])
    html = (tmp_path / "report.html").read_text()
    assert 'src="data:model/gltf-binary;base64,' in html and html.count('class="hotspot') == 5


def test_the_report_shows_the_histogram_export_itself(job_run):
    """With "histogram" exported too, the report embeds that very PNG (drawn once, not twice)."""
    import base64

    png = (job_run["out"] / "histogram.png").read_bytes()
    html = (job_run["out"] / "report.html").read_text()
    assert f'data:image/png;base64,{base64.b64encode(png).decode("ascii")}' in html


def test_weasyprint_is_imported_in_the_background_once():
    """The PDF writer's import starts in a thread (it overlaps the comparison); once imported, no thread."""
    from services.picture.report.pdf import import_in_background

    thread = import_in_background()
    if thread is not None:
        thread.join(120)
        assert not thread.is_alive()
    import sys

    assert sys.modules.get("weasyprint") is not None
    assert import_in_background() is None
