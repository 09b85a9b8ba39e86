"""Faults on the real stack: workers killed with kill -9, Redis stopped and started, storage cut off.

These tests run their own API and workers on a queue of their own, so the session's worker never
takes their jobs. The jobs here are a million samples (a few seconds), so there is a mid-job to hit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import httpx
import pytest
from service_stack import BUCKET, service_env, wait_for, wait_job

LONG = {"sampling": {"count": 1_000_000}, "export": {"formats": []}}
QUEUE = "abstand-faults"


@pytest.fixture(scope="module")
def queue_env(redis_server, proxy):
    return service_env(redis_server.url, proxy.endpoint, ABSTAND_QUEUE=QUEUE)


def submit_long(client, stored_meshes, overrides=LONG) -> str:
    response = client.post("/v1/jobs", json={"reference": stored_meshes["stanford-bunny.obj"],
                                             "actual": stored_meshes["bunny-10pct.obj"], "overrides": overrides})
    assert response.status_code == 202, response.text
    return response.json()["id"]


def wait_running(live, job_id, attempt=1, stages=None, timeout=60) -> dict:
    """Wait (on Redis directly) until the job runs its ``attempt``-th start, optionally in one of ``stages``."""
    def check():
        record = live.hgetall(f"abstand:job:{job_id}")
        if record.get("state") != "running" or int(record.get("attempts") or 0) != attempt:
            return None
        progress = json.loads(record.get("progress") or "{}")
        return record if stages is None or progress.get("stage") in stages else None

    return wait_for(check, timeout, f"job {job_id} running (attempt {attempt})", 0.02)


def pid_of(record) -> int:
    return int(record["worker"].split(":")[1])


def parent_of(pid: int) -> int:
    return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])


def ran_under(live, job_id, worker) -> bool:
    """The job's last run was in a pool child of ``worker``."""
    return parent_of(pid_of(live.hgetall(f"abstand:job:{job_id}"))) == worker.proc.pid


@pytest.fixture(scope="module")
def expected_long(meshes_dir, tmp_path_factory):
    """What `abstand compare` gives for the long job's inputs, once."""
    out = tmp_path_factory.mktemp("expected-long")
    subprocess.run([sys.executable, "-m", "services.cli", "compare", str(meshes_dir / "stanford-bunny.obj"),
                    str(meshes_dir / "bunny-10pct.obj"), "--set", "sampling.count=1000000", "--set",
                    "export.formats=[]", "--out", str(out), "--quiet"], check=True, timeout=180)
    return json.loads((out / "summary.json").read_text())


def assert_finished_once(client, s3, live, job_id, expected, starts):
    final = client.get(f"/v1/jobs/{job_id}").json()
    assert final["state"] == "succeeded", final["error"]
    assert final["summary"]["directions"] == expected["directions"]
    assert final["attempts"] == starts
    time.sleep(2)  # nothing runs it again afterwards
    assert int(live.get(f"abstand:starts:{job_id}")) == starts
    listing = s3.list_objects_v2(Bucket=BUCKET, Prefix=f"svc/tenant-a/jobs/{job_id}/")
    names = sorted(item["Key"].rsplit(f"{job_id}/", 1)[1] for item in listing["Contents"])
    # job.json: the job as accepted, written before the 202 (the store is the record)
    assert names == ["artifacts/samples_actual_to_reference.npz", "artifacts/summary.json", "job.json",
                     "manifest.json"]


def test_a_killed_pool_child_gives_the_job_to_another_child_and_it_finishes_once(
        queue_client, workers, live, stored_meshes, s3, expected_long):
    worker = workers("w-child")
    job_id = submit_long(queue_client, stored_meshes)
    record = wait_running(live, job_id, stages=("loading", "sampling", "distances"))
    os.kill(pid_of(record), signal.SIGKILL)
    killed = time.monotonic()
    wait_job(queue_client, job_id, timeout=60)
    assert time.monotonic() - killed < 60
    assert_finished_once(queue_client, s3, live, job_id, expected_long, starts=2)
    assert ran_under(live, job_id, worker)  # a fresh child of the same worker


def test_a_worker_killed_whole_is_noticed_and_its_job_rerun_by_another_within_a_minute(
        queue_client, workers, live, stored_meshes, s3, expected_long):
    first = workers("w-first")
    job_id = submit_long(queue_client, stored_meshes)
    wait_running(live, job_id, stages=("loading", "sampling", "distances"))
    first.kill_group()  # the worker and its pool children at once, as a host crash
    killed = time.monotonic()
    second = workers("w-second")
    wait_job(queue_client, job_id, timeout=90)
    assert time.monotonic() - killed < 60
    assert_finished_once(queue_client, s3, live, job_id, expected_long, starts=2)
    assert ran_under(live, job_id, second)


def test_a_job_that_kills_its_worker_three_times_fails_with_that_reason(queue_client, workers, live, stored_meshes):
    workers("w-doomed")
    job_id = submit_long(queue_client, stored_meshes)
    for attempt in (1, 2, 3):
        os.kill(pid_of(wait_running(live, job_id, attempt=attempt)), signal.SIGKILL)
    final = wait_job(queue_client, job_id, timeout=60)[-1]
    assert final["state"] == "failed"
    assert final["error"]["type"] == "worker-lost"
    assert "died 3 times" in final["error"]["detail"]
    assert int(live.get(f"abstand:starts:{job_id}")) == 4  # the fourth start gave up at once


def test_a_job_over_its_time_limit_fails_with_the_reason(queue_client, workers, stored_meshes):
    workers("w-hurried", ABSTAND_SOFT_TIME_LIMIT="1", ABSTAND_HARD_TIME_LIMIT="5")
    final = wait_job(queue_client, submit_long(queue_client, stored_meshes), timeout=60)[-1]
    assert final["state"] == "failed"
    assert final["error"]["type"] == "time-limit", final["error"]
    assert "1 s" in final["error"]["detail"]


def test_a_job_that_cannot_answer_its_soft_limit_is_killed_at_the_hard_limit_and_fails_with_the_reason(
        queue_client, workers, live, stored_meshes):
    workers("w-frozen", ABSTAND_SOFT_TIME_LIMIT="2", ABSTAND_HARD_TIME_LIMIT="4")
    job_id = submit_long(queue_client, stored_meshes)
    child = pid_of(wait_running(live, job_id))
    os.kill(child, signal.SIGSTOP)  # a child hung in a library: no signal handler of its runs any more
    frozen = time.monotonic()
    final = wait_job(queue_client, job_id, timeout=30)[-1]
    assert final["state"] == "failed"
    assert final["error"]["type"] == "time-limit", final["error"]
    assert "hard time limit of 4 s" in final["error"]["detail"]
    assert time.monotonic() - frozen < 15
    wait_for(lambda: not os.path.exists(f"/proc/{child}") or "Z" in open(f"/proc/{child}/stat").read().split()[2],
             10, "the frozen child killed")


def test_kill_usr2_makes_a_running_jobs_pool_child_write_its_threads_stacks_to_the_log_and_the_job_goes_on(
        queue_client, workers, live, stored_meshes, s3, expected_long):
    worker = workers("w-dumped")
    job_id = submit_long(queue_client, stored_meshes)
    os.kill(pid_of(wait_running(live, job_id, stages=("loading", "sampling", "distances"))), signal.SIGUSR2)
    wait_for(lambda: "in run_job_task" in worker.log.read_text(errors="replace"), 20, "the child's stacks in its log")
    wait_job(queue_client, job_id, timeout=60)
    assert_finished_once(queue_client, s3, live, job_id, expected_long, starts=1)
    assert "raised:" not in worker.log.read_text(errors="replace")  # no worker signal handler of ours failed


def test_celerys_soft_limit_signal_after_our_own_deadline_does_not_cut_the_jobs_ending_short():
    """Our deadline and Celery's signal race: CI saw the signal land inside the manifest write of the ending
    our deadline had begun, and the job stayed "running" for good. The second one now waits."""
    from billiard.pool import soft_timeout_sighandler
    from celery.exceptions import SoftTimeLimitExceeded

    from services.jobs.settings import Settings
    from worker.tasks import Reporter, SoftLimit

    previous = signal.signal(signal.SIGUSR1, soft_timeout_sighandler)  # what a pool child runs with
    try:
        soft_limit = SoftLimit()
        reporter = Reporter(None, "job", "owner", ("sampling",), Settings(), time.monotonic() - 1e6, soft_limit)
        with pytest.raises(SoftTimeLimitExceeded):
            reporter("sampling", 0.5)
        recorded = []
        os.kill(os.getpid(), signal.SIGUSR1)  # Celery's signal, while the ending is being recorded
        for step in range(10_000):  # Python code the signal could interrupt at any bytecode
            recorded.append(step)
        time.sleep(0.05)
        assert len(recorded) == 10_000 and soft_limit.arrived
        soft_limit.release()
        assert signal.getsignal(signal.SIGUSR1) is soft_timeout_sighandler  # the next job's limit raises again
        with pytest.raises(SoftTimeLimitExceeded):
            os.kill(os.getpid(), signal.SIGUSR1)
            time.sleep(1)
    finally:
        signal.signal(signal.SIGUSR1, previous)


def test_the_time_limit_is_recognised_when_a_library_turns_it_into_its_own_error():
    from celery.exceptions import SoftTimeLimitExceeded

    from worker.tasks import _from_time_limit

    def interrupted_kernel():  # CPython's SystemError for a compiled function interrupted by the signal
        try:
            raise SoftTimeLimitExceeded()
        except SoftTimeLimitExceeded as signal_raised:
            raise SystemError("CPUDispatcher(_build) returned a result with an exception set") from signal_raised

    def broad_parser():  # a parser that catches everything and reports a bad file
        try:
            raise SoftTimeLimitExceeded()
        except Exception:
            raise ValueError("could not parse the file") from None

    for library in (interrupted_kernel, broad_parser):
        with pytest.raises(Exception) as caught:
            library()
        assert _from_time_limit(caught.value)
    assert not _from_time_limit(SystemError("a real bug"))


def test_stopping_redis_gives_503_on_submit_keeps_serving_finished_jobs_and_queued_work_goes_on(
        queue_client, workers, redis_server, stored_meshes, queue_api):
    fast = {"sampling": {"count": 20000}, "export": {"formats": []}}
    worker = workers("w-before")
    finished = wait_job(queue_client, submit_long(queue_client, stored_meshes, fast))[-1]
    assert finished["state"] == "succeeded"
    worker.stop()
    queued = submit_long(queue_client, stored_meshes, fast)  # no worker consumes the queue now
    redis_server.stop()
    try:
        refused = queue_client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                                 "actual": stored_meshes["fandisk-20pct.obj"]})
        assert refused.status_code == 503
        assert refused.json()["type"] == "/problems/broker-unavailable"
        served = queue_client.get(f"/v1/jobs/{finished['id']}")
        assert served.status_code == 200 and served.json()["summary"] == finished["summary"]
        pending = queue_client.get(f"/v1/jobs/{queued}")  # the store has its record: never unknown
        assert pending.status_code == 200 and pending.json()["state"] == "queued"
        assert httpx.get(f"{queue_api}/readyz").status_code == 503
        metrics = queue_client.get("/metrics")
        assert metrics.status_code == 503 and metrics.json()["type"] == "/problems/broker-unavailable"
        listing = queue_client.get("/v1/jobs", params={"created_after": finished["created_at"]})
        assert listing.status_code == 200, listing.text  # listed from their records in the store alone
        assert [(j["id"], j["state"]) for j in listing.json()["jobs"]] == [(finished["id"], "succeeded"),
                                                                            (queued, "queued")]
    finally:
        redis_server.start()
    listing = queue_client.get("/v1/jobs", params={"created_after": finished["created_at"]}).json()["jobs"]
    assert [(j["id"], j["state"]) for j in listing] == [(finished["id"], "succeeded"), (queued, "queued")]
    workers("w-after")
    final = wait_job(queue_client, queued, timeout=60)[-1]
    assert final["state"] == "succeeded", final["error"]
    assert final["summary"]["directions"]["actual_to_reference"] == \
        finished["summary"]["directions"]["actual_to_reference"]


def test_storage_errors_on_upload_are_retried(queue_client, workers, live, proxy, stored_meshes, s3):
    # no watchdog sweep, and retries enough to outlast the break: other readers of the store (a sweep) may
    # meet the break first, so it is held until the job itself has met it
    workers("w-flaky", ABSTAND_WATCHDOG_INTERVAL="3600", ABSTAND_STORAGE_ATTEMPTS="8")
    job_id = submit_long(queue_client, stored_meshes)
    wait_running(live, job_id, stages=("distances",))
    proxy.break_()
    try:  # the store is unreachable until the job, past its distances, has tried (and failed) to upload
        wait_running(live, job_id, stages=("statistics", "exporting", "uploading"))
        dropped = proxy.dropped
        wait_for(lambda: proxy.dropped > dropped, 30, "an upload attempt", 0.01)
        time.sleep(1.0)  # the job's own first attempt falls in the break, whoever met it first
    finally:
        proxy.broken = False
    final = wait_job(queue_client, job_id, timeout=60)[-1]
    assert final["state"] == "succeeded", final["error"]
    manifest = json.loads(s3.get_object(Bucket=BUCKET, Key=f"svc/tenant-a/jobs/{job_id}/manifest.json")["Body"].read())
    assert manifest["storage_retries"] >= 1
    summary = httpx.get(next(a["url"] for a in final["artifacts"] if a["name"] == "summary.json")).json()
    assert summary == final["summary"]


def test_storage_errors_that_persist_fail_the_job_clearly(queue_client, workers, live, proxy, stored_meshes):
    workers("w-cut-off")
    job_id = submit_long(queue_client, stored_meshes)
    wait_running(live, job_id, stages=("distances",))
    proxy.break_()
    try:
        wait_for(lambda: live.hget(f"abstand:job:{job_id}", "state") == "failed", 60, "the job to fail", 0.05)
    finally:
        proxy.broken = False
    final = wait_job(queue_client, job_id)[-1]
    assert final["state"] == "failed"
    assert final["error"]["type"] == "storage-unavailable"
    assert "failed 3 times in a row" in final["error"]["detail"]


def test_jobs_queued_when_redis_loses_its_data_are_answered_listed_queued_again_and_complete(
        queue_client, workers, redis_server, stored_meshes, stack_dir):
    fast = {"sampling": {"count": 20000}, "export": {"formats": []}}
    ids = [submit_long(queue_client, stored_meshes, fast) for _ in range(2)]  # no worker consumes the queue yet
    redis_server.stop()
    for path in (stack_dir / "redis-data").rglob("*"):  # Redis comes back without its data
        if path.is_file():
            path.unlink()
    redis_server.start()
    for job_id in ids:
        response = queue_client.get(f"/v1/jobs/{job_id}")
        assert response.status_code == 200, response.text  # never 404: the store has the job's record
        assert response.json()["state"] == "queued" and "lost" in response.json()["note"]
    created = queue_client.get(f"/v1/jobs/{ids[0]}").json()["created_at"]
    listed = [j["id"] for j in queue_client.get("/v1/jobs", params={"created_after": created}).json()["jobs"]]
    assert listed == ids
    workers("w-after-data-loss", ABSTAND_WATCHDOG_INTERVAL="1")  # its watchdog finds them within seconds
    for job_id in ids:
        final = wait_job(queue_client, job_id, timeout=90)[-1]
        assert final["state"] == "succeeded", final["error"]


def test_a_job_refused_as_broker_unavailable_leaves_no_record_to_run_later(
        queue_client, redis_server, stored_meshes, s3):
    redis_server.stop()
    try:
        refused = queue_client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"],
                                                      "actual": stored_meshes["fandisk-20pct.obj"]})
        assert refused.status_code == 503
    finally:
        redis_server.start()
    accepted = s3.list_objects_v2(Bucket=BUCKET, Prefix="svc/_accepted/").get("Contents", [])
    records = s3.list_objects_v2(Bucket=BUCKET, Prefix="svc/tenant-a/jobs/").get("Contents", [])
    assert not [o for o in accepted if o["LastModified"].timestamp() > time.time() - 30]
    assert not [o for o in records if o["Key"].endswith("/job.json")
                and o["LastModified"].timestamp() > time.time() - 30
                and not any(m["Key"] == o["Key"].replace("job.json", "manifest.json") for m in records)]
