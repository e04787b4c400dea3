"""Clinician accounts and signed prescriptions: keys, login counters, signatures (docs/security.md)

Existing prescriptions are left unsigned here: the first admin's set-up
(`exo-session clinician add ID --admin`) signs them, and the audit log says so.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

import db.types

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "clinician_keys",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("clinician_id", sa.Integer(), nullable=False),
        sa.Column("public_key", sa.String(length=64), nullable=False),
        sa.Column("sealed_private_key", sa.Text(), nullable=False),
        sa.Column("is_admin", sa.Boolean(), nullable=False),
        sa.Column("trusted_by_key_id", sa.Integer(), nullable=True),
        sa.Column("trust_signature", sa.String(length=100), nullable=False),
        sa.Column("created_at", db.types.UTCDateTime(timezone=True), nullable=False),
        sa.Column("retired_at", db.types.UTCDateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["clinician_id"], ["clinicians.id"], name=op.f("fk_clinician_keys_clinician_id_clinicians")
        ),
        sa.ForeignKeyConstraint(
            ["trusted_by_key_id"],
            ["clinician_keys.id"],
            name=op.f("fk_clinician_keys_trusted_by_key_id_clinician_keys"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_clinician_keys")),
        sa.UniqueConstraint("public_key", name=op.f("uq_clinician_keys_public_key")),
    )
    with op.batch_alter_table("clinician_keys", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_clinician_keys_clinician_id"), ["clinician_id"], unique=False)
    with op.batch_alter_table("clinicians", schema=None) as batch_op:
        batch_op.add_column(sa.Column("failed_logins", sa.Integer(), server_default="0", nullable=False))
        batch_op.add_column(sa.Column("last_failed_at", db.types.UTCDateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column("locked_at", db.types.UTCDateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column("disabled_at", db.types.UTCDateTime(timezone=True), nullable=True))
    for table in ("protocol_versions", "assignments"):
        _add_signature_columns(table)


def _add_signature_columns(table: str) -> None:
    fk_name = op.f(f"fk_{table}_signed_by_key_id_clinician_keys")
    if op.get_bind().dialect.name == "sqlite":
        # ADD COLUMN ... REFERENCES, not Alembic's batch rebuild: SQLite cannot drop a table that
        # others refer to while foreign keys are enforced, and the record always enforces them.
        op.execute(
            f"ALTER TABLE {table} ADD COLUMN signed_by_key_id INTEGER "
            f"CONSTRAINT {fk_name} REFERENCES clinician_keys (id)"
        )
    else:
        op.add_column(
            table,
            sa.Column(
                "signed_by_key_id", sa.Integer(), sa.ForeignKey("clinician_keys.id", name=fk_name), nullable=True
            ),
        )
    op.add_column(table, sa.Column("signature", sa.String(length=100), nullable=True))


def downgrade() -> None:
    for table in ("assignments", "protocol_versions"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_constraint(batch_op.f(f"fk_{table}_signed_by_key_id_clinician_keys"), type_="foreignkey")
            batch_op.drop_column("signature")
            batch_op.drop_column("signed_by_key_id")
    with op.batch_alter_table("clinicians", schema=None) as batch_op:
        batch_op.drop_column("disabled_at")
        batch_op.drop_column("locked_at")
        batch_op.drop_column("last_failed_at")
        batch_op.drop_column("failed_logins")
    with op.batch_alter_table("clinician_keys", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_clinician_keys_clinician_id"))
    op.drop_table("clinician_keys")
