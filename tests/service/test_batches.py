"""Batches on the real stack: many pairs, one preset, one fleet summary worst first."""

from __future__ import annotations

import uuid

import pytest
import trimesh
from service_stack import BUCKET, FAST, wait_for

TOLERANCE = {**FAST, "tolerance": {"lower": -0.01, "upper": 0.01, "min_share": 0.9}}


def batch_done(client, batch_id):
    status = client.get(f"/v1/batches/{batch_id}").json()
    return status if status["state"] == "done" else None


@pytest.fixture()
def folder(s3):
    return f"tenant-a/batch-{uuid.uuid4().hex[:8]}"


def put(s3, key: str, data: bytes) -> None:
    s3.put_object(Bucket=BUCKET, Key=f"svc/{key}", Body=data)


def test_a_batch_of_three_scans_against_one_nominal_lists_each_worst_first(client, stored_meshes, meshes_dir, s3,
                                                                           folder):
    shifted = trimesh.load(meshes_dir / "fandisk.obj", process=False)
    shifted.apply_translation([0.2, 0.0, 0.0])  # 0.2 off, far outside the ±0.01 band
    put(s3, f"{folder}/scans/p1-same.obj", (meshes_dir / "fandisk.obj").read_bytes())
    put(s3, f"{folder}/scans/p2-simplified.obj", (meshes_dir / "fandisk-20pct.obj").read_bytes())
    put(s3, f"{folder}/scans/p3-shifted.obj", shifted.export(file_type="obj").encode())
    response = client.post("/v1/batches", json={"reference": stored_meshes["fandisk.obj"], "actuals": f"{folder}/scans/",
                                                "preset": "tolerance", "overrides": TOLERANCE,
                                                "labels": {"run": "night"}})
    assert response.status_code == 202, response.text
    assert response.headers["location"] == f"/v1/batches/{response.json()['id']}"
    assert response.json()["progress"]["jobs"] == 3
    status = wait_for(lambda: batch_done(client, response.json()["id"]), 90, "the batch", 0.3)

    assert status["progress"]["states"] == {"succeeded": 3} and status["progress"]["overall"] == 1.0
    rows = status["fleet"]
    assert sorted(row["key"] for row in rows) == ["p1-same", "p2-simplified", "p3-shifted"]
    for row in rows:  # each line is its job's own result
        job = client.get(f"/v1/jobs/{row['job_id']}").json()
        assert job["labels"] == {"run": "night", "batch": status["id"], "pair": row["key"]}
        assert row["verdict"] == job["verdict"]
        a2r = job["summary"]["directions"]["actual_to_reference"]
        assert row["max_deviation"] == max(abs(a2r["max"]), abs(a2r["min"]))
        assert row["actual"].endswith(row["key"] + ".obj")
    by_key = {row["key"]: row for row in rows}
    assert by_key["p1-same"]["verdict"]["pass"] is True and by_key["p1-same"]["max_deviation"] < 1e-9
    assert by_key["p3-shifted"]["verdict"]["pass"] is False
    assert by_key["p3-shifted"]["max_deviation"] > 0.1
    # Worst first: failed verdicts before passes, and within each, larger deviations first.
    order = [(row["verdict"]["pass"], -row["max_deviation"]) for row in rows]
    assert order == sorted(order)
    assert rows[0]["key"] == "p3-shifted" and rows[-1]["key"] == "p1-same"
    assert status["progress"]["outcomes"]["fail"] == sum(not row["verdict"]["pass"] for row in rows)


def test_a_batch_can_pair_two_folders_by_file_stem_and_reports_the_unmatched(client, meshes_dir, s3, folder):
    for stem in ("a", "b"):
        put(s3, f"{folder}/nominal/{stem}.obj", (meshes_dir / "fandisk.obj").read_bytes())
        put(s3, f"{folder}/scans/{stem}.obj", (meshes_dir / "fandisk-20pct.obj").read_bytes())
    put(s3, f"{folder}/scans/c.obj", (meshes_dir / "fandisk-20pct.obj").read_bytes())
    response = client.post("/v1/batches", json={"references": f"{folder}/nominal", "actuals": f"{folder}/scans",
                                                "overrides": FAST})
    assert response.status_code == 202, response.text
    assert response.json()["unmatched"] == [f"{folder}/scans/c.obj"]
    status = wait_for(lambda: batch_done(client, response.json()["id"]), 90, "the batch", 0.3)
    assert {(r["key"], r["reference"], r["state"]) for r in status["fleet"]} == {
        (stem, f"{folder}/nominal/{stem}.obj", "succeeded") for stem in ("a", "b")}
    assert all(row["verdict"] is None and row["outcome"] == "measured" for row in status["fleet"])
    rows = status["fleet"]
    assert rows[0]["max_deviation"] >= rows[1]["max_deviation"]


@pytest.mark.parametrize("body, slug", [
    ({"actuals": "tenant-a/none/"}, "invalid-job"),  # neither reference nor references
    ({"actuals": "tenant-b/scans/", "reference": "tenant-a/meshes/fandisk.obj"}, "invalid-input"),
    ({"actuals": "tenant-a/empty-folder/", "reference": "tenant-a/meshes/fandisk.obj"}, "invalid-job"),
])
def test_a_bad_batch_is_refused_with_a_problem(client, stored_meshes, body, slug):
    response = client.post("/v1/batches", json=body)
    assert response.status_code == 422, response.text
    assert response.json()["type"] == f"/problems/{slug}"


def test_an_unknown_batch_is_404(client):
    response = client.get(f"/v1/batches/{'0' * 32}")
    assert response.status_code == 404 and response.json()["type"] == "/problems/unknown-batch"

