"""A patient's home devices, seen from the clinic's record: one-time enrolment codes, device tokens, revocation.

No HTTP here (app/server/ serves these). A clinician makes a code for a patient; the device
exchanges it once for a token bound to that patient. The record keeps only SHA-256 digests of
codes and tokens: a copy of the clinic's database enrols no device and pushes nothing. A code is
single use even against several server processes on one database: the redeeming UPDATE is
conditional and must change exactly one row. Every code, enrolment, refusal and revocation is
in the audit log (docs/security.md).
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy import delete, or_, select, update
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import log_event, record_session
from db.engine import begin_writing
from db.errors import InvalidRecordError, NotFoundError
from db.identifiers import find_identified
from db.models import AuditEntry, Clinician, ClinicianKey, Device, Patient, StagedChunk, StagedSession
from db.models import EnrolmentCode as EnrolmentCodeRow
from db.prescriptions import Signer
from db.store import check_signer, get_patient

#: Crockford's base 32: no I, L, O or U, so a code read aloud or typed is not mistaken.
CODE_ALPHABET = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"
CODE_BITS = 80
CODE_LENGTH = CODE_BITS // 5
CODE_LIFETIME = timedelta(hours=24)
#: last_seen_at is written at most this often per device (not once per request).
SEEN_EVERY = timedelta(minutes=1)
LABEL_MAX = 200
REFUSED_MESSAGE = "enrolment code refused: it is wrong, expired or used already; ask your therapist for a new one"
_CROCKFORD_READS = str.maketrans({"O": "0", "I": "1", "L": "1"})


class EnrolmentRefused(InvalidRecordError):
    """A wrong, expired or used enrolment code: one message for all three (the audit row says which)."""

    def __init__(self, why: str) -> None:
        super().__init__(REFUSED_MESSAGE)
        self.why = why


@dataclass(frozen=True)
class EnrolmentCode:
    """A code as the clinician reads it out (e.g. K7QM-2XDA-9TRH-CP4W): shown once, never stored."""

    code: str
    expires_at: datetime
    patient_identifier: str


@dataclass(frozen=True)
class Enrolled:
    """What a device gets for its code: its token (shown once), its patient, the clinic's root key to pin."""

    device_id: int
    token: str
    patient_identifier: str
    root_public_key: str


@dataclass(frozen=True)
class DeviceScope:
    """What a device token may touch: one patient's sessions, prescriptions and profile."""

    device_id: int
    patient_id: int
    patient_identifier: str


@dataclass(frozen=True)
class DeviceInfo:
    id: int
    patient_identifier: str
    label: str
    enrolled_at: datetime
    enrolled_by: str | None
    revoked_at: datetime | None
    revoked_by: str | None
    last_seen_at: datetime | None
    last_push_at: datetime | None

    @property
    def state(self) -> str:
        return "revoked" if self.revoked_at is not None else "active"


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _new_code() -> str:
    value = secrets.randbits(CODE_BITS)
    symbols = "".join(CODE_ALPHABET[(value >> (5 * i)) & 31] for i in reversed(range(CODE_LENGTH)))
    return "-".join(symbols[i : i + 4] for i in range(0, CODE_LENGTH, 4))


def normalised_code(code: str) -> str | None:
    """The code's 16 symbols as stored (upper case, no dashes or spaces, O read as 0, I and L as 1); None if malformed."""
    symbols = "".join((code or "").split()).replace("-", "").upper().translate(_CROCKFORD_READS)
    if len(symbols) != CODE_LENGTH or any(c not in CODE_ALPHABET for c in symbols):
        return None
    return symbols


def _clinician_id(orm: Session, identifier: str) -> int | None:
    clinician = find_identified(orm, Clinician, identifier)
    return clinician.id if clinician is not None else None


def new_enrolment_code(
    engine: Engine, signer: Signer, patient_identifier: str, now: datetime | None = None
) -> EnrolmentCode:
    """A one-time code for one of the patient's devices, valid CODE_LIFETIME; only its SHA-256 is kept."""
    now = now or datetime.now(UTC)
    patient = get_patient(engine, patient_identifier)
    code = _new_code()
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        row = EnrolmentCodeRow(
            patient_id=patient.id,
            code_sha256=sha256_text(normalised_code(code) or ""),
            created_by_clinician_id=_clinician_id(orm, signer.clinician),
            created_at=now,
            expires_at=now + CODE_LIFETIME,
        )
        orm.add(row)
        orm.flush()
        log_event(orm, row, "insert", {"patient": patient.identifier, "expires_at": row.expires_at.isoformat()})
        orm.commit()
        return EnrolmentCode(code, row.expires_at, patient.identifier)  # as the record writes it


def check_label(label: str) -> str:
    label = (label or "").strip()
    if not label or len(label) > LABEL_MAX or not label.isprintable():
        raise InvalidRecordError(f"device label: give 1 to {LABEL_MAX} printable characters (e.g. 'home laptop')")
    return label


def redeem_code(engine: Engine, code: str, label: str, now: datetime | None = None) -> Enrolled:
    """Exchange a one-time code for a device token bound to the code's patient (EnrolmentRefused if not).

    Single use against any number of programs on one record: the UPDATE that marks the code used
    only matches it unused and unexpired, and exactly one redeemer changes it.
    """
    now = now or datetime.now(UTC)
    label = check_label(label)
    symbols = normalised_code(code)
    digest = sha256_text(symbols) if symbols else None
    token = secrets.token_urlsafe(32)
    with record_session(engine, "device enrolment") as orm:
        begin_writing(orm.connection())
        claimed = (
            orm.execute(
                update(EnrolmentCodeRow)
                .where(
                    EnrolmentCodeRow.code_sha256 == digest,
                    EnrolmentCodeRow.used_at.is_(None),
                    EnrolmentCodeRow.expires_at > now,
                )
                .values(used_at=now)
                .execution_options(synchronize_session=False)
            ).rowcount
            if digest
            else 0
        )
        if claimed != 1:
            orm.rollback()
            _refuse(orm, digest, now)
        row = orm.scalar(select(EnrolmentCodeRow).where(EnrolmentCodeRow.code_sha256 == digest))
        patient = orm.get(Patient, row.patient_id)
        root = _root_public_key(orm)
        device = Device(
            patient_id=row.patient_id,
            label=label,
            token_sha256=sha256_text(token),
            enrolled_at=now,
            enrolled_by_clinician_id=row.created_by_clinician_id,
        )
        orm.add(device)
        orm.flush()
        row.device_id = device.id
        orm.info["actor"] = f"device {device.id}"
        log_event(orm, device, "enrol", {"patient": patient.identifier, "label": label, "code": row.id})
        orm.commit()
        return Enrolled(device.id, token, patient.identifier, root)


def _root_public_key(orm: Session) -> str:
    roots = orm.scalars(select(ClinicianKey.public_key).where(ClinicianKey.trusted_by_key_id.is_(None))).all()
    if len(roots) != 1:
        raise InvalidRecordError(f"the clinic's record has {len(roots)} root keys, not one: set up its first admin")
    return roots[0]


def _refuse(orm: Session, digest: str | None, now: datetime) -> None:
    """Log why a code was refused (in its own transaction) and raise EnrolmentRefused."""
    row = orm.scalar(select(EnrolmentCodeRow).where(EnrolmentCodeRow.code_sha256 == digest)) if digest else None
    if row is None:
        why = "wrong code"
    elif row.used_at is not None:
        why = f"used already, at {row.used_at.isoformat()}"
    else:
        why = f"expired at {row.expires_at.isoformat()}"
    orm.add(
        AuditEntry(
            at=now,
            actor="device enrolment",
            table_name=EnrolmentCodeRow.__tablename__,
            row_id=str(row.id) if row else "",
            action="refused",
            changes={"why": why},
        )
    )
    orm.commit()
    raise EnrolmentRefused(why)


def device_scope(engine: Engine, token: str, now: datetime | None = None) -> DeviceScope | None:
    """The scope of a device token; None for an unknown or revoked one. Notes the device as seen,
    at most once every SEEN_EVERY (one conditional UPDATE, so several servers write once between them)."""
    if not token or len(token) > 256:
        return None
    now = now or datetime.now(UTC)
    with engine.connect() as connection:
        found = connection.execute(
            select(Device.id, Device.patient_id, Patient.identifier, Device.revoked_at, Device.last_seen_at)
            .join(Patient, Patient.id == Device.patient_id)
            .where(Device.token_sha256 == sha256_text(token))
        ).one_or_none()
    if found is None or found.revoked_at is not None:
        return None
    if found.last_seen_at is None or now - found.last_seen_at >= SEEN_EVERY:
        with engine.begin() as connection:
            connection.execute(
                update(Device)
                .where(
                    Device.id == found.id,
                    or_(Device.last_seen_at.is_(None), Device.last_seen_at <= now - SEEN_EVERY),
                )
                .values(last_seen_at=now)
            )
    return DeviceScope(found.id, found.patient_id, found.identifier)


def revoke_device(engine: Engine, signer: Signer, device_id: int, now: datetime | None = None) -> None:
    """Revoke a device: its token is refused from now on, and what it staged but never completed is dropped."""
    now = now or datetime.now(UTC)
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        device = orm.get(Device, device_id)
        if device is None:
            raise NotFoundError(f"device {device_id}: no such device")
        if device.revoked_at is not None:
            raise InvalidRecordError(f"device {device_id} is revoked already ({device.revoked_at:%Y-%m-%d %H:%M} UTC)")
        device.revoked_at = now
        device.revoked_by_clinician_id = _clinician_id(orm, signer.clinician)
        _drop_staging(orm, device_id)
        log_event(orm, device, "revoke", {"label": device.label})
        orm.commit()


def _drop_staging(orm: Session, device_id: int) -> None:
    orm.execute(delete(StagedChunk).where(StagedChunk.device_id == device_id))
    orm.execute(delete(StagedSession).where(StagedSession.device_id == device_id))


def revoke_own_token(engine: Engine, scope: DeviceScope, now: datetime | None = None) -> None:
    """The device gives its token up (an enrolment its home record then refused: no one would hold
    the token otherwise); revoked as a clinician's revocation is, by the device in the audit log."""
    now = now or datetime.now(UTC)
    with record_session(engine, f"device {scope.device_id}") as orm:
        device = orm.get(Device, scope.device_id)
        if device is None or device.revoked_at is not None:
            return  # revoked already (a retry of a lost answer): nothing to do
        device.revoked_at = now
        _drop_staging(orm, scope.device_id)
        log_event(orm, device, "revoke", {"label": device.label, "by": "the device itself"})
        orm.commit()


def list_devices(engine: Engine, patient_identifier: str | None = None) -> list[DeviceInfo]:
    """The devices enrolled (and revoked), of one patient or all, oldest first."""
    with record_session(engine) as orm:
        query = select(Device, Patient.identifier).join(Patient, Patient.id == Device.patient_id).order_by(Device.id)
        if patient_identifier is not None:
            patient = find_identified(orm, Patient, patient_identifier)
            if patient is None:
                raise NotFoundError(f"patient {patient_identifier}: no such patient")
            query = query.where(Device.patient_id == patient.id)
        names = dict(orm.execute(select(Clinician.id, Clinician.identifier)).all())
        return [
            DeviceInfo(
                device.id,
                identifier,
                device.label,
                device.enrolled_at,
                names.get(device.enrolled_by_clinician_id),
                device.revoked_at,
                names.get(device.revoked_by_clinician_id),
                device.last_seen_at,
                device.last_push_at,
            )
            for device, identifier in orm.execute(query)
        ]
