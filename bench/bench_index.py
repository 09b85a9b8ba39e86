"""The results index at a QA line's scale: synthetic jobs inserted through the index's own API
(:class:`services.jobs.index.Index`), then the queries the listing, its pages and a trend make, on SQLite
and on PostgreSQL.

One tenant, ``--rows`` ended jobs (default 1,000,000: 50 days of a line making 20,000 a day, ids and
``created_at`` spread evenly over them), each with two labels (``part`` among ``rows / 10,000`` part
numbers, so every part has 10,000 jobs, and ``station`` among 8), a tolerance verdict (9 in 10 pass)
and the five summary figures of a trend with the verdict's band; 1 in 50 failed with an error instead. Measured, each from a cold Python
call to rows in hand:

- **first page**: ``list_jobs(label part=X, limit=50)`` for 200 random part numbers: p50 and p99;
- **the same through the route**: ``GET /v1/jobs?label.part=X`` in process (FastAPI's TestClient, the
  app of ``api.app.create_app`` on this index): p50 and p99 of 200 requests;
  beside ``GET /healthz`` through the same client (p50), the harness's own cost;
- **paging 10,000 matches**: every page of one part number with ``limit=200`` (the route's largest),
  cursor after cursor: total seconds;
  and the CPU time per request of this process (client and app: the part the machine's load does not add);
- **trend**: ``trend(max_deviation, label part=X)``, 10,000 points: p50 of 20; and through the route,
  ``GET /v1/trends?label.part=X&metric=max&limit=10000`` (the chart, its rules and Cpk as JSON): p50 of 10;
- **a submit's write**: the row of one accepted job (``put``: on PostgreSQL one statement in autocommit),
  200 times, alternating with the same write as a transaction of two statements (``put_many``, which
  ``put`` was before): p50, p99 of each;
- **a /metrics scrape's counts**: jobs by tenant and state, webhooks, bytes by kind: p50 of 5;
- **bytes per job**: the database's size on disk (SQLite: the file after a checkpoint; PostgreSQL: the
  tables and their indexes, ``pg_total_relation_size``) over the rows.

    . .venv/bin/activate
    python bench/bench_index.py                                # SQLite in a temporary folder, 1,000,000 rows
    python bench/bench_index.py --postgres                     # also a PostgreSQL server of its own (initdb)
    python bench/bench_index.py --rows 100000 --json out.json  # smaller, and the figures as JSON

``--postgres`` starts PostgreSQL from the Debian package with the tests' helper
(``tests/service/postgres_server.py``) on a loopback port and stops it at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TENANT = "default"  # the route's tenant with authentication off
PER_PART = 10_000
DAY = 86_400.0
T0 = 1_796_083_200.0  # 2026-12-01T00:00:00Z


def synthetic_rows(n: int, seed: int = 7):
    """``n`` ended jobs in id order, in chunks of 5,000 (rows of :mod:`services.jobs.index.rows`)."""
    from services.jobs.spec import new_job_id

    rng = random.Random(seed)
    parts = max(1, n // PER_PART)
    span = n / 20_000 * DAY  # 20,000 jobs a day
    chunk = []
    for i in range(n):
        at = T0 + span * i / n
        created = int(at * 1000)
        failed = rng.random() < 0.02
        passed = rng.random() < 0.9
        deviation = rng.uniform(0.01, 0.2)
        row = {"tenant": TENANT, "id": new_job_id(at), "state": "failed" if failed else "succeeded",
               "created_ms": created, "started_ms": created + 300, "finished_ms": created + 3900, "attempts": 1,
               "labels": {"part": f"P-{rng.randrange(parts)}", "station": f"S{rng.randrange(8)}"},
               "passed": None if failed else passed, "error": {"type": "invalid-input", "detail":
                                                               "actual: the file ends early"} if failed else None,
               "verdict": None if failed else {
                   "pass": passed, "share_in_tolerance": round(rng.uniform(0.8, 1.0), 6),
                   "worst_deviation": deviation, "worst_location": [rng.random(), rng.random(), rng.random()],
                   "lower": -0.1, "upper": 0.1, "min_share": 0.95},
               "max_deviation": None if failed else deviation, "mean": None if failed else deviation / 4,
               "rms": None if failed else deviation / 3, "p90": None if failed else deviation / 2,
               "share_in_tolerance": None if failed else round(rng.uniform(0.8, 1.0), 6),
               "tolerance_lower": None if failed else -0.1, "tolerance_upper": None if failed else 0.1,
               "min_share": None if failed else 0.95, "purged": 0,
               # a QA-line job: 85 MB of per-sample arrays, ~12 MB of exports, ~60 kB of records
               "samples_bytes": 0 if failed else 85_000_000, "exports_bytes": 0 if failed else 12_000_000,
               "records_bytes": 0 if failed else 60_000}
        chunk.append(row)
        if len(chunk) == 5000:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def percentile(values, q):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def size_on_disk(index, url: str) -> int:
    from sqlalchemy import text

    with index.engine.connect() as connection:
        if index.engine.dialect.name == "sqlite":
            connection.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
            return os.path.getsize(url.split("///", 1)[1])
        return int(connection.execute(text(
            "SELECT sum(pg_total_relation_size(c)) FROM unnest(ARRAY['jobs', 'job_labels']) AS c")).scalar())


def run(url: str, n: int, label: str) -> dict:
    from fastapi.testclient import TestClient

    from api.app import create_app
    from services.jobs.index import open_index
    from services.jobs.settings import Settings

    index = open_index(url)
    start = time.perf_counter()
    for chunk in synthetic_rows(n):
        index.put_many(chunk)
    insert = time.perf_counter() - start
    if index.engine.dialect.name == "postgresql":
        with index.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
            connection.exec_driver_sql("VACUUM ANALYZE")
    else:
        with index.engine.connect() as connection:
            connection.exec_driver_sql("ANALYZE")
    parts = max(1, n // PER_PART)
    rng = random.Random(1)
    first = []
    for _ in range(200):
        part = f"P-{rng.randrange(parts)}"
        clock = time.perf_counter()
        page, _ = index.list_jobs(TENANT, labels={"part": part}, limit=50)
        first.append(time.perf_counter() - clock)
        assert len(page) == 50
    with tempfile.TemporaryDirectory() as store:
        settings = Settings(database_url=url, storage_url=f"file://{store}", broker_url="memory://", api_keys="")
        route = []
        with TestClient(create_app(settings)) as client:
            cpu = time.process_time()  # the client and the app's thread are this process: its CPU time
            for _ in range(200):
                part = f"P-{rng.randrange(parts)}"
                clock = time.perf_counter()
                response = client.get("/v1/jobs", params={"label.part": part})
                route.append(time.perf_counter() - clock)
                assert response.status_code == 200 and len(response.json()["jobs"]) == 50, response.text
            route_cpu = (time.process_time() - cpu) / 200
            charts = []  # GET /v1/trends: 10,000 points, the chart, the rules and Cpk, as JSON
            for i in range(10):
                clock = time.perf_counter()
                response = client.get("/v1/trends", params={"label.part": f"P-{i % parts}", "metric": "max",
                                                            "limit": 10_000})
                charts.append(time.perf_counter() - clock)
                assert response.status_code == 200 and response.json()["count"] > 9000, response.text[:300]
            harness = []  # what the in-process client itself costs: a route that does nothing
            for _ in range(200):
                clock = time.perf_counter()
                client.get("/healthz")
                harness.append(time.perf_counter() - clock)
    clock, cursor, matches = time.perf_counter(), None, 0
    while True:
        page, cursor = index.list_jobs(TENANT, labels={"part": "P-0"}, limit=200, cursor=cursor)
        matches += len(page)
        if cursor is None:
            break
    paging = time.perf_counter() - clock
    trends, points, cpu = [], 0, time.process_time()
    for i in range(20):
        clock = time.perf_counter()
        points = len(index.trend(TENANT, "max_deviation", labels={"part": f"P-{i % parts}"}))
        trends.append(time.perf_counter() - clock)
    trend_cpu = (time.process_time() - cpu) / 20  # this process's: SQLite's work, not PostgreSQL's
    counts = []
    for _ in range(5):  # what a /metrics scrape asks the index: jobs by state, webhooks, bytes by kind
        clock = time.perf_counter()
        index.counts(), index.webhook_counts(), index.stored_bytes()
        counts.append(time.perf_counter() - clock)
    size = size_on_disk(index, url)
    from services.jobs.index.rows import from_accepted
    from services.jobs.spec import new_job_id, now

    accepts, in_transaction = [], []
    for i in range(400):  # what a submit adds: one row and its labels (put), alternating with the same
        job = {"tenant": TENANT, "id": new_job_id(), "created_at": now(),  # write as the two statements
               "spec": {"labels": {"part": f"P-{i % parts}", "station": "S1"}}}  # of one transaction
        clock = time.perf_counter()
        if i % 2 == 0:
            index.put(from_accepted(job))
            accepts.append(time.perf_counter() - clock)
        else:  # put_many: what put was before revision 0005
            index.put_many([from_accepted(job)])
            in_transaction.append(time.perf_counter() - clock)
    return {"database": label, "rows": n, "insert_s": round(insert, 1), "rows_per_s": round(n / insert),
            "first_page_p50_ms": round(statistics.median(first) * 1000, 2),
            "first_page_p99_ms": round(percentile(first, 99) * 1000, 2),
            "route_p50_ms": round(statistics.median(route) * 1000, 2),
            "route_p99_ms": round(percentile(route, 99) * 1000, 2),
            "healthz_p50_ms": round(statistics.median(harness) * 1000, 2),
            "route_cpu_ms": round(route_cpu * 1000, 2),
            "trend_route_p50_ms": round(statistics.median(charts) * 1000, 1),
            "paging_matches": matches, "paging_s": round(paging, 3),
            "trend_points": points, "trend_p50_ms": round(statistics.median(trends) * 1000, 1),
            "trend_cpu_ms": round(trend_cpu * 1000, 1),
            "bytes_per_job": round(size / n),
            "metrics_counts_p50_ms": round(statistics.median(counts) * 1000, 1),
            "accept_write_p50_ms": round(statistics.median(accepts) * 1000, 2),
            "accept_write_p99_ms": round(percentile(accepts, 99) * 1000, 2),
            "two_statements_p50_ms": round(statistics.median(in_transaction) * 1000, 2),
            "two_statements_p99_ms": round(percentile(in_transaction, 99) * 1000, 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--postgres", action="store_true", help="also on a PostgreSQL server of its own")
    parser.add_argument("--no-sqlite", action="store_true")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as folder:
        if not args.no_sqlite:
            results.append(run(f"sqlite:///{folder}/index.sqlite3", args.rows, "SQLite"))
            print(json.dumps(results[-1]), flush=True)
        if args.postgres:
            sys.path.insert(0, str(REPO / "tests" / "service"))
            from postgres_server import Postgres

            server = Postgres().start()
            try:
                results.append(run(server.new_database(), args.rows, "PostgreSQL"))
                print(json.dumps(results[-1]), flush=True)
            finally:
                server.stop()
    print("\n| database | rows | insert | first page p50 / p99 | route p50 / p99 | paging 10,000 | trend 10,000 | "
          "bytes/job | a submit's write p50 / p99 | /metrics counts |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in results:
        print(f"| {r['database']} | {r['rows']:,} | {r['insert_s']} s ({r['rows_per_s']:,}/s) | "
              f"{r['first_page_p50_ms']} / {r['first_page_p99_ms']} ms | {r['route_p50_ms']} / {r['route_p99_ms']} ms "
              f"(healthz {r['healthz_p50_ms']}, CPU {r['route_cpu_ms']}) | "
              f"{r['paging_matches']:,} in {r['paging_s']} s | {r['trend_points']:,} in {r['trend_p50_ms']} ms "
              f"(CPU {r['trend_cpu_ms']}, route {r['trend_route_p50_ms']}) | "
              f"{r['bytes_per_job']} | {r['accept_write_p50_ms']} / {r['accept_write_p99_ms']} ms "
              f"(two statements {r['two_statements_p50_ms']} / {r['two_statements_p99_ms']}) | "
              f"{r['metrics_counts_p50_ms']} ms |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
