"""The results index on SQLite and on a real PostgreSQL server: filters and pages against a plain Python
filter of the same rows, tenants apart, no way back from an end, migrations, rebuild and repair from a
store's records alone."""

from __future__ import annotations

import json
import random
from datetime import datetime, timedelta, timezone

import pytest
from sqlalchemy import inspect, text

from services.jobs import manifests, spec
from services.jobs.index import database, open_index, rows, sync
from services.jobs.storage import FileStorage

T0 = datetime(2026, 12, 1, tzinfo=timezone.utc)


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'index.sqlite3'}"
    return request.getfixturevalue("postgres").new_database()


def synthetic(tenant: str, n: int, seed: int) -> list[dict]:
    """``n`` ended or live rows of one tenant, a second apart, with random labels, states and verdicts."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        at = T0 + timedelta(seconds=i, milliseconds=rng.randrange(1000))
        state = rng.choice(spec.STATES)
        passed = rng.choice([None, True, False]) if state == "succeeded" else None
        verdict = None if passed is None else {"pass": passed, "share_in_tolerance": rng.random()}
        out.append({**rows.from_accepted({"tenant": tenant, "id": spec.new_job_id(at.timestamp()),
                                          "created_at": at.isoformat(timespec="milliseconds"),
                                          "spec": {"labels": {"part": f"P-{rng.randrange(4)}",
                                                              "station": f"s{rng.randrange(3)}"}}}),
                    "state": state, "passed": passed, "verdict": verdict,
                    "max_deviation": rng.random() if state == "succeeded" else None})
    return out


def oracle(all_rows, tenant, labels=None, states=(), verdict=None, after=None, before=None):
    out = []
    for row in sorted(all_rows, key=lambda r: r["id"]):
        created = rows.to_ms(row["created_ms"] and rows.to_iso(row["created_ms"]))
        if row["tenant"] != tenant or any(row["labels"].get(k) != v for k, v in (labels or {}).items()):
            continue
        if states and row["state"] not in states or verdict is not None and row["passed"] is not verdict:
            continue
        if after is not None and created < rows.to_ms(after) or before is not None and created >= rows.to_ms(before):
            continue
        out.append(row["id"])
    return out


def all_pages(index, tenant, limit, **filters) -> list[str]:
    seen, cursor = [], None
    while True:
        page, cursor = index.list_jobs(tenant, cursor=cursor, limit=limit, **filters)
        assert len(page) <= limit
        seen += [row["id"] for row in page]
        if cursor is None:
            return seen
        assert page, "a cursor is given only when more matches follow"


def test_filters_and_pages_agree_with_a_plain_filter_and_tenants_stay_apart(url):
    index = open_index(url)
    a, b = synthetic("tenant-a", 400, 1), synthetic("tenant-b", 300, 2)
    index.put_many(a + b)
    both = a + b
    after = (T0 + timedelta(seconds=100)).isoformat()
    before = (T0 + timedelta(seconds=250, milliseconds=500)).isoformat()
    cases = [{}, {"labels": {"part": "P-1"}}, {"labels": {"part": "P-2", "station": "s0"}},
             {"states": ["failed", "cancelled"]}, {"verdict": True}, {"verdict": False, "labels": {"part": "P-3"}},
             {"after": after}, {"before": before}, {"after": after, "before": before, "labels": {"station": "s2"}},
             {"labels": {"part": "none"}}]
    for case in cases:
        filters = {"labels": case.get("labels"), "states": case.get("states", ()), "verdict": case.get("verdict"),
                   "created_after": case.get("after"), "created_before": case.get("before")}
        for tenant in ("tenant-a", "tenant-b"):
            expected = oracle(both, tenant, case.get("labels"), case.get("states", ()), case.get("verdict"),
                              case.get("after"), case.get("before"))
            assert all_pages(index, tenant, 7, **filters) == expected, (tenant, case)
            first, _ = index.list_jobs(tenant, limit=50, **filters)
            assert [row["id"] for row in first] == expected[:50]
    assert all(row["tenant"] == "tenant-b" for row in index.list_jobs("tenant-b", limit=200)[0])
    assert index.list_jobs("tenant-c", limit=200) == ([], None)
    counts = index.counts()
    for tenant, made in (("tenant-a", a), ("tenant-b", b)):
        for state in spec.STATES:
            assert counts.get((tenant, state), 0) == sum(1 for row in made if row["state"] == state)
    assert_totals(index)
    moved = [dict(row, state="succeeded", samples_bytes=1000 + i) for i, row in enumerate(a[:60])
             if row["state"] not in spec.TERMINAL]  # upserts that move rows between states
    index.put_many(moved)
    for row in b[:25]:
        index.delete("tenant-b", row["id"])
    assert_totals(index)
    a = [next((m for m in moved if m["id"] == row["id"]), row) for row in a]
    b = b[25:]
    series = index.trend("tenant-a", "max_deviation", labels={"part": "P-1"})
    expected = [(r["id"], r["created_ms"], r["max_deviation"], None, None, None)
                for r in sorted(a, key=lambda r: r["id"]) if r["labels"]["part"] == "P-1" and r["state"] == "succeeded"
                and r["max_deviation"] is not None]
    assert series == expected
    # the last points of the series (a window ending at a job), oldest first, and tenants apart
    assert index.trend("tenant-a", "max_deviation", labels={"part": "P-1"}, limit=5) == expected[-5:]
    assert index.trend("tenant-a", "max_deviation", labels={"part": "P-1"}, until_id=expected[-3][0],
                       limit=4) == expected[-6:-2]
    assert index.trend("tenant-b", "max_deviation", labels={"part": "P-1"}) == [
        (r["id"], r["created_ms"], r["max_deviation"], None, None, None) for r in sorted(b, key=lambda r: r["id"])
        if r["labels"]["part"] == "P-1" and r["state"] == "succeeded" and r["max_deviation"] is not None]


def assert_totals(index) -> None:
    """The totals the triggers keep equal a group-by over the rows."""
    from sqlalchemy import func, select

    from services.jobs.index.models import jobs
    from services.jobs.kinds import KINDS

    with index.engine.connect() as connection:
        counted = {(t, s): n for t, s, n in connection.execute(
            select(jobs.c.tenant, jobs.c.state, func.count()).group_by(jobs.c.tenant, jobs.c.state))}
        summed = {(row[0], kind): int(row[i + 1] or 0) for row in connection.execute(
            select(jobs.c.tenant, *(func.sum(jobs.c[f"{k}_bytes"]) for k in KINDS)).group_by(jobs.c.tenant))
            for i, kind in enumerate(KINDS)}
    assert index.counts() == counted
    assert index.stored_bytes() == summed


def test_an_ended_row_is_never_moved_back_and_labels_only_grow(url):
    index = open_index(url)
    job = {"tenant": "t", "id": spec.new_job_id(), "created_at": spec.now(), "spec": {"labels": {"part": "x"}}}
    index.put(rows.from_accepted(job))
    index.put(dict(rows.from_accepted(job), state="running", attempts=1))
    assert index.get("t", job["id"])["state"] == "running"
    manifest = manifests.build_manifest(job, "failed", error={"type": "invalid-input", "detail": "bad"})
    index.put(rows.from_manifest(manifest))
    index.put(dict(rows.from_accepted(job), state="running", attempts=2))  # a late write of a start
    assert not index.set_state("t", job["id"], "queued")
    row = index.get("t", job["id"])
    assert row["state"] == "failed" and row["error"]["type"] == "invalid-input" and row["attempts"] is None
    assert index.get("other", job["id"]) is None
    assert index.trend("t", "max_deviation", labels={"part": "x"}) == []  # failed: no point
    # a succeeded job's point (beside its labels) is there from its end on, a late start leaves it
    job = dict(job, id=spec.new_job_id(), spec={"labels": {"part": "x", "line": "2"}})
    index.put(rows.from_accepted(job))
    assert index.trend("t", "max_deviation", labels={"part": "x"}) == []  # queued: no point yet
    summary = {"directions": {"actual_to_reference": {"min": -0.25, "max": 0.125, "mean": 0.05, "rms": 0.1}},
               "verdict": {"pass": True, "lower": -0.3, "upper": 0.3, "min_share": 0.9}}
    index.put(rows.from_manifest(manifests.build_manifest(job, "succeeded", summary=summary, attempts=1)))
    index.put(dict(rows.from_accepted(job), state="running", attempts=2))
    point = [(job["id"], rows.to_ms(job["created_at"]), 0.25, -0.3, 0.3, 0.9)]
    for labels in ({"part": "x"}, {"line": "2"}, {"part": "x", "line": "2"}):
        assert index.trend("t", "max_deviation", labels=labels) == point
    assert index.trend("t", "max_deviation", labels={"part": "x", "line": "1"}) == []
    assert index.trend("other", "max_deviation", labels={"part": "x"}) == []


def test_migrations_upgrade_an_empty_and_a_populated_database_and_match_the_models(url):
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from services.jobs.index.models import metadata

    engine = database.connect(url)
    assert database.current_revision(engine) is None and inspect(engine).get_table_names() == []
    database.upgrade(engine, "0001")  # the first schema, populated as a deployment of it would be
    made = synthetic("t", 50, 3)
    with engine.begin() as connection:
        for row in made:
            connection.execute(text("INSERT INTO jobs (tenant, id, state, created_ms, labels) "
                                    "VALUES (:tenant, :id, :state, :created_ms, :labels)"),
                               dict(row, labels=json.dumps(row["labels"])))
            for key, value in row["labels"].items():
                connection.execute(text("INSERT INTO job_labels VALUES (:t, :k, :v, :i)"),
                                   {"t": "t", "k": key, "v": value, "i": row["id"]})
    database.upgrade(engine, "0004")
    with engine.begin() as connection:  # the figures a 0004 index held (revision 0003's columns)
        for row in made:
            connection.execute(text("UPDATE jobs SET max_deviation = :m, tolerance_upper = 0.5 WHERE id = :id"),
                               {"m": row["max_deviation"], "id": row["id"]})
    database.upgrade(engine)
    assert database.current_revision(engine) == database.head_revision() == "0006"
    assert set(inspect(engine).get_table_names()) >= {"jobs", "job_labels", "batches", "webhooks", "index_state"}
    with engine.connect() as connection:  # the migrations make exactly the tables the code expects
        assert compare_metadata(MigrationContext.configure(connection), metadata) == []
    index = open_index(url)
    assert all_pages(index, "t", 20) == sorted(r["id"] for r in made)
    assert all(row["purged"] == 0 and row["samples_bytes"] is None for row in index.list_jobs("t", limit=50)[0])
    part = made[0]["labels"]["part"]
    assert all_pages(index, "t", 5, labels={"part": part}) == oracle(made, "t", {"part": part})
    assert index.counts() == {("t", state): sum(1 for r in made if r["state"] == state)
                              for state in {r["state"] for r in made}}  # the totals filled from the rows
    labelled = next(r["labels"] for r in made if r["state"] == "succeeded")
    assert index.trend("t", "max_deviation", labels={"part": labelled["part"]})  # revision 0005's points
    for labels in ({"part": labelled["part"]}, {"station": labelled["station"]}, labelled):
        assert index.trend("t", "max_deviation", labels=labels) == [
            (r["id"], r["created_ms"], r["max_deviation"], None, 0.5, None) for r in sorted(made, key=lambda r: r["id"])
            if r["state"] == "succeeded" and all(r["labels"][k] == v for k, v in labels.items())]
    database.upgrade(engine)  # again: nothing lost, nothing doubled
    with engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM job_labels")).scalar() == 100
        assert connection.execute(text("SELECT count(*) FROM jobs")).scalar() == 50


def figured(tenant: str, n: int, seed: int) -> list[dict]:
    """:func:`synthetic` rows with every figure of a trend's point and the band, and labels that JSON
    escapes (quotes, backslashes, accents, emoji) or that are empty."""
    rng = random.Random(seed)
    out = []
    for row in synthetic(tenant, n, seed):
        figures = {name: rng.random() if row["state"] == "succeeded" and rng.random() < 0.9 else None
                   for name in rows.FIGURES + rows.BAND}
        labels = dict(row["labels"], **({"note": rng.choice(['é "x"', "a\\b", "Ω 🙂", "", "\\t", "tab\there\n", "\u2028</"])}
                                        if rng.random() < 0.5 else {}))
        out.append({**row, **figures, "max_deviation": row["max_deviation"], "labels": labels,
                    "error": {"type": "invalid-input", "detail": "ünreadable"} if row["state"] == "failed" else None,
                    "samples_bytes": rng.randrange(10**9), "records_bytes": rng.randrange(10**5),
                    "finished_ms": row["created_ms"] + 5000 if row["state"] in spec.TERMINAL else None})
    return out


def insert_at_0005(engine, made: list[dict]) -> None:
    """``made`` written as the index of revision 0005 held it: ids as text, every figure in ``jobs`` too,
    JSON as SQLAlchemy's default serializer wrote it (spaces, non-ASCII escaped)."""
    columns = ["tenant", "id", "state", "created_ms", "started_ms", "finished_ms", "attempts", "labels", "passed",
               "verdict", "error", *rows.FIGURES, *rows.BAND, "purged", "samples_bytes", "exports_bytes",
               "records_bytes"]
    point = ["created_ms", *rows.FIGURES, *rows.BAND]
    with engine.begin() as connection:
        for row in made:
            values = {name: row.get(name) for name in columns}
            values.update({name: json.dumps(row[name]) for name in ("labels", "verdict", "error")}, purged=0)
            connection.execute(text(f"INSERT INTO jobs ({', '.join(columns)}) "
                                    f"VALUES ({', '.join(':' + name for name in columns)})"), values)
            for key, value in row["labels"].items():
                label = {"tenant": row["tenant"], "key": key, "value": value, "job_id": row["id"],
                         **{name: row[name] if name == "created_ms" or row["state"] == "succeeded" else None
                            for name in point}}
                connection.execute(text(f"INSERT INTO job_labels ({', '.join(label)}) "
                                        f"VALUES ({', '.join(':' + name for name in label)})"), label)


def everything(index, made: list[dict]) -> dict:
    """What the index answers about ``made``: every page of every filter, every trend, counts, bytes, and
    the JSON text it stores."""
    out: dict = {"counts": index.counts(), "bytes": index.stored_bytes()}
    for tenant in sorted({row["tenant"] for row in made}):
        labels = sorted({(k, v) for row in made if row["tenant"] == tenant for k, v in row["labels"].items()})
        out[tenant, "all"] = [index.list_jobs(tenant, limit=500)[0], all_pages(index, tenant, 9)]
        out[tenant, "failed"] = all_pages(index, tenant, 4, states=["failed"], verdict=None)
        for key, value in labels:
            out[tenant, key, value] = all_pages(index, tenant, 6, labels={key: value})
            for figure in rows.FIGURES:
                out[tenant, key, value, figure] = index.trend(tenant, figure, labels={key: value})
    with index.engine.connect() as connection:
        out["json"] = sorted((tuple(row) for row in connection.execute(text(
            "SELECT CAST(labels AS TEXT), CAST(verdict AS TEXT), CAST(error AS TEXT) FROM jobs"))), key=repr)
    return out


def test_revision_0006_keeps_every_answer_of_a_populated_index_and_goes_back(url, tmp_path, request):
    """A 0005 index upgraded to 0006 answers exactly as an index the code writes at 0006 (listings,
    filters, pages, trends, counts, the JSON text), and back to 0005 and up again it still does."""
    made = figured("t-1", 150, 11) + figured("t-2", 60, 12)
    fresh = open_index(f"sqlite:///{tmp_path / 'fresh.sqlite3'}" if url.startswith("sqlite")
                       else request.getfixturevalue("postgres").new_database())
    engine = database.connect(url)
    database.upgrade(engine, "0005")
    insert_at_0005(engine, made)
    database.upgrade(engine)
    assert database.current_revision(engine) == "0006"
    migrated = everything(open_index(url), made)
    fresh.put_many(made)
    expected = everything(fresh, made)
    assert migrated == expected
    stored = [value for values in migrated["json"] for value in values if value is not None]
    assert all(value == database.dumps(json.loads(value)) for value in stored)  # compact, UTF-8 as it is
    assert any("é" in value for value in stored) and not any("\\u00e9" in value for value in stored)
    with engine.connect() as connection:
        columns = {column["name"] for column in inspect(connection).get_columns("jobs")}
    assert columns.isdisjoint({"mean", "rms", "p90", "share_in_tolerance", "tolerance_lower", "tolerance_upper",
                               "min_share"}) and "max_deviation" in columns
    database.upgrade(engine, "0006")  # current: nothing to do
    from alembic import command

    config = database.alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "0005")
    with engine.connect() as connection:
        ids = {job_id for (job_id,) in connection.execute(text("SELECT id FROM jobs"))}
    assert ids == {row["id"] for row in made}  # text again
    database.upgrade(engine)
    assert everything(open_index(url), made) == expected


def store_with_jobs(root) -> tuple[FileStorage, list[dict]]:
    """A local store holding ended jobs (manifests), one accepted job, a webhook record and a batch."""
    store = FileStorage(root)
    ended = []
    for i, state in enumerate(["succeeded", "failed", "cancelled", "succeeded"]):
        job = {"tenant": "tenant-a" if i < 3 else "tenant-b", "id": spec.new_job_id(), "created_at": spec.now(),
               "spec": {"labels": {"part": "P-7", "i": str(i)}, "callback_url": "http://h/x" if i == 0 else None}}
        manifests.write_accepted(store, job)
        summary = {"directions": {"actual_to_reference": {"min": -0.5, "max": 0.25, "mean": 0.1, "rms": 0.2}},
                   "verdict": {"pass": i == 0}} if state == "succeeded" else None
        manifest = manifests.build_manifest(job, state, started_at=spec.now(), summary=summary, attempts=1)
        manifests.write_manifest(store, manifest)
        ended.append(manifest)
    queued = {"tenant": "tenant-a", "id": spec.new_job_id(), "created_at": spec.now(), "spec": {"labels": {}}}
    manifests.write_accepted(store, queued)
    manifests.write_json(store, spec.webhook_key("tenant-a", ended[0]["id"]),
                         {"url": "http://h/x", "state": "delivered", "attempts": [
                             {"attempt": 1, "at": spec.now(), "status_code": 200, "error": None}]})
    manifests.write_json(store, "tenant-a/batches/" + spec.new_job_id() + "/batch.json",
                         {"created_at": spec.now(), "pairs": [{}, {}], "unmatched": []})
    return store, ended + [queued]


def test_rebuilt_from_the_store_alone_the_index_lists_the_same_and_the_watchdog_repairs_rows(url, tmp_path):
    store, made = store_with_jobs(tmp_path / "store")
    index = open_index(url)
    for record in made:  # as the API and the workers write it
        index.put(rows.from_manifest(record) if "state" in record else rows.from_accepted(record))
    index.put_webhook("tenant-a", made[0]["id"], {"state": "delivered", "attempts": [{"status_code": 200}]})
    listing = {t: index.list_jobs(t, limit=100)[0] for t in ("tenant-a", "tenant-b")}
    assert [len(v) for v in listing.values()] == [4, 1]
    assert listing["tenant-a"][0]["max_deviation"] == 0.5 and listing["tenant-a"][0]["passed"] is True
    # the points of a trend beside the labels: the succeeded jobs only, each tenant its own
    series = {t: index.trend(t, "mean", labels={"part": "P-7"}) for t in listing}
    assert {t: [(p[0], p[2]) for p in v] for t, v in series.items()} == {
        "tenant-a": [(made[0]["id"], 0.1)], "tenant-b": [(made[3]["id"], 0.1)]}
    counts = sync.rebuild(store, index)
    assert counts == {"tenants": 2, "jobs": 5, "batches": 1, "webhooks": 1}
    assert {t: index.list_jobs(t, limit=100)[0] for t in listing} == listing
    assert {t: index.trend(t, "mean", labels={"part": "P-7"}) for t in listing} == series
    assert index.webhook_counts() == {("tenant-a", "delivered"): 1}
    # a row missing, a row behind (still running in the index though its manifest is written)
    index.delete("tenant-a", made[1]["id"])
    index.delete("tenant-b", made[3]["id"])  # an end never written: the row stays as the start left it
    index.put(dict(rows.from_accepted({"tenant": "tenant-b", "id": made[3]["id"], "created_at": made[3]["created_at"],
                                       "spec": made[3]["spec"]}), state="running"))
    assert index.get("tenant-b", made[3]["id"])["state"] == "running"
    assert sorted(sync.repair(store, index)) == sorted([made[1]["id"], made[3]["id"]])
    assert {t: index.list_jobs(t, limit=100)[0] for t in listing} == listing
    assert {t: index.trend(t, "mean", labels={"part": "P-7"}) for t in listing} == series
    assert sync.repair(store, index) == []  # nothing left to repair


def test_the_watchdog_round_reaches_old_rows_a_budget_at_a_time(tmp_path):
    store = FileStorage(tmp_path / "store")
    old = T0.timestamp()
    ids = []
    for i in range(7):
        job = {"tenant": "t", "id": spec.new_job_id(old + i), "created_at": spec.now(), "spec": {"labels": {}}}
        manifests.write_manifest(store, manifests.build_manifest(job, "succeeded"))
        ids.append(job["id"])
    index = open_index(f"sqlite:///{tmp_path / 'i.sqlite3'}")
    found = []
    for _ in range(3):  # old jobs (not of the last hour): three at a time along the round
        found.append(sync.repair(store, index, budget=3))
    assert found == [ids[:3], ids[3:6], ids[6:]]
    assert sorted(row["id"] for row in index.list_jobs("t", limit=10)[0]) == ids


def test_an_ended_jobs_listing_made_from_its_row_is_what_the_model_gives():
    from api.jobs import Job
    from api.listing import empty_job, listed_document

    job = {"tenant": "t", "id": spec.new_job_id(), "created_at": spec.now(), "spec": {"labels": {"part": "x"}}}
    summary = {"directions": {"actual_to_reference": {"min": -0.25, "max": 0.125, "mean": 0.05}},
               "verdict": {"pass": False, "share_in_tolerance": 0.5, "worst_location": [1.0, 2.0, 3.0]}}
    ended = [rows.from_manifest(manifests.build_manifest(job, "succeeded", started_at=spec.now(), summary=summary,
                                                         attempts=2)),
             rows.from_manifest(manifests.build_manifest(job, "failed", error={"type": "invalid-input",
                                                                                "detail": "bad"})),
             rows.from_manifest(manifests.build_manifest(dict(job, spec={}), "cancelled"))]
    for row in ended:
        by_model = Job.model_validate(rows.listed(row)).model_dump(mode="json")
        made = listed_document(row, empty_job())
        assert made == by_model and list(made) == list(by_model), row["state"]
    assert ended[0]["verdict"]["worst_location"] == [1.0, 2.0, 3.0] and ended[1]["error"]["detail"] == "bad"


def test_the_listing_answers_byte_for_byte_what_the_model_gives(url, tmp_path):
    """``GET /v1/jobs`` in every state, with labels JSON escapes (quotes, backslashes, control characters,
    accents, emoji), verdicts with odd floats and unicode, errors: every page's bytes are what
    ``JSONResponse`` makes of the model's dump of each job (a job not ended: as the index shows it, the
    live state having no record of it), in the order a plain filter gives."""
    from fastapi.responses import JSONResponse
    from fastapi.testclient import TestClient

    from api.app import create_app
    from api.jobs import Job
    from services.jobs.settings import Settings

    made = figured("default", 160, 21)
    for i, row in enumerate(made):
        if row["verdict"] is not None:
            row["verdict"] = dict(row["verdict"], worst_location=[1e-300, -0.0, 123456789.125 + i],
                                  lower=-1e-7 * i, upper=0.1 + i / 3, note='ü "q" \\ 🙂\u0007')
    open_index(url).put_many(made)
    by_id = {row["id"]: row for row in made}
    assert {row["state"] for row in made} == set(spec.STATES)
    cases = [({}, {}), ({"label.part": "P-1"}, {"labels": {"part": "P-1"}}),
             ({"state": ["queued", "running"]}, {"states": ("queued", "running")}),
             ({"state": "failed", "limit": 7}, {"states": ("failed",)}), ({"verdict": "fail"}, {"verdict": False}),
             ({"label.note": 'é "x"', "limit": 3}, {"labels": {"note": 'é "x"'}}),
             ({"label.note": "tab\there\n"}, {"labels": {"note": "tab\there\n"}})]
    settings = Settings(database_url=url, storage_url=(tmp_path / "store").as_uri(), broker_url="memory://",
                        api_keys="")
    with TestClient(create_app(settings)) as client:
        for params, filters in cases:
            seen, cursor = [], None
            while True:
                response = client.get("/v1/jobs", params={**params, **({"cursor": cursor} if cursor else {})})
                assert response.status_code == 200 and response.headers["content-type"] == "application/json"
                body = response.json()
                ids = [job["id"] for job in body["jobs"]]
                expected = {"jobs": [Job.model_validate(rows.listed(by_id[job_id])).model_copy(update={
                    "summary": None, "artifacts": []}).model_dump(mode="json") for job_id in ids],
                    "next_cursor": body["next_cursor"]}
                assert response.content == JSONResponse(expected).body, params
                seen += ids
                cursor = body["next_cursor"]
                if cursor is None:
                    break
            assert seen == oracle(made, "default", filters.get("labels"), filters.get("states", ()),
                                  filters.get("verdict")), params
            assert seen, params


def test_times_formatted_at_once_are_those_of_to_iso():
    rng = random.Random(5)
    values = [0, -1, 1, 999, -86_400_001, 253_402_300_799_999, rows.to_ms(spec.now()), None,
              *(rng.randrange(-10**12, 10**13) for _ in range(2000)), None]
    assert rows.iso_times(values) == [None if ms is None else rows.to_iso(ms) for ms in values]
    assert rows.iso_times([]) == []


def test_time_bounds_before_1970_are_below_every_id(url):
    """A ``created_before``/``created_after`` before the epoch (schemathesis sent year 432) bounds ids
    below every id: nothing before it, everything after it; never an error."""
    index = open_index(url)
    made = synthetic("t", 30, 9)
    index.put_many(made)
    everyone = sorted(row["id"] for row in made)
    for early in ("0432-09-18T04:46:30Z", "0032-02-13T10:06:04.129057+05:52", "1969-12-31T23:59:59.999Z"):
        assert index.list_jobs("t", created_before=early) == ([], None)
        assert index.listing("t", created_before=early, labels={"part": "P-1"}) == ([], None)
        assert all_pages(index, "t", 7, created_after=early) == everyone
        assert [row[0] for row in index.listing("t", created_after=early, limit=100)[0]] == everyone
        assert index.trend("t", "max_deviation", labels={"part": "P-1"}, created_before=early) == []
        assert len(index.trend("t", "max_deviation", labels={"part": "P-1"}, created_after=early)) == sum(
            1 for row in made if row["labels"]["part"] == "P-1" and row["state"] == "succeeded")
