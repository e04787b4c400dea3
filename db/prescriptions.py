"""What a clinician's signature covers, and the check that a prescription is theirs before anything moves.

A protocol version is signed over its name, version and content digest; an assignment over
its patient, its protocol version's digest, its rule, zone, start, end and prescriber. Each
digest is recomputed from the stored content at every check, never read from the row, so an
edit made in the database file is found. A key counts only when its trust chains, key by key,
to the record's one root (the first admin's first key) through admins' signatures
(docs/security.md). Technician runs without a patient are not prescriptions and are not checked.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from sqlalchemy import func, select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import log_event, record_session
from db.errors import InvalidRecordError, NotFoundError, RecordError
from db.identifiers import find_identified
from db.models import (
    Assignment,
    Clinician,
    ClinicianKey,
    ClinicLink,
    Patient,
    PrescriptionSequence,
    ProtocolVersion,
)
from protocols import signing

#: What the patient sees when a prescription does not verify (the reason goes to the record).
PATIENT_MESSAGE = "This exercise has been changed outside the therapist's app: ask your therapist"
_MAX_CHAIN = 32


class PrescriptionRefused(RecordError):
    """A prescription whose signature does not verify: nothing may move. `reason` is for the record."""

    bad_input = True

    def __init__(self, reason: str) -> None:
        super().__init__(PATIENT_MESSAGE)
        self.reason = reason


class NotPrescribedError(InvalidRecordError):
    """A recorded session of a protocol the patient has no prescription of, in force now."""


@dataclass(frozen=True)
class Signer:
    """A clinician who has given their passphrase: their current key, opened, for this sitting only."""

    clinician: str
    key_id: int
    private_key: Ed25519PrivateKey
    is_admin: bool


def content_sha256(name: str, version: int, content: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no spaces, UTF-8) of name, version and content."""
    try:
        canonical = json.dumps(
            {"name": name, "version": version, "content": content},
            sort_keys=True,
            separators=(",", ":"),
            ensure_ascii=False,
            allow_nan=False,
        )
    except (TypeError, ValueError) as error:
        raise InvalidRecordError(f"protocol {name} version {version}: content is not plain JSON ({error})") from None
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def statement_time(value: datetime | None) -> str | None:
    """A time as a signed statement holds it: UTC, ISO 8601, to the microsecond (db/sync/prescriptions_in.py checks pulled rows with it)."""
    return None if value is None else value.astimezone(UTC).isoformat(timespec="microseconds")


def protocol_statement(row: ProtocolVersion) -> dict[str, Any]:
    return {
        "name": row.name,
        "version": row.version,
        "content_sha256": content_sha256(row.name, row.version, row.content),
    }


def assignment_statement(orm: Session, row: Assignment) -> dict[str, Any]:
    patient = orm.get(Patient, row.patient_id)
    version = orm.get(ProtocolVersion, row.protocol_version_id)
    prescriber = orm.get(Clinician, row.clinician_id) if row.clinician_id is not None else None
    return {
        "patient": patient.identifier if patient else None,
        "protocol": protocol_statement(version) if version else None,
        "rrule": row.rrule,
        "timezone": row.timezone,
        "starts_at": statement_time(row.starts_at),
        "ends_at": statement_time(row.ends_at),
        "prescriber": prescriber.identifier if prescriber else None,
    }


def key_statement(orm: Session, key: ClinicianKey) -> dict[str, Any]:
    clinician = orm.get(Clinician, key.clinician_id)
    truster = orm.get(ClinicianKey, key.trusted_by_key_id) if key.trusted_by_key_id is not None else None
    return {
        "clinician": clinician.identifier if clinician else None,
        "public_key": key.public_key,
        "admin": bool(key.is_admin),
        "trusted_by": truster.public_key if truster else None,
    }


def sign_protocol_version(row: ProtocolVersion, signer: Signer) -> None:
    row.signed_by_key_id = signer.key_id
    row.signature = signing.sign(signer.private_key, "protocol-version", protocol_statement(row))


def sign_assignment(orm: Session, row: Assignment, signer: Signer) -> None:
    """Sign the row as it stands (its patient, version and prescriber already in the record). Not
    flushed first: a new or changed row is then written, and audited, once, with its signature."""
    with orm.no_autoflush:
        statement = assignment_statement(orm, row)
    row.signed_by_key_id = signer.key_id
    row.signature = signing.sign(signer.private_key, "assignment", statement)


def signed_assignments(orm: Session, patient_id: int) -> list[Assignment]:
    """The patient's signed assignments of signed protocol versions, by id: what the clinic serves a
    home (db/sync/prescriptions_out.py) and what its prescription sequence covers."""
    return list(
        orm.scalars(
            select(Assignment)
            .join(ProtocolVersion, Assignment.protocol_version_id == ProtocolVersion.id)
            .where(
                Assignment.patient_id == patient_id,
                Assignment.signature.is_not(None),
                ProtocolVersion.signature.is_not(None),
            )
            .order_by(Assignment.id)
        )
    )


def assignments_sha256(statements: Mapping[str, Mapping[str, Any]]) -> str:
    """SHA-256 of the canonical JSON of the assignments' signed statements by global id: one patient's
    prescriptions as signed, computed the same way at the clinic and, from a pulled bundle, at home."""
    canonical = json.dumps(statements, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def current_assignments_sha256(orm: Session, patient_id: int) -> str:
    with orm.no_autoflush:
        return assignments_sha256(
            {a.global_id: assignment_statement(orm, a) for a in signed_assignments(orm, patient_id)}
        )


def sequence_statement(patient: str, sequence: int, digest: str) -> dict[str, Any]:
    return {"patient": patient, "sequence": sequence, "assignments_sha256": digest}


def sign_prescription_sequence(orm: Session, patient_id: int, signer: Signer) -> PrescriptionSequence:
    """After a signed change of the patient's prescriptions: the next sequence number, signed over the
    patient's signed assignments as they now stand, so an older signed state restored is found."""
    orm.flush()
    patient = orm.get(Patient, patient_id)
    row = orm.scalar(  # locked: two clinicians signing for one patient at once take two numbers
        select(PrescriptionSequence).where(PrescriptionSequence.patient_id == patient_id).with_for_update()
    )
    if row is None:
        row = PrescriptionSequence(patient_id=patient_id, sequence=0)
        orm.add(row)
    row.sequence += 1
    row.assignments_sha256 = current_assignments_sha256(orm, patient_id)
    row.signed_by_key_id = signer.key_id
    row.signed_at = datetime.now(UTC)
    row.signature = signing.sign(
        signer.private_key,
        "prescription-sequence",
        sequence_statement(patient.identifier, row.sequence, row.assignments_sha256),
    )
    return row


def sign_key_trust(orm: Session, key: ClinicianKey, truster: Signer | None, private_key: Ed25519PrivateKey) -> None:
    """An admin's statement that `key` is the clinician's (the root's: `truster` None, signed by itself)."""
    key.trusted_by_key_id = truster.key_id if truster else None
    signer_key = truster.private_key if truster else private_key
    key.trust_signature = signing.sign(signer_key, "key-trust", key_statement(orm, key))


def key_problem(orm: Session, key_id: int | None, need_admin: bool = False) -> str | None:
    """Why key `key_id` cannot vouch for a prescription (or, `need_admin`, for another key); None if it can."""
    roots = orm.scalar(select(func.count()).select_from(ClinicianKey).where(ClinicianKey.trusted_by_key_id.is_(None)))
    if roots != 1:
        return f"the record has {roots} root keys, not one"
    seen: set[int] = set()
    current = key_id
    while True:
        if current is None:
            return "not signed"
        key = orm.get(ClinicianKey, current)
        if key is None:
            return f"signed by key {current}, which is not in the record"
        if current in seen or len(seen) > _MAX_CHAIN:
            return f"key {current}'s trust goes round in a circle"
        seen.add(current)
        if need_admin and not key.is_admin:
            return f"key {current} is not an admin's, yet vouches for another key"
        statement = key_statement(orm, key)
        truster = orm.get(ClinicianKey, key.trusted_by_key_id) if key.trusted_by_key_id is not None else key
        if truster is None or not signing.verify(truster.public_key, "key-trust", statement, key.trust_signature):
            return f"key {current} of {statement['clinician']}: its trust does not verify"
        if key.trusted_by_key_id is None:
            return None
        current, need_admin = key.trusted_by_key_id, True


def _signature_problem(orm: Session, what: str, key_id: int | None, kind: str, statement, signature) -> str | None:
    problem = key_problem(orm, key_id)
    if problem is not None:
        return f"{what}: {problem}"
    key = orm.get(ClinicianKey, key_id)
    if not signing.verify(key.public_key, kind, statement, signature):
        return f"{what}: its signature does not verify (changed after it was signed)"
    return None


def protocol_version_problem(orm: Session, version: ProtocolVersion) -> str | None:
    """Why this protocol version is not as a clinician the record trusts signed it; None if it is."""
    try:
        return _signature_problem(
            orm,
            f"protocol {version.name} version {version.version}",
            version.signed_by_key_id,
            "protocol-version",
            protocol_statement(version),
            version.signature,
        )
    except InvalidRecordError as error:  # content that is no longer plain JSON: changed in the file
        return str(error)


def prescription_problem(orm: Session, row: Assignment) -> str | None:
    """Why assignment `row` and its protocol version are not as a trusted clinician signed them; None if they are."""
    version = orm.get(ProtocolVersion, row.protocol_version_id)
    if version is None:
        return f"assignment {row.id}: its protocol version is not in the record"
    try:
        return _prescription_problem(orm, row, version)
    except InvalidRecordError as error:  # content that is no longer plain JSON: changed in the file
        return str(error)


def _prescription_problem(orm: Session, row: Assignment, version: ProtocolVersion) -> str | None:
    return protocol_version_problem(orm, version) or _signature_problem(
        orm,
        f"assignment {row.id}",
        row.signed_by_key_id,
        "assignment",
        assignment_statement(orm, row),
        row.signature,
    )


def _not_the_clinics(orm: Session) -> str | None:
    """On a record linked to a clinic, why its prescriptions are not the clinic's (a root key other than
    the pinned one): a session of them could never be taken by the clinic. None if they are, or unlinked."""
    link = orm.get(ClinicLink, 1)
    if link is None:
        return None
    roots = set(orm.scalars(select(ClinicianKey.public_key).where(ClinicianKey.trusted_by_key_id.is_(None))))
    if roots != {link.root_public_key}:
        return "this record is linked to a clinic, but its prescriptions are not signed under the clinic's root key"
    return None


def verified_prescription(
    engine: Engine, patient_identifier: str, name: str, version: int, content: Mapping[str, Any], at: datetime
) -> Assignment:
    """The patient's assignment of this exact protocol in force at `at`, its signatures verified.

    Called before anything moves (app/session_recording.py). A prescription that does not
    verify is refused with PATIENT_MESSAGE, and the reason is in the audit log ("refused").
    """
    digest = content_sha256(name, version, content)
    with record_session(engine, f"patient {patient_identifier}") as orm:
        patient = find_identified(orm, Patient, patient_identifier)
        if patient is None:
            raise NotFoundError(f"patient {patient_identifier}: no such patient")
        candidates = list(
            orm.scalars(
                select(Assignment)
                .join(ProtocolVersion, Assignment.protocol_version_id == ProtocolVersion.id)
                .where(
                    Assignment.patient_id == patient.id,
                    ProtocolVersion.name == name,
                    ProtocolVersion.version == version,
                    Assignment.starts_at <= at,
                    (Assignment.ends_at.is_(None)) | (Assignment.ends_at > at),
                )
                .order_by(Assignment.starts_at.desc(), Assignment.id.desc())
            )
        )
        problems = []
        for row in candidates:
            stored = orm.get(ProtocolVersion, row.protocol_version_id)
            problem = prescription_problem(orm, row) or _not_the_clinics(orm)
            # the digest of the content as signed, never the column's: that can be set to any protocol's
            if problem is None and content_sha256(stored.name, stored.version, stored.content) == digest:
                return row
            problems.append((row, problem or f"protocol {name} version {version}: not the content prescribed"))
        if not problems:
            raise NotPrescribedError(
                f"patient {patient_identifier} has no prescription of {name} v{version} in force now; "
                "a run without --patient is not recorded"
            )
        for row, problem in problems:
            log_event(orm, row, "refused", {"why": problem})
        orm.commit()
        raise PrescriptionRefused(problems[0][1])
