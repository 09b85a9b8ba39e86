"""Trends: the p90 and the share in tolerance of a job, and the tolerance band it was held to.

Rows indexed before this revision have them null until ``abstand index rebuild`` reads the manifests
again (a trend leaves points without a value out).

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None
COLUMNS = ("p90", "share_in_tolerance", "tolerance_lower", "tolerance_upper", "min_share")


def upgrade() -> None:
    for name in COLUMNS:
        op.add_column("jobs", sa.Column(name, sa.Float))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        for name in reversed(COLUMNS):
            batch.drop_column(name)
