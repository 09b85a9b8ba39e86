"""A job's exports written after it is reported succeeded, on the real stack (Redis, SeaweedFS, workers).

The numbers (summary, verdict, bounds) are stored and the job is ``succeeded`` with
``exports: "writing"``; the same task then draws and uploads the exports and rewrites the manifest with
``exports: "stored"`` (or ``"failed"``, the job still succeeded). These tests run their own API and
workers on a queue of their own (like test_faults.py).
"""

from __future__ import annotations

import json
import os
import signal
import time
from datetime import datetime, timezone

import pytest
from service_stack import WebhookReceiver, service_env, wait_for, wait_job

QUEUE = "abstand-exports"
FORMATS = ["obj", "glb", "ply", "png", "histogram"]
EXPORTS = {"sampling": {"count": 200_000}, "export": {"formats": FORMATS}}
EXPORT_NAMES = {"legend.png", "legend_captions.png", "scene.obj", "scene.mtl", "actual.ply", "scene.glb",
                "preview.png", "histogram.png", "histogram.svg", "samples_actual_to_reference.npz"}
NUMBERS = ["summary.json"]


@pytest.fixture(scope="module")
def queue_env(redis_server, proxy):
    return service_env(redis_server.url, proxy.endpoint, ABSTAND_QUEUE=QUEUE)


def submit_exports(client, stored_meshes, **fields) -> str:
    response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                             "actual": stored_meshes["fandisk-20pct.obj"], "overrides": EXPORTS,
                                             **fields})
    assert response.status_code == 202, response.text
    return response.json()["id"]


def writing_exports(live, job_id, attempt=1, timeout=90) -> dict:
    """Wait (on Redis directly) until the job is succeeded and writes its exports in its ``attempt``-th start."""
    def check():
        record = live.hgetall(f"abstand:job:{job_id}")
        writing = record.get("state") == "succeeded" and record.get("exports") == "writing"
        return record if writing and int(record.get("attempts") or 0) == attempt else None

    return wait_for(check, timeout, f"job {job_id} writing its exports (start {attempt})", 0.02)


def pid_of(record) -> int:
    return int(record["worker"].split(":")[1])


def download(client, job_id, name) -> bytes:
    response = client.get(f"/v1/jobs/{job_id}/artifacts/{name}")
    assert response.status_code == 200, (name, response.text)
    return response.content


def assert_every_artifact_stored(client, final) -> None:
    names = {a["name"] for a in final["artifacts"]}
    assert names == EXPORT_NAMES | set(NUMBERS)
    for artifact in final["artifacts"]:
        assert len(download(client, final["id"], artifact["name"])) == artifact["size"]


def same_numbers(final: dict, first: dict) -> bool:
    """The summary once its exports are stored holds the numbers reported at succeeded, bit for bit, and
    gains what a comparison's summary says of its exports (``picture``, their artifacts)."""
    assert "picture" not in first and final["picture"]["legend"] == "legend.png"
    assert {a["name"] for a in final["artifacts"]} == EXPORT_NAMES | set(NUMBERS)
    drop = ("picture", "artifacts", "warnings")
    return json.dumps({k: v for k, v in final.items() if k not in drop}, sort_keys=True) == \
        json.dumps({k: v for k, v in first.items() if k not in drop}, sort_keys=True)


def test_a_job_is_succeeded_with_its_exports_writing_then_stored_and_a_pending_artifact_answers_retry_later(
        queue_client, workers, live, stored_meshes):
    workers("w-exports")
    job_id = submit_exports(queue_client, stored_meshes)
    child = pid_of(writing_exports(live, job_id))
    os.kill(child, signal.SIGSTOP)  # held inside its exports (well within its lease) while the API is asked
    try:
        first = queue_client.get(f"/v1/jobs/{job_id}").json()
        early = queue_client.get(f"/v1/jobs/{job_id}/artifacts/scene.glb")
        summary_then = download(queue_client, job_id, "summary.json")
    finally:
        os.kill(child, signal.SIGCONT)
    assert first["state"] == "succeeded", first["error"]
    assert first["exports"] == "writing" and set(first["exports_pending"]) == EXPORT_NAMES
    assert sorted(a["name"] for a in first["artifacts"]) == NUMBERS
    assert first["summary"]["directions"] and first["finished_at"]
    assert early.status_code == 409, early.text
    assert early.headers["content-type"] == "application/problem+json"
    assert early.json()["type"] == "/problems/artifact-not-ready"
    assert int(early.headers["Retry-After"]) > 0
    final = wait_job(queue_client, job_id)[-1]
    assert final["state"] == "succeeded" and final["exports"] == "stored", final
    assert final["exports_pending"] == [] and final["exports_error"] is None
    assert same_numbers(final["summary"], first["summary"]) and final["finished_at"] == first["finished_at"]
    assert same_numbers(json.loads(download(queue_client, job_id, "summary.json")), json.loads(summary_then))
    assert final["picture"]["legend"] == "legend.png" and final["picture"]["obj"]["groups"]
    assert final["timings"]["exporting"] > 0
    assert_every_artifact_stored(queue_client, final)
    missing = queue_client.get(f"/v1/jobs/{job_id}/artifacts/nothing.png")
    assert missing.status_code == 404 and missing.json()["type"] == "/problems/unknown-artifact"


def test_a_pool_child_killed_during_the_exports_has_them_redone_and_the_summary_stays_bit_for_bit(
        queue_client, workers, live, stored_meshes):
    workers("w-exports-killed")
    job_id = submit_exports(queue_client, stored_meshes)
    record = writing_exports(live, job_id)
    first = queue_client.get(f"/v1/jobs/{job_id}").json()
    summary_then = download(queue_client, job_id, "summary.json")
    os.kill(pid_of(record), signal.SIGKILL)
    final = wait_job(queue_client, job_id, timeout=90)[-1]
    assert final["state"] == "succeeded" and final["exports"] == "stored", final
    assert int(live.get(f"abstand:starts:{job_id}")) == 2  # the redelivered task wrote the exports alone
    assert same_numbers(final["summary"], first["summary"]) and final["finished_at"] == first["finished_at"]
    assert same_numbers(json.loads(download(queue_client, job_id, "summary.json")), json.loads(summary_then))
    assert_every_artifact_stored(queue_client, final)


def test_a_worker_killed_whole_during_the_exports_is_noticed_and_another_writes_them(
        queue_client, workers, live, stored_meshes):
    first = workers("w-exports-crash")
    job_id = submit_exports(queue_client, stored_meshes)
    writing_exports(live, job_id)
    summary_then = download(queue_client, job_id, "summary.json")
    first.kill_group()  # the worker and its child at once: nobody redelivers, the watchdog must notice
    second = workers("w-exports-rescue")
    final = wait_job(queue_client, job_id, timeout=90)[-1]
    assert final["state"] == "succeeded" and final["exports"] == "stored", final
    assert int(live.get(f"abstand:starts:{job_id}")) == 2
    record = live.hgetall(f"abstand:job:{job_id}")
    assert int(open(f"/proc/{pid_of(record)}/stat").read().rsplit(")", 1)[1].split()[1]) == second.proc.pid
    assert same_numbers(json.loads(download(queue_client, job_id, "summary.json")), json.loads(summary_then))
    assert_every_artifact_stored(queue_client, final)


def test_the_hard_time_limit_reached_during_the_exports_fails_them_and_the_job_stays_succeeded(
        queue_client, workers, live, stored_meshes):
    workers("w-exports-frozen", ABSTAND_SOFT_TIME_LIMIT="20", ABSTAND_HARD_TIME_LIMIT="24",
            ABSTAND_HEARTBEAT_TIMEOUT="45")
    job_id = submit_exports(queue_client, stored_meshes)
    child = pid_of(writing_exports(live, job_id))
    os.kill(child, signal.SIGSTOP)  # hung in a library during the exports: only the hard limit ends it
    final = wait_job(queue_client, job_id, timeout=60)[-1]
    assert final["state"] == "succeeded" and final["error"] is None, final
    assert final["exports"] == "failed" and final["exports_error"]["type"] == "time-limit", final
    assert "hard time limit of 24 s" in final["exports_error"]["detail"]
    assert final["summary"]["directions"]


def test_exports_whose_worker_dies_three_times_fail_with_that_reason_and_the_job_stays_succeeded(
        queue_client, workers, live, stored_meshes):
    workers("w-exports-doomed")
    job_id = submit_exports(queue_client, stored_meshes)
    for attempt in (1, 2, 3):
        os.kill(pid_of(writing_exports(live, job_id, attempt)), signal.SIGKILL)
    final = wait_job(queue_client, job_id, timeout=60)[-1]
    assert final["state"] == "succeeded" and final["error"] is None
    assert final["exports"] == "failed" and final["exports_error"]["type"] == "worker-lost", final
    assert sorted(a["name"] for a in final["artifacts"]) == NUMBERS
    assert queue_client.get(f"/v1/jobs/{job_id}/artifacts/scene.glb").status_code == 404


def test_the_soft_time_limit_reached_during_the_exports_fails_them_and_the_job_stays_succeeded(
        queue_client, workers, live, stored_meshes):
    # the heartbeat outlasts the pause below, so the watchdog does not requeue the stopped child's exports
    workers("w-exports-late", ABSTAND_SOFT_TIME_LIMIT="20", ABSTAND_HARD_TIME_LIMIT="60",
            ABSTAND_HEARTBEAT_TIMEOUT="45")
    job_id = submit_exports(queue_client, stored_meshes)
    record = writing_exports(live, job_id)
    child = pid_of(record)
    os.kill(child, signal.SIGSTOP)  # held inside its exports until its soft limit has passed
    try:
        started = datetime.fromisoformat(record["started_at"])
        while (datetime.now(timezone.utc) - started).total_seconds() < 21:
            time.sleep(0.2)
    finally:
        os.kill(child, signal.SIGCONT)
    final = wait_job(queue_client, job_id, timeout=60)[-1]
    assert final["state"] == "succeeded" and final["error"] is None, final
    assert final["exports"] == "failed" and final["exports_error"]["type"] == "time-limit", final
    assert "20 s" in final["exports_error"]["detail"]
    assert sorted(a["name"] for a in final["artifacts"]) == NUMBERS and final["summary"]["directions"]


def test_the_jobs_webhook_waits_for_the_exports_and_lists_every_artifact(queue_client, workers, stored_meshes):
    receiver = WebhookReceiver()
    try:
        workers("w-exports-hook")
        job_id = submit_exports(queue_client, stored_meshes, callback_url=receiver.url + "/done")
        final = wait_job(queue_client, job_id)[-1]
        assert final["exports"] == "stored"
        [hook] = wait_for(lambda: receiver.requests("/done") or None, 30, "the job's webhook")
        time.sleep(1)
        assert len(receiver.requests("/done")) == 1  # once, not at succeeded and again at stored
        body = json.loads(hook["body"])
        assert hook["headers"]["Abstand-Event"] == "job.succeeded"
        assert body["exports"] == "stored" and {a["name"] for a in body["artifacts"]} == EXPORT_NAMES | set(NUMBERS)
    finally:
        receiver.close()
