"""trend.alarm on a real stack (``abstand serve``: the API, its worker thread, the local store and the
results index): real jobs of two part numbers, one stable and one with a drift injected, each job's
callback opted in to trend.alarm only, and a receiver on loopback that the test starts and stops.

The actual is a unit box scaled by ``s`` against the unit box, so every distance figure of a job grows
with ``s - 1``: the stable part alternates between two scales (every point within 1 sigma of the centre,
never 8 on one side), the drifting part does the same for 8 jobs and then jumps (beyond 3 sigma).
"""

from __future__ import annotations

import json
import os
import sys
import time

import httpx
import pytest
from service_stack import WEBHOOK_SECRET, Process, WebhookReceiver, free_port, wait_for, wait_job

from services.jobs import verify_webhook

TINY = {"sampling": {"count": 1000, "seed": 3}, "export": {"formats": []}}
STABLE = [1.010, 1.012] * 4
DRIFT = STABLE + [1.05]


def box_obj(scale: float) -> bytes:
    """A cube of half-size ``scale`` about the origin, 12 outward triangles."""
    corners = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    faces = [(1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4), (1, 5, 6), (1, 6, 2), (3, 4, 8), (3, 8, 7),
             (1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6)]
    lines = [f"v {scale * x:.6f} {scale * y:.6f} {scale * z:.6f}" for x, y, z in corners]
    return ("\n".join(lines + [f"f {a} {b} {c}" for a, b, c in faces]) + "\n").encode()


@pytest.fixture()
def serve(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ABSTAND_")}
    env.update(ABSTAND_STORAGE_URL=f"file://{tmp_path / 'store'}", ABSTAND_WEBHOOK_SECRET=WEBHOOK_SECRET,
               ABSTAND_CALLBACK_ALLOWED_NETWORKS="127.0.0.1/32", PYTHONUNBUFFERED="1")
    port = free_port()
    proc = Process("serve-trends", [sys.executable, "-c",
                                    f"from services.serve import run_serve; run_serve('127.0.0.1', {port})"],
                   tmp_path, env).start()
    receiver = WebhookReceiver()
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(lambda: httpx.get(f"{url}/healthz").status_code == 200, 60, "abstand serve")
        yield url, receiver
    finally:
        receiver.close()
        proc.stop()


def run_series(client: httpx.Client, part: str, scales: list[float], callback: str) -> list[str]:
    ids = []
    for scale in scales:  # one after the other: each job's point is judged on the series before it
        files = {"reference": ("nominal.obj", box_obj(1.0)), "actual": (f"scan-{scale}.obj", box_obj(scale))}
        job = {"overrides": TINY, "labels": {"part": part}, "callback_url": callback,
               "callback_events": ["trend.alarm"]}
        response = client.post("/v1/jobs", files=files, data={"job": json.dumps(job)})
        assert response.status_code == 202, response.text
        # the first loads the engine; a slow poll leaves the worker thread of this one process the CPU
        final = wait_job(client, response.json()["id"], timeout=300, interval=0.5)[-1]
        assert final["state"] == "succeeded", final["error"]
        ids.append(final["id"])
    return ids


def test_a_drift_raises_the_rule_and_the_webhook_and_a_stable_series_does_not(serve):
    url, receiver = serve
    with httpx.Client(base_url=url, timeout=30) as client:
        stable = run_series(client, "STABLE-1", STABLE, f"{receiver.url}/stable")
        drift = run_series(client, "DRIFT-1", DRIFT, f"{receiver.url}/drift")
        wait_for(lambda: receiver.requests("/drift"), 60, "the trend alarm")
        time.sleep(1.0)  # anything queued after it (there should be nothing) arrives by now
        chart = client.get("/v1/trends", params={"label.part": "DRIFT-1", "metric": "mean"}).json()
        calm = client.get("/v1/trends", params={"label.part": "STABLE-1", "metric": "p90"}).json()
    assert receiver.requests("/stable") == []  # a stable series raises nothing, and no job.<state> was asked for
    [delivery] = receiver.requests("/drift")
    assert delivery["headers"]["Abstand-Event"] == "trend.alarm"
    assert delivery["headers"]["Abstand-Delivery"] == f"{drift[-1]}.alarm.1"
    alarm = verify_webhook(WEBHOOK_SECRET, delivery["body"], delivery["headers"])
    assert alarm["event"] == "trend.alarm" and alarm["job_id"] == drift[-1] and alarm["labels"] == {"part": "DRIFT-1"}
    metrics = {item["metric"]: item for item in alarm["alarms"]}
    assert set(metrics) == {"p90", "max", "mean", "rms"}  # no verdict in this preset: no share in tolerance
    for item in metrics.values():
        assert "we1" in item["violations"] and item["label"] == {"part": "DRIFT-1"} and item["count"] == 9
        assert item["value"] > item["limits"]["upper"]
    # the route draws the same chart over the 9 points: the jump beyond the limits, and the jump raises the
    # centre above all 8 points before it, which makes the 8th the end of 8 in a row below (rule 4)
    assert [p["job_id"] for p in chart["points"]] == drift
    violations = [p["violations"] for p in chart["points"]]
    assert violations[:7] == [[]] * 7 and violations[7] == ["we4"] and "we1" in violations[8]
    assert chart["points"][-1]["value"] == metrics["mean"]["value"]
    assert [p["job_id"] for p in calm["points"]] == stable and all(p["violations"] == [] for p in calm["points"])
    assert calm["cpk"] is None and calm["tolerance"] is None
