"""One large job on 1 and on 2 worker processes: the speed-up of sharing a job between workers.

Starts redis-server, SeaweedFS (``weed mini``), Celery workers and one API per configuration on free
loopback ports with the test helpers (``tests/service/service_stack.py``); every server it started is
stopped at the end, also on Ctrl-C, SIGTERM or an error.

The job: ``ogre.obj`` (124,008 faces) as the reference against a copy with seeded Gaussian vertex noise
(sigma 0.05% of the diagonal) as the actual, preset ``asymmetric`` (signed) with ``--count`` samples
(default 4,000,000) and no exports: over the default split threshold (2,000,000), so it is cut into parts
of 262,144 samples.

Configurations, each on a queue (and API) of its own, all started before the first round, run round after
round so that load from elsewhere hits them alike:

- ``1 worker``: one worker process, one pool child, ``NUMBA_NUM_THREADS=1`` (one core's worth);
- ``2 workers``: two such processes: the job's worker and a helper measure the parts together;
- ``1 worker, 2 threads``: for context, one process whose engine uses both cores itself.

Before each round, two CPU-bound Python processes run alone and together: how many cores two processes
really get on this (shared) machine, the ceiling of any speed-up here.

End to end is the client's clock from ``POST /v1/jobs`` to the first ``GET`` (every 50 ms) that says
``succeeded``; the stages are the job's own ``timings``; "parts by helper" from the service's metric
``abstand_parts_measured_total``. The results of every run are checked equal (the summary's statistics).

    . .venv/bin/activate
    python bench/bench_split.py                   # about 3 minutes here
    python bench/bench_split.py --count 8000000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for path in (REPO, REPO / "tests" / "service", REPO / "bench"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import httpx
import numpy as np
import service_stack as ss
from bench_service import KEY, MESHES, TENANT, loadavg, med, say, stop_servers_on_sigterm

CONFIGS = {  # name: (worker processes, numba threads per process)
    "1 worker": (1, 1),
    "2 workers": (2, 1),
    "1 worker, 2 threads": (1, 2),
}
STAGES = ("fetching", "loading", "sampling", "distances", "statistics", "uploading")
HELPER_PARTS = 'abstand_parts_measured_total{"by": "helper"}'


SPIN = "import time\nt = time.perf_counter()\nx = 0\nfor i in range(12_000_000):\n    x += i\n" \
       "print(time.perf_counter() - t)"


def parallel_ceiling() -> float:
    """How many cores two CPU-bound processes get here: 2 x (one alone) / (two at once, until both end).

    2.0 on two idle cores; less when the machine is shared. No split can beat it."""
    import subprocess

    def spin(n: int) -> float:
        started = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", SPIN], stdout=subprocess.DEVNULL) for _ in range(n)]
        for proc in procs:
            proc.wait()
        return time.perf_counter() - started

    return 2 * spin(1) / spin(2)


def make_actual(folder: Path) -> Path:
    import trimesh

    mesh = trimesh.load(MESHES / "ogre.obj", force="mesh", process=False)
    diagonal = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    noisy = mesh.vertices + np.random.default_rng(20261213).normal(scale=0.0005 * diagonal, size=mesh.vertices.shape)
    path = folder / "ogre-noisy.obj"
    trimesh.Trimesh(noisy, mesh.faces, process=False).export(path)
    return path


def run_job(client: httpx.Client, body: dict) -> tuple[dict, float]:
    sent = time.monotonic()
    response = client.post("/v1/jobs", json=body)
    if response.status_code != 202:
        raise RuntimeError(f"submit answered {response.status_code}: {response.text[:300]}")
    job_id = response.json()["id"]
    while True:
        status = client.get(f"/v1/jobs/{job_id}").json()
        if status["state"] in ss.TERMINAL:
            if status["state"] != "succeeded":
                raise RuntimeError(f"job {job_id} {status['state']}: {status.get('error')}")
            return status, time.monotonic() - sent
        if time.monotonic() - sent > 600:
            raise TimeoutError(job_id)
        time.sleep(0.05)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=4_000_000, help="samples of the job")
    parser.add_argument("--repeats", type=int, default=3, help="rounds (each runs every configuration once)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder (logs)")
    args = parser.parse_args(argv)

    stop_servers_on_sigterm()
    work = Path(tempfile.mkdtemp(prefix="abstand-bench-split-"))
    logs = work / "logs"
    logs.mkdir()
    began, load_before = time.monotonic(), loadavg()
    say(f"load average {load_before}; working in {work}")
    runs: dict[str, list] = {name: [] for name in CONFIGS}
    try:
        with ExitStack() as exits:
            redis = ss.Redis(logs)
            exits.callback(redis.stop)
            redis.start()
            seaweed = ss.SeaweedFS(logs)
            exits.callback(seaweed.stop)
            seaweed.start()
            s3 = seaweed.client()
            actual = make_actual(work)
            for local, name in ((MESHES / "ogre.obj", "ogre.obj"), (actual, "ogre-noisy.obj")):
                s3.upload_file(str(local), ss.BUCKET, f"svc/{TENANT}/bench/{name}")
            body = {"reference": f"{TENANT}/bench/ogre.obj", "actual": f"{TENANT}/bench/ogre-noisy.obj",
                    "preset": "asymmetric", "overrides": {"sampling": {"count": args.count},
                                                          "export": {"formats": []}}}
            urls = {}
            for i, (name, (processes, threads)) in enumerate(CONFIGS.items()):
                env = ss.service_env(redis.url, seaweed.endpoint, ABSTAND_QUEUE=f"split-{i}",
                                     NUMBA_NUM_THREADS=str(threads), ABSTAND_SOFT_TIME_LIMIT="500",
                                     ABSTAND_HARD_TIME_LIMIT="560", ABSTAND_HEARTBEAT_INTERVAL="5",
                                     ABSTAND_HEARTBEAT_TIMEOUT="30", ABSTAND_PROGRESS_INTERVAL="0.5")
                api, urls[name] = ss.api_process(env, logs, name=f"api-{i}")
                exits.callback(api.stop)
                for k in range(processes):
                    worker = ss.worker_process(f"worker-{i}-{k}", env, logs, concurrency=1).start()
                    exits.callback(worker.stop, 30)
                    ss.wait_worker_ready(worker, timeout=120)
            import redis as redis_py

            metrics = redis_py.Redis(port=redis.port, decode_responses=True)
            clients = {name: httpx.Client(base_url=url, headers={"Authorization": f"Bearer {KEY}"}, timeout=60)
                       for name, url in urls.items()}
            for client in clients.values():  # untimed: the first job of each pool child (helpers too) pays imports
                run_job(client, body)
            reference_stats = None
            ceilings = []
            for r in range(args.repeats):
                ceilings.append(parallel_ceiling())
                say(f"round {r + 1}: two CPU-bound processes get {ceilings[-1]:.2f} cores")
                for name, client in clients.items():
                    before = float(metrics.hget("abstand:metrics", HELPER_PARTS) or 0)
                    status, e2e = run_job(client, body)
                    helped = float(metrics.hget("abstand:metrics", HELPER_PARTS) or 0) - before
                    stats = json.dumps(status["summary"]["directions"], sort_keys=True)
                    reference_stats = reference_stats or stats
                    if stats != reference_stats:
                        raise AssertionError(f"{name} round {r + 1}: statistics differ from the first run")
                    runs[name].append({"e2e": e2e, "timings": status["timings"], "helped": helped})
                    say(f"round {r + 1} {name}: {e2e:.2f} s end to end, distances "
                        f"{status['timings']['distances']:.2f} s, parts by helper {helped:.0f}")
            for client in clients.values():
                client.close()
    except BaseException:
        for log in sorted(logs.glob("*.log")):
            say(f"--- {log.name} (last lines) ---\n" + "\n".join(log.read_text(errors="replace").splitlines()[-8:]))
        raise
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    parts = -(-args.count // 262_144)
    print(f"\n### One job of {args.count:,} samples (ogre.obj vs a noisy copy, signed, {parts} parts), medians of "
          f"{args.repeats}\n")
    base = med([x["e2e"] for x in runs["1 worker"]])
    base_d = med([x["timings"]["distances"] for x in runs["1 worker"]])
    header = ["configuration", "end to end s", "speed-up", "distances s", "speed-up"] + [f"{s} s" for s in STAGES
                                                                                          if s != "distances"]
    print("| " + " | ".join(header + ["parts by helper"]) + " |")
    print("|---" + "|---:" * (len(header)) + "|")
    for name, values in runs.items():
        e2e = med([x["e2e"] for x in values])
        d = med([x["timings"]["distances"] for x in values])
        cells = [name, f"{e2e:.2f}", f"{base / e2e:.2f}x", f"{d:.2f}", f"{base_d / d:.2f}x"]
        cells += [f"{med([x['timings'].get(s, 0.0) for x in values]):.2f}" for s in STAGES if s != "distances"]
        cells.append(f"{med([x['helped'] for x in values]):.0f} of {parts}")
        print("| " + " | ".join(cells) + " |")
    print(f"\nThe machine's ceiling for two processes (two CPU-bound Python processes at once against one alone, "
          f"before each round): {med(ceilings):.2f}x (rounds: {', '.join(f'{c:.2f}' for c in ceilings)}).")
    print(f"\nload average (1/5/15 min) before {load_before}, after {loadavg()}; whole run "
          f"{time.monotonic() - began:.0f} s; statistics identical in every run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
