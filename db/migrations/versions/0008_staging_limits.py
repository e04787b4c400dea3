"""Clinic: staged sessions, one row per session a device is pushing, bound to that device, dated and sized

A session id belongs to the device that first staged its chunks (the key is the id alone), so
another device can neither stage nor complete under it; `staged_at` (the last chunk staged) lets
the clinic drop what a device never completed, and `staged_bytes` counts its staging quota
(docs/server.md, "Limits"). Chunks staged before this revision are dropped: they have no row to
count them, and their homes send them again at their next sync (a push resumes from what the
clinic holds).

Revision ID: 0008
Revises: 0007
"""

import sqlalchemy as sa
from alembic import op

import db.types

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.execute("DELETE FROM staged_chunks")
    op.create_table(
        "staged_sessions",
        sa.Column("session_global_id", sa.String(length=36), nullable=False),
        sa.Column("device_id", sa.Integer(), nullable=False),
        sa.Column("staged_at", db.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("staged_bytes", sa.BigInteger(), nullable=False),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.id"], name=op.f("fk_staged_sessions_device_id_devices"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("session_global_id", name=op.f("pk_staged_sessions")),
    )
    op.create_index(op.f("ix_staged_sessions_device_id"), "staged_sessions", ["device_id"], unique=False)
    op.create_index(op.f("ix_staged_sessions_staged_at"), "staged_sessions", ["staged_at"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_staged_sessions_staged_at"), table_name="staged_sessions")
    op.drop_index(op.f("ix_staged_sessions_device_id"), table_name="staged_sessions")
    op.drop_table("staged_sessions")
