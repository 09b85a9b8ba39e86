"""End to end on the real stack: Redis, a Celery worker process, SeaweedFS (S3, SigV4) and uvicorn."""

from __future__ import annotations

import hashlib
import io
import json
import subprocess
import sys

import httpx
import numpy as np
import pytest
from service_stack import BUCKET, FAST, submit, wait_job

STAGE_ORDER = ["fetching", "loading", "sampling", "distances", "statistics", "exporting", "uploading"]
# Everything in a summary that legitimately differs between two runs of the same comparison.
VOLATILE = ("timings", "artifacts")


def comparable(summary: dict) -> dict:
    summary = {k: v for k, v in summary.items() if k not in VOLATILE}
    summary["inputs"] = {side: {k: v for k, v in report.items() if k != "path"}
                         for side, report in summary["inputs"].items()}
    return summary


def cli_summary(meshes_dir, tmp_path, reference: str, actual: str, assignments: list[str]) -> dict:
    out = tmp_path / "cli"
    argv = [sys.executable, "-m", "services.cli", "compare", str(meshes_dir / reference), str(meshes_dir / actual),
            "--out", str(out), "--quiet"]
    for assignment in assignments:
        argv += ["--set", assignment]
    subprocess.run(argv, check=True, timeout=120)
    return json.loads((out / "summary.json").read_text())


def test_a_job_advances_through_the_stages_and_its_summary_equals_abstand_compare(
        client, stored_meshes, meshes_dir, tmp_path, s3):
    overrides = {"sampling": {"count": 20000}}  # with the preset's exports: OBJ/MTL, PLY, GLB, PNG, histogram
    job = submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"], overrides,
                 labels={"part": "4711", "station": "cmm-2"})
    assert job["state"] in ("queued", "running")
    snapshots = wait_job(client, job["id"], timeout=120, interval=0.02)
    final = snapshots[-1]
    assert final["state"] == "succeeded", final["error"]
    assert final["labels"] == {"part": "4711", "station": "cmm-2"}

    running = [s["progress"] for s in snapshots if s["state"] == "running" and s["progress"]]
    stages = [p["stage"] for p in running]
    assert len(set(stages)) >= 3, stages
    assert [STAGE_ORDER.index(s) for s in stages] == sorted(STAGE_ORDER.index(s) for s in stages)
    overall = [p["overall"] for p in running]
    assert overall == sorted(overall) and 0 <= overall[0] <= overall[-1] <= 1
    assert final["progress"] == {"stage": "uploading", "fraction": 1.0, "overall": 1.0}
    assert {"fetching", "loading", "distances", "uploading", "total"} <= set(final["timings"])

    expected = cli_summary(meshes_dir, tmp_path, "fandisk.obj", "fandisk-20pct.obj", ["sampling.count=20000"])
    # stored at succeeded without the exports, completed by them: once stored, as the CLI's
    assert final["exports"] == "stored" and final["summary"]["picture"] == final["picture"]
    assert comparable(final["summary"]) == comparable(expected)
    assert final["summary"]["inputs"]["reference"]["path"] == f"s3://{BUCKET}/svc/{stored_meshes['fandisk.obj']}"

    names = {a["name"] for a in final["artifacts"]}
    assert {"summary.json", "samples_actual_to_reference.npz", "scene.obj", "scene.mtl", "scene.glb"} <= names
    assert names == {p.name for p in (tmp_path / "cli").iterdir()}
    for artifact in final["artifacts"]:
        response = httpx.get(artifact["url"], timeout=30)  # presigned: no API key needed
        assert response.status_code == 200, artifact["name"]
        assert len(response.content) == artifact["size"]
        if artifact["name"] == "summary.json":
            assert response.json() == final["summary"]
        if artifact["name"].endswith(".npz"):
            arrays = np.load(io.BytesIO(response.content))
            assert len(arrays["distance"]) == final["summary"]["directions"]["actual_to_reference"]["total"]
    by_name = {a["name"]: a for a in final["artifacts"]}
    assert by_name["scene.obj"]["content_type"] == "model/obj"
    assert by_name["scene.mtl"]["content_type"] == "model/mtl"
    head = s3.head_object(Bucket=BUCKET, Key=f"svc/tenant-a/jobs/{job['id']}/artifacts/scene.obj")
    assert head["ContentType"] == "model/obj"


def test_submitting_answers_202_with_a_location_that_serves_the_job(client, stored_meshes):
    response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                             "actual": stored_meshes["fandisk-20pct.obj"], "overrides": FAST})
    assert response.status_code == 202
    location = response.headers["location"]
    assert location == f"/v1/jobs/{response.json()['id']}"
    assert client.get(location).json()["id"] == response.json()["id"]
    assert wait_job(client, response.json()["id"])[-1]["state"] == "succeeded"


def test_multipart_upload_runs_a_job_on_the_uploaded_files(client, meshes_dir):
    files = {"reference": ("cad.obj", (meshes_dir / "fandisk.obj").read_bytes(), "model/obj"),
             "actual": ("scan.obj", (meshes_dir / "fandisk-20pct.obj").read_bytes(), "model/obj")}
    job = json.dumps({"preset": "asymmetric", "overrides": FAST, "labels": {"serial": "S-1"}})
    response = client.post("/v1/jobs", files=files, data={"job": job})
    assert response.status_code == 202, response.text
    final = wait_job(client, response.json()["id"])[-1]
    assert final["state"] == "succeeded", final["error"]
    assert final["labels"] == {"serial": "S-1"}
    assert final["summary"]["inputs"]["actual"]["path"].endswith(f"tenant-a/jobs/{final['id']}/inputs/actual.obj")


def test_an_upload_id_can_be_used_as_an_input(client, meshes_dir, stored_meshes):
    data = (meshes_dir / "fandisk-20pct.obj").read_bytes()
    response = client.post("/v1/uploads", files={"file": ("scan.obj", data)})
    assert response.status_code == 201, response.text
    upload = response.json()
    assert upload["size"] == len(data) and upload["key"].startswith("tenant-a/uploads/")
    final = wait_job(client, submit(client, stored_meshes["fandisk.obj"], upload["ref"])["id"])[-1]
    assert final["state"] == "succeeded", final["error"]
    assert final["summary"]["inputs"]["actual"]["sha256"] == hashlib.sha256(data).hexdigest()


def test_a_retried_post_with_the_same_idempotency_key_returns_the_same_job(client, stored_meshes, redis_server):
    body = {"reference": stored_meshes["fandisk.obj"], "actual": stored_meshes["fandisk-20pct.obj"], "overrides": FAST}
    first = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "order-17-scan-3"})
    again = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "order-17-scan-3"})
    other = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "order-17-scan-4"})
    assert first.status_code == again.status_code == other.status_code == 202
    assert again.json()["id"] == first.json()["id"] != other.json()["id"]
    wait_job(client, first.json()["id"])
    wait_job(client, other.json()["id"])
    import redis

    starts = redis.Redis(port=redis_server.port).get(f"abstand:starts:{first.json()['id']}")
    assert int(starts) == 1  # ran once, not twice


def test_a_finished_job_is_served_from_its_manifest_after_redis_is_flushed(client, stored_meshes, redis_server):
    final = wait_job(client, submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"])["id"])[-1]
    import redis

    redis.Redis(port=redis_server.port).flushall()
    again = client.get(f"/v1/jobs/{final['id']}")
    assert again.status_code == 200
    served = again.json()
    assert served["state"] == "succeeded"
    assert served["summary"] == final["summary"]
    assert [a["name"] for a in served["artifacts"]] == [a["name"] for a in final["artifacts"]]
    assert httpx.get(served["artifacts"][0]["url"]).status_code == 200


def test_a_tenant_sees_only_its_own_jobs(client, api_url, stored_meshes):
    job = submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"])
    wait_job(client, job["id"])
    with httpx.Client(base_url=api_url, headers={"Authorization": "Bearer key-b"}) as other:
        response = other.get(f"/v1/jobs/{job['id']}")
        assert response.status_code == 404
        assert response.json()["type"] == "/problems/unknown-job"
        assert other.get(f"/v1/jobs/{job['id']}/artifacts/summary.json").status_code == 404


def test_a_tolerance_preset_reports_its_verdict(client, stored_meshes):
    final = wait_job(client, submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"],
                                    {**FAST, "tolerance": {"lower": -0.01, "upper": 0.01, "min_share": 0.9}},
                                    preset="tolerance")["id"])[-1]
    assert final["state"] == "succeeded", final["error"]
    verdict = final["summary"]["verdict"]
    assert verdict["pass"] is (verdict["share_in_tolerance"] >= 0.9)


def test_both_directions_give_the_symmetric_figures(client, stored_meshes):
    final = wait_job(client, submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"],
                                    preset="symmetric")["id"])[-1]
    assert final["state"] == "succeeded", final["error"]
    summary = final["summary"]
    assert set(summary["directions"]) == {"actual_to_reference", "reference_to_actual"}
    assert summary["hausdorff"] == pytest.approx(max(d["max"] for d in summary["directions"].values()))


def test_health_and_readiness(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["checks"] == {"broker": "ok", "storage": "ok"}


def test_a_running_job_can_be_cancelled_and_stops_without_artifacts(client, stored_meshes, s3):
    long = {"sampling": {"count": 1_000_000}, "export": {"formats": []}}
    job = submit(client, stored_meshes["stanford-bunny.obj"], stored_meshes["bunny-10pct.obj"], long)
    wait_job(client, job["id"], until=("running",), interval=0.02)
    response = client.post(f"/v1/jobs/{job['id']}:cancel")
    assert response.status_code == 202 and response.json()["state"] == "cancelled"
    key = f"svc/tenant-a/jobs/{job['id']}/manifest.json"

    def manifest():
        return json.loads(s3.get_object(Bucket=BUCKET, Key=key)["Body"].read())

    from service_stack import wait_for

    assert wait_for(manifest, 30, "the worker to stop the job")["state"] == "cancelled"
    listing = s3.list_objects_v2(Bucket=BUCKET, Prefix=f"svc/tenant-a/jobs/{job['id']}/artifacts/")
    assert listing.get("KeyCount", 0) == 0
    assert client.get(f"/v1/jobs/{job['id']}").json()["state"] == "cancelled"


def test_a_retry_while_the_first_request_is_still_submitting_gets_409(client, stored_meshes, redis_server):
    import redis

    # The first request has claimed the key but not yet created its job (it is still uploading).
    redis.Redis(port=redis_server.port).set("abstand:idem:tenant-a:in-flight", "f" * 32)
    body = {"reference": stored_meshes["fandisk.obj"], "actual": stored_meshes["fandisk-20pct.obj"], "overrides": FAST}
    response = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "in-flight"})
    assert response.status_code == 409
    assert response.json()["type"] == "/problems/idempotency-conflict"
