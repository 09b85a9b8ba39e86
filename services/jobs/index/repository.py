"""The index's own API: write rows as jobs change, list and filter them by tenant, trends, counts.

Every read takes the tenant first and every query is scoped by it: no call returns another tenant's rows.
Writes are upserts that never move a job back: a row in a terminal state is replaced only by another
terminal row (the manifest's), so a late "running" never hides an end. Labels never change after a job
is accepted (they are its spec's), so they are only ever added.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from functools import cached_property
from typing import Any

from sqlalchemy import (
    ColumnClause,
    Float,
    Integer,
    Text,
    and_,
    bindparam,
    case,
    cast,
    delete,
    exists,
    func,
    literal_column,
    or_,
    select,
    true,
    update,
)
from sqlalchemy.engine import Connection, Engine

from services.jobs.index import database
from services.jobs.index.models import SERIES, batches, index_state, job_labels, jobs, totals, webhooks
from services.jobs.index.rows import BAND, FIGURES, to_ms
from services.jobs.spec import STATES, TERMINAL, id_floor

JOB_COLUMNS = [c.name for c in jobs.columns]
DEFAULTS = {"purged": 0}  # a row given without them (the columns are not null)
SLACK_MS = 60_000  # an id is made just before its job's created_at: time bounds widen the id range by this
CHUNK = 500  # rows per statement of a bulk write
PAGE_SHAPES = 64  # page statements an index keeps (Index._page): the shapes of filter a service sees
# the terminal states as SQL literals: a statement run with many parameter sets cannot expand a bound list
ENDED: list[ColumnClause[str]] = [literal_column(f"'{state}'") for state in TERMINAL]
# the columns of a listed job (Index.listing), in this order; the JSON ones as their stored text
LISTED = ("id", "state", "created_ms", "started_ms", "finished_ms", "attempts", "labels", "verdict", "error")
JSON_TEXT = ("labels", "verdict", "error")
POINT = ("created_ms", *SERIES)  # what a label row holds beside the label: its job's point of a trend


def id_bound(ms: int) -> str:
    """The smallest job id made at ``ms`` (epoch milliseconds); for a time before 1970 the smallest id
    there is (ids count milliseconds from 1970: such a bound is below every id, as its text was)."""
    return id_floor(max(ms, 0) / 1000)


def _values(row: dict) -> dict:
    """The parameters of a job's row: every column (the not-null ones defaulted)."""
    return {name: row.get(name, DEFAULTS.get(name)) for name in JOB_COLUMNS}


def _point(row: dict) -> dict:
    """The parameters of :meth:`Index.put`'s statement on PostgreSQL that only its labels take."""
    return {f"point_{name}": row.get(name) for name in SERIES}


def _labels(row: dict) -> list[dict]:
    """The label rows of a job's row, each with the job's point: its figures only if it succeeded."""
    succeeded = row["state"] == "succeeded"
    point = {"created_ms": row.get("created_ms"),
             **{name: row.get(name) if succeeded else None for name in SERIES}}
    return [{"tenant": row["tenant"], "key": key, "value": value, "job_id": row["id"], **point}
            for key, value in (row.get("labels") or {}).items()]


def _insert(dialect: str) -> Callable[..., Any]:
    """The dialect's INSERT, which has ON CONFLICT (upserts) in both."""
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as postgresql_insert

        return postgresql_insert
    from sqlalchemy.dialects.sqlite import insert as sqlite_insert

    return sqlite_insert


def _page_statement(columns: str, labels: int, states: int, verdict: bool | None, after: bool, before: bool,
                    cursor: bool):
    """A page's statement for one shape of the filter (:meth:`Index._page`), its values as parameters:
    ``tenant``, ``key_<i>`` and ``value_<i>`` for each label, ``states``, ``cursor``, ``after`` and
    ``after_id``, ``before`` and ``before_id`` (their id bounds), ``limit``."""
    tenant = bindparam("tenant", type_=jobs.c.tenant.type)
    chosen = (jobs,) if columns == "rows" else (cast(jobs.c[name], Text) if name in JSON_TEXT else jobs.c[name]
                                                for name in LISTED)
    if labels:  # the first label's jobs are one range of the labels' key, in id order
        order = job_labels.c.job_id
        query = (select(*chosen).select_from(job_labels.join(jobs, and_(
            jobs.c.tenant == job_labels.c.tenant, jobs.c.id == job_labels.c.job_id)))
            .where(job_labels.c.tenant == tenant, job_labels.c.key == bindparam("key_0"),
                   job_labels.c.value == bindparam("value_0")))
    else:
        order = jobs.c.id
        query = select(*chosen).where(jobs.c.tenant == tenant)
    for i in range(1, labels):
        other = job_labels.alias()
        query = query.where(exists().where(other.c.tenant == tenant, other.c.job_id == jobs.c.id,
                                           other.c.key == bindparam(f"key_{i}"),
                                           other.c.value == bindparam(f"value_{i}")))
    if cursor:
        query = query.where(order > bindparam("cursor"))
    if after:
        query = query.where(order >= bindparam("after_id"), jobs.c.created_ms >= bindparam("after"))
    if before:
        query = query.where(order < bindparam("before_id"), jobs.c.created_ms < bindparam("before"))
    if states:
        query = query.where(jobs.c.state.in_(bindparam("states", expanding=True)))
    if verdict is not None:
        query = query.where(jobs.c.passed.is_(verdict))
    return query.order_by(order).limit(bindparam("limit", type_=Integer))


class Index:
    """The jobs, labels, batches and webhook outcomes of every tenant, in one database.

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        Made by :func:`open_index` (schema upgraded).
    """

    def __init__(self, engine: Engine):
        self.engine = engine
        self.insert = _insert(engine.dialect.name)
        self._pages: dict[tuple, Any] = {}  # the statements of pages by the filter's shape (_page)

    @cached_property
    def _upserts(self):
        """The statements of :meth:`put_many`, made once: building them took as long as the write itself.

        One statement, many parameter sets: SQLAlchemy batches them into multi-row INSERTs itself
        ("insertmanyvalues"), and compiles the statement once (its cache). The labels of a job not ended
        are only ever added; those of an ended job take its point of the series (its figures), which the
        job's row took too (a terminal row always replaces the one before).
        """
        statement = self.insert(jobs)
        changed = {name: statement.excluded[name] for name in JOB_COLUMNS if name not in ("tenant", "id")}
        # never back from an end: a terminal row is replaced by a terminal row only
        statement = statement.on_conflict_do_update(
            index_elements=["tenant", "id"], set_=changed,
            where=jobs.c.state.not_in(ENDED) | statement.excluded.state.in_(ENDED))
        labelled = self.insert(job_labels)
        ended = labelled.on_conflict_do_update(index_elements=["tenant", "key", "value", "job_id"],
                                               set_={name: labelled.excluded[name] for name in POINT})
        return statement, labelled.on_conflict_do_nothing(), ended

    # writes ------------------------------------------------------------------------------------------
    def put(self, row: dict) -> None:
        """Insert or update one job's row (see :mod:`services.jobs.index.rows` for its fields).

        On PostgreSQL one statement in autocommit: the job's row, and its labels from the row written (a
        ``WITH`` of the upsert, :meth:`_one`), one round trip to the server where a transaction of two
        statements took four (bench/README.md).
        """
        if self.engine.dialect.name != "postgresql":
            self.put_many([row])
            return
        with self.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
            connection.execute(self._one[row["state"] in TERMINAL], {**_values(row), **_point(row)})

    @cached_property
    def _one(self) -> dict[bool, Any]:
        """The statements of :meth:`put` on PostgreSQL, made once (by whether the row has ended): the
        upsert of :attr:`_upserts` returning the row it wrote, and its labels (``json_each_text`` of its
        ``labels``) with its point. An upsert refused (a late start after an end) returns no row and
        adds no labels; its labels came with the job's first row."""
        statement, _, _ = self._upserts
        written = statement.values({name: bindparam(name, type_=jobs.c[name].type) for name in JOB_COLUMNS})
        written = written.returning(jobs.c.tenant, jobs.c.id, jobs.c.state, jobs.c.labels,
                                    jobs.c.created_ms).cte("written")
        pairs = func.json_each_text(written.c.labels).table_valued("key", "value").alias("label")
        succeeded = written.c.state == "succeeded"
        # the figures only the labels hold (revision 0006) are parameters of their own (:func:`_point`)
        source = (select(written.c.tenant, pairs.c.key, pairs.c.value, written.c.id, written.c.created_ms,
                         *(case((succeeded, cast(bindparam(f"point_{name}"), Float))) for name in SERIES))
                  .select_from(written).join(pairs, true()))
        names = ["tenant", "key", "value", "job_id", *POINT]
        added = self.insert(job_labels).from_select(names, source)
        taken = self.insert(job_labels).from_select(names, source)
        return {False: added.on_conflict_do_nothing(),
                True: taken.on_conflict_do_update(index_elements=["tenant", "key", "value", "job_id"],
                                                  set_={name: taken.excluded[name] for name in POINT})}

    def put_many(self, rows: Sequence[dict], connection: Connection | None = None) -> None:
        """Upsert many job rows in chunks of :data:`CHUNK`, in one transaction."""
        if connection is None:
            with self.engine.begin() as connection:
                return self.put_many(rows, connection)
        statement, added, taken = self._upserts
        for start in range(0, len(rows), CHUNK):
            chunk = rows[start:start + CHUNK]
            connection.execute(statement, [_values(row) for row in chunk])
            for ended, labelled in ((False, added), (True, taken)):
                labels = [label for row in chunk if (row["state"] in TERMINAL) is ended for label in _labels(row)]
                if labels:
                    connection.execute(labelled, labels)

    def delete(self, tenant: str, job_id: str) -> None:
        """Remove a job's row and labels (a submit answered as refused, a job whose records expired).

        Its labels are found by their keys, from the row's ``labels``: ``job_labels`` is keyed by label
        first, so a search by job id alone would read every label of the tenant.
        """
        with self.engine.begin() as connection:
            labels = connection.execute(select(jobs.c.labels).where(jobs.c.tenant == tenant, jobs.c.id == job_id)
                                        ).scalar()
            for key, value in (labels or {}).items():
                connection.execute(delete(job_labels).where(job_labels.c.tenant == tenant, job_labels.c.key == key,
                                                            job_labels.c.value == value,
                                                            job_labels.c.job_id == job_id))
            connection.execute(delete(jobs).where(jobs.c.tenant == tenant, jobs.c.id == job_id))
            connection.execute(delete(webhooks).where(webhooks.c.tenant == tenant, webhooks.c.job_id == job_id))

    def put_batch(self, tenant: str, batch_id: str, created_at: str | None, pairs: int, unmatched: int,
                  connection: Connection | None = None) -> None:
        values = {"tenant": tenant, "id": batch_id, "created_ms": to_ms(created_at), "pairs": pairs,
                  "unmatched": unmatched}
        statement = self.insert(batches).values(values)
        statement = statement.on_conflict_do_update(index_elements=["tenant", "id"], set_=values)
        self._execute(statement, connection)

    def put_webhook(self, tenant: str, job_id: str, record: dict, connection: Connection | None = None) -> None:
        """The outcome of a job's webhook so far (its ``webhook.json``: state and attempts)."""
        attempts = record.get("attempts") or []
        last = attempts[-1] if attempts else {}
        values = {"tenant": tenant, "job_id": job_id, "state": record.get("state", "pending"),
                  "attempts": len(attempts), "last_status": last.get("status_code"),
                  "last_at_ms": to_ms(last.get("at"))}
        statement = self.insert(webhooks).values(values)
        statement = statement.on_conflict_do_update(index_elements=["tenant", "job_id"], set_=values)
        self._execute(statement, connection)

    def _execute(self, statement, connection: Connection | None) -> None:
        if connection is not None:
            connection.execute(statement)
            return
        with self.engine.begin() as own:
            own.execute(statement)

    def clear(self, connection: Connection) -> None:
        """Delete every row of every table (``abstand index rebuild`` fills them again in the same transaction)."""
        for table in (totals, job_labels, jobs, batches, webhooks, index_state):
            connection.execute(delete(table))

    def set_mark(self, name: str, value: str) -> None:
        statement = self.insert(index_state).values(name=name, value=value)
        self._execute(statement.on_conflict_do_update(index_elements=["name"], set_={"value": value}), None)

    def mark(self, name: str) -> str | None:
        with self.engine.connect() as connection:
            return connection.execute(select(index_state.c.value).where(index_state.c.name == name)).scalar()

    # reads -------------------------------------------------------------------------------------------
    def get(self, tenant: str, job_id: str) -> dict | None:
        with self.engine.connect() as connection:
            row = connection.execute(select(jobs).where(jobs.c.tenant == tenant, jobs.c.id == job_id)).first()
        return dict(row._mapping) if row is not None else None

    def states(self, tenant: str, job_ids: Iterable[str]) -> dict[str, str]:
        """``{job id: state}`` of those of ``job_ids`` that have a row."""
        ids = list(job_ids)
        out: dict[str, str] = {}
        with self.engine.connect() as connection:
            for start in range(0, len(ids), CHUNK):
                query = select(jobs.c.id, jobs.c.state).where(jobs.c.tenant == tenant,
                                                               jobs.c.id.in_(ids[start:start + CHUNK]))
                out.update({job_id: state for job_id, state in connection.execute(query)})
        return out

    def list_jobs(self, tenant: str, *, labels: dict[str, str] | None = None, states: Sequence[str] = (),
                  verdict: bool | None = None, created_after: str | None = None, created_before: str | None = None,
                  cursor: str | None = None, limit: int = 50) -> tuple[list[dict], str | None]:
        """A page of the tenant's jobs in creation (id) order after ``cursor``, and the cursor of the next
        page (None: no more).

        Parameters
        ----------
        labels : dict
            Every ``key: value`` must match.
        states : sequence of str
            Any of them (empty: all).
        verdict : bool, optional
            True: passed, False: failed a tolerance verdict; None: either or none.
        created_after, created_before : str, optional
            ISO 8601 times: after inclusive, before exclusive.
        """
        query, params = self._page("rows", tenant, labels or {}, states, verdict, created_after, created_before,
                                   cursor, limit)
        with self.engine.connect() as connection:
            rows = [dict(row._mapping) for row in connection.execute(query, params)]
        more = len(rows) > limit
        rows = rows[:limit]
        return rows, rows[-1]["id"] if more else None

    def listing(self, tenant: str, *, labels: dict[str, str] | None = None, states: Sequence[str] = (),
                verdict: bool | None = None, created_after: str | None = None, created_before: str | None = None,
                cursor: str | None = None, limit: int = 50) -> tuple[list[tuple], str | None]:
        """:meth:`list_jobs`' page as the driver's tuples of the :data:`LISTED` columns, what
        ``GET /v1/jobs`` shows: the id as its hex digits, the JSON columns as the text stored (compact,
        ``database.dumps``), not decoded; and the cursor of the next page."""
        query, params = self._page("listed", tenant, labels or {}, states, verdict, created_after, created_before,
                                   cursor, limit)
        with self.engine.connect() as connection:
            # the driver's tuples as they are: SQLAlchemy's rows and their JSON decoding cost more than
            # the query (bench/README.md)
            found = connection.execute(query, params).cursor.fetchall()
        page = [(bytes(row[0]).hex(), *row[1:]) for row in found[:limit]]
        return page, page[-1][0] if len(found) > limit else None

    def trend(self, tenant: str, figure: str, *, labels: dict[str, str] | None = None,
              created_after: str | None = None, created_before: str | None = None, until_id: str | None = None,
              limit: int = 10_000) -> list[tuple]:
        """The series of one part number over the archive: ``(job id, created ms, figure, tolerance_lower,
        tolerance_upper, min_share)`` of the tenant's succeeded jobs matching ``labels`` (at least one)
        that have the figure, the last ``limit`` of them (up to ``until_id`` inclusive, if given), oldest
        first. ``figure`` is one of :data:`FIGURES`."""
        if figure not in FIGURES:
            raise ValueError(f"figure: one of {', '.join(FIGURES)}, not {figure!r}")
        items = list((labels or {}).items())
        if not items:
            raise ValueError("a trend is the series of a label: give at least one")
        # one range of the first label's key, in id order, its points beside it (revision 0005): the
        # figures are there for succeeded jobs only
        series = job_labels
        (key, value), others = items[0], items[1:]
        query = (select(series.c.job_id, series.c.created_ms, series.c[figure], *(series.c[name] for name in BAND))
                 .where(series.c.tenant == tenant, series.c.key == key, series.c.value == value,
                        series.c[figure].is_not(None)))
        for key, value in others:
            other = job_labels.alias()
            query = query.where(exists().where(other.c.tenant == tenant, other.c.key == key, other.c.value == value,
                                               other.c.job_id == series.c.job_id))
        after, before = to_ms(created_after), to_ms(created_before)
        if after is not None:
            query = query.where(series.c.job_id >= id_bound(after - SLACK_MS), series.c.created_ms >= after)
        if before is not None:
            query = query.where(series.c.job_id < id_bound(before + SLACK_MS), series.c.created_ms < before)
        if until_id is not None:
            query = query.where(series.c.job_id <= until_id)
        query = query.order_by(series.c.job_id.desc()).limit(limit)
        with self.engine.connect() as connection:
            # the driver's tuples as they are (these columns need no conversion): SQLAlchemy's rows cost
            # more than the query (bench/README.md)
            found = connection.execute(query).cursor.fetchall()
        # the ids as the driver gives them are their 16 bytes (models.JobId): their hex digits
        return [(bytes(row[0]).hex(), *row[1:]) for row in reversed(found)]

    def counts(self) -> dict[tuple[str, str], int]:
        """``{(tenant, state): jobs}`` over the whole index (the metrics' gauge), from the totals the
        triggers keep (revision 0004): a few rows, however many jobs."""
        query = select(totals.c.tenant, totals.c.state, totals.c.jobs).where(totals.c.jobs > 0)
        with self.engine.connect() as connection:
            return {(tenant, state): int(n) for tenant, state, n in connection.execute(query)}

    def webhook_counts(self) -> dict[tuple[str, str], int]:
        query = select(webhooks.c.tenant, webhooks.c.state, func.count()).group_by(webhooks.c.tenant,
                                                                                  webhooks.c.state)
        with self.engine.connect() as connection:
            return {(tenant, state): n for tenant, state, n in connection.execute(query)}

    def _page(self, columns: str, tenant: str, labels: dict[str, str], states: Sequence[str], verdict: bool | None,
              created_after: str | None, created_before: str | None, cursor: str | None, limit: int):
        """The statement of a page of :meth:`list_jobs` (``columns="rows"``: every column) or :meth:`listing`
        (``"listed"``) and its parameters (``limit + 1`` rows: one more says there is a next page).

        The statement has the values as parameters and is made once per shape of the filter (which
        filters, how many labels and states; up to :data:`PAGE_SHAPES` of them kept): making and
        compiling it cost a listing more than running it.
        """
        unknown = set(states) - set(STATES)
        if unknown:
            raise ValueError(f"state: unknown state {sorted(unknown)[0]!r}")
        after, before = to_ms(created_after), to_ms(created_before)
        items = list(labels.items())
        shape = (columns, len(items), len(states), verdict, after is not None, before is not None, bool(cursor))
        statement = self._pages.get(shape)
        if statement is None:
            statement = _page_statement(*shape)
            if len(self._pages) < PAGE_SHAPES:
                self._pages[shape] = statement
        params: dict[str, Any] = {"tenant": tenant, "limit": limit + 1, "cursor": cursor, "states": list(states)}
        for i, (key, value) in enumerate(items):
            params.update({f"key_{i}": key, f"value_{i}": value})
        if after is not None:
            params.update(after=after, after_id=id_bound(after - SLACK_MS))
        if before is not None:
            params.update(before=before, before_id=id_bound(before + SLACK_MS))
        return statement, params

    def retention_candidates(self, lifetimes: dict[str, float], at_ms: int, limit: int) -> list[tuple[str, str]]:
        """``(tenant, id)`` of up to ``limit`` ended jobs, oldest end first, with a kind whose lifetime
        (days, by kind) has passed at ``at_ms`` and that is not purged yet; never a pinned job
        (label ``retention=keep``). Across tenants: the purge serves them all."""
        from services.jobs.kinds import BIT, DAY_MS, PIN

        due = [and_(jobs.c.finished_ms <= at_ms - int(days * DAY_MS), jobs.c.purged.op("&")(BIT[kind]) == 0)
               for kind, days in lifetimes.items()]
        if not due:
            return []
        pin = job_labels.alias()
        query = (select(jobs.c.tenant, jobs.c.id)
                 .where(jobs.c.state.in_(list(TERMINAL)), jobs.c.finished_ms.is_not(None), or_(*due),
                        ~exists().where(pin.c.tenant == jobs.c.tenant, pin.c.job_id == jobs.c.id,
                                        pin.c.key == PIN[0], pin.c.value == PIN[1]))
                 .order_by(jobs.c.finished_ms).limit(limit))
        with self.engine.connect() as connection:
            return [(tenant, job_id) for tenant, job_id in connection.execute(query)]

    def stored_bytes(self) -> dict[tuple[str, str], int]:
        """``{(tenant, kind): bytes}`` of the artifacts in the store, by the index (the metrics' gauge),
        from the totals the triggers keep."""
        from services.jobs.kinds import KINDS

        query = select(totals.c.tenant, *(func.sum(totals.c[f"{kind}_bytes"]) for kind in KINDS)
                       ).group_by(totals.c.tenant).having(func.sum(totals.c.jobs) > 0)
        with self.engine.connect() as connection:
            return {(row[0], kind): int(row[i + 1]) for row in connection.execute(query)
                    for i, kind in enumerate(KINDS)}

    def set_state(self, tenant: str, job_id: str, state: str, **fields) -> bool:
        """Move a job that has not ended to ``state`` (queued or running); False if it has no such row."""
        with self.engine.begin() as connection:
            result = connection.execute(update(jobs).where(jobs.c.tenant == tenant, jobs.c.id == job_id,
                                                           jobs.c.state.not_in(TERMINAL))
                                        .values(state=state, **fields))
        return result.rowcount > 0


def open_index(url: str) -> Index:
    """The index at ``url`` with its schema brought up to date."""
    engine = database.connect(url)
    if database.current_revision(engine) != database.head_revision():
        database.upgrade(engine)
    return Index(engine)
