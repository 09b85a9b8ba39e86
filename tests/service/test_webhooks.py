"""Webhook safety: where a callback may go (checked at submit and at every delivery), and no delivery lost
while Redis is down at the moment a job ends.

The stack tests run their own APIs and workers on a queue of their own (like test_faults.py): one API
with the tests' allow list (127.0.0.1/32), one with the default policy, and workers started per test.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import socket
import ssl
import threading
import time
import uuid
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest
from service_stack import (
    BUCKET,
    FAST,
    WEBHOOK_SECRET,
    WebhookReceiver,
    api_process,
    service_env,
    submit,
    tenant_client,
    wait_for,
    wait_job,
)

from services.jobs.callbacks import check_callback_url
from services.jobs.webhooks import post

QUEUE = "abstand-hooks"
LONG = {"sampling": {"count": 1_000_000}, "export": {"formats": []}}  # a few seconds: a mid-job to stop Redis in

# A test CA and a certificate it signed for the name callback.test only (EC P-256, valid until 2126).
CA_PEM = """-----BEGIN CERTIFICATE-----
MIIBmzCCAUGgAwIBAgIUFkMVHEdMrKKJF7E2m7tG1fYVnMswCgYIKoZIzj0EAwIw
GjEYMBYGA1UEAwwPQWJzdGFuZCB0ZXN0IENBMCAXDTI2MTIxMzE0MTI0OVoYDzIx
MjYxMTE5MTQxMjQ5WjAaMRgwFgYDVQQDDA9BYnN0YW5kIHRlc3QgQ0EwWTATBgcq
hkjOPQIBBggqhkjOPQMBBwNCAAT7VZHa+YTFfzHWAnW5F7fAL9RJ5QXIkb9lW8DI
cS25ObK+E/Wchg9iDyFSqDxD2eD6rfTrQBD9J2h3tQmHs99Do2MwYTAdBgNVHQ4E
FgQURIi4hueU/97LybSgsSIQP+X/bLEwHwYDVR0jBBgwFoAURIi4hueU/97LybSg
sSIQP+X/bLEwDwYDVR0TAQH/BAUwAwEB/zAOBgNVHQ8BAf8EBAMCAQYwCgYIKoZI
zj0EAwIDSAAwRQIgEBwKOpR3z4Z/Xkq7+G/YtGpH7AwqupABMnCZNk+3AxMCIQCs
lHH5VIKkd5cM8AZxSrOCV9pCXNX9M9eZLk24jtG6bg==
-----END CERTIFICATE-----
"""
LEAF_PEM = """-----BEGIN CERTIFICATE-----
MIIBxzCCAW2gAwIBAgIUMSnUSWCBZl+caUjZMsb5ZlzlHo0wCgYIKoZIzj0EAwIw
GjEYMBYGA1UEAwwPQWJzdGFuZCB0ZXN0IENBMCAXDTI2MTIxMzE0MTI0OVoYDzIx
MjYxMTE5MTQxMjQ5WjAYMRYwFAYDVQQDDA1jYWxsYmFjay50ZXN0MFkwEwYHKoZI
zj0CAQYIKoZIzj0DAQcDQgAEhE8Lz5krdJhHh+XQG0fihpf6u8DHAkVPsosfqlWZ
3ITG1dlLB2RISuJ7Jvcve7M55rcYiSkBw8UdYc0sXgcdJqOBkDCBjTAYBgNVHREE
ETAPgg1jYWxsYmFjay50ZXN0MAwGA1UdEwEB/wQCMAAwDgYDVR0PAQH/BAQDAgeA
MBMGA1UdJQQMMAoGCCsGAQUFBwMBMB8GA1UdIwQYMBaAFESIuIbnlP/ey8m0oLEi
ED/l/2yxMB0GA1UdDgQWBBS+RMAXArcDEdKkVbxLmAFrAIFiyzAKBggqhkjOPQQD
AgNIADBFAiEA0hVhqckXkcyv0avLHO60DUP1pVrAmMQOUogbF3Jxc5QCIGNnodG7
BTBgq3EFXfS/w4MNkJsRzq8/tgwFgKhRiokf
-----END CERTIFICATE-----
"""
LEAF_KEY = """-----BEGIN PRIVATE KEY-----
MIGHAgEAMBMGByqGSM49AgEGCCqGSM49AwEHBG0wawIBAQQghui4OYE5NoZBQvdY
LN8DOKNsukXgo5YztZLkqKYiESmhRANCAASETwvPmSt0mEeH5dAbR+KGl/q7wMcC
RU+yix+qVZnchMbV2UsHZEhK4nsm9y97sznmtxiJKQHDxR1hzSxeBx0m
-----END PRIVATE KEY-----
"""


def verify(delivery: dict, secret: str = WEBHOOK_SECRET) -> bool:
    """The receiver's side of the signature, from the documented scheme."""
    fields = dict(part.split("=", 1) for part in delivery["headers"]["Abstand-Signature"].split(","))
    headers = delivery["headers"]
    signed = f"{fields['t']}\n{headers['Abstand-Delivery']}\n{headers['Abstand-Event']}\n".encode() + delivery["body"]
    expected = hmac.new(secret.encode(), signed, hashlib.sha256).hexdigest()
    return hmac.compare_digest(fields["v2"], expected) and -30 < time.time() - int(fields["t"]) < 300


def resolver(table: dict[str, list[str]]):
    def resolve(host, port, type=0, **kwargs):
        return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", (address, port)) for address in table[host]]

    return resolve


@pytest.fixture()
def no_name_resolution(monkeypatch):
    """socket.getaddrinfo that refuses any name (addresses pass): a delivery must not resolve again."""
    real = socket.getaddrinfo

    def numeric_only(host, *args, **kwargs):
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in str(host) else socket.AF_INET, host)
        except OSError:
            raise AssertionError(f"the delivery resolved {host!r} again") from None
        return real(host, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", numeric_only)


@pytest.fixture()
def receiver():
    server = WebhookReceiver()
    yield server
    server.close()


class TLSReceiver:
    """An HTTPS server on 127.0.0.1 serving the callback.test certificate; records SNI and Host."""

    def __init__(self, tmp_path):
        (tmp_path / "leaf.pem").write_text(LEAF_PEM + LEAF_KEY)
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(tmp_path / "leaf.pem")
        self.server_names, self.hosts = [], []
        context.sni_callback = lambda sock, name, ctx: self.server_names.append(name)
        hosts = self.hosts

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                hosts.append(self.headers["Host"])
                self.send_response(204)
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.socket = context.wrap_socket(self.server.socket, server_side=True)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def test_a_delivery_connects_to_the_checked_address_and_sends_the_name_as_host(receiver, no_name_resolution):
    port = int(receiver.url.rsplit(":", 1)[1])
    target = check_callback_url(f"http://mes.plant:{port}/in?line=2", allowed="127.0.0.1/32",
                                resolve=resolver({"mes.plant": ["127.0.0.1"]}))
    response = post(target, b'{"id": 1}', {"Content-Type": "application/json"}, 5)
    assert response.status_code == 200
    (delivery,) = receiver.requests("/in?line=2")
    assert delivery["headers"]["Host"] == f"mes.plant:{port}" and delivery["body"] == b'{"id": 1}'


def test_a_delivery_tries_the_next_checked_address_when_one_refuses_the_connection(receiver, no_name_resolution):
    port = int(receiver.url.rsplit(":", 1)[1])  # the receiver listens on 127.0.0.1 only, not on 127.0.0.3
    target = check_callback_url(f"http://two.plant:{port}/two", allowed="127.0.0.0/8",
                                resolve=resolver({"two.plant": ["127.0.0.3", "127.0.0.1"]}))
    assert target.addresses == ("127.0.0.3", "127.0.0.1")
    assert post(target, b"{}", {}, 5).status_code == 200
    assert len(receiver.requests("/two")) == 1


def test_https_to_a_checked_address_presents_the_name_for_sni_and_the_certificate_check(tmp_path,
                                                                                         no_name_resolution):
    server = TLSReceiver(tmp_path)
    trust = ssl.create_default_context(cadata=CA_PEM)
    try:
        lookup = resolver({"callback.test": ["127.0.0.1"], "other.test": ["127.0.0.1"]})
        target = check_callback_url(f"https://callback.test:{server.port}/hook", allowed="127.0.0.1/32",
                                    resolve=lookup)
        assert post(target, b"{}", {}, 5, verify=trust).status_code == 204
        assert server.server_names == ["callback.test"] and server.hosts == [f"callback.test:{server.port}"]
        # The certificate is checked against the name, not the address connected to: a name it does not
        # carry fails although the address is the same.
        wrong = check_callback_url(f"https://other.test:{server.port}/hook", allowed="127.0.0.1/32", resolve=lookup)
        with pytest.raises(httpx.ConnectError, match="certificate verify failed"):
            post(wrong, b"{}", {}, 5, verify=trust)
        assert server.hosts == [f"callback.test:{server.port}"]
    finally:
        server.close()


def test_attempts_the_broker_refused_are_published_once_it_takes_them_keeping_their_delay():
    from services.jobs.producer import Producer

    class Broker:  # refuses the first three publications, like Redis while it is down
        def __init__(self):
            self.refusals, self.taken = 3, []

        def send_task(self, name, args, queue, countdown=None):
            if self.refusals:
                self.refusals -= 1
                raise ConnectionRefusedError("Error 111 connecting to 127.0.0.1:6379")
            self.taken.append((name, args, queue, countdown, time.time()))

    broker = Broker()
    producer = Producer(broker)
    resender = producer.resender
    resender.first, resender.longest = 0.05, 0.1
    due = time.time() + 1.0
    producer.send_webhook(["tenant-a", "job-1", 2, "abstand"], countdown=1.0)
    producer.send_webhook(["tenant-a", "job-2", 1, "abstand"])
    wait_for(lambda: len(broker.taken) == 2 and resender.thread is None, 5, "both to be published")
    (name, args, queue, countdown, at), (_, args_2, _, countdown_2, _) = broker.taken
    assert (name, args, queue) == ("abstand.deliver_webhook", ["tenant-a", "job-1", 2, "abstand"], "abstand.webhooks")
    assert at + countdown == pytest.approx(due, abs=0.05)  # the retry still goes out when it was due
    assert args_2 == ["tenant-a", "job-2", 1, "abstand"] and countdown_2 is None
    assert resender.pending == []


# The real stack ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def queue_env(redis_server, proxy):
    return service_env(redis_server.url, proxy.endpoint, ABSTAND_QUEUE=QUEUE)


@pytest.fixture(scope="module")
def strict_api(queue_env, stack_dir, stored_meshes):
    """An API with the default callback policy (no allow list)."""
    proc, url = api_process(dict(queue_env, ABSTAND_CALLBACK_ALLOWED_NETWORKS=""), stack_dir, name="strict-api")
    yield url
    proc.stop()


def refused(client, stored_meshes, url: str, labels: dict) -> dict:
    response = client.post("/v1/jobs", json={"reference": stored_meshes["fandisk.obj"], "labels": labels,
                                             "actual": stored_meshes["fandisk-20pct.obj"], "callback_url": url})
    assert response.status_code == 422, response.text
    problem = response.json()
    assert problem["type"] == "/problems/invalid-job" and problem["errors"][0]["loc"] == "callback_url"
    return problem


def test_a_callback_to_the_cloud_metadata_address_is_refused_at_submit_and_nothing_is_queued(
        queue_client, stored_meshes, live):
    labels = {"probe": uuid.uuid4().hex}
    depth = live.llen(QUEUE)
    for url in ("http://169.254.169.254/latest/meta-data/iam/", "http://[::ffff:169.254.169.254]/"):
        problem = refused(queue_client, stored_meshes, url, labels)
        assert "169.254.169.254" in problem["detail"] and "link-local" in problem["detail"]
    assert queue_client.get("/v1/jobs", params={"label.probe": labels["probe"]}).json()["jobs"] == []
    assert live.llen(QUEUE) == depth


def test_the_allow_list_lets_exactly_its_networks_through(queue_client, stored_meshes):
    # The tests' stack allows 127.0.0.1/32 (the receivers' address), not the rest of loopback.
    problem = refused(queue_client, stored_meshes, "http://127.0.0.2:6379/", {})
    assert "127.0.0.2" in problem["detail"] and "loopback" in problem["detail"]
    accepted = queue_client.post("/v1/jobs", json={"reference": "tenant-a/meshes/none.obj", "actual": "x",
                                              "callback_url": "http://127.0.0.1:9/hook"})
    assert accepted.json()["type"] == "/problems/input-not-found"  # past the callback check, stopped later


def test_loopback_and_names_that_resolve_to_it_are_refused_by_default(strict_api, stored_meshes):
    with tenant_client(strict_api) as strict:
        for url, shown in (("http://127.0.0.1:6379/", "127.0.0.1"), ("http://[::1]:8000/", "::1"),
                           ("http://localhost:8000/hook", "'localhost' resolves to 127.0.0.1"),
                           ("http://0.0.0.0:8000/", "0.0.0.0")):
            problem = refused(strict, stored_meshes, url, {})
            assert shown in problem["detail"] and ("loopback" in problem["detail"] or "unspecified" in
                                                   problem["detail"])


def webhook_settled(client, job_id):
    webhook = client.get(f"/v1/jobs/{job_id}").json()["webhook"]
    return webhook if webhook["state"] in ("delivered", "failed") else None


def test_a_delivery_checks_the_policy_again_and_records_a_refusal_without_retrying(
        queue_client, workers, stored_meshes, receiver):
    workers("w-hook-strict", ABSTAND_CALLBACK_ALLOWED_NETWORKS="")  # the API allowed it; the worker does not
    path = f"/refused/{uuid.uuid4().hex}"
    job = submit(queue_client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"], FAST,
                 callback_url=receiver.url + path)
    assert wait_job(queue_client, job["id"])[-1]["state"] == "succeeded"
    webhook = wait_for(lambda: webhook_settled(queue_client, job["id"]), 30, "the webhook to settle")
    assert webhook["state"] == "failed"
    (attempt,) = webhook["attempts"]
    assert attempt["status_code"] is None and attempt["error"].startswith("refused: ")
    assert "127.0.0.1" in attempt["error"] and "loopback" in attempt["error"]
    assert receiver.requests(path) == []


def wait_running(live, job_id, stage: str, timeout=60):
    def check():
        record = live.hgetall(f"abstand:job:{job_id}")
        return record.get("state") == "running" and json.loads(record.get("progress") or "{}").get("stage") == stage

    wait_for(check, timeout, f"job {job_id} in {stage}", 0.02)


def end_job_while_redis_is_down(queue_client, stored_meshes, receiver, live, redis_server, s3, worker, path) -> str:
    """Submit a long job, stop Redis while it measures; return once it ended and its webhook was not queued."""
    job_id = submit(queue_client, stored_meshes["stanford-bunny.obj"], stored_meshes["bunny-10pct.obj"], LONG,
                    callback_url=receiver.url + path)["id"]
    wait_running(live, job_id, "distances")
    redis_server.stop()
    key = f"svc/tenant-a/jobs/{job_id}/manifest.json"
    manifest = wait_for(lambda: json.loads(s3.get_object(Bucket=BUCKET, Key=key)["Body"].read()), 60,
                        "the job to end")
    assert manifest["state"] == "succeeded"
    wait_for(lambda: f"job {job_id}: webhook attempt 1 not queued" in worker.log.read_text(errors="replace"), 30,
             "the worker to fail to queue the webhook")
    assert receiver.requests(path) == []
    return job_id


def assert_delivered_once(queue_client, receiver, job_id, path):
    (delivery,) = wait_for(lambda: receiver.requests(path), 60, "the webhook after Redis came back")
    # Only the watchdog's recovery of the job sets its live state (the worker could not); it may queue the
    # webhook a second time, and that copy must not reach the receiver.
    final = wait_for(lambda: (s := queue_client.get(f"/v1/jobs/{job_id}").json())["state"] == "succeeded" and s, 30,
                     "the watchdog to recover the job")
    time.sleep(2)
    assert len(receiver.requests(path)) == 1
    assert verify(delivery) and delivery["headers"]["Abstand-Delivery"] == f"{job_id}.1"
    body = json.loads(delivery["body"])
    assert body["id"] == job_id and body["state"] == "succeeded"
    assert body["summary"] == final["summary"]
    assert final["webhook"]["state"] == "delivered"
    assert [(a["attempt"], a["status_code"]) for a in final["webhook"]["attempts"]] == [(1, 200)]


def test_a_webhook_is_delivered_once_when_redis_is_down_as_the_job_ends(
        queue_client, workers, stored_meshes, receiver, live, redis_server, s3):
    worker = workers("w-hook-outage")
    path = f"/outage/{uuid.uuid4().hex}"
    try:
        job_id = end_job_while_redis_is_down(queue_client, stored_meshes, receiver, live, redis_server, s3, worker, path)
        time.sleep(2)  # down a while longer: the worker keeps trying in the background
    finally:
        redis_server.start()
    assert_delivered_once(queue_client, receiver, job_id, path)
    assert f"job {job_id}: webhook attempt 1 queued after all" in worker.log.read_text(errors="replace")


def test_a_webhook_is_delivered_once_when_the_worker_that_ended_the_job_dies_before_redis_is_back(
        queue_client, workers, stored_meshes, receiver, live, redis_server, s3):
    worker = workers("w-hook-doomed")
    path = f"/doomed/{uuid.uuid4().hex}"
    try:
        job_id = end_job_while_redis_is_down(queue_client, stored_meshes, receiver, live, redis_server, s3, worker, path)
        worker.kill_group()  # its background retry dies with it
    finally:
        redis_server.start()
    rescuer = workers("w-hook-rescuer")  # a watchdog finds the job still marked running, with a manifest
    assert_delivered_once(queue_client, receiver, job_id, path)
    # Every worker on this Redis runs a watchdog (the session's too): whichever recovered the job says so.
    logs = [log.read_text(errors="replace") for log in rescuer.log.parent.glob("*.log")]
    assert any(f"job {job_id} ended while its end could not be recorded" in text for text in logs)


def test_a_job_ending_while_storage_is_down_is_recorded_and_its_webhook_sent_once_when_it_is_back(
        queue_client, workers, stored_meshes, receiver, live, proxy, s3):
    workers("w-store-outage", ABSTAND_STORAGE_ATTEMPTS="2", ABSTAND_STORAGE_BACKOFF="0.1",
            ABSTAND_WATCHDOG_INTERVAL="1")
    path = f"/store-outage/{uuid.uuid4().hex}"
    job_id = submit(queue_client, stored_meshes["stanford-bunny.obj"], stored_meshes["bunny-10pct.obj"], LONG,
                    callback_url=receiver.url + path)["id"]
    wait_running(live, job_id, "distances")
    proxy.break_()
    try:  # down for longer than the job's retries: it ends (failed: its uploads failed) with nowhere to write
        # the worker marks the job failed, then holds its outcome: two writes, so wait for both
        wait_for(lambda: live.hget(f"abstand:job:{job_id}", "state") == "failed"
                 and live.sismember("abstand:held", job_id), 90, "the job to end, held", 0.05)
        assert live.ttl(f"abstand:job:{job_id}") == -1
        held = queue_client.get(f"/v1/jobs/{job_id}").json()
        assert held["state"] == "failed" and held["error"]["type"] == "storage-unavailable"
        time.sleep(3)  # several watchdog sweeps while the store is still down
        assert receiver.requests(path) == []
    finally:
        proxy.broken = False
    (delivery,) = wait_for(lambda: receiver.requests(path), 60, "the webhook once the store is back")
    key = f"svc/tenant-a/jobs/{job_id}/manifest.json"
    manifest = json.loads(s3.get_object(Bucket=BUCKET, Key=key)["Body"].read())
    assert manifest["state"] == "failed" and manifest["error"]["type"] == "storage-unavailable"
    assert not live.sismember("abstand:held", job_id) and live.ttl(f"abstand:job:{job_id}") > 0
    assert json.loads(delivery["body"])["state"] == "failed"
    time.sleep(3)
    assert len(receiver.requests(path)) == 1
