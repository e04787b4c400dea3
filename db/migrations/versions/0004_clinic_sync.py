"""Home and clinic: global ids, devices, enrolment codes, staged chunks, the clinic link, reviews

Every existing session and assignment gets a random global id (uuid4) here, so a record made
before sync pushes and pulls like a new one (docs/record.md, "Sync").

Revision ID: 0004
Revises: 0003
"""

import uuid

import sqlalchemy as sa
from alembic import op

import db.types

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def _at() -> db.types.UTCDateTime:
    return db.types.UTCDateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "devices",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("label", sa.String(length=200), nullable=False),
        sa.Column("token_sha256", sa.String(length=64), nullable=False),
        sa.Column("enrolled_at", _at(), nullable=False),
        sa.Column("enrolled_by_clinician_id", sa.Integer(), nullable=True),
        sa.Column("revoked_at", _at(), nullable=True),
        sa.Column("revoked_by_clinician_id", sa.Integer(), nullable=True),
        sa.Column("last_seen_at", _at(), nullable=True),
        sa.Column("last_push_at", _at(), nullable=True),
        sa.ForeignKeyConstraint(
            ["enrolled_by_clinician_id"], ["clinicians.id"], name=op.f("fk_devices_enrolled_by_clinician_id_clinicians")
        ),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name=op.f("fk_devices_patient_id_patients")),
        sa.ForeignKeyConstraint(
            ["revoked_by_clinician_id"], ["clinicians.id"], name=op.f("fk_devices_revoked_by_clinician_id_clinicians")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_devices")),
        sa.UniqueConstraint("token_sha256", name=op.f("uq_devices_token_sha256")),
    )
    op.create_index(op.f("ix_devices_patient_id"), "devices", ["patient_id"], unique=False)
    op.create_table(
        "enrolment_codes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("code_sha256", sa.String(length=64), nullable=False),
        sa.Column("created_by_clinician_id", sa.Integer(), nullable=False),
        sa.Column("created_at", _at(), nullable=False),
        sa.Column("expires_at", _at(), nullable=False),
        sa.Column("used_at", _at(), nullable=True),
        sa.Column("device_id", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["created_by_clinician_id"],
            ["clinicians.id"],
            name=op.f("fk_enrolment_codes_created_by_clinician_id_clinicians"),
        ),
        sa.ForeignKeyConstraint(["device_id"], ["devices.id"], name=op.f("fk_enrolment_codes_device_id_devices")),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name=op.f("fk_enrolment_codes_patient_id_patients")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_enrolment_codes")),
        sa.UniqueConstraint("code_sha256", name=op.f("uq_enrolment_codes_code_sha256")),
    )
    op.create_index(op.f("ix_enrolment_codes_patient_id"), "enrolment_codes", ["patient_id"], unique=False)
    op.create_table(
        "staged_chunks",
        sa.Column("device_id", sa.Integer(), nullable=False),
        sa.Column("session_global_id", sa.String(length=36), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("t_start_s", sa.Float(), nullable=False),
        sa.Column("t_end_s", sa.Float(), nullable=False),
        sa.Column("sample_count", sa.Integer(), nullable=False),
        sa.Column("codec", sa.Integer(), nullable=False),
        sa.Column("channels", sa.Text(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("abs_error_sum_deg", sa.Float(), nullable=False),
        sa.Column("abs_error_count", sa.Integer(), nullable=False),
        *[
            sa.Column(f"{joint}_{kind}_deg", sa.Float(), nullable=True)
            for kind in ("flexion_max", "extension_min")
            for joint in ("mcp", "pip", "dip")
        ],
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.id"], name=op.f("fk_staged_chunks_device_id_devices"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("device_id", "session_global_id", "seq", name=op.f("pk_staged_chunks")),
    )
    op.create_table(
        "clinic_link",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("server_url", sa.Text(), nullable=False),
        sa.Column("ca_pem", sa.Text(), nullable=True),
        sa.Column("device_token", sa.Text(), nullable=False),
        sa.Column("patient_identifier", sa.String(length=64), nullable=False),
        sa.Column("root_public_key", sa.String(length=64), nullable=False),
        sa.Column("enrolled_at", _at(), nullable=False),
        sa.Column("last_sync_at", _at(), nullable=True),
        sa.Column("last_attempt_at", _at(), nullable=True),
        sa.Column("last_error", sa.Text(), nullable=True),
        sa.Column("revoked_at", _at(), nullable=True),
        sa.CheckConstraint("id = 1", name=op.f("ck_clinic_link_one_row")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_clinic_link")),
    )
    op.create_table(
        "patient_reviews",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("patient_id", sa.Integer(), nullable=False),
        sa.Column("clinician_id", sa.Integer(), nullable=False),
        sa.Column("reviewed_at", _at(), nullable=False),
        sa.ForeignKeyConstraint(
            ["clinician_id"], ["clinicians.id"], name=op.f("fk_patient_reviews_clinician_id_clinicians")
        ),
        sa.ForeignKeyConstraint(["patient_id"], ["patients.id"], name=op.f("fk_patient_reviews_patient_id_patients")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_patient_reviews")),
    )
    op.create_index(
        "ix_patient_reviews_patient_reviewed", "patient_reviews", ["patient_id", "reviewed_at"], unique=False
    )
    for table in ("sessions", "assignments"):
        _add_global_id(table)
    _add_column_referencing("sessions", "device_id", "devices")
    op.add_column("sessions", sa.Column("synced_at", _at(), nullable=True))
    op.add_column("sessions", sa.Column("received_at", _at(), nullable=True))


def _add_global_id(table: str) -> None:
    """A NOT NULL, unique global id, each existing row given its own uuid4 first."""
    sqlite = op.get_bind().dialect.name == "sqlite"
    if sqlite:
        # SQLite adds a NOT NULL column only with a default; the unique index below refuses a
        # second row left at it, and every writer sets the id (db.models.new_global_id).
        op.execute(f"ALTER TABLE {table} ADD COLUMN global_id VARCHAR(36) NOT NULL DEFAULT ''")
    else:
        op.add_column(table, sa.Column("global_id", sa.String(length=36), nullable=True))
    rows = sa.table(table, sa.column("id", sa.Integer()), sa.column("global_id", sa.String()))
    bind = op.get_bind()
    ids = bind.execute(sa.select(rows.c.id)).scalars().all()
    if ids:
        bind.execute(
            sa.update(rows).where(rows.c.id == sa.bindparam("row_id")).values(global_id=sa.bindparam("new_id")),
            [{"row_id": row_id, "new_id": str(uuid.uuid4())} for row_id in ids],
        )
    if not sqlite:
        op.alter_column(table, "global_id", existing_type=sa.String(length=36), nullable=False)
    op.create_index(op.f(f"ix_{table}_global_id"), table, ["global_id"], unique=True)


def _add_column_referencing(table: str, column: str, referred: str) -> None:
    fk_name = op.f(f"fk_{table}_{column}_{referred}")
    if op.get_bind().dialect.name == "sqlite":
        # as in 0003: ADD COLUMN ... REFERENCES, not a batch rebuild of a table others refer to
        op.execute(f"ALTER TABLE {table} ADD COLUMN {column} INTEGER CONSTRAINT {fk_name} REFERENCES {referred} (id)")
    else:
        op.add_column(
            table, sa.Column(column, sa.Integer(), sa.ForeignKey(f"{referred}.id", name=fk_name), nullable=True)
        )


def downgrade() -> None:
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_sessions_global_id"))
        batch_op.drop_constraint(batch_op.f("fk_sessions_device_id_devices"), type_="foreignkey")
        batch_op.drop_column("received_at")
        batch_op.drop_column("synced_at")
        batch_op.drop_column("device_id")
        batch_op.drop_column("global_id")
    with op.batch_alter_table("assignments", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_assignments_global_id"))
        batch_op.drop_column("global_id")
    op.drop_index("ix_patient_reviews_patient_reviewed", table_name="patient_reviews")
    op.drop_table("patient_reviews")
    op.drop_table("clinic_link")
    op.drop_table("staged_chunks")
    op.drop_index(op.f("ix_enrolment_codes_patient_id"), table_name="enrolment_codes")
    op.drop_table("enrolment_codes")
    op.drop_index(op.f("ix_devices_patient_id"), table_name="devices")
    op.drop_table("devices")
