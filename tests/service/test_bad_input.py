"""Bad input gets its status code and problem type (RFC 9457), and no worker crashes on it."""

from __future__ import annotations

import httpx
import pytest
from service_stack import FAST, submit, wait_job

PROBLEM = "application/problem+json"


def assert_problem(response: httpx.Response, status: int, slug: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["type"] == f"/problems/{slug}" and body["status"] == status
    assert body["title"] and body["detail"] and "Traceback" not in body["detail"]
    return body


def job_body(stored_meshes, **fields):
    body = {"reference": stored_meshes["fandisk.obj"], "actual": stored_meshes["fandisk-20pct.obj"],
            "overrides": FAST}
    body.update(fields)
    return body


def test_malformed_json_is_a_422_malformed_request(client):
    response = client.post("/v1/jobs", content=b'{"reference": "tenant-a/x.obj",', headers={
        "content-type": "application/json"})
    assert "not valid JSON" in assert_problem(response, 422, "malformed-request")["detail"]


def test_a_json_array_is_not_a_job(client):
    assert_problem(client.post("/v1/jobs", json=[1, 2]), 422, "malformed-request")


def test_an_unknown_job_field_is_named(client, stored_meshes):
    body = assert_problem(client.post("/v1/jobs", json=job_body(stored_meshes, refrence="x")), 422, "invalid-job")
    assert {"loc": "refrence", "msg": "Extra inputs are not permitted"} in body["errors"]


def test_an_unknown_preset_key_is_named_with_its_path(client, stored_meshes):
    response = client.post("/v1/jobs", json=job_body(stored_meshes, overrides={"sampling": {"cuont": 5}}))
    body = assert_problem(response, 422, "invalid-preset")
    assert body["errors"] == [{"loc": "sampling.cuont", "msg": "unknown key"}]


def test_an_unknown_builtin_preset_is_a_422(client, stored_meshes):
    body = assert_problem(client.post("/v1/jobs", json=job_body(stored_meshes, preset="asymetric")), 422,
                          "invalid-preset")
    assert "asymetric" in body["detail"]


def test_a_missing_input_object_is_a_422_naming_it(client, stored_meshes):
    response = client.post("/v1/jobs", json=job_body(stored_meshes, actual="tenant-a/meshes/nope.obj"))
    body = assert_problem(response, 422, "input-not-found")
    assert "tenant-a/meshes/nope.obj" in body["detail"] and body["errors"][0]["loc"] == "actual"


@pytest.mark.parametrize("ref", [
    "tenant-b/meshes/fandisk.obj",  # another tenant's prefix
    "tenant-a/../tenant-b/meshes/fandisk.obj",
    "/etc/passwd",
    "s3://another-bucket/svc/tenant-a/meshes/fandisk.obj",
    "s3://abstand/elsewhere/tenant-a/meshes/fandisk.obj",
    "https://example.com/scan.obj",
    "file:///etc/passwd",
    "upload:../../tenant-b/x",
])
def test_an_input_outside_the_tenants_prefix_is_refused(client, stored_meshes, ref):
    body = assert_problem(client.post("/v1/jobs", json=job_body(stored_meshes, reference=ref)), 422, "invalid-input")
    assert body["errors"][0]["loc"] == "reference"


def test_a_full_s3_uri_inside_the_store_is_accepted(client, stored_meshes):
    uri = f"s3://abstand/svc/{stored_meshes['fandisk.obj']}"
    final = wait_job(client, submit(client, uri, stored_meshes["fandisk-20pct.obj"])["id"])[-1]
    assert final["state"] == "succeeded", final["error"]


def test_a_wrong_or_missing_api_key_is_a_401(api_url):
    for headers in ({"Authorization": "Bearer not-a-key"}, {}):
        response = httpx.get(f"{api_url}/v1/presets", headers=headers)
        assert_problem(response, 401, "unauthorized")
        assert response.headers["www-authenticate"] == "Bearer"


def test_an_upload_over_the_limit_is_a_413(client):
    too_big = b"v 0 0 0\n" * (4 * 1024 * 1024 // 8 + 1024)  # over ABSTAND_MAX_UPLOAD_BYTES (4 MiB)
    response = client.post("/v1/jobs", files={"reference": ("a.obj", too_big), "actual": ("b.obj", b"v 0 0 0\n")})
    assert_problem(response, 413, "upload-too-large")


def test_a_streamed_upload_over_the_limit_is_a_413_too(client):
    def chunks():  # no Content-Length: the limit applies while the body streams
        yield b'--zzz\r\nContent-Disposition: form-data; name="file"; filename="a.obj"\r\n\r\n'
        for _ in range(5):
            yield b"v 0 0 0\n" * (1024 * 1024 // 8)
        yield b"\r\n--zzz--\r\n"

    response = client.post("/v1/uploads", content=chunks(), headers={
        "content-type": "multipart/form-data; boundary=zzz"})
    assert_problem(response, 413, "upload-too-large")


def test_an_unsupported_content_type_is_a_415(client):
    assert_problem(client.post("/v1/jobs", content=b"x", headers={"content-type": "text/plain"}), 415,
                   "unsupported-media-type")


def test_an_unknown_job_is_a_404(client):
    assert_problem(client.get("/v1/jobs/0123456789abcdef0123456789abcdef"), 404, "unknown-job")
    assert_problem(client.get("/v1/jobs/not-a-job-id"), 404, "unknown-job")


def test_a_corrupt_mesh_fails_the_job_at_once_with_the_cores_message_and_the_worker_carries_on(
        client, stored_meshes, redis_server):
    job = submit(client, stored_meshes["fandisk.obj"], stored_meshes["corrupt.obj"])
    final = wait_job(client, job["id"])[-1]
    assert final["state"] == "failed"
    assert final["error"]["type"] == "invalid-input"
    assert "tenant-a/meshes/corrupt.obj" in final["error"]["detail"]
    assert "/tmp" not in final["error"]["detail"]  # names the stored object, not the worker's copy
    import redis

    assert int(redis.Redis(port=redis_server.port).get(f"abstand:starts:{job['id']}")) == 1  # never retried
    again = wait_job(client, submit(client, stored_meshes["fandisk.obj"], stored_meshes["fandisk-20pct.obj"])["id"])
    assert again[-1]["state"] == "succeeded"
