"""The storage interface, the same tests on the filesystem and on a real S3 server (SeaweedFS, SigV4)."""

from __future__ import annotations

import base64
import io
import json
import time
import zlib

import httpx
import numpy as np
import pytest
from service_stack import BUCKET, S3_KEY, S3_SECRET

from services import jobs
from services.errors import AbstandInputError
from services.jobs.settings import Settings
from services.jobs.storage import FileStorage, ObjectNotFound, S3Storage, StorageError, open_storage


@pytest.fixture(params=["file", "s3"])
def store(request, tmp_path, seaweed):
    if request.param == "file":
        return FileStorage(tmp_path / "store")
    prefix = f"unit-{time.monotonic_ns()}"
    return S3Storage(BUCKET, prefix, endpoint_url=seaweed.endpoint, access_key_id=S3_KEY,
                     secret_access_key=S3_SECRET)


def test_objects_round_trip_from_bytes_files_and_open_handles(store, tmp_path):
    source = tmp_path / "in.obj"
    source.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert store.put_file("t/a/in.obj", source) == source.stat().st_size
    with open(source, "rb") as handle:
        assert store.put_file("t/a/again.obj", handle) == source.stat().st_size
    assert store.put_bytes("t/a/b.json", b'{"x": 1}') == 8
    out = tmp_path / "out.obj"
    store.get_file("t/a/in.obj", out)
    assert out.read_bytes() == source.read_bytes() == store.get_bytes("t/a/again.obj")
    assert store.size("t/a/b.json") == 8 and store.size("t/a/none") is None
    store.put_bytes("t/a/b.json", b"{}")  # deterministic names: a rewrite replaces
    assert store.get_bytes("t/a/b.json") == b"{}"
    store.check()


def test_folders_and_objects_list_in_key_order_and_resume_after_a_name(store):
    for key in ("t/jobs/b2/manifest.json", "t/jobs/a1/artifacts/x.npz", "t/jobs/c3/manifest.json", "t/jobs/loose.txt",
                "t/scans/p2.obj", "t/scans/p1.ply", "t/scans/deeper/p3.obj"):
        store.put_bytes(key, b"x")
    assert store.children("t/jobs/") == ["a1", "b2", "c3"]
    assert store.children("t/jobs/", start_after="a1") == ["b2", "c3"]
    assert store.children("t/jobs/", start_after="b", limit=1) == ["b2"]
    assert store.children("t/nothing/") == []
    assert store.objects("t/scans") == ["p1.ply", "p2.obj"]  # not the sub-folder's
    assert store.objects("t/scans/", limit=1) == ["p1.ply"]


def test_a_missing_object_is_an_input_error_naming_the_key(store):
    with pytest.raises(ObjectNotFound, match="t/missing.obj"):
        store.get_bytes("t/missing.obj")
    assert issubclass(ObjectNotFound, AbstandInputError)


@pytest.mark.parametrize("key", ["../x", "a/../b", "/abs", "a//b", "a/./b", "", "a\\b"])
def test_unclean_keys_are_refused(store, key):
    with pytest.raises(AbstandInputError):
        store.put_bytes(key, b"x")


def test_uris_resolve_to_keys_only_inside_the_store(store):
    key = store.key_from_uri(f"{store.url}/tenant-a/x.obj")
    assert key == "tenant-a/x.obj"
    for outside in ("s3://other-bucket/x.obj", "file:///etc/passwd", f"{store.url}/../x.obj"):
        with pytest.raises(AbstandInputError):
            store.key_from_uri(outside)


def test_job_input_references_stay_in_the_tenants_prefix(store):
    assert jobs.input_key("tenant-a/scans/a.obj", "tenant-a", store) == "tenant-a/scans/a.obj"
    assert jobs.input_key("upload:0a1b.obj", "tenant-a", store) == "tenant-a/uploads/0a1b.obj"
    for ref in ("tenant-b/a.obj", "tenant-a-evil/a.obj", "http://example.com/a.obj", "upload:../x"):
        with pytest.raises(AbstandInputError):
            jobs.input_key(ref, "tenant-a", store)


def test_3d_types_are_stored_with_their_content_types(seaweed):
    store = S3Storage(BUCKET, "types", endpoint_url=seaweed.endpoint, access_key_id=S3_KEY,
                      secret_access_key=S3_SECRET)
    client = seaweed.client()
    for name, expected in (("a.obj", "model/obj"), ("a.mtl", "model/mtl"), ("a.glb", "model/gltf-binary"),
                           ("a.png", "image/png"), ("a.json", "application/json")):
        store.put_bytes(f"t/{name}", b"x")
        assert client.head_object(Bucket=BUCKET, Key=f"types/t/{name}")["ContentType"] == expected


def test_every_upload_carries_a_crc32_of_its_bytes(seaweed, tmp_path):
    store = S3Storage(BUCKET, "sums", endpoint_url=seaweed.endpoint, access_key_id=S3_KEY,
                      secret_access_key=S3_SECRET)
    sent = []
    store.client.meta.events.register("before-send.s3.PutObject", lambda request, **kw: sent.append(request))
    data = bytes(range(256)) * 4096  # 1 MiB
    source = tmp_path / "samples.npz"
    source.write_bytes(data)
    store.put_file("t/samples.npz", source)
    store.put_bytes("t/summary.json", b'{"x": 1}')
    expected = [base64.b64encode(zlib.crc32(body).to_bytes(4, "big")) for body in (data, b'{"x": 1}')]
    assert [bytes(request.headers["x-amz-checksum-crc32"]) for request in sent] == expected
    assert store.get_bytes("t/samples.npz") == data


def test_presigned_urls_work_and_the_server_refuses_forged_and_expired_ones(seaweed):
    store = S3Storage(BUCKET, "signed", endpoint_url=seaweed.endpoint, access_key_id=S3_KEY,
                      secret_access_key=S3_SECRET)
    store.put_bytes("t/summary.json", b'{"ok": true}')
    url = store.presigned_url("t/summary.json", 60)
    assert "X-Amz-Algorithm=AWS4-HMAC-SHA256" in url  # SigV4, not the SigV2 fallback
    assert httpx.get(url).json() == {"ok": True}
    forged = url.replace("X-Amz-Signature=", "X-Amz-Signature=0")
    assert httpx.get(forged).status_code == 403
    other_key = url.replace("t/summary.json", "t/other.json")
    assert httpx.get(other_key).status_code == 403
    short = store.presigned_url("t/summary.json", 1)
    time.sleep(2.1)
    assert httpx.get(short).status_code == 403


def test_wrong_credentials_are_a_storage_error(seaweed):
    store = S3Storage(BUCKET, "x", endpoint_url=seaweed.endpoint, access_key_id=S3_KEY, secret_access_key="wrong")
    with pytest.raises(StorageError, match="SignatureDoesNotMatch|AccessDenied|InvalidAccessKeyId"):
        store.put_bytes("t/a.json", b"{}")


def test_an_unreachable_store_is_a_storage_error():
    from service_stack import free_port

    store = S3Storage(BUCKET, "x", endpoint_url=f"http://127.0.0.1:{free_port()}", access_key_id=S3_KEY,
                      secret_access_key=S3_SECRET)
    with pytest.raises(StorageError):
        store.check()


def test_storage_urls_choose_the_implementation(tmp_path):
    assert isinstance(open_storage(f"file://{tmp_path}"), FileStorage)
    s3 = open_storage("s3://bucket/some/prefix", Settings(s3_endpoint_url="http://127.0.0.1:9"))
    assert isinstance(s3, S3Storage) and s3.bucket == "bucket" and s3.prefix == "some/prefix"
    with pytest.raises(ValueError, match="ABSTAND_STORAGE_URL"):
        open_storage("ftp://x")


def _job(store, meshes_dir, overrides) -> dict:
    for name in ("fandisk.obj", "fandisk-20pct.obj"):
        store.put_file(f"tenant-a/meshes/{name}", meshes_dir / name)
    return {"id": f"j{time.monotonic_ns()}", "tenant": "tenant-a", "created_at": jobs.now(),
            "spec": {"reference": "tenant-a/meshes/fandisk.obj", "actual": "tenant-a/meshes/fandisk-20pct.obj",
                     "overrides": {"sampling": {"count": 20000}, **overrides}}}


def _artifacts(store, job) -> list[str]:
    return store.objects(jobs.artifact_key(job["tenant"], job["id"], "x")[:-1])


def test_a_job_stores_its_numbers_before_it_draws_the_exports_and_lists_every_artifact_at_the_end(store, meshes_dir):
    job = _job(store, meshes_dir, {"export": {"formats": ["png", "histogram"]}})
    seen_while_exporting, numbers = [], []

    def progress(stage, fraction):
        if stage == "exporting" and fraction == 0.0:
            seen_while_exporting.extend(_artifacts(store, job))

    manifest = jobs.run_job(job, store, progress, on_numbers=numbers.append)
    assert seen_while_exporting == ["summary.json"]  # the per-sample arrays are an export: written after
    [first] = numbers
    assert first["state"] == "succeeded" and first["exports"] == "writing"
    assert first["exports_pending"] == ["histogram.png", "histogram.svg", "legend.png", "preview.png",
                                        "samples_actual_to_reference.npz"]
    assert [a["name"] for a in first["artifacts"]] == seen_while_exporting
    assert manifest["exports"] == "stored" and manifest["exports_pending"] == []
    assert manifest["finished_at"] == first["finished_at"]
    # the numbers as reported at succeeded; the summary completed by what the exports drew, as the CLI's
    assert manifest["summary"] == dict(first["summary"], picture=manifest["picture"],
                                       artifacts=manifest["summary"]["artifacts"])
    assert manifest["picture"]["legend"] == "legend.png" and "picture" not in first["summary"]
    listed = [a["name"] for a in manifest["summary"]["artifacts"]]  # in the CLI's order: samples, exports, itself
    assert listed[0] == "samples_actual_to_reference.npz" and listed[-1] == "summary.json"
    assert sorted(listed[1:-1]) == first["exports_pending"][:-1]
    assert json.loads(store.get_bytes(jobs.artifact_key("tenant-a", job["id"], "summary.json"))) == manifest["summary"]
    names = [a["name"] for a in manifest["artifacts"]]
    assert names == sorted(names) == _artifacts(store, job)
    assert set(first["exports_pending"]) <= set(names)
    assert all(a["size"] == store.size(jobs.artifact_key("tenant-a", job["id"], a["name"]))
               for a in manifest["artifacts"])
    assert manifest["timings"]["exporting"] > 0 and "exporting" not in manifest["summary"]["timings"]


def test_a_job_without_exports_is_reported_with_exports_none(store, meshes_dir):
    job = _job(store, meshes_dir, {"export": {"formats": [], "samples": False}})
    numbers = []
    manifest = jobs.run_job(job, store, on_numbers=numbers.append)
    assert numbers == [manifest] and manifest["exports"] == "none" and manifest["exports_pending"] == []
    assert _artifacts(store, job) == ["summary.json"]


def test_the_per_sample_arrays_alone_are_exports_written_after_the_numbers(store, meshes_dir):
    job = _job(store, meshes_dir, {"export": {"formats": []}})
    numbers = []
    manifest = jobs.run_job(job, store, on_numbers=numbers.append)
    [first] = numbers
    assert first["exports"] == "writing" and first["exports_pending"] == ["samples_actual_to_reference.npz"]
    assert [a["name"] for a in first["artifacts"]] == ["summary.json"]
    assert manifest["exports"] == "stored" and _artifacts(store, job) == [
        "samples_actual_to_reference.npz", "summary.json"]
    assert [a["name"] for a in manifest["summary"]["artifacts"]] == ["samples_actual_to_reference.npz",
                                                                     "summary.json"]
    key = jobs.artifact_key("tenant-a", job["id"], "samples_actual_to_reference.npz")
    arrays = np.load(io.BytesIO(store.get_bytes(key)))
    assert len(arrays["distance"]) == manifest["summary"]["directions"]["actual_to_reference"]["total"] == 20000


def test_a_job_that_fails_after_some_uploads_leaves_no_artifacts(store, meshes_dir):
    job = _job(store, meshes_dir, {"export": {"formats": ["png"]}})

    def progress(stage, fraction):
        if stage == "uploading":  # the numbers' upload: summary.json
            raise RuntimeError("cancelled while uploading")

    with pytest.raises(RuntimeError):
        jobs.run_job(job, store, progress)
    assert _artifacts(store, job) == []
    assert jobs.read_manifest(store, "tenant-a", job["id"]) is None


def test_exports_that_fail_leave_the_numbers_stored_and_none_of_the_exports(store, meshes_dir):
    job = _job(store, meshes_dir, {"export": {"formats": ["png", "histogram"]}})

    def progress(stage, fraction):
        if stage == "exporting" and fraction == 1.0:  # every export is written, some uploaded
            raise RuntimeError("stopped while exporting")

    numbers = []
    with pytest.raises(RuntimeError):
        jobs.run_job(job, store, progress, on_numbers=numbers.append)
    assert numbers and _artifacts(store, job) == ["summary.json"]
    failed = jobs.exports_failed(numbers[0], "internal-error", "stopped")
    assert failed["state"] == "succeeded" and failed["exports"] == "failed" and failed["artifacts"] == numbers[0][
        "artifacts"]
