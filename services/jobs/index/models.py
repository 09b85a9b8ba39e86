"""The index's tables (SQLAlchemy Core): one row per job, its labels, batches, webhook outcomes.

Everything here is derived from the store (manifests, ``job.json``, ``batch.json``, ``webhook.json``):
dropping every table loses nothing, ``abstand index rebuild`` fills them again. Every query is by tenant
first, so every key and index starts with ``tenant``. Times are integer milliseconds since the epoch
(UTC), exact for the ISO strings the service writes (millisecond precision). Job ids are stored as
their 16 bytes (:class:`JobId`: the 32 hex digits' value, in the same order), half the text's size in
every key that holds one. On SQLite the tables are ``WITHOUT ROWID``: the primary key is the table, no
second copy of it.

The migrations (``migrations/versions``) create these tables; a change here needs a new revision.
"""

from __future__ import annotations

from sqlalchemy import JSON, BigInteger, Boolean, Column, Float, Index, Integer, LargeBinary, MetaData, String, Table
from sqlalchemy.types import TypeDecorator

from services.jobs.index.rows import BAND, FIGURES

SERIES = FIGURES + BAND  # a trend's point: the columns job_labels holds beside each label of a job


class JobId(TypeDecorator):
    """A job id (32 lowercase hex digits, :func:`services.jobs.spec.new_job_id`) stored as its 16 bytes.

    The bytes sort as the digits do (both big-endian), so id order, cursors and the time bounds of
    :func:`services.jobs.spec.id_floor` compare the same. Values pass as ``str`` both ways.
    """

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value, dialect):
        return bytes.fromhex(value) if isinstance(value, str) else value

    def process_result_value(self, value, dialect):
        return None if value is None else bytes(value).hex()


metadata = MetaData()
# every table is keyed by its primary key: on SQLite, WITHOUT ROWID stores the rows in that key order

jobs = Table(
    "jobs", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("id", JobId, primary_key=True),  # sorts by creation time: the listing's order and cursor
    Column("state", String(16), nullable=False),
    Column("created_ms", BigInteger),
    Column("started_ms", BigInteger),
    Column("finished_ms", BigInteger),
    Column("attempts", Integer),
    Column("labels", JSON, nullable=False),
    Column("passed", Boolean),  # verdict.pass, for the verdict filter; null: no verdict
    Column("verdict", JSON),
    Column("error", JSON),
    # the figure a batch's fleet shows (actual -> reference, else the first direction measured); the
    # others of a trend's point are beside the labels only (revision 0006 took them out of jobs)
    Column("max_deviation", Float),
    # retention (revision 0002): the bytes of the job's artifacts by kind, and the kinds purged (bits of
    # services.jobs.retention.KINDS)
    Column("purged", Integer, nullable=False, server_default="0"),
    Column("samples_bytes", BigInteger),
    Column("exports_bytes", BigInteger),
    Column("records_bytes", BigInteger),
    Index("ix_jobs_tenant_state", "tenant", "state"),
    Index("ix_jobs_finished", "finished_ms"),
    sqlite_with_rowid=False,
)

job_labels = Table(
    "job_labels", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("key", String(200), primary_key=True),
    Column("value", String(400), primary_key=True),
    Column("job_id", JobId, primary_key=True),  # a label's jobs in creation order, a range of the key
    # a trend's point beside the label (revision 0005), so a label's series is one range of this key and
    # not one lookup into jobs per point: the job's creation time, and its figures and band if it
    # succeeded (null while it has not, or if it ended otherwise)
    Column("created_ms", BigInteger),
    *(Column(name, Float) for name in SERIES),
    sqlite_with_rowid=False,
)

batches = Table(
    "batches", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("id", String(32), primary_key=True),
    Column("created_ms", BigInteger),
    Column("pairs", Integer, nullable=False),
    Column("unmatched", Integer, nullable=False),
    sqlite_with_rowid=False,
)

webhooks = Table(
    "webhooks", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("job_id", String(32), primary_key=True),
    Column("state", String(16), nullable=False),  # pending, delivered, failed
    Column("attempts", Integer, nullable=False),
    Column("last_status", Integer),
    Column("last_at_ms", BigInteger),
    sqlite_with_rowid=False,
)

totals = Table(  # jobs and stored bytes by tenant and state, kept by triggers on jobs (revision 0004)
    "totals", metadata,
    Column("tenant", String(64), primary_key=True),
    Column("state", String(16), primary_key=True),
    Column("jobs", BigInteger, nullable=False),
    Column("samples_bytes", BigInteger, nullable=False),
    Column("exports_bytes", BigInteger, nullable=False),
    Column("records_bytes", BigInteger, nullable=False),
    sqlite_with_rowid=False,
)

index_state = Table(  # the watchdog's place in its round through the store, by tenant
    "index_state", metadata,
    Column("name", String(200), primary_key=True),
    Column("value", String(200), nullable=False),
    sqlite_with_rowid=False,
)
