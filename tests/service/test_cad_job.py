"""A STEP nominal through the API (``abstand serve``): the job tessellates it and reports per-region figures."""

from __future__ import annotations

import json
import os
import sys

import httpx
from service_stack import Process, free_port, wait_for, wait_job

from services.surface.cad import Tessellation
from services.surface.load import load_surface
from tests.cad.part import analytic_faces, analytic_scan, match_regions, plate, write_cloud_ply, write_step


def test_a_step_job_through_the_api_gives_regions(tmp_path):
    shape = plate()
    step = write_step(shape, tmp_path / "part.step")
    nominal = load_surface(step, tessellation=Tessellation(1e-3))
    surfaces = analytic_faces(shape)
    match = match_regions(nominal.vertices, nominal.faces, nominal.regions, surfaces)
    points, normals, _ = analytic_scan(nominal.vertices, nominal.faces, nominal.regions, surfaces, match, {}, 5000)
    scan = write_cloud_ply(tmp_path / "scan.ply", points, normals)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ABSTAND_")}
    env.update(ABSTAND_STORAGE_URL=f"file://{tmp_path / 'store'}", PYTHONUNBUFFERED="1")
    port = free_port()
    proc = Process("serve-cad", [sys.executable, "-c", f"from services.serve import run_serve; run_serve('127.0.0.1', "
                                 f"{port})"], tmp_path, env).start()
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(lambda: httpx.get(f"{url}/healthz").status_code == 200, 60, "abstand serve")
        with httpx.Client(base_url=url, timeout=30) as client:
            files = {"reference": ("part.step", step.read_bytes()), "actual": ("scan.ply", scan.read_bytes())}
            overrides = {"sampling": {"count": 5000}, "cad": {"deflection": 1e-3}, "export": {"formats": ["obj"]},
                         "distance": {"signed": True}}
            job = {"preset": "tolerance", "overrides": overrides}
            response = client.post("/v1/jobs", files=files, data={"job": json.dumps(job)})
            assert response.status_code == 202, response.text
            final = wait_job(client, response.json()["id"], timeout=180)[-1]
            assert final["state"] == "succeeded", final["error"]
            summary = final["summary"]
            assert summary["inputs"]["reference"]["cad"]["requested"] == 1e-3
            assert [r["name"] for r in summary["regions"]] == nominal.region_names
            assert all(max(abs(r["min"]), abs(r["max"])) <= 1e-3 * (1 + 1e-9) for r in summary["regions"])
            assert summary["verdict"]["outcome"] == "pass"
            cut = step.read_bytes()[:2000]
            refused = client.post("/v1/jobs", files={"reference": ("part.step", cut), "actual": ("scan.ply",
                                                                                               scan.read_bytes())},
                                  data={"job": json.dumps(job)})
            assert refused.status_code in (400, 422) and "cut short" in refused.text, refused.text
    finally:
        proc.stop()
