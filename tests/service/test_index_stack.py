"""The results index on the real stack (API and Celery workers over Redis and SeaweedFS), on SQLite and on a
real PostgreSQL server: it follows every state of a job, answers the listing and the batch summary, is
rebuilt by ``abstand index rebuild`` to the same listing, and a row deleted behind its back is repaired
by the watchdog."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid

import pytest
from service_stack import (
    FAST,
    REPO,
    api_process,
    service_env,
    submit,
    tenant_client,
    wait_for,
    wait_job,
    wait_worker_ready,
    worker_process,
)
from sqlalchemy import create_engine, delete, select, text

from services.jobs.index.models import job_labels, jobs

QUEUE = "index-pg"
LONG = {"sampling": {"count": 1_000_000}, "export": {"formats": []}}


@pytest.fixture(scope="module")
def pg_stack(redis_server, proxy, postgres, stack_dir, stored_meshes):
    """An API and a worker (two pool children) on their own queue whose index is a PostgreSQL database."""
    url = postgres.new_database()
    env = service_env(redis_server.url, proxy.endpoint, ABSTAND_QUEUE=QUEUE, ABSTAND_DATABASE_URL=url)
    worker = worker_process("index-pg-worker", env, stack_dir, concurrency=2).start()
    wait_worker_ready(worker)
    api, api_url = api_process(env, stack_dir, name="index-pg-api")
    yield {"url": api_url, "database": url, "env": env}
    api.stop()
    worker.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def stack(request, api_url, index_database, env):
    if request.param == "sqlite":
        return {"url": api_url, "database": index_database, "env": env}
    return request.getfixturevalue("pg_stack")


def index_row(engine, job_id: str) -> dict | None:
    with engine.connect() as connection:  # the models' types: ids are stored as their bytes
        row = connection.execute(select(jobs).where(jobs.c.tenant == "tenant-a", jobs.c.id == job_id)).first()
    return dict(row._mapping) if row is not None else None


def label_points(engine, job_id: str) -> list[dict]:
    """The trend's points beside the job's labels."""
    with engine.connect() as connection:
        return [dict(row._mapping) for row in connection.execute(
            select(job_labels).where(job_labels.c.tenant == "tenant-a", job_labels.c.job_id == job_id))]


def follow(engine, job_id: str, until: str, timeout: float = 90) -> list[str]:
    """The states the job's row takes (each once, in order) until it is ``until``."""
    seen, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        row = index_row(engine, job_id)
        if row is not None and (not seen or seen[-1] != row["state"]):
            seen.append(row["state"])
        if seen and seen[-1] == until:
            return seen
        time.sleep(0.01)
    raise TimeoutError(f"job {job_id}: index states {seen}, never {until}")


def test_the_index_follows_every_state_of_a_job_and_answers_the_listing(stack, stored_meshes):
    engine = create_engine(stack["database"])
    part = uuid.uuid4().hex[:8]
    with tenant_client(stack["url"]) as client:
        ok = submit(client, stored_meshes["stanford-bunny.obj"], stored_meshes["bunny-10pct.obj"],
                    {"sampling": {"count": 400_000}, "export": {"formats": []}}, labels={"part": part})
        assert index_row(engine, ok["id"]) is not None  # written before the API answered 202
        assert follow(engine, ok["id"], "succeeded") == ["queued", "running", "succeeded"]
        final = wait_job(client, ok["id"])[-1]
        row = index_row(engine, ok["id"])
        stats = final["summary"]["directions"]["actual_to_reference"]
        assert row["max_deviation"] == max(abs(stats["max"]), abs(stats["min"]))
        assert [(p["max_deviation"], p["rms"], p["p90"]) for p in label_points(engine, ok["id"])] == [
            (row["max_deviation"], stats["rms"], stats["p90"])]

        bad = submit(client, stored_meshes["fandisk.obj"], stored_meshes["corrupt.obj"], labels={"part": part})
        assert follow(engine, bad["id"], "failed")[-1] == "failed"
        cancelled = submit(client, stored_meshes["stanford-bunny.obj"], stored_meshes["bunny-10pct.obj"], LONG,
                           labels={"part": part})
        follow(engine, cancelled["id"], "running")
        assert client.delete(f"/v1/jobs/{cancelled['id']}").status_code == 202
        assert follow(engine, cancelled["id"], "cancelled")[-1] == "cancelled"

        ids = [ok["id"], bad["id"], cancelled["id"]]
        listed = client.get("/v1/jobs", params={"label.part": part}).json()
        assert [j["id"] for j in listed["jobs"]] == ids and listed["next_cursor"] is None
        assert [j["state"] for j in listed["jobs"]] == ["succeeded", "failed", "cancelled"]
        for job in listed["jobs"]:  # as its status says, less the summary and artifacts
            status = client.get(f"/v1/jobs/{job['id']}").json()
            for field in ("state", "labels", "created_at", "started_at", "finished_at", "verdict", "error"):
                assert job[field] == status[field], (field, job, status)
        assert client.get("/v1/jobs", params={"label.part": part, "state": "failed"}).json()["jobs"][0]["id"] \
            == bad["id"]
        with tenant_client(stack["url"], key="key-b") as other:
            assert other.get("/v1/jobs", params={"label.part": part}).json()["jobs"] == []
        metrics = client.get("/metrics").text
        assert 'abstand_jobs{state="succeeded",tenant="tenant-a"}' in metrics


def listing(client, part: str) -> list[dict]:
    pages, cursor = [], None
    while True:
        page = client.get("/v1/jobs", params={"label.part": part, "limit": 2, **({"cursor": cursor} if cursor
                                                                                   else {})}).json()
        pages += page["jobs"]
        cursor = page["next_cursor"]
        if cursor is None:
            return pages


def test_deleted_and_rebuilt_the_index_lists_the_same_and_a_missing_row_is_repaired(stack, stored_meshes):
    engine = create_engine(stack["database"])
    part = uuid.uuid4().hex[:8]
    with tenant_client(stack["url"]) as client:
        made = [submit(client, stored_meshes["fandisk.obj"], stored_meshes[actual], FAST, labels={"part": part})
                for actual in ("fandisk-20pct.obj", "corrupt.obj", "fandisk-20pct.obj", "fandisk-20pct.obj")]
        for job in made:
            wait_job(client, job["id"])
        before = listing(client, part)
        assert [j["id"] for j in before] == [j["id"] for j in made]
        with engine.begin() as connection:  # the database lost: every row gone
            for table in ("job_labels", "jobs", "batches", "webhooks", "index_state"):
                connection.execute(text(f"DELETE FROM {table}"))
        rebuilt = subprocess.run([sys.executable, "-m", "services.cli", "index", "rebuild"], env=stack["env"],
                                 cwd=REPO, capture_output=True, text=True, timeout=300)
        assert rebuilt.returncode == 0, rebuilt.stderr
        assert "index rebuilt from s3://" in rebuilt.stdout
        assert listing(client, part) == before

        with engine.begin() as connection:  # one row lost behind the service's back
            connection.execute(delete(jobs).where(jobs.c.tenant == "tenant-a", jobs.c.id == made[2]["id"]))
        assert [j["id"] for j in listing(client, part)] == [made[0]["id"], made[1]["id"], made[3]["id"]]
        wait_for(lambda: index_row(engine, made[2]["id"]), 75, "the watchdog to repair the row")  # every 30 s
        assert listing(client, part) == before
