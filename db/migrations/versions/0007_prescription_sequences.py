"""Prescription sequences: each patient's prescriptions as a clinician last signed them, numbered,
so a rollback to an older signed state is refused at home and at the clinic (docs/record.md, "Sync").

A record made before this revision has no sequence for anyone: its patients get one at the next
signed change of their prescriptions (a migration holds no clinician's key to sign with).

Revision ID: 0007
Revises: 0006
"""

import sqlalchemy as sa
from alembic import op

import db.types

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "prescription_sequences",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("sequence", sa.Integer(), nullable=False),
        sa.Column("assignments_sha256", sa.String(length=64), nullable=False),
        sa.Column("signed_by_key_id", sa.Integer(), nullable=True),
        sa.Column("signature", sa.String(length=100), nullable=False),
        sa.Column("signed_at", db.types.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["patient_id"], ["patients.id"], name=op.f("fk_prescription_sequences_patient_id_patients")
        ),
        sa.ForeignKeyConstraint(
            ["signed_by_key_id"],
            ["clinician_keys.id"],
            name=op.f("fk_prescription_sequences_signed_by_key_id_clinician_keys"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_prescription_sequences")),
        sa.UniqueConstraint("patient_id", name=op.f("uq_prescription_sequences_patient_id")),
    )


def downgrade() -> None:
    op.drop_table("prescription_sequences")
