"""Issue 15's table with real jobs: the listing, a label's matches and every job paged, through HTTP on
the real stack, as the store grows.

Starts redis-server, one worker (``--children`` pool children, 2 as in the issue's table) and the API
(uvicorn) on loopback with the tests' helpers (``tests/service/service_stack.py``), the local file store
in ``--store DIR`` and the results index beside it (SQLite, ``DIR/_index.sqlite3``), or
``--database URL``. It uploads two boxes (a unit cube and a cube 1% larger, 12 triangles each), submits
tiny real jobs through ``POST /v1/jobs`` until the store holds ``--jobs`` of them (``sampling.count =
1000``, ``export.formats = []``, ``export.samples = false``; labels ``part=P-k`` with ``k = i // 100``
for the store's i-th job, so ``N / 100`` parts of 100 jobs each, and ``bench=store-scale``), waits
until every job has ended, then measures through HTTP, as the issue's table did:

- ``GET /v1/jobs`` first page (50 jobs): median and largest of ``--repeats * 10`` requests;
- ``GET /v1/jobs?label.part=P-3`` every page (50 a page): its matches and the seconds for all of them;
- every job, paged (50 a page): jobs, pages and seconds;
- ``GET /healthz`` beside them (median): what the client, uvicorn and the machine's load cost alone;

each paging ``--repeats`` times (median), with the load average beside, and the jobs' rate
(submitted and ended per second of the run). The store is kept: a later run with a larger ``--jobs``
adds jobs to it and measures again. Every server it started is stopped at the end (also on Ctrl-C);
their logs are kept in ``DIR-logs``.

    . .venv/bin/activate
    python bench/bench_store_scale.py --store /tmp/scale --jobs 500      # the rate, first
    python bench/bench_store_scale.py --store /tmp/scale --jobs 10000    # adds 9,500, measures
    python bench/bench_store_scale.py --store /tmp/scale --jobs 100000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for path in (REPO, REPO / "tests" / "service"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import httpx  # noqa: E402
import service_stack as ss  # noqa: E402

PER_PART = 100
OVERRIDES = {"sampling": {"count": 1000}, "export": {"formats": [], "samples": False}}
STATES_NOT_ENDED = ("queued", "running")


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def say(*args) -> None:
    print(time.strftime("%H:%M:%S"), *args, flush=True)


def box(size: float) -> bytes:
    """An OBJ cube of edge ``size`` at the origin: 8 vertices, 12 triangles, outward."""
    corners = [(x, y, z) for x in (0, size) for y in (0, size) for z in (0, size)]
    faces = [(1, 3, 4), (1, 4, 2), (5, 6, 8), (5, 8, 7), (1, 2, 6), (1, 6, 5), (3, 7, 8), (3, 8, 4),
             (1, 5, 7), (1, 7, 3), (2, 4, 8), (2, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners] + [f"f {a} {b} {c}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode()


class Stack:
    """redis-server, one worker and the API on loopback, the local file store in ``store``."""

    def __init__(self, store: Path, logs: Path, children: int, database: str | None, exits: ExitStack):
        self.store, self.logs, self.children, self.database, self.exits = store, logs, children, database, exits

    def start(self) -> Stack:
        redis = ss.Redis(self.logs)
        self.exits.callback(redis.stop)
        redis.start()
        env = ss.service_env(redis.url, "", ABSTAND_STORAGE_URL=self.store.resolve().as_uri(), ABSTAND_API_KEYS="",
                             ABSTAND_SOFT_TIME_LIMIT="300", ABSTAND_HARD_TIME_LIMIT="330",
                             ABSTAND_VISIBILITY_TIMEOUT="3600", ABSTAND_HEARTBEAT_INTERVAL="5",
                             ABSTAND_HEARTBEAT_TIMEOUT="30", ABSTAND_WATCHDOG_INTERVAL="10",
                             ABSTAND_PROGRESS_INTERVAL="0.5")
        for name in ("ABSTAND_S3_ENDPOINT_URL", "ABSTAND_S3_ACCESS_KEY_ID", "ABSTAND_S3_SECRET_ACCESS_KEY",
                     "ABSTAND_DATABASE_URL"):
            env.pop(name, None)
        if self.database:
            env["ABSTAND_DATABASE_URL"] = self.database
        worker = ss.worker_process("worker", env, self.logs, self.children).start()
        self.exits.callback(lambda: worker.stop(30))
        api, self.url = ss.api_process(env, self.logs)
        self.exits.callback(api.stop)
        ss.wait_worker_ready(worker, timeout=600)  # the first start compiles the kernels
        return self

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=60)


def all_pages(client: httpx.Client, params: dict) -> tuple[int, int, float]:
    """(jobs, pages, seconds) of every page of ``GET /v1/jobs`` with ``params`` (50 a page)."""
    start, cursor, jobs, pages = time.perf_counter(), None, 0, 0
    while True:
        response = client.get("/v1/jobs", params={**params, **({"cursor": cursor} if cursor else {})})
        response.raise_for_status()
        body = response.json()
        jobs, pages, cursor = jobs + len(body["jobs"]), pages + 1, body["next_cursor"]
        if cursor is None:
            return jobs, pages, time.perf_counter() - start


def count_jobs(client: httpx.Client) -> int:
    return all_pages(client, {"limit": 200})[0]


def not_ended(client: httpx.Client) -> int:
    return all_pages(client, {"state": list(STATES_NOT_ENDED), "limit": 200})[0]


def submit_all(stack: Stack, refs: tuple[str, str], first: int, last: int, threads: int) -> float:
    """Submit the store's jobs ``first`` .. ``last - 1``; the seconds it took."""
    local = threading.local()

    def one(i: int) -> None:
        if not hasattr(local, "client"):
            local.client = stack.client()
        body = {"reference": refs[0], "actual": refs[1], "preset": "asymmetric", "overrides": OVERRIDES,
                "labels": {"part": f"P-{i // PER_PART}", "bench": "store-scale"}}
        for attempt in range(5):
            response = local.client.post("/v1/jobs", json=body)
            if response.status_code == 202:
                return
            time.sleep(0.5 * (attempt + 1))
        raise RuntimeError(f"job {i}: {response.status_code} {response.text[:300]}")

    start = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        for done, _ in enumerate(pool.map(one, range(first, last)), 1):
            if done % 1000 == 0:
                say(f"submitted {done:,} of {last - first:,} (load {loadavg()})")
    return time.perf_counter() - start


def wait_ended(client: httpx.Client, started: float, total_new: int) -> float:
    """Wait until no job is queued or running; the seconds since ``started``."""
    last_say = 0.0
    while True:
        left = not_ended(client)
        now = time.perf_counter()
        if left == 0:
            return now - started
        if now - last_say > 30:
            done = total_new - left
            say(f"{left:,} not ended; {done / (now - started):.1f} jobs/s so far (load {loadavg()})")
            last_say = now
        time.sleep(2)


def measure(client: httpx.Client, repeats: int) -> dict:
    loads = [loadavg()]
    first = []
    for _ in range(repeats * 10):
        clock = time.perf_counter()
        response = client.get("/v1/jobs")
        first.append(time.perf_counter() - clock)
        response.raise_for_status()
    harness = []  # a route that does nothing: what the client, uvicorn and the machine's load cost alone
    for _ in range(repeats * 10):
        clock = time.perf_counter()
        client.get("/healthz").raise_for_status()
        harness.append(time.perf_counter() - clock)
    label = [all_pages(client, {"label.part": "P-3"}) for _ in range(repeats)]
    loads.append(loadavg())
    paged = [all_pages(client, {}) for _ in range(repeats)]
    loads.append(loadavg())
    return {"first_page_ms": round(statistics.median(first) * 1000, 1), "first_page_max_ms": round(max(first) * 1000, 1),
            "healthz_ms": round(statistics.median(harness) * 1000, 1),
            "label_matches": label[0][0], "label_s": round(statistics.median(s for _, _, s in label), 3),
            "paged_jobs": paged[0][0], "paged_pages": paged[0][1],
            "paged_s": round(statistics.median(s for _, _, s in paged), 2), "load": loads}


def store_bytes(store: Path) -> tuple[int, int]:
    """(bytes of the store's files, of which the index's)."""
    total = index = 0
    for path in store.rglob("*"):
        if path.is_file():
            size = path.stat().st_size
            total += size
            index += size if path.name.startswith("_index.sqlite3") else 0
    return total, index


def stop_on_sigterm(signum, frame) -> None:
    """SIGTERM unwinds like Ctrl-C, so the ExitStack stops every server the bench started."""
    raise KeyboardInterrupt(f"signal {signum}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--store", type=Path, required=True, help="the local store's folder, kept between runs")
    parser.add_argument("--jobs", type=int, required=True, help="jobs the store holds when measured")
    parser.add_argument("--children", type=int, default=2, help="the worker's pool children")
    parser.add_argument("--threads", type=int, default=4, help="submitting threads")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--database", help="ABSTAND_DATABASE_URL (default: SQLite beside the store)")
    parser.add_argument("--json", type=Path, help="append the figures to this JSON list")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, stop_on_sigterm)
    args.store.mkdir(parents=True, exist_ok=True)
    logs = args.store.parent / f"{args.store.name}-logs"  # the servers' logs, beside the store
    logs.mkdir(exist_ok=True)
    with ExitStack() as exits:
        stack = Stack(args.store, logs, args.children, args.database, exits).start()
        with stack.client() as client:
            before = count_jobs(client)
            say(f"the store holds {before:,} jobs; {not_ended(client):,} not ended (load {loadavg()})")
            new = max(0, args.jobs - before)
            rate = None
            if new:
                refs = tuple(client.post("/v1/uploads", files={"file": (name, box(size))}).json()["ref"]
                             for name, size in (("box.obj", 1.0), ("box-1pct.obj", 1.01)))
                started = time.perf_counter()
                submitted = submit_all(stack, refs, before, before + new, args.threads)
                ended = wait_ended(client, started, new)
                rate = {"new_jobs": new, "submit_s": round(submitted, 1), "all_ended_s": round(ended, 1),
                        "jobs_per_s": round(new / ended, 2), "load_after": loadavg()}
                say(f"{new:,} jobs submitted in {submitted:.0f} s, all ended after {ended:.0f} s: "
                    f"{new / ended:.2f} jobs/s (load {loadavg()})")
            figures = measure(client, args.repeats)
        total, index = store_bytes(args.store)
        result = {"jobs": figures["paged_jobs"], **figures, "store_bytes": total, "index_bytes": index,
                  "children": args.children, "rate": rate, "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    print(json.dumps(result), flush=True)
    print("\n| jobs in the store | `GET /v1/jobs` first page | `?label.part=P-3` all matches | all jobs, paged | "
          "`GET /healthz` | store (index) | load |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    print(f"| {result['jobs']:,} | {result['first_page_ms']} ms (max {result['first_page_max_ms']}) | "
          f"{result['label_matches']:,} matches in {result['label_s']} s | "
          f"{result['paged_jobs']:,} in {result['paged_s']} s ({result['paged_pages']:,} pages) | "
          f"{result['healthz_ms']} ms | "
          f"{total / 1e6:,.1f} MB ({index / 1e6:,.1f}) | {' / '.join(result['load'])} |")
    if args.json:
        previous = json.loads(args.json.read_text()) if args.json.exists() else []
        args.json.write_text(json.dumps(previous + [result], indent=2))


if __name__ == "__main__":
    main()
