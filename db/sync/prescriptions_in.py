"""Home: the clinic's prescription bundle, verified against the pinned root key, then stored."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import record_session
from db.engine import begin_writing
from db.errors import InvalidRecordError
from db.identifiers import find_identified
from db.models import (
    Assignment,
    Clinician,
    ClinicianKey,
    Patient,
    PrescriptionSequence,
    ProtocolVersion,
)
from db.models import ClinicLink as ClinicLinkRow
from db.prescriptions import (
    assignments_sha256,
    content_sha256,
    prescription_problem,
    sequence_statement,
    statement_time,
)
from db.store import check_identifier, check_name
from db.sync.wire import (
    _MAX_CHAIN,
    SYNC_ACTOR,
    BundleRefused,
    PrescriptionBundleAnswer,
    PrescriptionBundleRefused,
    parsed,
)
from protocols import signing


@dataclass(frozen=True)
class AppliedCounts:
    """Rows a prescription bundle added or changed at home (0 everywhere: nothing new)."""

    clinicians: int = 0
    keys: int = 0
    protocol_versions: int = 0
    assignments: int = 0
    patient: int = 0

    @property
    def total(self) -> int:
        return self.clinicians + self.keys + self.protocol_versions + self.assignments + self.patient


# --- home: prescriptions in ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Pulled:
    patient: dict[str, Any]
    clinicians: dict[str, dict[str, Any]]
    keys: dict[str, dict[str, Any]]
    versions: dict[str, dict[str, Any]]
    assignments: list[dict[str, Any]]
    sequence: dict[str, Any] | None


def _pulled(bundle: Any) -> _Pulled:
    """The bundle's parts as the wire's PrescriptionBundleAnswer reads them (signatures are checked after)."""
    try:
        pulled = parsed(PrescriptionBundleAnswer, bundle)
    except BundleRefused as refused:
        raise PrescriptionBundleRefused(str(refused)) from None
    return _Pulled(
        pulled.patient.model_dump(),
        {c.identifier: c.model_dump(exclude={"identifier"}) for c in pulled.clinicians},
        {k.public_key: k.model_dump(exclude={"public_key"}) for k in pulled.keys},
        {v.content_sha256: v.model_dump(exclude={"content_sha256"}) for v in pulled.protocol_versions},
        [a.model_dump() for a in pulled.assignments],
        pulled.sequence.model_dump() if pulled.sequence is not None else None,
    )


def _key_chain_problem(pulled: _Pulled, public_key: str, root_public_key: str) -> str | None:
    """Why this key of the bundle does not chain to the pinned root through admins' signatures; None if it does."""
    seen: set[str] = set()
    current, need_admin = public_key, False
    while True:
        key = pulled.keys.get(current)
        if key is None:
            return f"key {current} is not in the bundle"
        if current in seen or len(seen) > _MAX_CHAIN:
            return f"key {current}'s trust goes round in a circle"
        seen.add(current)
        if need_admin and not key["is_admin"]:
            return f"key {current} is not an admin's, yet vouches for another key"
        statement = {
            "clinician": key["clinician"],
            "public_key": current,
            "admin": key["is_admin"],
            "trusted_by": key["trusted_by"],
        }
        truster = key["trusted_by"] or current
        if not signing.verify(truster, "key-trust", statement, key["trust_signature"]):
            return f"key {current} of {key['clinician']}: its trust does not verify"
        if key["trusted_by"] is None:
            return None if current == root_public_key else f"key {current} is a root, but not the clinic's pinned root"
        current, need_admin = key["trusted_by"], True


def _verification_problem(pulled: _Pulled, root_public_key: str) -> str | None:
    """The first thing in the bundle that does not verify, as db/prescriptions.py would find it; None if all do."""
    for public_key, key in pulled.keys.items():
        if key["clinician"] not in pulled.clinicians:
            return f"key {public_key}: its clinician {key['clinician']} is not in the bundle"
        problem = _key_chain_problem(pulled, public_key, root_public_key)
        if problem:
            return problem
    for digest, v in pulled.versions.items():
        what = f"protocol {v['name']} version {v['version']}"
        try:
            actual = content_sha256(v["name"], v["version"], v["content"])
        except InvalidRecordError as error:
            return str(error)
        if actual != digest:
            return f"{what}: its content is not the content signed"
        if v["signer_public_key"] not in pulled.keys:
            return f"{what}: signed by a key not in the bundle"
        statement = {"name": v["name"], "version": v["version"], "content_sha256": actual}
        if not signing.verify(v["signer_public_key"], "protocol-version", statement, v["signature"]):
            return f"{what}: its signature does not verify (changed after it was signed)"
    statements = {}
    for a in pulled.assignments:
        what = f"assignment {a['global_id']}"
        version = pulled.versions.get(a["protocol_content_sha256"])
        if version is None:
            return f"{what}: its protocol version is not in the bundle"
        if a["prescriber"] is not None and a["prescriber"] not in pulled.clinicians:
            return f"{what}: its prescriber is not in the bundle"
        if a["signer_public_key"] not in pulled.keys:
            return f"{what}: signed by a key not in the bundle"
        statement = {
            "patient": pulled.patient["identifier"],
            "protocol": {
                "name": version["name"],
                "version": version["version"],
                "content_sha256": a["protocol_content_sha256"],
            },
            "rrule": a["rrule"],
            "timezone": a["timezone"],
            "starts_at": statement_time(a["starts_at"]),
            "ends_at": statement_time(a["ends_at"]),
            "prescriber": a["prescriber"],
        }
        if not signing.verify(a["signer_public_key"], "assignment", statement, a["signature"]):
            return f"{what}: its signature does not verify (changed after it was signed)"
        statements[a["global_id"]] = statement
    return _sequence_problem(pulled, statements)


def _sequence_problem(pulled: _Pulled, statements: dict[str, dict[str, Any]]) -> str | None:
    """Why the bundle's signed sequence does not cover exactly its assignments; None if it does (or it has none)."""
    sequence = pulled.sequence
    if sequence is None:
        return None
    what = f"prescription sequence {sequence['sequence']}"
    if sequence["signer_public_key"] not in pulled.keys:
        return f"{what}: signed by a key not in the bundle"
    statement = sequence_statement(pulled.patient["identifier"], sequence["sequence"], sequence["assignments_sha256"])
    if not signing.verify(sequence["signer_public_key"], "prescription-sequence", statement, sequence["signature"]):
        return f"{what}: its signature does not verify (changed after it was signed)"
    if assignments_sha256(statements) != sequence["assignments_sha256"]:
        return f"{what}: the assignments sent are not those a clinician signed at that sequence"
    return None


def _set(row: Any, values: Mapping[str, Any]) -> int:
    """Set the values that differ; 1 if any did (the row changed), else 0."""
    changed = 0
    for key, value in values.items():
        if getattr(row, key) != value:
            setattr(row, key, value)
            changed = 1
    return changed


def apply_prescription_bundle(engine: Engine, bundle: Any, root_public_key: str) -> AppliedCounts:
    """Store the clinic's prescriptions at home, after verifying every key, version and assignment
    against the pinned root key; PrescriptionBundleRefused, and nothing written, if anything fails.

    Clinicians come without a passphrase (nobody logs in at home), keys without their private half.
    """
    pulled = _pulled(bundle)
    problem = _verification_problem(pulled, root_public_key)
    if problem is not None:
        raise PrescriptionBundleRefused(problem)
    identifier = pulled.patient["identifier"]
    try:
        check_identifier(identifier)
        name = check_name(pulled.patient["name"])
    except InvalidRecordError as error:
        raise PrescriptionBundleRefused(str(error)) from None
    with record_session(engine, SYNC_ACTOR) as orm:
        begin_writing(orm.connection())
        link = orm.get(ClinicLinkRow, 1)
        if link is not None and link.patient_identifier != identifier:
            raise PrescriptionBundleRefused(
                f"it is patient {identifier}'s, and this record is {link.patient_identifier}'s"
            )
        patient = find_identified(orm, Patient, identifier)
        applied = (
            orm.scalar(select(PrescriptionSequence).where(PrescriptionSequence.patient_id == patient.id))
            if patient is not None
            else None
        )
        problem = _rollback_problem(applied, pulled.sequence)
        if problem is not None:
            raise PrescriptionBundleRefused(problem)
        profile = {
            "identifier": identifier,  # the clinic's spelling, should the record have another (IDs are case-blind)
            "name": name,
            "birth_date": pulled.patient["birth_date"],
            "affected_hand": pulled.patient["affected_hand"],
        }
        if patient is None:
            patient = Patient(created_at=datetime.now(UTC), **profile)
            orm.add(patient)
            patient_changes = 1
        else:
            patient_changes = _set(patient, profile)
        counts = {"clinicians": 0, "keys": 0, "protocol_versions": 0, "assignments": 0}
        clinicians = _apply_clinicians(orm, pulled, counts)
        keys = _apply_keys(orm, pulled, clinicians, counts)
        versions = _apply_versions(orm, pulled, keys, counts)
        orm.flush()
        rows = _apply_assignments(orm, pulled, patient, clinicians, keys, versions, counts)
        if pulled.sequence is not None:
            _apply_sequence(orm, applied, patient, pulled.sequence, keys)
        orm.flush()
        for row in rows:  # the record's own check, on what is now in it: what the patient app will run
            problem = prescription_problem(orm, row)
            if problem is not None:
                orm.rollback()
                raise PrescriptionBundleRefused(problem)
        orm.commit()
        return AppliedCounts(patient=patient_changes, **counts)


def _rollback_problem(applied: PrescriptionSequence | None, sequence: dict[str, Any] | None) -> str | None:
    """Why a bundle of this signed sequence would take this record back to an older state of its
    prescriptions (say, one restored at the clinic from a backup); None if it would not."""
    if applied is None:
        return None
    held = f"sequence {applied.sequence}, which this record applied"
    rollback = "a rollback at the clinic (restored from a backup?): nothing was taken"
    if sequence is None:
        return f"the clinic sent its prescriptions without a signed sequence, older than {held}: {rollback}"
    if sequence["sequence"] < applied.sequence:
        return f"prescription sequence {sequence['sequence']} is older than {held}: {rollback}"
    if sequence["sequence"] == applied.sequence and sequence["assignments_sha256"] != applied.assignments_sha256:
        return f"prescription sequence {sequence['sequence']} comes with other prescriptions than {held}: {rollback}"
    return None


def _apply_sequence(
    orm: Session,
    applied: PrescriptionSequence | None,
    patient: Patient,
    sequence: dict[str, Any],
    keys: dict[str, ClinicianKey],
) -> None:
    """The bundle's signed sequence, kept as the last one applied here."""
    if applied is None:
        applied = PrescriptionSequence(patient_id=patient.id)
        orm.add(applied)
    _set(
        applied,
        {
            "sequence": sequence["sequence"],
            "assignments_sha256": sequence["assignments_sha256"],
            "signed_by_key_id": keys[sequence["signer_public_key"]].id,
            "signature": sequence["signature"],
            "signed_at": sequence["signed_at"],
        },
    )


def _apply_clinicians(orm: Session, pulled: _Pulled, counts: dict[str, int]) -> dict[str, Clinician]:
    rows = {}
    for identifier, c in pulled.clinicians.items():
        row = find_identified(orm, Clinician, identifier)
        if row is None:
            row = Clinician(identifier=identifier, name=c["name"], created_at=c["created_at"], passphrase_hash=None)
            orm.add(row)
            counts["clinicians"] += 1
        else:
            counts["clinicians"] += _set(row, {"identifier": identifier, "name": c["name"], "passphrase_hash": None})
        rows[identifier] = row
    orm.flush()
    return rows


def _apply_keys(
    orm: Session, pulled: _Pulled, clinicians: dict[str, Clinician], counts: dict[str, int]
) -> dict[str, ClinicianKey]:
    """Keys by public key, each after the key that trusts it (the root first)."""
    rows: dict[str, ClinicianKey] = {}
    waiting = dict(pulled.keys)
    while waiting:
        ready = [pk for pk, k in waiting.items() if k["trusted_by"] is None or k["trusted_by"] in rows]
        if not ready:  # cannot happen after verification: every chain ends at the root
            raise PrescriptionBundleRefused("the keys' trust does not end at the root")
        for public_key in ready:
            key = waiting.pop(public_key)
            values = {
                "clinician_id": clinicians[key["clinician"]].id,
                "is_admin": key["is_admin"],
                "trusted_by_key_id": rows[key["trusted_by"]].id if key["trusted_by"] else None,
                "trust_signature": key["trust_signature"],
                "retired_at": key["retired_at"],
            }
            row = orm.scalar(select(ClinicianKey).where(ClinicianKey.public_key == public_key))
            if row is None:
                row = ClinicianKey(public_key=public_key, sealed_private_key="", created_at=key["created_at"], **values)
                orm.add(row)
                counts["keys"] += 1
            else:
                counts["keys"] += _set(row, values)
            orm.flush()
            rows[public_key] = row
    return rows


def _apply_versions(
    orm: Session, pulled: _Pulled, keys: dict[str, ClinicianKey], counts: dict[str, int]
) -> dict[str, ProtocolVersion]:
    rows = {}
    for digest, v in pulled.versions.items():
        row = orm.scalar(select(ProtocolVersion).where(ProtocolVersion.content_sha256 == digest))
        signed = {"signed_by_key_id": keys[v["signer_public_key"]].id, "signature": v["signature"]}
        if row is None:
            if orm.scalar(
                select(ProtocolVersion.id).where(
                    ProtocolVersion.name == v["name"], ProtocolVersion.version == v["version"]
                )
            ):
                raise PrescriptionBundleRefused(
                    f"protocol {v['name']} version {v['version']}: this record holds other content under that version"
                )
            row = ProtocolVersion(
                name=v["name"],
                version=v["version"],
                content=v["content"],
                content_sha256=digest,
                created_at=v["created_at"],
                **signed,
            )
            orm.add(row)
            counts["protocol_versions"] += 1
        elif row.signature is None:  # stored here unsigned: it gains the clinic's signature
            counts["protocol_versions"] += _set(row, signed)
        rows[digest] = row
    return rows


def _apply_assignments(
    orm: Session,
    pulled: _Pulled,
    patient: Patient,
    clinicians: dict[str, Clinician],
    keys: dict[str, ClinicianKey],
    versions: dict[str, ProtocolVersion],
    counts: dict[str, int],
) -> list[Assignment]:
    rows = []
    for a in pulled.assignments:
        values = {
            "patient_id": patient.id,
            "protocol_version_id": versions[a["protocol_content_sha256"]].id,
            "clinician_id": clinicians[a["prescriber"]].id if a["prescriber"] else None,
            "rrule": a["rrule"],
            "timezone": a["timezone"],
            "starts_at": a["starts_at"],
            "ends_at": a["ends_at"],
            "signed_by_key_id": keys[a["signer_public_key"]].id,
            "signature": a["signature"],
        }
        row = orm.scalar(select(Assignment).where(Assignment.global_id == a["global_id"]))
        if row is None:
            row = Assignment(global_id=a["global_id"], created_at=a["created_at"], **values)
            orm.add(row)
            counts["assignments"] += 1
        elif row.patient_id != patient.id:
            raise PrescriptionBundleRefused(f"assignment {a['global_id']} is another patient's in this record")
        else:
            counts["assignments"] += _set(row, values)
        rows.append(row)
    return rows
