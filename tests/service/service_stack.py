"""Real servers for the service tests, on free loopback ports: redis-server, SeaweedFS, workers, the API.

Each is a subprocess in its own process group, so a test can kill a worker whole (kill -9 the group),
and every fixture stops what it started.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
S3_KEY, S3_SECRET, BUCKET = "abstand-test", "abstand-test-secret", "abstand"
S3_READER_KEY, S3_READER_SECRET = "abstand-reader", "abstand-reader-secret"  # Read and List only
WEBHOOK_SECRET = "abstand-test-webhook-secret"
TERMINAL = ("succeeded", "failed", "cancelled")
MESHES = ("fandisk.obj", "fandisk-20pct.obj", "spot.obj", "stanford-bunny.obj", "bunny-10pct.obj")
TEST_INDEX = "ABSTAND_TEST_DATABASE_URL"  # set for the session by conftest.py
FAST = {"sampling": {"count": 20000}, "export": {"formats": []}}  # about a second a job


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except Exception:  # noqa: BLE001 - the server is not up yet
            value = None
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"{what} not within {timeout} s")


class Process:
    """A server subprocess in its own session (process group), logging to a file."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, env: dict | None = None):
        self.name, self.argv, self.env = name, argv, env
        self.log = log_dir / f"{name}.log"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Process:
        with open(self.log, "ab") as handle:
            self.proc = subprocess.Popen(self.argv, stdout=handle, stderr=subprocess.STDOUT, env=self.env,
                                         start_new_session=True, cwd=REPO)
        return self

    def kill_group(self) -> None:
        """kill -9 the process and all its children at once, as a host crash would."""
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    def stop(self, timeout: float = 10) -> None:
        if not self.proc or self.proc.poll() is not None:
            return
        os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill_group()

    def tail(self, n: int = 40) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:]) if self.log.exists() else ""


class Redis(Process):
    def __init__(self, log_dir: Path):
        self.port = free_port()
        data = log_dir / "redis-data"
        data.mkdir(exist_ok=True)
        # Append-only with fsync per write: queued jobs survive a stop and start, as in production.
        super().__init__("redis", ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1",
                                   "--save", "", "--appendonly", "yes", "--appendfsync", "always",
                                   "--dir", str(data), "--protected-mode", "no"], log_dir)
        self.url = f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> Redis:
        super().start()
        import redis

        client = redis.Redis(port=self.port, socket_connect_timeout=0.5)
        wait_for(client.ping, 20, "redis-server")
        return self


class SeaweedFS(Process):
    """``weed mini`` serving S3 (SigV4 enforced) with one bucket and one identity."""

    def __init__(self, log_dir: Path):
        data = log_dir / "weed-data"
        data.mkdir(exist_ok=True)
        config = log_dir / "s3.json"
        config.write_text(json.dumps({"identities": [{
            "name": "abstand", "credentials": [{"accessKey": S3_KEY, "secretKey": S3_SECRET}],
            "actions": ["Admin", "Read", "Write", "List", "Tagging"]}, {
            "name": "reader", "credentials": [{"accessKey": S3_READER_KEY, "secretKey": S3_READER_SECRET}],
            "actions": ["Read", "List"]}]}))
        ports = {name: free_port() for name in (
            "master.port", "master.port.grpc", "volume.port", "volume.port.grpc", "filer.port", "filer.port.grpc",
            "s3.port", "s3.port.grpc", "webdav.port", "admin.port", "admin.port.grpc", "s3.port.iceberg",
            "s3.port.lance")}
        self.s3_port = ports["s3.port"]
        weed = str(Path(sys.executable).with_name("weed"))
        argv = [weed, "mini", f"-dir={data}", "-ip=127.0.0.1", "-ip.bind=127.0.0.1", "-master.telemetry=false",
                f"-s3.config={config}", f"-bucket={BUCKET}", "-admin.ui=false"]
        argv += [f"-{name}={port}" for name, port in ports.items()]
        super().__init__("seaweedfs", argv, log_dir)
        self.endpoint = f"http://127.0.0.1:{self.s3_port}"

    def client(self, endpoint: str | None = None):
        import boto3
        from botocore.config import Config

        return boto3.client("s3", endpoint_url=endpoint or self.endpoint, aws_access_key_id=S3_KEY,
                            aws_secret_access_key=S3_SECRET, region_name="us-east-1",
                            config=Config(signature_version="s3v4", s3={"addressing_style": "path"}))

    def start(self) -> SeaweedFS:
        super().start()
        client = self.client()
        wait_for(lambda: client.put_object(Bucket=BUCKET, Key="ready", Body=b"1"), 60, "SeaweedFS S3", 0.3)
        return self


class FaultProxy:
    """A TCP proxy in front of the S3 port that a test can switch to drop every connection.

    The code under test talks to the proxy as to any S3 endpoint; ``broken = True`` is a network
    fault between the worker and the store, nothing the code can tell from a real one.
    """

    def __init__(self, target_port: int):
        self.target_port, self.port = target_port, free_port()
        self.broken = False
        self.dropped = 0
        self.server = socket.create_server(("127.0.0.1", self.port))
        self.server.settimeout(0.2)
        self.conns: list[socket.socket] = []
        self.stopped = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def break_(self) -> None:
        self.broken = True
        for conn in list(self.conns):
            _close(conn)

    def _accept(self):
        while not self.stopped.is_set():
            try:
                client, _ = self.server.accept()
            except OSError:
                continue
            if self.broken:
                self.dropped += 1
                _close(client)
                continue
            upstream = socket.create_connection(("127.0.0.1", self.target_port))
            self.conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src, dst):
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            _close(src)
            _close(dst)

    def close(self):
        self.stopped.set()
        self.server.close()
        for conn in list(self.conns):
            _close(conn)


def _close(conn):
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()


def service_env(redis_url: str, s3_endpoint: str, **extra) -> dict:
    """The environment the API and the workers run with in the tests."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ABSTAND_")}
    env.update({
        "ABSTAND_BROKER_URL": redis_url,
        "ABSTAND_STORAGE_URL": f"s3://{BUCKET}/svc",
        "ABSTAND_S3_ENDPOINT_URL": s3_endpoint,
        "ABSTAND_S3_ACCESS_KEY_ID": S3_KEY,
        "ABSTAND_S3_SECRET_ACCESS_KEY": S3_SECRET,
        "ABSTAND_API_KEYS": "key-a:tenant-a,key-b:tenant-b",
        "ABSTAND_MAX_UPLOAD_BYTES": str(4 * 1024 * 1024),
        "ABSTAND_SOFT_TIME_LIMIT": "60",
        "ABSTAND_HARD_TIME_LIMIT": "75",
        "ABSTAND_VISIBILITY_TIMEOUT": "600",
        "ABSTAND_HEARTBEAT_INTERVAL": "1",
        "ABSTAND_HEARTBEAT_TIMEOUT": "6",
        "ABSTAND_WATCHDOG_INTERVAL": "1",
        "ABSTAND_PROGRESS_INTERVAL": "0.2",
        "ABSTAND_STORAGE_ATTEMPTS": "3",
        "ABSTAND_STORAGE_BACKOFF": "0.5",
        "ABSTAND_WEBHOOK_SECRET": WEBHOOK_SECRET,
        "ABSTAND_WEBHOOK_ATTEMPTS": "4",
        "ABSTAND_WEBHOOK_BACKOFF": "0.3",
        "ABSTAND_WEBHOOK_TIMEOUT": "5",
        "ABSTAND_CALLBACK_ALLOWED_NETWORKS": "127.0.0.1/32",  # the tests' receivers listen on loopback
        "PYTHONUNBUFFERED": "1",
    })
    if os.environ.get(TEST_INDEX):  # the session's one index, as its one store (conftest: index_database)
        env["ABSTAND_DATABASE_URL"] = os.environ[TEST_INDEX]
    env.update(extra)
    return env


def worker_process(name: str, env: dict, log_dir: Path, concurrency: int = 1) -> Process:
    code = f"from worker.app import run_worker; run_worker({concurrency})"
    return Process(name, [sys.executable, "-c", code], log_dir, env)


def wait_worker_ready(worker: Process, timeout: float = 90) -> None:
    wait_for(lambda: "ready." in worker.log.read_text(errors="replace"), timeout, f"worker {worker.name}", 0.2)


def api_process(env: dict, log_dir: Path, name: str = "api") -> tuple[Process, str]:
    port = free_port()
    code = f"from api.server import run_api; run_api('127.0.0.1', {port})"
    proc = Process(name, [sys.executable, "-c", code], log_dir, env).start()
    url = f"http://127.0.0.1:{port}"
    wait_for(lambda: httpx.get(url + "/healthz", timeout=1).status_code == 200, 60, "the API")
    return proc, url


def tenant_client(base_url: str, key: str = "key-a") -> httpx.Client:
    """An HTTP client of the API at ``base_url`` that authenticates as the tenant of ``key``."""
    return httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {key}"}, timeout=30)


def wait_job(client: httpx.Client, job_id: str, timeout: float = 90, until=TERMINAL, interval=0.05,
             exports: bool = True) -> list[dict]:
    """Poll a job until its state is in ``until`` and, with ``exports``, a succeeded job's exports are no
    longer being written (``exports`` "stored", "failed" or "none": every artifact it will have is
    listed); return every snapshot seen (the last one last)."""
    snapshots, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        response = client.get(f"/v1/jobs/{job_id}")
        if response.status_code == 200:
            snapshots.append(response.json())
            last = snapshots[-1]
            if last["state"] in until and not (exports and last.get("exports") == "writing"):
                return snapshots
        time.sleep(interval)
    last = snapshots[-1] if snapshots else None
    raise TimeoutError(f"job {job_id} not {until} within {timeout} s; last seen: {last}")


def submit(client: httpx.Client, reference: str, actual: str, overrides=None, **fields) -> dict:
    body = {"reference": reference, "actual": actual, "overrides": FAST if overrides is None else overrides}
    body.update(fields)
    response = client.post("/v1/jobs", json=body)
    assert response.status_code == 202, response.text
    return response.json()


class WebhookReceiver:
    """An HTTP server on loopback that records every POST; ``fail_first[path] = n`` answers 500 n times first."""

    def __init__(self):
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        receiver = self
        self.received: list[dict] = []
        self.fail_first: dict[str, int] = {}
        self.lock = threading.Lock()

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # the http.server interface names it
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                with receiver.lock:
                    seen = sum(1 for r in receiver.received if r["path"] == self.path)
                    code = 500 if seen < receiver.fail_first.get(self.path, 0) else 200
                    receiver.received.append({"path": self.path, "headers": dict(self.headers), "body": body,
                                              "at": time.time(), "answered": code})
                self.send_response(code)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def requests(self, path: str) -> list[dict]:
        with self.lock:
            return [r for r in self.received if r["path"] == path]

    def close(self):
        self.server.shutdown()
        self.server.server_close()
