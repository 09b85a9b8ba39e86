"""The service stack for the tests: redis-server, SeaweedFS behind a fault proxy, a worker and the API.

Session-scoped: started once, stopped at the end. Fault tests that kill workers build their own
workers and API on a queue of their own (see test_faults.py).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import pytest
from service_stack import (
    BUCKET,
    MESHES,
    FaultProxy,
    Redis,
    SeaweedFS,
    api_process,
    service_env,
    tenant_client,
    wait_worker_ready,
    worker_process,
)


@pytest.fixture(scope="session")
def stack_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("stack")


@pytest.fixture(scope="session", autouse=True)
def index_database(stack_dir):
    """The results index of the session's stack: one SQLite file, as there is one store. Every API and
    worker the tests start gets it as ABSTAND_DATABASE_URL (service_env)."""
    import os

    from service_stack import TEST_INDEX

    url = f"sqlite:///{stack_dir / 'index.sqlite3'}"
    os.environ[TEST_INDEX] = url
    yield url
    os.environ.pop(TEST_INDEX, None)


@pytest.fixture(scope="session")
def redis_server(stack_dir):
    server = Redis(stack_dir).start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def seaweed(stack_dir):
    server = SeaweedFS(stack_dir).start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def proxy(seaweed):
    fault_proxy = FaultProxy(seaweed.s3_port)
    yield fault_proxy
    fault_proxy.close()


@pytest.fixture(scope="session")
def s3(seaweed):
    """A boto3 client straight to SeaweedFS (not through the proxy), to lay out and inspect objects."""
    return seaweed.client()


@pytest.fixture(scope="session")
def stored_meshes(s3, meshes_dir) -> dict[str, str]:
    """The shared meshes under tenant-a's prefix, plus a corrupt one: {file name: job key}."""
    keys = {}
    for name in MESHES:
        s3.upload_file(str(meshes_dir / name), BUCKET, f"svc/tenant-a/meshes/{name}")
        keys[name] = f"tenant-a/meshes/{name}"
    s3.put_object(Bucket=BUCKET, Key="svc/tenant-a/meshes/corrupt.obj", Body=b"v 0 0 zero\nf 1 2 3 4\n\x00\xff")
    keys["corrupt.obj"] = "tenant-a/meshes/corrupt.obj"
    s3.upload_file(str(meshes_dir / "fandisk.obj"), BUCKET, "svc/tenant-b/meshes/fandisk.obj")
    return keys


@pytest.fixture(scope="session")
def env(redis_server, proxy) -> dict:
    return service_env(redis_server.url, proxy.endpoint)


@pytest.fixture(scope="session")
def worker(env, stack_dir, stored_meshes):
    proc = worker_process("worker", env, stack_dir, concurrency=2).start()
    wait_worker_ready(proc)
    yield proc
    proc.stop()


@pytest.fixture(scope="session")
def api_url(env, stack_dir, worker):
    proc, url = api_process(env, stack_dir)
    yield url
    proc.stop()


@pytest.fixture()
def client(api_url):
    with tenant_client(api_url) as c:
        yield c


@pytest.fixture()
def live(redis_server):
    """Redis itself, to watch the service's records, leases and metrics from a test."""
    import redis as redis_py

    return redis_py.Redis(port=redis_server.port, decode_responses=True)


@pytest.fixture(scope="module")
def queue_api(queue_env, stack_dir, stored_meshes):
    """An API on the module's own queue (its ``queue_env`` fixture): its URL."""
    proc, url = api_process(queue_env, stack_dir, name=f"{queue_env['ABSTAND_QUEUE']}-api")
    yield url
    proc.stop()


@pytest.fixture()
def queue_client(queue_api):
    """An HTTP client of the module's API, as tenant-a."""
    with tenant_client(queue_api) as c:
        yield c


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test's report ends with the last lines of the logs of the workers it started: their
    temporary folder may be gone by the time anyone looks."""
    report = yield
    if report.when == "call" and report.failed:
        started = [proc for proc in getattr(item, "abstand_workers", ()) if proc.proc and proc.proc.poll() is None]
        for proc in started:  # every thread's stack into its log (services.logs.stacks_on_signal)
            with contextlib.suppress(OSError):
                os.killpg(proc.proc.pid, signal.SIGUSR2)
        time.sleep(1.0 if started else 0)
        for proc in getattr(item, "abstand_workers", ()):
            report.sections.append((f"worker {proc.name}: the end of its log", proc.tail(150)))
    return report


@pytest.fixture()
def workers(request, queue_env, stack_dir):
    """Start workers by name on the module's own queue (its ``queue_env`` fixture), one pool child each, with
    optional environment overrides; every one is stopped after the test (a failed test's report ends with
    the last lines of their logs: pytest_runtest_makereport)."""
    started = request.node.abstand_workers = []

    def start(name, **env_overrides):
        proc = worker_process(name, dict(queue_env, **env_overrides), stack_dir, concurrency=1).start()
        started.append(proc)
        wait_worker_ready(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()



@pytest.fixture(scope="session")
def postgres():
    """A real PostgreSQL server on loopback for the session (see postgres_server.py)."""
    from postgres_server import Postgres

    server = Postgres().start()
    yield server
    server.stop()
