"""Narrower rows: the figures only trends read leave ``jobs`` (revision 0005 put each job's point beside
its labels), job ids are stored as their 16 bytes instead of 32 hex digits, and JSON columns are
stored compact (``database.dumps``), the text the API answers.

``jobs`` keeps ``max_deviation`` (a batch's fleet shows it); ``mean``, ``rms``, ``p90``,
``share_in_tolerance`` and the band (``tolerance_lower``, ``tolerance_upper``, ``min_share``) are in
``job_labels`` only. The ids' bytes sort as their digits do, so every order and range stays the same.
The JSON already stored is written again compact (same values, same key order): a listing answers the
stored text as it is.

On PostgreSQL the tables are altered in place (one rewrite each, after the JSON's update, so the
rewrite also drops the rows the update left behind); on SQLite, whose ``ALTER TABLE`` cannot change a
column's type, they are copied into new ``WITHOUT ROWID`` tables and renamed, and the totals' triggers
on ``jobs`` made again.

Downgrade: the ids as text again and the seven columns back, empty (``abstand index rebuild`` of that
revision fills them from the manifests).

Revision ID: 0006
Revises: 0005
"""

import json

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None
MOVED = ("mean", "rms", "p90", "share_in_tolerance", "tolerance_lower", "tolerance_upper", "min_share")
SERIES = ("max_deviation", *MOVED)
JSON_COLUMNS = ("labels", "verdict", "error")
CHUNK = 2000


def compact(value: str | None) -> str | None:
    """The JSON text ``value`` as ``database.dumps`` writes it (frozen here: a migration does not change)."""
    if value is None:
        return None
    return json.dumps(json.loads(value), ensure_ascii=False, separators=(",", ":"))


def unhex(value: str | None) -> bytes | None:
    return None if value is None else bytes.fromhex(value)


def jobs_columns(id_type) -> list[sa.Column]:
    """``jobs`` as of this revision, its id of ``id_type``."""
    return [sa.Column("tenant", sa.String(64), primary_key=True), sa.Column("id", id_type, primary_key=True),
            sa.Column("state", sa.String(16), nullable=False), sa.Column("created_ms", sa.BigInteger),
            sa.Column("started_ms", sa.BigInteger), sa.Column("finished_ms", sa.BigInteger),
            sa.Column("attempts", sa.Integer), sa.Column("labels", sa.JSON, nullable=False),
            sa.Column("passed", sa.Boolean), sa.Column("verdict", sa.JSON), sa.Column("error", sa.JSON),
            sa.Column("max_deviation", sa.Float),
            sa.Column("purged", sa.Integer, nullable=False, server_default="0"),
            *(sa.Column(f"{kind}_bytes", sa.BigInteger) for kind in ("samples", "exports", "records"))]


def labels_columns(id_type) -> list[sa.Column]:
    return [sa.Column("tenant", sa.String(64), primary_key=True), sa.Column("key", sa.String(200), primary_key=True),
            sa.Column("value", sa.String(400), primary_key=True), sa.Column("job_id", id_type, primary_key=True),
            sa.Column("created_ms", sa.BigInteger), *(sa.Column(name, sa.Float) for name in SERIES)]


def upgrade() -> None:
    if op.get_context().dialect.name == "postgresql":
        _compact_json_postgresql()
        drops = ", ".join(f"DROP COLUMN {name}" for name in MOVED)
        op.execute(f"ALTER TABLE jobs {drops}, ALTER COLUMN id TYPE bytea USING decode(id, 'hex')")
        op.execute("ALTER TABLE job_labels ALTER COLUMN job_id TYPE bytea USING decode(job_id, 'hex')")
        return
    driver = op.get_bind().connection.driver_connection
    assert driver is not None  # sqlite3's connection: the two functions the copies call
    driver.create_function("abstand_unhex", 1, unhex, deterministic=True)
    driver.create_function("abstand_compact", 1, compact, deterministic=True)
    jobs_names = [column.name for column in jobs_columns(sa.LargeBinary)]
    source = ", ".join("abstand_unhex(id)" if name == "id" else f"abstand_compact({name})" if name in JSON_COLUMNS
                       else name for name in jobs_names)
    labels_names = [column.name for column in labels_columns(sa.LargeBinary)]
    _copy_sqlite("jobs", jobs_columns(sa.LargeBinary), jobs_names, f"SELECT {source} FROM jobs",
                 [("ix_jobs_tenant_state", ["tenant", "state"]), ("ix_jobs_finished", ["finished_ms"])])
    _copy_sqlite("job_labels", labels_columns(sa.LargeBinary), labels_names,
                 "SELECT " + ", ".join("abstand_unhex(job_id)" if name == "job_id" else name for name in labels_names)
                 + " FROM job_labels", [])


def _compact_json_postgresql() -> None:
    """The JSON of every job row written again compact, a chunk at a time along the primary key."""
    bind = op.get_bind()
    select = sa.text("SELECT tenant, id, labels::text, verdict::text, error::text FROM jobs "
                     "WHERE (tenant, id) > (:tenant, :id) ORDER BY tenant, id LIMIT :n")
    update = sa.text("UPDATE jobs SET labels = CAST(:labels AS json), verdict = CAST(:verdict AS json), "
                     "error = CAST(:error AS json) WHERE tenant = :tenant AND id = :id")
    place = {"tenant": "", "id": ""}
    while True:
        found = bind.execute(select, {**place, "n": CHUNK}).all()
        if not found:
            return
        changed = [{"tenant": tenant, "id": job_id, "labels": compact(labels), "verdict": compact(verdict),
                    "error": compact(error)} for tenant, job_id, labels, verdict, error in found
                   if (labels, verdict, error) != (compact(labels), compact(verdict), compact(error))]
        if changed:
            bind.execute(update, changed)
        place = {"tenant": found[-1][0], "id": found[-1][1]}


def _copy_sqlite(table: str, columns: list[sa.Column], names: list[str], source: str,
                 indexes: list[tuple[str, list[str]]]) -> None:
    """``table`` made again with ``columns``, its columns ``names`` filled from ``source`` (a SELECT of the
    old table, in their order), its indexes and triggers made again."""
    bind = op.get_bind()
    triggers = [sql for (sql,) in bind.execute(sa.text(
        "SELECT sql FROM sqlite_master WHERE type = 'trigger' AND tbl_name = :t"), {"t": table})]
    op.create_table(f"{table}_new", *columns, sqlite_with_rowid=False)
    op.execute(f"INSERT INTO {table}_new ({', '.join(names)}) {source}")
    op.execute(f"DROP TABLE {table}")
    op.execute(f"ALTER TABLE {table}_new RENAME TO {table}")
    for name, on in indexes:
        op.create_index(name, table, on)
    for sql in triggers:
        op.execute(sql)


def downgrade() -> None:
    if op.get_context().dialect.name == "postgresql":
        adds = ", ".join(f"ADD COLUMN {name} double precision" for name in MOVED)
        op.execute(f"ALTER TABLE jobs ALTER COLUMN id TYPE varchar(32) USING encode(id, 'hex'), {adds}")
        op.execute("ALTER TABLE job_labels ALTER COLUMN job_id TYPE varchar(32) USING encode(job_id, 'hex')")
        return
    old_jobs = jobs_columns(sa.String(32))
    old_jobs[12:12] = [sa.Column(name, sa.Float) for name in MOVED]
    kept = [column.name for column in jobs_columns(sa.String(32))]
    source = ", ".join("lower(hex(id))" if name == "id" else name for name in kept)
    _copy_sqlite("jobs", old_jobs, kept, f"SELECT {source} FROM jobs",
                 [("ix_jobs_tenant_state", ["tenant", "state"]), ("ix_jobs_finished", ["finished_ms"])])
    labels_names = [column.name for column in labels_columns(sa.String(32))]
    _copy_sqlite("job_labels", labels_columns(sa.String(32)), labels_names,
                 "SELECT " + ", ".join("lower(hex(job_id))" if name == "job_id" else name for name in labels_names)
                 + " FROM job_labels", [])
