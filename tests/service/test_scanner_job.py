"""A scanner's E57 file as a job's actual, through the API on the real stack (Redis, a worker, SeaweedFS):
every valid point of every scan is measured in the file's world frame and unit, against a closed form."""

from __future__ import annotations

import json

import numpy as np
from service_stack import wait_job

from tests.core.test_scanners import POSES, e57_scan, in_world, write_e57

# z = 0 over [-100, 100]^2, far wider than the scans: a point's distance to it is |z|, its signed one z
PLANE = b"v -100 -100 0\nv 100 -100 0\nv 100 100 0\nv -100 100 0\nf 1 2 3\nf 1 3 4\n"
JOB = {"preset": "asymmetric", "overrides": {"export": {"formats": []}, "distance": {"signed": True}}}


def test_an_e57_with_two_posed_scans_is_measured_point_by_point_in_the_files_world_frame(client, tmp_path):
    scans = [e57_scan(3000), e57_scan(2000)]
    scan = write_e57(tmp_path / "scan.e57", scans).read_bytes()
    world = np.vstack([in_world(data, pose) for data, pose in zip(scans, POSES, strict=True)])
    files = {"reference": ("plane.obj", PLANE, "model/obj"), "actual": ("scan.e57", scan, "application/octet-stream")}
    response = client.post("/v1/jobs", files=files, data={"job": json.dumps(JOB)})
    assert response.status_code == 202, response.text
    final = wait_job(client, response.json()["id"], timeout=180)[-1]
    assert final["state"] == "succeeded", final["error"]
    summary = final["summary"]
    figures = summary["directions"]["actual_to_reference"]
    assert figures["count"] == figures["total"] == len(world)
    np.testing.assert_allclose(figures["max"], np.abs(world[:, 2]).max(), rtol=1e-9)
    np.testing.assert_allclose(figures["mean"], np.abs(world[:, 2]).mean(), rtol=1e-9)
    # the plane's normal is +z (its faces wind counter-clockwise seen from above): signed = z
    np.testing.assert_allclose(figures["signed"]["min"], world[:, 2].min(), rtol=1e-9)
    np.testing.assert_allclose(figures["signed"]["mean"], world[:, 2].mean(), rtol=1e-9)
    assert summary["units"]["actual"] == "m" and summary["units"]["sources"]["actual"] == "file"


def test_a_truncated_e57_upload_is_refused_with_the_reason_and_makes_no_job(client, tmp_path):
    whole = write_e57(tmp_path / "whole.e57", [e57_scan(3000), e57_scan(3000)]).read_bytes()
    files = {"reference": ("plane.obj", PLANE, "model/obj"), "actual": ("scan.e57", whole[:-1024])}
    response = client.post("/v1/jobs", files=files, data={"job": json.dumps(JOB)})
    assert response.status_code in (400, 422), response.text
    assert "E57" in response.json()["detail"], response.text
    assert response.headers["content-type"].startswith("application/problem+json")
