"""The page at ``/`` in a real browser (Debian's chromium, headless, every off-loopback request blocked),
end to end against the real stack: Redis, a Celery worker, SeaweedFS and the API.

With ABSTAND_SCREENSHOTS=docs/screenshots the screenshots of each page go where the README shows them.
"""

from __future__ import annotations

import base64
import json
import os
import re
import uuid
from pathlib import Path

import numpy as np
import pytest
from browser import axe_violations, browser_context
from scipy.spatial import cKDTree
from service_stack import BUCKET, FAST, tenant_client, wait_for, wait_job

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"

@pytest.fixture()
def shots(tmp_path) -> Path:
    """Where the screenshots go: ABSTAND_SCREENSHOTS=docs/screenshots rewrites the README's; else a temporary folder."""
    folder = os.environ.get("ABSTAND_SCREENSHOTS")
    return Path(folder) if folder else tmp_path


def open_page(context, api_url: str, key: str, hash_: str = "#/"):
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{api_url}/{hash_}")
    page.fill("#api-key", key)
    page.click("#key-form button[type=submit]")
    page.errors = errors
    return page


def drop_file(page, selector: str, path: Path) -> None:
    """Drop ``path`` on the element as a user dragging it from the desktop would (a DataTransfer with the file)."""
    data = base64.b64encode(path.read_bytes()).decode()
    page.evaluate("""([selector, name, data]) => {
        const bytes = Uint8Array.from(atob(data), (c) => c.charCodeAt(0));
        const transfer = new DataTransfer();
        transfer.items.add(new File([bytes], name));
        const zone = document.querySelector(selector);
        for (const type of ["dragenter", "dragover", "drop"])
            zone.dispatchEvent(new DragEvent(type, {dataTransfer: transfer, bubbles: true, cancelable: true}));
    }""", [selector, path.name, data])


def read_ply_vertices(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """x y z and the distance property of actual.ply (binary little-endian, the layout services/picture/ply.py writes)."""
    head, body = data.split(b"end_header\n", 1)
    assert b"property float distance" in head
    count = int(re.search(rb"element vertex (\d+)", head).group(1))
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                      ("alpha", "u1"), ("distance", "<f4"), ("quality", "<f4")])
    vertex = np.frombuffer(body[:count * dtype.itemsize], dtype=dtype)
    return np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(float), vertex["distance"].astype(float)


def coloured_pixels(png: bytes) -> int:
    """Pixels of a screenshot with a clear hue (max - min channel over 60 of 255): the signal colours and
    the glyphs, not the grey of the background, the in-band grey or white."""
    import io

    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int(((rgb.max(axis=2) - rgb.min(axis=2)) > 60).sum())


def test_the_qa_flow_in_a_browser_from_two_files_to_the_coloured_part_and_a_download(api_url, tmp_path, shots):
    blocked: list[str] = []
    part = f"F-{uuid.uuid4().hex[:6]}"
    with browser_context(blocked) as context:
        page = open_page(context, api_url, "key-a")
        # 1 inputs: one dropped, one chosen
        drop_file(page, ".drop[data-side=reference]", EXAMPLES / "flange.obj")
        page.set_input_files("#file-actual", str(EXAMPLES / "flange-scan.ply"))
        page.wait_for_selector(".drop.chosen[data-side=reference]", timeout=30000)
        page.wait_for_selector(".drop.chosen[data-side=actual]", timeout=30000)
        assert "flange.obj" in page.text_content(".drop[data-side=reference] .file")
        # 2 scenario: the built-ins as cards with their purpose
        cards = page.locator(".card")
        with tenant_client(api_url) as client:
            presets = client.get("/v1/presets").json()["presets"]
        assert cards.count() == len(presets) >= 5
        assert presets[0]["description"] in cards.nth(0).text_content()
        # a preset without a tolerance band: its empty band fields are not sent when another field changes
        page.click("[data-preset=asymmetric]")
        page.wait_for_selector("form.settings[data-validated]")
        assert page.input_value("#set-tolerance-lower") == ""
        page.fill("#set-glyphs-count", "100")
        page.wait_for_selector("form.settings[data-validated='2']")
        assert page.locator(".field-error:not(:empty), .form-errors .error").count() == 0
        page.click("[data-preset=tolerance]")
        # 3 settings: the form from the schema, a bad value refused inline by POST /v1/presets:validate
        page.wait_for_selector("#set-sampling-count")
        assert page.input_value("#set-sampling-count") == "200000"  # the preset's value
        # a boolean that may be null (histogram.signed: follow distance.signed) is a choice of three
        assert page.eval_on_selector_all("#set-histogram-signed option", "(os) => os.map((o) => o.value)") == [
            "", "true", "false"] and page.input_value("#set-histogram-signed") == ""
        page.fill("#set-sampling-count", "-5")
        page.wait_for_selector("#set-sampling-count-error:not(:empty)")
        assert "greater than or equal to 1" in page.text_content("#set-sampling-count-error")
        assert page.get_attribute("#set-sampling-count", "aria-invalid") == "true"
        assert page.is_disabled("button.primary")
        page.fill("#labels", f"part={part}")
        assert axe_violations(page) == []
        page.screenshot(path=str(shots / "compare.png"), full_page=True)
        page.fill("#set-sampling-count", "20000")
        page.wait_for_function("document.querySelector('#set-sampling-count-error').textContent === ''")
        page.wait_for_selector("button.primary:not([disabled])")
        # the uploads are the tenant's earlier uploads from now on
        with tenant_client(api_url) as client:
            names = {u["name"] for u in client.get("/v1/uploads").json()["uploads"]}
        assert {"flange.obj", "flange-scan.ply"} <= names
        # 4 submit and watch the stages
        page.click("button.primary")
        page.wait_for_selector("ol.stages li")
        page.evaluate("""() => { window.seen = new Set();
            new MutationObserver(() => document.querySelectorAll('ol.stages li').forEach(
                (li) => window.seen.add(li.dataset.stage + ':' + li.className))).observe(
                document.getElementById('view'), {subtree: true, childList: true}); }""")
        job_id = page.url.rsplit("/", 1)[1]
        page.wait_for_selector("model-viewer[data-state=loaded]", timeout=120000)
        seen = set(page.evaluate("[...window.seen]"))
        stages = page.locator("ol.stages li")
        assert [stages.nth(i).get_attribute("data-stage") for i in range(stages.count())] == [
            "fetching", "loading", "sampling", "distances", "statistics", "exporting", "uploading"]
        assert all(stages.nth(i).get_attribute("class") == "done" for i in range(stages.count()))
        assert any(s.endswith(":running") for s in seen), seen  # it was watched while it ran

        # 5 the result, as the API has it
        with tenant_client(api_url) as client:
            job = client.get(f"/v1/jobs/{job_id}").json()
            ply = client.get(f"/v1/jobs/{job_id}/artifacts/actual.ply").content
            summary_bytes = client.get(f"/v1/jobs/{job_id}/artifacts/summary.json").content
        assert job["state"] == "succeeded" and job["labels"] == {"part": part}
        with tenant_client(api_url) as client:
            preset = client.get("/v1/presets/tolerance").json()
        preset["sampling"]["count"] = 20000  # the one setting changed, and nothing else sent
        assert job["summary"]["preset"] == preset
        verdict = job["verdict"]
        assert page.text_content(".verdict .badge") == ("PASS" if verdict["pass"] else "FAIL")
        a2r = job["summary"]["directions"]["actual_to_reference"]
        stats = {row.locator("th").text_content(): row.locator("td").first.text_content()
                 for row in page.locator("section[aria-label=Statistics] tbody tr").all()}
        assert float(stats["d5 max (Hausdorff, directed)"]) == pytest.approx(a2r["max"], rel=1e-3)
        assert float(stats["RMS"]) == pytest.approx(a2r["rms"], rel=1e-3)
        assert float(stats["signed min"]) == pytest.approx(a2r["signed"]["min"], rel=1e-3)
        assert stats["excluded by the cone"] == str(a2r["excluded"]["cone"])

        # the 3D view is drawn: coloured pixels in its canvas (the band's signal colours, the glyphs)
        page.wait_for_timeout(1500)
        viewer = page.locator("model-viewer")
        shown = coloured_pixels(viewer.screenshot())
        assert shown > 2000, shown

        # hover: the distance under the cursor is the nearest vertex's, as actual.ply has it
        points, distance = read_ply_vertices(ply)
        box = viewer.bounding_box()
        hit = None
        for fx in np.linspace(0.3, 0.6, 7):
            for fy in np.linspace(0.3, 0.7, 9):
                x, y = box["x"] + fx * box["width"], box["y"] + fy * box["height"]
                page.mouse.move(x, y)
                page.wait_for_timeout(60)
                text = page.text_content(".readout")
                if text.startswith("actual: "):
                    hit = (x, y, text)
                    break
            if hit:
                break
        assert hit, "no point of the view showed the actual surface's distance"
        position = page.evaluate("([x, y]) => document.querySelector('model-viewer').positionAndNormalFromPoint(x, y)"
                                 ".position.toString()", [hit[0], hit[1]])
        xyz = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", position)]
        gap, index = cKDTree(points).query(xyz)
        assert gap < 0.05 * job["summary"]["inputs"]["actual"]["bbox"]["diagonal"]
        shown_value = float(hit[2].split(": ")[1].split()[0])
        assert shown_value == pytest.approx(distance[index], rel=1e-3, abs=1e-9)

        # a histogram bin hides and shows its glyph group
        groups = [g for g in job["picture"]["obj"]["groups"] if g.startswith("glyphs_actual_to_reference_bin")]
        bin_ = int(groups[len(groups) // 2].rsplit("bin", 1)[1])
        bar = page.locator(f".bar[data-bin='{bin_}']")
        material = ("() => { const m = document.querySelector('model-viewer').model.materials.find("
                    f"(m) => m.name === '{groups[len(groups) // 2]}'); "
                    "return [m.getAlphaMode(), m.pbrMetallicRoughness.baseColorFactor[3]]; }")
        assert bar.get_attribute("aria-pressed") == "true" and page.evaluate(material) == ["OPAQUE", 1]
        bar.click()
        assert bar.get_attribute("aria-pressed") == "false" and page.evaluate(material) == ["MASK", 0]
        page.screenshot(path=str(shots / "result.png"), full_page=True)
        bar.click()
        assert bar.get_attribute("aria-pressed") == "true" and page.evaluate(material) == ["OPAQUE", 1]
        assert axe_violations(page) == []

        # a download: fetched with the key, saved by the browser, the same bytes as the API's
        with page.expect_download() as info:
            page.click("[data-artifact='summary.json']")
        saved = tmp_path / "summary.json"
        info.value.save_as(saved)
        assert saved.read_bytes() == summary_bytes and json.loads(saved.read_bytes())["verdict"] == verdict
        assert page.errors == []
    assert blocked == []  # the page needs nothing from off this machine


def test_the_jobs_page_lists_a_tenants_own_jobs_only_and_charts_a_part(api_url, stored_meshes, shots):
    part = f"P-{uuid.uuid4().hex[:6]}"
    with tenant_client(api_url) as client:
        ids = []
        for _ in range(2):
            response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                                     "actual": stored_meshes["fandisk-20pct.obj"], "preset": "tolerance",
                                                     "overrides": FAST, "labels": {"part": part}})
            assert response.status_code == 202, response.text
            ids.append(response.json()["id"])
        jobs = [wait_job(client, i)[-1] for i in ids]
        trend = client.get("/v1/trends", params={"label.part": part, "metric": "p90"})
    assert [j["state"] for j in jobs] == ["succeeded", "succeeded"]
    blocked: list[str] = []
    with browser_context(blocked) as context:
        page = open_page(context, api_url, "key-a", "#/jobs")
        page.fill("#f-label", f"part={part}")
        page.click(".filters button[type=submit]")
        page.wait_for_selector(f"tr[data-job='{ids[1]}']")
        assert [r.get_attribute("data-job") for r in page.locator("tbody tr").all()] == ids
        badge = page.locator(f"tr[data-job='{ids[0]}'] .badge").text_content()
        assert badge == ("PASS" if jobs[0]["verdict"]["pass"] else "FAIL")
        figure = page.locator(f"figure.trend[data-label='{part}']")
        if trend.status_code == 200 and trend.json().get("points"):
            figure.locator("svg.chart").wait_for()
            assert figure.locator("circle").count() == len(trend.json()["points"])
        else:  # the trends route is not there (or has no series): the page says so
            figure.locator("text=no trend data").wait_for()
        assert axe_violations(page) == []
        page.screenshot(path=str(shots / "jobs.png"), full_page=True)
        # a page at a time
        page.fill("#f-limit", "1")
        page.click(".filters button[type=submit]")
        page.wait_for_selector(f"tr[data-job='{ids[0]}']")
        assert page.locator("tbody tr").count() == 1 and page.is_disabled(".pager button >> nth=0")
        page.click("text=Next page")
        page.wait_for_selector(f"tr[data-job='{ids[1]}']")
        assert page.locator("tbody tr").count() == 1 and page.is_disabled("text=Next page")
        page.click("text=Previous page")
        page.wait_for_selector(f"tr[data-job='{ids[0]}']")
        page.click(f"tr[data-job='{ids[0]}'] a")
        page.wait_for_selector(".verdict .badge")

        # the other tenant's key: none of it is visible
        other = open_page(context, api_url, "key-b", "#/jobs")
        other.fill("#f-label", f"part={part}")
        other.click(".filters button[type=submit]")
        other.wait_for_selector("text=No jobs match.")
        other.goto(f"{api_url}/#/job/{ids[0]}")
        other.wait_for_selector(".state .error")
        assert "no finished job" in other.text_content(".state .error") or "no job" in other.text_content(".state .error")
        other.goto(f"{api_url}/#/")
        other.wait_for_selector(".card")
        with tenant_client(api_url, "key-a") as a:
            a_uploads = {u["id"] for u in a.get("/v1/uploads").json()["uploads"]}
        b_options = other.eval_on_selector_all("#earlier-actual option", "(os) => os.map((o) => o.value)")
        assert not {o.removeprefix("upload:") for o in b_options} & a_uploads
        html = other.content()
        assert all(i not in html for i in ids)
        assert page.errors == [] and other.errors == []
    assert blocked == []


def test_the_jobs_page_draws_a_trend_as_the_trends_route_answers_it(api_url, stored_meshes, shots):
    """The chart from a ``GET /v1/trends`` answer of the issue's contract (points with their rule
    violations, centre, limits, Cpk), answered here by the test: the route itself is another module's."""
    part = f"T-{uuid.uuid4().hex[:6]}"
    with tenant_client(api_url) as client:
        response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"], "actual":
                                                 stored_meshes["fandisk-20pct.obj"], "overrides": FAST,
                                                 "labels": {"part": part}})
        job_id = response.json()["id"]
        wait_job(client, job_id)
    values = [0.10, 0.11, 0.10, 0.12, 0.31]
    trend = {"points": [{"job_id": f"{k:032x}", "time": f"2026-12-21T0{k}:00:00Z", "value": v,
                         "violations": ["rule1"] if v > 0.3 else []} for k, v in enumerate(values)],
             "centre": 0.11, "limits": {"lower": 0.05, "upper": 0.17}, "cpk": 1.4}
    asked = []
    blocked: list[str] = []
    with browser_context(blocked) as context:
        page = context.new_page()
        page.route("**/v1/trends?*", lambda route: (asked.append(route.request.url), route.fulfill(json=trend)))
        page.goto(f"{api_url}/#/jobs")
        page.fill("#api-key", "key-a")
        page.click("#key-form button[type=submit]")
        page.fill("#f-label", f"part={part}")
        page.click(".filters button[type=submit]")
        page.wait_for_function(f"[...document.querySelectorAll('tbody tr')].map((r) => r.dataset.job).join() === '{job_id}'")
        chart = page.locator(f"figure.trend[data-label='{part}'] svg.chart")
        chart.locator("circle").nth(4).wait_for()
        assert chart.locator("circle").count() == 5 and chart.locator("circle.violation").count() == 1
        assert "rule1" in chart.locator("circle.violation title").text_content()
        assert chart.locator("line.limit").count() == 2 and chart.locator("line.centre").count() == 1
        assert "Cpk 1.4" in page.text_content(f"figure.trend[data-label='{part}']")
        # the highest point is the topmost (SVG y grows down)
        ys = [float(c.get_attribute("cy")) for c in chart.locator("circle").all()]
        assert ys.index(min(ys)) == 4
        page.screenshot(path=str(shots / "jobs-trend.png"), full_page=True)
    assert f"{api_url}/v1/trends?label.part={part}&metric=p90" in asked and blocked == []


def test_the_batch_page_shows_the_fleet_worst_first(api_url, stored_meshes, meshes_dir, s3, shots):
    import trimesh

    folder = f"tenant-a/web-batch-{uuid.uuid4().hex[:8]}"
    shifted = trimesh.load(meshes_dir / "fandisk.obj", process=False)
    shifted.apply_translation([0.2, 0.0, 0.0])
    s3.put_object(Bucket=BUCKET, Key=f"svc/{folder}/scans/p1-same.obj", Body=(meshes_dir / "fandisk.obj").read_bytes())
    s3.put_object(Bucket=BUCKET, Key=f"svc/{folder}/scans/p2-shifted.obj", Body=shifted.export(file_type="obj").encode())
    with tenant_client(api_url) as client:
        response = client.post("/v1/batches", json={
            "reference": stored_meshes["fandisk.obj"], "actuals": f"{folder}/scans/", "preset": "tolerance",
            "overrides": {**FAST, "tolerance": {"lower": -0.01, "upper": 0.01}}})
        assert response.status_code == 202, response.text
        batch_id = response.json()["id"]
        status = wait_for(lambda: (s := client.get(f"/v1/batches/{batch_id}").json())["state"] == "done" and s, 90,
                          "the batch", 0.3)
    blocked: list[str] = []
    with browser_context(blocked) as context:
        page = open_page(context, api_url, "key-a", f"#/batch/{batch_id}")
        page.wait_for_selector("table.fleet tbody tr")
        keys = [r.locator("th").text_content() for r in page.locator("table.fleet tbody tr").all()]
        assert keys == [row["key"] for row in status["fleet"]] == ["p2-shifted", "p1-same"]
        assert page.locator("table.fleet tbody tr").first.locator(".badge").text_content() == "FAIL"
        assert axe_violations(page) == []
        page.screenshot(path=str(shots / "batch.png"), full_page=True)
        assert page.errors == []
    assert blocked == []


def test_the_page_and_its_assets_are_served_by_the_api_and_the_uploads_list_needs_a_key(api_url):
    import httpx

    with httpx.Client(base_url=api_url, timeout=30) as anonymous:
        page = anonymous.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert '<script type="module" src="/static/app.js">' in page.text
        for asset, kind in (("/static/app.js", "javascript"), ("/static/style.css", "text/css"),
                            ("/static/vendor/model-viewer.min.js", "javascript")):
            response = anonymous.get(asset)
            assert response.status_code == 200 and kind in response.headers["content-type"], asset
        assert anonymous.get("/static/nope.js").status_code == 404
        assert anonymous.get("/v1/uploads").status_code == 401


def test_a_job_with_an_alignment_shows_its_pose_and_its_regions(api_url, stored_meshes):
    with tenant_client(api_url) as client:
        response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                                 "actual": stored_meshes["fandisk-20pct.obj"], "preset": "scan-to-cad",
                                                 "overrides": FAST})
        assert response.status_code == 202, response.text
        job = wait_job(client, response.json()["id"])[-1]
    assert job["state"] == "succeeded" and job["alignment"]["mode"] == "best_fit"
    # regions as services.regions.region_statistics gives them for a reference with named regions (a STEP
    # nominal's faces): added to this job's answer here, the flange's OBJ having none
    regions = [{"name": "bore", "area": 120.5, "count": 800, "min": -0.02, "mean": 0.001, "max": 0.03, "rms": 0.01,
                "share_in_tolerance": 0.97, "verdict": {"pass": False, "outcome": "fail", "basis": "samples"},
                "reference_to_actual": {"count": 700, "min": 0.0, "mean": 0.01, "max": 0.04, "rms": 0.012}},
               {"name": "face 2", "area": 80.0, "count": 500, "min": -0.01, "mean": 0.0, "max": 0.01, "rms": 0.004,
                "share_in_tolerance": 1.0, "verdict": {"pass": True, "outcome": "pass", "basis": "samples"}}]

    def with_regions(route):
        response = route.fetch()
        answer = response.json()
        if response.status == 200:  # (the page asks once before the key is entered: 401)
            answer["summary"]["regions"] = regions
        route.fulfill(response=response, json=answer)

    blocked: list[str] = []
    with browser_context(blocked) as context:
        context.route(f"**/v1/jobs/{job['id']}", with_regions)
        page = open_page(context, api_url, "key-a", f"#/job/{job['id']}")
        table = page.locator("section[aria-label=Regions] table")
        table.wait_for()
        heads = table.locator("thead th").all_text_contents()
        bore = dict(zip(heads[1:], table.locator("tr[data-region=bore] td").all_text_contents()))
        assert bore["max"] == "0.03" and bore["share in tolerance"] == "97 %" and bore["ref → act max"] == "0.04"
        assert bore["verdict"] == "FAIL" and table.locator("tr[data-region='face 2'] .badge").text_content() == "PASS"
        section = page.locator("section[aria-label=Alignment]")
        section.wait_for()
        rows = {r.locator("th").text_content(): r.locator("td").all_text_contents()
                for r in section.locator("tbody tr").all()}
        assert rows["mode"] == ["best_fit"]
        shown = [float(v) for v in rows["translation"][0].split(", ")]
        assert shown == pytest.approx(job["alignment"]["translation"], rel=1e-3, abs=1e-12)
        assert [float(v) for v in rows["row 1"]] == pytest.approx(job["alignment"]["transform"][0], rel=1e-5, abs=1e-12)
        assert page.errors == []
    assert blocked == []
