"""Alignment through the API: a scan-to-cad job on a moved copy of a shared mesh aligns it (a stage of its
own in the job's progress) and returns the pose in its status and its summary."""

from __future__ import annotations

import math

import numpy as np
from service_stack import BUCKET, submit, wait_job

from services.alignment.rigid import apply, pose, rotation_matrix, rotation_vector
from services.surface.load import load_surface

STAGE_ORDER = ["fetching", "loading", "alignment", "sampling", "distances", "statistics", "uploading"]


def _obj(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces.tolist()]
    return ("\n".join(lines) + "\n").encode()


def test_a_scan_to_cad_job_on_a_moved_copy_returns_the_pose_in_its_status_and_summary(
        client, stored_meshes, meshes_dir, s3):
    reference = load_surface(meshes_dir / "fandisk.obj")
    truth = pose(rotation_matrix(np.array([0.3, -1.1, 0.7])), np.array([0.4, -0.2, 1.3]) * reference.diagonal)
    key = "tenant-a/meshes/fandisk-moved.obj"  # the copy in the "scanner's" frame: truth maps it back
    s3.put_object(Bucket=BUCKET, Key=f"svc/{key}",
                  Body=_obj(apply(np.linalg.inv(truth), reference.vertices), reference.faces))
    overrides = {"sampling": {"count": 20000}, "export": {"formats": []},
                 "tolerance": {"lower": -1e-3 * reference.diagonal, "upper": 1e-3 * reference.diagonal}}
    job = submit(client, stored_meshes["fandisk.obj"], key, overrides, preset="scan-to-cad")
    snapshots = wait_job(client, job["id"], timeout=240, interval=0.02)
    final = snapshots[-1]
    assert final["state"] == "succeeded", final["error"]

    stages = [s["progress"]["stage"] for s in snapshots if s["state"] == "running" and s["progress"]]
    assert "alignment" in stages, stages  # the fit takes seconds: the polling sees it
    assert [STAGE_ORDER.index(s) for s in stages] == sorted(STAGE_ORDER.index(s) for s in stages)
    assert "alignment" in final["timings"]

    block = final["alignment"]
    assert block == final["summary"]["alignment"]
    assert block["mode"] == "best_fit" and block["converged"] is True
    error = np.array(block["transform"]) @ np.linalg.inv(truth)
    centre = reference.vertices.mean(axis=0)
    assert np.linalg.norm(apply(error, centre[None])[0] - centre) < 1e-6 * reference.diagonal
    assert math.degrees(np.linalg.norm(rotation_vector(error[:3, :3]))) < 1e-4
    robust = final["summary"]["verdict"]["pose_robust"]  # an exact copy: its pose is pinned to rounding
    assert robust["sigma"] == 2.0 and robust["max_shift"] < 1e-6 * reference.diagonal
    assert robust["holds"] is (robust["outcome_at_shift"] == final["summary"]["verdict"]["outcome"])
