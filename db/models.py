"""The record's tables as typed SQLAlchemy models. docs/record.md describes each one.

Times are aware UTC (`UTCDateTime`); angles are degrees and say so in their names. Samples
are not one row per tick: `SampleChunk` holds about one second of them as a compact blob
(db/samples.py) beside the per-chunk figures that progress queries need without decoding.
"""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    Date,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from db.types import UTCDateTime

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map: ClassVar[dict[Any, Any]] = {datetime: UTCDateTime(), dict[str, Any]: JSON(), list[str]: JSON()}


def new_global_id() -> str:
    """A row's id across records (home and clinic): a random UUID as text, made where the row is born."""
    return str(uuid.uuid4())


class JointRange:
    """The largest and smallest measured angle per joint that a row saw (NULL: never measured)."""

    mcp_flexion_max_deg: Mapped[float | None] = mapped_column(Float)
    pip_flexion_max_deg: Mapped[float | None] = mapped_column(Float)
    dip_flexion_max_deg: Mapped[float | None] = mapped_column(Float)
    mcp_extension_min_deg: Mapped[float | None] = mapped_column(Float)
    pip_extension_min_deg: Mapped[float | None] = mapped_column(Float)
    dip_extension_min_deg: Mapped[float | None] = mapped_column(Float)


class Patient(Base):
    __tablename__ = "patients"
    __table_args__ = (CheckConstraint("affected_hand IN ('left', 'right')", name="affected_hand"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    identifier: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200))
    birth_date: Mapped[date | None] = mapped_column(Date)
    affected_hand: Mapped[str | None] = mapped_column(String(5))
    notes: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime]

    assignments: Mapped[list[Assignment]] = relationship(back_populates="patient", order_by="Assignment.id")


class Clinician(Base):
    __tablename__ = "clinicians"

    id: Mapped[int] = mapped_column(primary_key=True)
    identifier: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[datetime]
    #: The passphrase as "scrypt$n$r$p$salt$hash" (db/passphrase.py), never the passphrase; none: locked.
    passphrase_hash: Mapped[str | None] = mapped_column(String(200))
    #: Wrong passphrases since the last login, and the last one's time: the next try waits (db/accounts.py).
    failed_logins: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    last_failed_at: Mapped[datetime | None]
    #: Locked after too many wrong passphrases, until an admin unlocks; disabled by an admin.
    locked_at: Mapped[datetime | None]
    disabled_at: Mapped[datetime | None]

    keys: Mapped[list[ClinicianKey]] = relationship(
        back_populates="clinician", order_by="ClinicianKey.id", foreign_keys="ClinicianKey.clinician_id"
    )


class ClinicianKey(Base):
    """A clinician's Ed25519 key: the public half, the private half sealed under their passphrase.

    Trusted by an admin's key, which signed `trust_signature` over the clinician's ID, this
    public key, the admin role and the admin's public key (protocols/signing.py); the first
    admin's first key signs itself and is the record's one root. A reset retires a key (its
    earlier signatures stay valid) and makes a new one.
    """

    __tablename__ = "clinician_keys"

    id: Mapped[int] = mapped_column(primary_key=True)
    clinician_id: Mapped[int] = mapped_column(ForeignKey("clinicians.id"), index=True)
    public_key: Mapped[str] = mapped_column(String(64), unique=True)
    sealed_private_key: Mapped[str] = mapped_column(Text)
    is_admin: Mapped[bool]
    trusted_by_key_id: Mapped[int | None] = mapped_column(ForeignKey("clinician_keys.id"))
    trust_signature: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime]
    retired_at: Mapped[datetime | None]

    clinician: Mapped[Clinician] = relationship(back_populates="keys", foreign_keys=[clinician_id])


class ProtocolVersion(Base):
    """One immutable version of a protocol: an edit is a new row, the same content is the same row."""

    __tablename__ = "protocol_versions"
    __table_args__ = (UniqueConstraint("name", "version", name="name_version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    version: Mapped[int]
    content: Mapped[dict[str, Any]]
    content_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime]
    #: The clinician key that signed this version, and its signature (db/prescriptions.py).
    signed_by_key_id: Mapped[int | None] = mapped_column(ForeignKey("clinician_keys.id"))
    signature: Mapped[str | None] = mapped_column(String(100))


class Assignment(Base):
    """A patient's prescription: a protocol version on an RFC 5545 recurrence, in the patient's time zone."""

    __tablename__ = "assignments"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    protocol_version_id: Mapped[int] = mapped_column(ForeignKey("protocol_versions.id"))
    clinician_id: Mapped[int | None] = mapped_column(ForeignKey("clinicians.id"))
    rrule: Mapped[str] = mapped_column(Text)
    timezone: Mapped[str] = mapped_column(String(64))
    starts_at: Mapped[datetime]
    ends_at: Mapped[datetime | None]
    created_at: Mapped[datetime]
    #: The key of the clinician who last wrote it (made, ended) and their signature (db/prescriptions.py).
    signed_by_key_id: Mapped[int | None] = mapped_column(ForeignKey("clinician_keys.id"))
    signature: Mapped[str | None] = mapped_column(String(100))
    #: The same prescription in every record (migration 0004): a pulled assignment is one row at home.
    global_id: Mapped[str] = mapped_column(String(36), unique=True, index=True, default=new_global_id)

    patient: Mapped[Patient] = relationship(back_populates="assignments")
    protocol_version: Mapped[ProtocolVersion] = relationship()


class PrescriptionSequence(Base):
    """A patient's prescriptions as a clinician last signed them (migration 0007): at the clinic, made
    at every signed change with the next sequence number; at home, the last one a sync applied. A
    rollback to an older signed state shows as a lower sequence, or as rows that no longer match."""

    __tablename__ = "prescription_sequences"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), unique=True)
    sequence: Mapped[int]
    #: SHA-256 of the patient's signed assignments' statements (db/prescriptions.py).
    assignments_sha256: Mapped[str] = mapped_column(String(64))
    signed_by_key_id: Mapped[int | None] = mapped_column(ForeignKey("clinician_keys.id"))
    signature: Mapped[str] = mapped_column(String(100))
    signed_at: Mapped[datetime]


class TherapySession(JointRange, Base):
    """One therapy session. `status` is NULL while a recorder is writing it."""

    __tablename__ = "sessions"
    __table_args__ = (
        CheckConstraint("status IN ('completed', 'stopped', 'tripped', 'interrupted')", name="status"),
        Index("ix_sessions_patient_started", "patient_id", "started_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"))
    protocol_version_id: Mapped[int] = mapped_column(ForeignKey("protocol_versions.id"))
    assignment_id: Mapped[int | None] = mapped_column(ForeignKey("assignments.id"))
    scheduled_at: Mapped[datetime | None]
    started_at: Mapped[datetime]
    ended_at: Mapped[datetime | None]
    status: Mapped[str | None] = mapped_column(String(16))
    rig: Mapped[str] = mapped_column(String(200))
    controller: Mapped[str] = mapped_column(String(50))
    controller_params: Mapped[dict[str, Any]]
    controlled_joints: Mapped[list[str]]
    software_version: Mapped[str] = mapped_column(String(50))
    # Who is writing it: lets the start-up sweep tell a live recording from a dead one.
    recorder_host: Mapped[str | None] = mapped_column(String(255))
    recorder_pid: Mapped[int | None]
    heartbeat_at: Mapped[datetime | None]
    # Summary of the samples, filled when the session ends (or is found interrupted).
    sample_count: Mapped[int] = mapped_column(default=0)
    recorded_s: Mapped[float | None] = mapped_column(Float)
    tracking_error_deg: Mapped[float | None] = mapped_column(Float)
    max_overshoot_deg: Mapped[float | None] = mapped_column(Float)
    # Sync (migration 0004, db/sync/): the session's id in every record; at home, when the clinic
    # confirmed it whole; at the clinic, the device that pushed it (NULL: recorded here) and when.
    global_id: Mapped[str] = mapped_column(String(36), unique=True, index=True, default=new_global_id)
    synced_at: Mapped[datetime | None]
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id"))
    received_at: Mapped[datetime | None]

    patient: Mapped[Patient] = relationship()
    protocol_version: Mapped[ProtocolVersion] = relationship()
    comfort: Mapped[ComfortReport | None] = relationship(back_populates="session")


class StepResult(Base):
    __tablename__ = "step_results"
    __table_args__ = (UniqueConstraint("session_id", "repetition", "step", name="session_repetition_step"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    repetition: Mapped[int]
    step: Mapped[int]
    pose: Mapped[str] = mapped_column(String(50))
    target_mcp_deg: Mapped[float] = mapped_column(Float)
    target_pip_deg: Mapped[float] = mapped_column(Float)
    target_dip_deg: Mapped[float] = mapped_column(Float)
    reached: Mapped[bool]
    time_to_reach_s: Mapped[float | None] = mapped_column(Float)
    max_overshoot_deg: Mapped[float] = mapped_column(Float)
    mean_error_deg: Mapped[float] = mapped_column(Float)
    # Per joint, the angle held (median over the hold) and the furthest past the target it was
    # flexed to; null in sessions recorded before schema 0005.
    held_mcp_deg: Mapped[float | None] = mapped_column(Float)
    held_pip_deg: Mapped[float | None] = mapped_column(Float)
    held_dip_deg: Mapped[float | None] = mapped_column(Float)
    past_mcp_deg: Mapped[float | None] = mapped_column(Float)
    past_pip_deg: Mapped[float | None] = mapped_column(Float)
    past_dip_deg: Mapped[float | None] = mapped_column(Float)


class SampleChunk(JointRange, Base):
    """About one second of samples, encoded by db/samples.py, with the figures progress needs."""

    __tablename__ = "sample_chunks"

    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True)
    seq: Mapped[int] = mapped_column(primary_key=True)
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    sample_count: Mapped[int]
    codec: Mapped[int]
    channels: Mapped[str] = mapped_column(Text)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    abs_error_sum_deg: Mapped[float] = mapped_column(Float)
    abs_error_count: Mapped[int]


class SafetyEventRow(Base):
    __tablename__ = "safety_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    t_s: Mapped[float] = mapped_column(Float)
    reason: Mapped[str] = mapped_column(String(50))
    action: Mapped[str] = mapped_column(String(16))
    message: Mapped[str] = mapped_column(Text)
    values: Mapped[dict[str, Any]]
    channel: Mapped[str | None] = mapped_column(String(16))
    joint: Mapped[str | None] = mapped_column(String(8))


class ComfortReport(Base):
    """The patient's own word after a session: pain on the 0–10 numeric rating scale."""

    __tablename__ = "comfort_reports"
    __table_args__ = (CheckConstraint("pain BETWEEN 0 AND 10", name="pain_range"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), unique=True)
    pain: Mapped[int] = mapped_column(Integer)
    note: Mapped[str | None] = mapped_column(Text)
    reported_at: Mapped[datetime]

    session: Mapped[TherapySession] = relationship(back_populates="comfort")


class Device(Base):
    """A patient's home device enrolled at the clinic (db/devices.py): only its token's SHA-256 is kept."""

    __tablename__ = "devices"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    label: Mapped[str] = mapped_column(String(200))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    enrolled_at: Mapped[datetime]
    enrolled_by_clinician_id: Mapped[int | None] = mapped_column(ForeignKey("clinicians.id"))
    revoked_at: Mapped[datetime | None]
    revoked_by_clinician_id: Mapped[int | None] = mapped_column(ForeignKey("clinicians.id"))
    last_seen_at: Mapped[datetime | None]
    last_push_at: Mapped[datetime | None]


class EnrolmentCode(Base):
    """A one-time code a clinician made for a patient's device (clinic): its SHA-256, never the code."""

    __tablename__ = "enrolment_codes"

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    code_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_by_clinician_id: Mapped[int] = mapped_column(ForeignKey("clinicians.id"))
    created_at: Mapped[datetime]
    expires_at: Mapped[datetime]
    used_at: Mapped[datetime | None]
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id"))


class StagedChunk(JointRange, Base):
    """A sample chunk a device pushed for a session it has not completed yet (clinic, db/sync/clinic_receive.py).

    Keyed by the device too: one device can neither see nor touch another's staging.
    """

    __tablename__ = "staged_chunks"

    device_id: Mapped[int] = mapped_column(ForeignKey("devices.id", ondelete="CASCADE"), primary_key=True)
    session_global_id: Mapped[str] = mapped_column(String(36), primary_key=True)
    seq: Mapped[int] = mapped_column(primary_key=True)
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    sample_count: Mapped[int]
    codec: Mapped[int]
    channels: Mapped[str] = mapped_column(Text)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    abs_error_sum_deg: Mapped[float] = mapped_column(Float)
    abs_error_count: Mapped[int]


class StagedSession(Base):
    """A session a device is pushing and has not completed (clinic): bound to that device, dated, sized.

    Keyed by the session id alone, so the first device to stage it holds it: another can neither
    stage nor complete under it (db/sync/clinic_receive.py). `staged_at` is when its last chunk was
    staged (expiry); `staged_bytes` the data staged (the device's quota).
    """

    __tablename__ = "staged_sessions"

    session_global_id: Mapped[str] = mapped_column(String(36), primary_key=True)
    device_id: Mapped[int] = mapped_column(ForeignKey("devices.id", ondelete="CASCADE"), index=True)
    staged_at: Mapped[datetime] = mapped_column(index=True)
    staged_bytes: Mapped[int] = mapped_column(BigInteger)


#: How a clinic link's `last_error` begins when the clinic was not reached (app/sync_client.py
#: writes it); any other error is the clinic's refusal of something sent or pulled.
SYNC_UNREACHABLE = "server unreachable"


class ClinicLink(Base):
    """The home record's link to its clinic (at most one row): where, the device's token, the pinned root."""

    __tablename__ = "clinic_link"
    __table_args__ = (CheckConstraint("id = 1", name="one_row"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    server_url: Mapped[str] = mapped_column(Text)
    #: The CA certificate given at enrolment (PEM), pinned; NULL: the system's CAs.
    ca_pem: Mapped[str | None] = mapped_column(Text)
    #: Always empty: the device's token is kept out of the record, in a file of its owner's alone
    #: (db/device_token.py), so that no backup or export carries it (migration 0009 moved old ones).
    device_token: Mapped[str] = mapped_column(Text, default="")
    patient_identifier: Mapped[str] = mapped_column(String(64))
    #: The clinic's root clinician key: every pulled prescription must chain to it.
    root_public_key: Mapped[str] = mapped_column(String(64))
    enrolled_at: Mapped[datetime]
    last_sync_at: Mapped[datetime | None]
    last_attempt_at: Mapped[datetime | None]
    last_error: Mapped[str | None] = mapped_column(Text)
    revoked_at: Mapped[datetime | None]


class RecordIdentity(Base):
    """The record's identity (one row), made with it and carried by every copy and backup of it:
    a backup replaces only an older backup of the same record (db/maintenance.py)."""

    __tablename__ = "record_identity"
    __table_args__ = (CheckConstraint("id = 1", name="one_row"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    #: A random UUID as text, made when the record was made (or first opened by a version that has this table).
    record_id: Mapped[str] = mapped_column(String(36))


class PatientReview(Base):
    """A clinician looked at a patient's record (clinic caseload): "since the last review" counts from it."""

    __tablename__ = "patient_reviews"
    __table_args__ = (Index("ix_patient_reviews_patient_reviewed", "patient_id", "reviewed_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"))
    clinician_id: Mapped[int] = mapped_column(ForeignKey("clinicians.id"))
    reviewed_at: Mapped[datetime]


class AuditEntry(Base):
    """Who changed what, when: written by the flush listener in db/audit.py."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime]
    actor: Mapped[str] = mapped_column(String(200))
    table_name: Mapped[str] = mapped_column(String(64))
    row_id: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(8))
    changes: Mapped[dict[str, Any]]


#: Tables in an order that respects foreign keys (parents first): backups and exports walk it.
TABLES_IN_ORDER = [
    m.__table__
    for m in (
        Patient,
        Clinician,
        ClinicianKey,
        ProtocolVersion,
        Assignment,
        PrescriptionSequence,
        Device,
        EnrolmentCode,
        TherapySession,
        StepResult,
        SampleChunk,
        StagedChunk,
        SafetyEventRow,
        ComfortReport,
        ClinicLink,
        PatientReview,
        AuditEntry,
    )
]
