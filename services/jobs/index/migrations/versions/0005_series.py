"""Series: a trend's point beside each label of a job (its creation time, and its figures and tolerance
band if it succeeded), so a label's series is one range of the labels' key instead of one lookup into
``jobs`` per point (bench/README.md: 10,000 points at a million rows).

Filled from the jobs' rows already there (the figures of succeeded jobs only, as the index writes them).

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None
SERIES = ("max_deviation", "mean", "rms", "p90", "share_in_tolerance", "tolerance_lower", "tolerance_upper",
          "min_share")


def upgrade() -> None:
    op.add_column("job_labels", sa.Column("created_ms", sa.BigInteger))
    for name in SERIES:
        op.add_column("job_labels", sa.Column(name, sa.Float))
    figures = ", ".join(f"{name} = CASE WHEN j.state = 'succeeded' THEN j.{name} END" for name in SERIES)
    op.execute(f"UPDATE job_labels SET created_ms = j.created_ms, {figures} FROM jobs AS j "
               "WHERE j.tenant = job_labels.tenant AND j.id = job_labels.job_id")


def downgrade() -> None:
    with op.batch_alter_table("job_labels") as batch:
        for name in reversed(SERIES):
            batch.drop_column(name)
        batch.drop_column("created_ms")
