"""Totals: jobs and stored bytes by tenant and state, kept by triggers on the jobs table, so a /metrics
scrape reads a few rows instead of summing every job.

Every insert, update (an upsert's update too) and delete of a job row moves its count and bytes from
its old (tenant, state) to its new one, in the same transaction as the write: the totals cannot drift
from the rows. Filled from the rows already there.

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None
KINDS = ("samples", "exports", "records")
ADD = ", ".join(f"{kind}_bytes = totals.{kind}_bytes + excluded.{kind}_bytes" for kind in KINDS)
SUBTRACT = ", ".join(f"{kind}_bytes = {kind}_bytes - coalesce(OLD.{kind}_bytes, 0)" for kind in KINDS)
NEW_VALUES = ", ".join(f"coalesce(NEW.{kind}_bytes, 0)" for kind in KINDS)
COLUMNS = ", ".join(f"{kind}_bytes" for kind in KINDS)
ADD_NEW = (f"INSERT INTO totals (tenant, state, jobs, {COLUMNS}) VALUES (NEW.tenant, NEW.state, 1, {NEW_VALUES}) "
           f"ON CONFLICT (tenant, state) DO UPDATE SET jobs = totals.jobs + 1, {ADD};")
TAKE_OLD = f"UPDATE totals SET jobs = jobs - 1, {SUBTRACT} WHERE tenant = OLD.tenant AND state = OLD.state;"


def upgrade() -> None:
    op.create_table(
        "totals",
        sa.Column("tenant", sa.String(64), primary_key=True),
        sa.Column("state", sa.String(16), primary_key=True),
        sa.Column("jobs", sa.BigInteger, nullable=False),
        *(sa.Column(f"{kind}_bytes", sa.BigInteger, nullable=False) for kind in KINDS),
        sqlite_with_rowid=False,
    )
    sums = ", ".join(f"coalesce(sum({kind}_bytes), 0)" for kind in KINDS)
    op.execute(f"INSERT INTO totals (tenant, state, jobs, {COLUMNS}) "
               f"SELECT tenant, state, count(*), {sums} FROM jobs GROUP BY tenant, state")
    if op.get_context().dialect.name == "postgresql":
        op.execute(f"""CREATE FUNCTION jobs_totals() RETURNS trigger AS $$
BEGIN
  IF TG_OP IN ('UPDATE', 'DELETE') THEN {TAKE_OLD} END IF;
  IF TG_OP IN ('INSERT', 'UPDATE') THEN {ADD_NEW} END IF;
  RETURN NULL;
END $$ LANGUAGE plpgsql""")
        op.execute("CREATE TRIGGER jobs_totals AFTER INSERT OR UPDATE OR DELETE ON jobs "
                   "FOR EACH ROW EXECUTE FUNCTION jobs_totals()")
    else:
        op.execute(f"CREATE TRIGGER jobs_totals_insert AFTER INSERT ON jobs BEGIN {ADD_NEW} END")
        op.execute(f"CREATE TRIGGER jobs_totals_update AFTER UPDATE ON jobs BEGIN {TAKE_OLD} {ADD_NEW} END")
        op.execute(f"CREATE TRIGGER jobs_totals_delete AFTER DELETE ON jobs BEGIN {TAKE_OLD} END")


def downgrade() -> None:
    if op.get_context().dialect.name == "postgresql":
        op.execute("DROP TRIGGER jobs_totals ON jobs")
        op.execute("DROP FUNCTION jobs_totals()")
    else:
        for name in ("insert", "update", "delete"):
            op.execute(f"DROP TRIGGER jobs_totals_{name}")
    op.drop_table("totals")
