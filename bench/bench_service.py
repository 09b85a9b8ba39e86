"""The job service end to end on a real stack on loopback: QA-line latency, throughput, status latency.

Starts redis-server, SeaweedFS (``weed mini``), Celery workers and the API on free loopback ports with
the test helpers (``tests/service/service_stack.py``), runs three measurements and prints tables; every
server it started is stopped at the end, also on Ctrl-C, SIGTERM or an error.

1. **QA line**: ``ogre.obj`` (124,008 faces, the nominal) against a ~70k-face scan made from it (pymeshlab
   quadric edge collapse to 70,000 faces, then seeded Gaussian vertex noise of sigma 0.05% of the
   diagonal; a new seed, so a new scan file, for every job), preset ``asymmetric`` with
   ``sampling.count = 1,000,000``, with its default exports, with ``export.formats = []`` (numbers
   only: summary and the 85 MB of per-sample arrays) and with ``export.samples = false`` too (summary
   only: what a line that keeps the verdict and statistics stores), on one worker process with one pool
   child. As on a real line only the nominal repeats, so the
   worker's cache of loaded surfaces (and the engine's tree cache) hold it: the line's steady state. The
   cold case is the first job of a new nominal (``ogre.obj`` with one vertex moved by 1e-7: new bytes,
   new geometry). End to end is the client's clock from sending ``POST /v1/jobs`` to the first
   ``GET /v1/jobs/{id}`` (polled every 50 ms) that says ``succeeded`` (the numbers stored), and to the
   first that says ``exports: "stored"`` (the exports are written after). Also back to back: the next
   part sent as soon as the last one is succeeded, while its exports are written. Compared against the bare distance
   time of the same comparison: the job's own ``summary.timings.distances``, and that of
   ``services.pipeline.run_comparison`` run in this process on the same local files. Goal: end to end
   <= 1.5 x distances + 1 s.
2. **Throughput**: N small jobs (fandisk.obj vs fandisk-20pct.obj, 20,000 samples, no exports) submitted at
   once from N threads to one worker with two pool children: submission latency (POST to 202) and jobs
   per minute (first POST to the last job's ``finished_at``).
3. **Status latency**: ``GET /v1/jobs/{id}`` from 4 threads at ~20 Hz each, round-robin over a batch of
   small jobs while they run on that worker; split by the answer's state (queued/running come from Redis,
   succeeded from the job's manifest in the object store).

    . .venv/bin/activate
    python bench/bench_service.py                 # about 3 to 4 minutes on 2 cores
    python bench/bench_service.py --repeats 5 --json results.json
    python bench/bench_service.py --repeats 3 --qa-only     # the QA line alone

Settings are production defaults (heartbeat 5 s, progress every 0.5 s, watchdog 10 s) except the
time limits (300 / 330 s); the store is SeaweedFS over S3 (SigV4), as in the tests but without their
fault proxy.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for path in (REPO, REPO / "tests" / "service"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import httpx
import numpy as np
import service_stack as ss

MESHES = Path(os.environ.get("ABSTAND_SHARED_MESHES", REPO.parent / "shared" / "data" / "meshes"))
TENANT, KEY = "tenant-a", "key-a"
QA_COUNT = 1_000_000
NUMBERS_ONLY = {"sampling": {"count": QA_COUNT}, "export": {"formats": []}}
SUMMARY_ONLY = {"sampling": {"count": QA_COUNT}, "export": {"formats": [], "samples": False}}
QA_VARIANTS = {  # name: (overrides, a nominal never seen before?)
    "exports (preset default)": ({"sampling": {"count": QA_COUNT}}, False),
    "numbers only": (NUMBERS_ONLY, False),
    "numbers only, new nominal (cold)": (NUMBERS_ONLY, True),
    "summary only": (SUMMARY_ONLY, False),
    "summary only, new nominal (cold)": (SUMMARY_ONLY, True),
}
SMALL = {"sampling": {"count": 20000}, "export": {"formats": []}}
STAGES = ("fetching", "loading", "sampling", "compile", "distances", "statistics", "exporting", "uploading")
POLL = 0.05


# ---------------------------------------------------------------- helpers

def pct(values, q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q)) if len(values) else float("nan")


def med(values) -> float:
    return float(statistics.median(values)) if values else float("nan")


def iso(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


def table(header: list[str], rows: list[list], align: str | None = None) -> str:
    align = align or "l" + "r" * (len(header) - 1)
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" if a == "l" else "---:" for a in align) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def stop_servers_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C, so the ExitStack stops every server the bench started."""
    def on_term(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, on_term)


def say(*args) -> None:
    print(*args, file=sys.stderr, flush=True)


def decimated_nominal() -> tuple[np.ndarray, np.ndarray, dict]:
    """ogre.obj decimated to 70k faces (pymeshlab quadric edge collapse): the scan before its noise."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(MESHES / "ogre.obj"))
    nominal_faces = ms.current_mesh().face_number()
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=70000)
    mesh = ms.current_mesh()
    vertices, faces = mesh.vertex_matrix().copy(), mesh.face_matrix().copy()
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    return vertices, faces, {"nominal_faces": nominal_faces, "scan_faces": len(faces), "noise_sigma": 0.0005 * diagonal}


def make_scan(folder: Path, base: tuple, seed: int) -> Path:
    """A fresh scan: the decimated nominal with seeded vertex noise (sigma 0.05% of the diagonal), as OBJ."""
    import pymeshlab

    vertices, faces, info = base
    noisy = vertices + np.random.default_rng(seed).normal(scale=info["noise_sigma"], size=vertices.shape)
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(vertex_matrix=noisy, face_matrix=faces))
    path = folder / f"ogre-scan-70k-{seed}.obj"
    out.save_current_mesh(str(path), save_vertex_normal=False)
    return path


def new_nominal(folder: Path, k: int) -> Path:
    """ogre.obj with its first vertex moved by (k + 1) x 1e-7 in z: new bytes and geometry, same size and form,
    so that neither the surface cache nor the distance engine's tree cache has seen it."""
    text = (MESHES / "ogre.obj").read_bytes()
    start = text.index(b"\nv ") + 1
    end = text.index(b"\n", start)
    *head, z = text[start:end].split()
    line = b" ".join(head) + b" " + f"{float(z) + (k + 1) * 1e-7:.7f}".encode()
    path = folder / f"ogre-new-{k}.obj"
    path.write_bytes(text[:start] + line + text[end:])
    return path


class Stack:
    """redis-server, SeaweedFS, one worker (restartable with another concurrency) and the API."""

    def __init__(self, work: Path, exits: ExitStack):
        self.work, self.exits = work, exits
        self.logs = work / "logs"
        self.logs.mkdir()
        self.worker: ss.Process | None = None
        self.workers_started = 0

    def start(self) -> Stack:
        self.redis = ss.Redis(self.logs)
        self.exits.callback(self.redis.stop)
        self.redis.start()
        self.seaweed = ss.SeaweedFS(self.logs)
        self.exits.callback(self.seaweed.stop)
        self.seaweed.start()
        self.s3 = self.seaweed.client()
        self.env = ss.service_env(
            self.redis.url, self.seaweed.endpoint,
            ABSTAND_SOFT_TIME_LIMIT="300", ABSTAND_HARD_TIME_LIMIT="330", ABSTAND_VISIBILITY_TIMEOUT="3600",
            ABSTAND_HEARTBEAT_INTERVAL="5", ABSTAND_HEARTBEAT_TIMEOUT="30", ABSTAND_WATCHDOG_INTERVAL="10",
            ABSTAND_PROGRESS_INTERVAL="0.5", ABSTAND_STORAGE_ATTEMPTS="4", ABSTAND_STORAGE_BACKOFF="1.0",
            ABSTAND_MAX_UPLOAD_BYTES=str(512 * 1024 * 1024))
        self.exits.callback(self.stop_worker)
        api, self.url = ss.api_process(self.env, self.logs)
        self.exits.callback(api.stop)
        self.api = api
        return self

    def put(self, local: Path, name: str) -> str:
        self.s3.upload_file(str(local), ss.BUCKET, f"svc/{TENANT}/bench/{name}")
        return f"{TENANT}/bench/{name}"

    def start_worker(self, concurrency: int) -> float:
        self.stop_worker()
        self.workers_started += 1
        started = time.monotonic()
        self.worker = ss.worker_process(f"worker{self.workers_started}-c{concurrency}", self.env, self.logs,
                                        concurrency).start()
        ss.wait_worker_ready(self.worker, timeout=120)
        return time.monotonic() - started

    def stop_worker(self) -> None:
        if self.worker is not None:
            self.worker.stop(30)
            self.worker = None

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {KEY}"}, timeout=60)


def submit(client: httpx.Client, reference: str, actual: str, overrides: dict) -> tuple[str, float, float]:
    """POST a job: (id, time sent, latency)."""
    sent = time.time()
    clock = time.perf_counter()
    response = client.post("/v1/jobs", json={"reference": reference, "actual": actual, "preset": "asymmetric",
                                             "overrides": overrides})
    latency = time.perf_counter() - clock
    if response.status_code != 202:
        raise RuntimeError(f"submit answered {response.status_code}: {response.text[:500]}")
    return response.json()["id"], sent, latency


def wait_done(client: httpx.Client, job_id: str, timeout: float = 300, interval: float = POLL
              ) -> tuple[dict, float, dict, float]:
    """Poll until the job ends and then until its exports are no longer being written: (its status at the
    first poll that saw it succeeded, time.time() of that poll, its status once its exports are stored,
    time.time() of that poll; the same twice when it had no exports to write)."""
    deadline = time.monotonic() + timeout
    first: tuple[dict, float] | None = None
    while time.monotonic() < deadline:
        response = client.get(f"/v1/jobs/{job_id}")
        if response.status_code == 200 and response.json()["state"] in ss.TERMINAL:
            seen = time.time()
            status = response.json()
            if status["state"] != "succeeded":
                raise RuntimeError(f"job {job_id} {status['state']}: {status.get('error')}")
            first = first or (status, seen)
            if status.get("exports") == "failed":
                raise RuntimeError(f"job {job_id}: its exports failed: {status.get('exports_error')}")
            if status.get("exports") != "writing":
                return first[0], first[1], status, seen
        time.sleep(interval)
    raise TimeoutError(f"job {job_id} not finished within {timeout} s")


def exports_span(status: dict) -> dict:
    """What a job's exports took (s, from its stored manifest's timings): exporting, uploading, whole."""
    t = status["timings"]
    return {k: t.get(k, 0.0) for k in ("exporting", "exports_uploading", "exports_total")}


# ---------------------------------------------------------------- 1. the QA line

def qa_line(stack: Stack, repeats: int, base: tuple, work: Path) -> dict:
    from services import presets
    from services.distance.engine import warm_up
    from services.pipeline import run_comparison

    say(f"[1] QA line: worker with 1 pool child (ready in {stack.start_worker(1):.1f} s)")
    warm_up()
    nominal = stack.put(MESHES / "ogre.obj", "ogre.obj")
    scans = iter(range(20261213, 20261213 + 10000))  # a new noise seed for every job: only the nominal repeats
    nominals = iter(range(10000))  # every cold job, and its in-process twin, gets a nominal never seen before

    def fresh_scan() -> tuple[Path, str]:
        path = make_scan(work, base, next(scans))
        return path, stack.put(path, path.name)

    runs = {name: {"service": [], "inprocess": []} for name in QA_VARIANTS}
    with stack.client() as client:
        client.get("/healthz")
        # The first job of a fresh pool child pays imports (matplotlib for the exports) and loads the
        # nominal; a QA line's worker is long-lived, so that job is shown apart and not in the medians.
        scan, actual = fresh_scan()
        job_id, sent, _ = submit(client, nominal, actual, QA_VARIANTS["exports (preset default)"][0])
        status, seen, _, stored = wait_done(client, job_id)
        cold = {"e2e": seen - sent, "stored": stored - sent, "total": status["timings"]["total"], "load": loadavg()}
        say(f"    first job of a fresh pool child: {cold['e2e']:.2f} s to succeeded, {cold['stored']:.2f} s to its "
            f"exports stored (load {cold['load']})")
        exports = presets.resolve("asymmetric", QA_VARIANTS["exports (preset default)"][0])
        run_comparison(MESHES / "ogre.obj", scan, exports, work / "first")  # the same for the in-process twin
        scan.unlink()
        for r in range(repeats):
            for name, (overrides, new) in QA_VARIANTS.items():
                scan, actual = fresh_scan()
                local = new_nominal(work, next(nominals)) if new else MESHES / "ogre.obj"
                reference = stack.put(local, local.name) if new else nominal
                job_id, sent, post = submit(client, reference, actual, overrides)
                status, seen, final, stored = wait_done(client, job_id)
                t = status["timings"]
                runs[name]["service"].append({
                    "e2e": seen - sent, "stored": stored - sent, "exports": exports_span(final),
                    "load": loadavg(), "post": post, "timings": t,
                    "distances": status["summary"]["timings"]["distances"],
                    "queued": iso(status["started_at"]) - iso(status["created_at"]),
                    "server": iso(status["finished_at"]) - iso(status["created_at"]),
                    "artifact_bytes": sum(a.get("size") or 0 for a in final["artifacts"]),
                    "artifacts": len(final["artifacts"])})
                preset = presets.resolve("asymmetric", overrides)
                if new:  # the in-process twin gets a nominal of its own that nothing has seen either
                    local = new_nominal(work, next(nominals))
                out = work / f"inprocess-{r}"
                clock = time.perf_counter()
                summary = run_comparison(local, scan, preset, out)
                wall = time.perf_counter() - clock
                shutil.rmtree(out, ignore_errors=True)
                scan.unlink()
                runs[name]["inprocess"].append({"wall": wall, "timings": summary["timings"]})
                s = runs[name]["service"][-1]
                say(f"    round {r + 1} {name}: e2e {s['e2e']:.2f} s (goal {1.5 * s['distances'] + 1:.2f}), exports "
                    f"stored at {s['stored']:.2f} s, loading {t['loading']:.3f} s, job distances "
                    f"{s['distances']:.3f} s, in-process {wall:.2f} s (load {s['load']})")
        back = back_to_back(client, nominal, fresh_scan, repeats)
    return {"cold": cold, "runs": runs, "back_to_back": back}


def back_to_back(client: httpx.Client, nominal: str, fresh_scan, repeats: int) -> list[dict]:
    """A line that sends the next part as soon as the last one is succeeded (not waiting for its exports):
    on one pool child the next job waits for the exports still being written. Per pair: the second job's
    POST to succeeded and to its exports stored."""
    overrides = QA_VARIANTS["exports (preset default)"][0]
    pairs = []
    for r in range(repeats):
        scans = [fresh_scan() for _ in range(2)]
        first, _, _ = submit(client, nominal, scans[0][1], overrides)
        _, seen_first, _, _ = wait_done_first(client, first)
        second, sent, _ = submit(client, nominal, scans[1][1], overrides)
        status, seen, _, stored = wait_done(client, second)
        wait_done(client, first)
        pairs.append({"e2e": seen - sent, "stored": stored - sent, "distances": status["summary"]["timings"]["distances"],
                      "queued": iso(status["started_at"]) - iso(status["created_at"]), "load": loadavg()})
        for path, _ in scans:
            path.unlink()
        p = pairs[-1]
        say(f"    back to back {r + 1}: the next part succeeded {p['e2e']:.2f} s after its POST (queued "
            f"{p['queued']:.2f} s behind the last part's exports), its exports stored at {p['stored']:.2f} s")
    return pairs


def wait_done_first(client: httpx.Client, job_id: str) -> tuple[dict, float, None, None]:
    """Poll until the job is succeeded, not waiting for its exports."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        status = client.get(f"/v1/jobs/{job_id}").json()
        if status["state"] in ss.TERMINAL:
            if status["state"] != "succeeded":
                raise RuntimeError(f"job {job_id} {status['state']}: {status.get('error')}")
            return status, time.time(), None, None
        time.sleep(POLL)
    raise TimeoutError(f"job {job_id} not succeeded within 300 s")


def qa_tables(qa: dict) -> str:
    rows, stage_rows = [], []
    for name, data in qa["runs"].items():
        svc, inp = data["service"], data["inprocess"]
        e2e = med([s["e2e"] for s in svc])
        d_job = med([s["distances"] for s in svc])
        d_inp = med([i["timings"]["distances"] for i in inp])
        met = [s["e2e"] <= 1.5 * s["distances"] + 1 for s in svc]
        stored = med([s["stored"] for s in svc])
        load = med([float(s["load"].split()[0]) for s in svc])
        rows.append([name, f"{e2e:.2f}", f"{stored:.2f}" if stored > e2e + 1e-9 else "= succeeded",
                     f"{d_job:.3f}", f"{d_inp:.3f}", f"{1.5 * d_job + 1:.2f}",
                     f"{e2e / d_job:.1f}x", f"{med([i['wall'] for i in inp]):.2f}",
                     f"{e2e / med([i['wall'] for i in inp]):.2f}x",
                     ("**yes**" if all(met) else "**no**") + f" ({sum(met)}/{len(met)})", f"{load:.1f}"])
        named = {k: med([s["timings"].get(k, 0.0) for s in svc]) for k in STAGES}
        total = med([s["timings"]["total"] for s in svc])
        other = med([s["timings"]["total"] - sum(s["timings"].get(k, 0.0) for k in STAGES) for s in svc])
        outside = med([s["e2e"] - s["timings"]["total"] for s in svc])
        queued = med([s["queued"] for s in svc])
        inp_named = {k: med([i["timings"].get(k, 0.0) for i in inp]) for k in STAGES}
        for k in STAGES:
            if named[k] or inp_named[k]:
                stage_rows.append([name, k, f"{named[k]:.3f}", f"{inp_named[k]:.3f}" if k not in ("fetching", "uploading") else "-",
                                   f"{100 * named[k] / e2e:.0f}%"])
        stage_rows.append([name, "other in run_job (npz + summary write, temp dir)", f"{other:.3f}", "-",
                           f"{100 * other / e2e:.0f}%"])
        stage_rows.append([name, "outside run_job (POST, queue, start checks, manifest, poll)", f"{outside:.3f}",
                           "-", f"{100 * outside / e2e:.0f}%"])
        stage_rows.append([name, "  of which created_at -> started_at", f"{queued:.3f}", "-",
                           f"{100 * queued / e2e:.0f}%"])
        stage_rows.append([name, "**end to end** (run_job total)", f"**{e2e:.3f}** ({total:.3f})",
                           f"{med([i['wall'] for i in inp]):.3f}", "100%"])
        if stored > e2e + 1e-9:
            for k, label in (("exporting", "after succeeded: exporting"),
                             ("exports_uploading", "after succeeded: uploading the rest"),
                             ("exports_total", "after succeeded: exports, whole")):
                stage_rows.append([name, label, f"{med([s['exports'][k] for s in svc]):.3f}",
                                   f"{med([i['timings'].get('exporting', 0.0) for i in inp]):.3f}"
                                   if k == "exporting" else "-", ""])
            stage_rows.append([name, "**POST to exports stored**", f"**{stored:.3f}**", "-", ""])
        uploaded = f"{svc[-1]['artifacts']} files, {svc[-1]['artifact_bytes'] / 1e6:.0f} MB"
        stage_rows.append([name, "artifacts uploaded", uploaded, "-", ""])
    posts = [s["post"] for data in qa["runs"].values() for s in data["service"]]
    head = ["variant", "POST to succeeded s", "POST to exports stored s", "job distances s",
            "in-process distances s", "goal 1.5d+1 s", "e2e / distances", "in-process run_comparison s",
            "e2e / in-process", "goal met", "load 1 min"]
    back = qa.get("back_to_back") or []
    pairs = ""
    if back:
        met = [p["e2e"] <= 1.5 * p["distances"] + 1 for p in back]
        pairs = (f"\n\nBack to back (the next part sent as soon as the last one is succeeded; one pool child): the next "
                 f"part's POST to succeeded {med([p['e2e'] for p in back]):.2f} s (of it queued behind the last "
                 f"part's exports {med([p['queued'] for p in back]):.2f} s), to its exports stored "
                 f"{med([p['stored'] for p in back]):.2f} s; goal met {sum(met)}/{len(met)}; load "
                 f"{', '.join(p['load'].split()[0] for p in back)}.")
    return (table(head, rows) + pairs + "\n\nBreakdown (medians, s; the job's `timings`, in-process `summary.timings` beside):\n\n"
            + table(["variant", "stage", "job s", "in-process s", "share of e2e"], stage_rows, "llrrr")
            + f"\n\nFirst job of a fresh pool child (exports, not in the medians): {qa['cold']['e2e']:.2f} s to "
            f"succeeded, {qa['cold']['stored']:.2f} s to its exports stored (load {qa['cold']['load']}). "
            f"A lone POST /v1/jobs (idle worker): median {1000 * med(posts):.0f} ms.")


# ---------------------------------------------------------------- 2. throughput

def throughput(stack: Stack, rounds: int, n: int, reference: str, actual: str) -> list[dict]:
    say(f"[2] throughput: worker with 2 pool children (ready in {stack.start_worker(2):.1f} s)")
    with stack.client() as client:  # warm both pool children
        ids = [submit(client, reference, actual, SMALL)[0] for _ in range(2)]
        for job_id in ids:
            wait_done(client, job_id)
    results = []
    for r in range(rounds):
        clients = [stack.client() for _ in range(n)]
        for c in clients:
            c.get("/healthz")  # connect before the clock starts
        barrier = threading.Barrier(n)
        out: list = [None] * n

        def one(i: int, barrier=barrier, out=out, clients=clients) -> None:
            barrier.wait()
            try:
                out[i] = submit(clients[i], reference, actual, SMALL)
            except Exception as exc:  # noqa: BLE001 - reported below
                out[i] = exc

        threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        errors = [o for o in out if isinstance(o, Exception)]
        if errors:
            raise RuntimeError(f"{len(errors)} submissions failed, first: {errors[0]}")
        first_sent = min(o[1] for o in out)
        statuses = []
        with stack.client() as client:
            for job_id, _, _ in out:
                statuses.append(wait_done(client, job_id, interval=0.25)[0])
        for c in clients:
            c.close()
        last = max(iso(s["finished_at"]) for s in statuses)
        span = last - first_sent
        busy = sum(s["timings"]["total"] for s in statuses)
        results.append({"latencies": [o[2] for o in out], "span": span, "jobs_per_min": n * 60 / span,
                        "job_total": med([s["timings"]["total"] for s in statuses]),
                        "queued": [iso(s["started_at"]) - iso(s["created_at"]) for s in statuses],
                        "busy": busy})
        say(f"    round {r + 1}: {n} jobs in {span:.1f} s = {n * 60 / span:.0f} jobs/min; submit median "
            f"{med(results[-1]['latencies']) * 1000:.0f} ms")
    return results


def throughput_table(results: list[dict], n: int) -> str:
    lat = [x for r in results for x in r["latencies"]]
    rows = [[f"round {i + 1}", f"{med(r['latencies']) * 1000:.0f}", f"{pct(r['latencies'], 90) * 1000:.0f}",
             f"{max(r['latencies']) * 1000:.0f}", f"{r['span']:.1f}", f"{r['jobs_per_min']:.0f}",
             f"{r['job_total']:.2f}", f"{2 * 60 / r['job_total']:.0f}"] for i, r in enumerate(results)]
    rows.append(["**all rounds**", f"**{med(lat) * 1000:.0f}**", f"**{pct(lat, 90) * 1000:.0f}**",
                 f"{max(lat) * 1000:.0f}", f"{med([r['span'] for r in results]):.1f}",
                 f"**{med([r['jobs_per_min'] for r in results]):.0f}**",
                 f"{med([r['job_total'] for r in results]):.2f}",
                 f"{med([2 * 60 / r['job_total'] for r in results]):.0f}"])
    return table(["", "submit median ms", "submit p90 ms", "submit max ms", f"{n} jobs done in s",
                  "jobs/min", "run_job total per job s", "2 children x 60 / job s"], rows)


# ---------------------------------------------------------------- 3. status latency

def status_latency(stack: Stack, rounds: int, jobs: int, reference: str, actual: str,
                   threads: int = 4, hz: float = 20) -> dict:
    say(f"[3] status latency: {threads} threads at {hz:.0f} Hz, {jobs} jobs a round")
    samples: list[tuple[str, float]] = []

    def poll(ids: list[str], stop: threading.Event, start: int, sink: list) -> None:
        with stack.client() as client:
            client.get("/healthz")
            i, period = start, 1 / hz
            while not stop.is_set():
                tick = time.perf_counter()
                response = client.get(f"/v1/jobs/{ids[i % len(ids)]}")
                latency = time.perf_counter() - tick
                state = response.json().get("state", "?") if response.status_code == 200 else str(response.status_code)
                sink.append((state, latency))
                i += 1
                time.sleep(max(0.0, period - (time.perf_counter() - tick)))

    # Idle baseline: the same polling of finished jobs, nothing running.
    def run_polls(ids: list[str], until) -> list:
        stop, sinks = threading.Event(), [[] for _ in range(threads)]
        pollers = [threading.Thread(target=poll, args=(ids, stop, k, sinks[k])) for k in range(threads)]
        for t in pollers:
            t.start()
        try:
            until()
        finally:
            stop.set()
            for t in pollers:
                t.join()
        return [x for s in sinks for x in s]

    per_round = []
    with stack.client() as client:
        for r in range(rounds):
            ids = [submit(client, reference, actual, SMALL)[0] for _ in range(jobs)]
            started = time.monotonic()

            def all_done(ids=ids, started=started) -> None:
                with stack.client() as watcher:
                    for job_id in ids:
                        wait_done(watcher, job_id, timeout=max(1.0, 120 - (time.monotonic() - started)), interval=0.25)

            got = run_polls(ids, all_done)
            samples += got
            per_round.append(got)
            say(f"    round {r + 1}: {len(got)} polls in {time.monotonic() - started:.1f} s")
        idle = run_polls(ids, lambda: time.sleep(3))
    return {"loaded": samples, "rounds": per_round, "idle": idle, "threads": threads, "hz": hz}


def status_table(result: dict) -> str:
    def row(label: str, values: list[float]) -> list:
        ms = [v * 1000 for v in values]
        return [label, len(ms), f"{med(ms):.1f}", f"{pct(ms, 90):.1f}", f"{pct(ms, 99):.1f}", f"{max(ms):.1f}"]

    loaded = result["loaded"]
    rows = [row("**while jobs run, all**", [v for _, v in loaded])]
    for label, states in (("  queued/running (Redis)", ("queued", "running")), ("  succeeded (manifest from S3)", ("succeeded",))):
        values = [v for s, v in loaded if s in states]
        if values:
            rows.append(row(label, values))
    for i, got in enumerate(result["rounds"]):
        rows.append(row(f"  round {i + 1}", [v for _, v in got]))
    rows.append(row("idle, finished jobs (baseline)", [v for _, v in result["idle"]]))
    return table(["GET /v1/jobs/{id}", "polls", "median ms", "p90 ms", "p99 ms", "max ms"], rows)


# ---------------------------------------------------------------- main

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="QA-line rounds (each: both variants, service and in-process)")
    parser.add_argument("--jobs", type=int, default=20, help="concurrent submissions for the throughput run")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the throughput and status runs")
    parser.add_argument("--status-jobs", type=int, default=16, help="small jobs per status-latency round")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder (logs, data)")
    parser.add_argument("--qa-only", action="store_true", help="the QA line only (no throughput, no status latency)")
    args = parser.parse_args(argv)

    stop_servers_on_sigterm()
    work = Path(tempfile.mkdtemp(prefix="abstand-bench-service-"))
    began, load_before = time.monotonic(), loadavg()
    say(f"load average {load_before}; working in {work}")
    results: dict = {"load_before": load_before}
    stack = None
    try:
        with ExitStack() as exits:
            stack = Stack(work, exits).start()
            say(f"stack up in {time.monotonic() - began:.1f} s: redis {stack.redis.url}, S3 {stack.seaweed.endpoint}, "
                f"API {stack.url}")
            base = decimated_nominal()
            scan_info = base[2]
            say(f"scan: {scan_info['scan_faces']} faces")
            small_ref = stack.put(MESHES / "fandisk.obj", "fandisk.obj")
            small_act = stack.put(MESHES / "fandisk-20pct.obj", "fandisk-20pct.obj")
            results["qa"] = qa_line(stack, args.repeats, base, work)
            if not args.qa_only:
                results["throughput"] = throughput(stack, args.rounds, args.jobs, small_ref, small_act)
                results["status"] = status_latency(stack, args.rounds, args.status_jobs, small_ref, small_act)
            say("stopping the stack")
    except BaseException:
        if stack is not None:
            for proc in (getattr(stack, name, None) for name in ("api", "worker", "seaweed", "redis")):
                if proc is not None and proc.log.exists():
                    say(f"--- {proc.name} log (last lines) ---\n{proc.tail(15)}")
        raise
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    load_after = loadavg()
    results["load_after"] = load_after
    elapsed = time.monotonic() - began

    print(f"\n### 1. QA line: ogre.obj ({scan_info['nominal_faces']:,} faces) vs a {scan_info['scan_faces']:,}-face scan, "
          f"{QA_COUNT:,} samples, asymmetric, 1 worker x 1 child; medians of {args.repeats}\n")
    print(qa_tables(results["qa"]))
    if not args.qa_only:
        print(f"\n### 2. {args.jobs} concurrent submissions (fandisk vs fandisk-20pct, 20,000 samples, no exports), "
              f"1 worker x 2 children; {args.rounds} rounds\n")
        print(throughput_table(results["throughput"], args.jobs))
        st = results["status"]
        print(f"\n### 3. Status latency: {st['threads']} threads x {st['hz']:.0f} Hz while {args.status_jobs} small jobs "
              f"run on 2 children; {args.rounds} rounds pooled\n")
        print(status_table(st))
    print(f"\nload average (1/5/15 min) before {load_before}, after {load_after}; whole run {elapsed:.0f} s")
    if args.json:
        raw = json.loads(json.dumps(results, default=str))
        args.json.write_text(json.dumps(raw, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
