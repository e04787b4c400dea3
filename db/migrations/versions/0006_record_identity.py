"""The record's identity: one random UUID, made here (for a new record and for an existing one),
carried by its copies and backups, so that `db backup --force` replaces only an older backup of
the same record (docs/record.md, "Backup and check").

Revision ID: 0006
Revises: 0005
"""

import uuid

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    table = op.create_table(
        "record_identity",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("record_id", sa.String(length=36), nullable=False),
        sa.CheckConstraint("id = 1", name=op.f("ck_record_identity_one_row")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_record_identity")),
    )
    op.bulk_insert(table, [{"id": 1, "record_id": str(uuid.uuid4())}])


def downgrade() -> None:
    op.drop_table("record_identity")
