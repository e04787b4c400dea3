"""Step results per joint: each joint's held angle (the median over the hold) and its furthest
past the target it was flexed to. Null in sessions recorded before (docs/record.md).

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

JOINTS = ("mcp", "pip", "dip")


def upgrade() -> None:
    with op.batch_alter_table("step_results") as table:
        for joint in JOINTS:
            table.add_column(sa.Column(f"held_{joint}_deg", sa.Float(), nullable=True))
        for joint in JOINTS:
            table.add_column(sa.Column(f"past_{joint}_deg", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("step_results") as table:
        for joint in (*(f"held_{j}_deg" for j in JOINTS), *(f"past_{j}_deg" for j in JOINTS)):
            table.drop_column(joint)
