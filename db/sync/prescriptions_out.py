"""Clinic: the device's patient's signed prescriptions, with the keys that verify them."""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.devices import DeviceScope
from db.models import (
    Clinician,
    ClinicianKey,
    Patient,
    PrescriptionSequence,
    ProtocolVersion,
)
from db.prescriptions import current_assignments_sha256, signed_assignments
from db.sync.wire import (
    _MAX_CHAIN,
    BUNDLE_FORMAT,
    OutOfScope,
    SyncConflict,
    _json_value,
    _utc_text,
)

# --- clinic: prescriptions out -------------------------------------------------------------------


def _key_json(orm: Session, key: ClinicianKey) -> dict[str, Any]:
    clinician = orm.get(Clinician, key.clinician_id)
    truster = orm.get(ClinicianKey, key.trusted_by_key_id) if key.trusted_by_key_id is not None else None
    return {
        "clinician": clinician.identifier,
        "public_key": key.public_key,
        "is_admin": bool(key.is_admin),
        "trusted_by": truster.public_key if truster else None,
        "trust_signature": key.trust_signature,
        "created_at": _utc_text(key.created_at),
        "retired_at": _json_value(key.retired_at),
    }


def prescription_bundle(engine: Engine, scope: DeviceScope) -> dict[str, Any]:
    """The device's patient's profile and signed prescriptions, with the clinicians and keys that verify them
    (never a passphrase hash or a sealed key). Unsigned rows are left out: no home could verify them."""
    with Session(engine) as orm:
        patient = orm.get(Patient, scope.patient_id)
        if patient is None:
            raise OutOfScope(f"patient {scope.patient_identifier}: not in this record")
        assignments = signed_assignments(orm, patient.id)
        versions = {
            v.id: v
            for v in orm.scalars(
                select(ProtocolVersion).where(ProtocolVersion.id.in_({a.protocol_version_id for a in assignments}))
            )
        }
        sequence = _sequence(orm, patient)
        keys: dict[int, ClinicianKey] = {}
        signed_rows = (*assignments, *versions.values(), *([sequence] if sequence is not None else []))
        pending = [r.signed_by_key_id for r in signed_rows if r.signed_by_key_id is not None]
        while pending:
            key_id = pending.pop()
            if key_id in keys or len(keys) > 10 * _MAX_CHAIN:
                continue
            key = orm.get(ClinicianKey, key_id)
            if key is None:
                continue
            keys[key_id] = key
            if key.trusted_by_key_id is not None:
                pending.append(key.trusted_by_key_id)
        clinician_ids = {k.clinician_id for k in keys.values()} | {
            a.clinician_id for a in assignments if a.clinician_id is not None
        }
        clinicians = orm.scalars(
            select(Clinician).where(Clinician.id.in_(clinician_ids)).order_by(Clinician.identifier)
        )
        public = {k.id: k.public_key for k in keys.values()}
        prescribers = {
            c.id: c.identifier for c in orm.scalars(select(Clinician).where(Clinician.id.in_(clinician_ids)))
        }
        return {
            "format": BUNDLE_FORMAT,
            "patient": {
                "identifier": patient.identifier,
                "name": patient.name,
                "birth_date": _json_value(patient.birth_date),
                "affected_hand": patient.affected_hand,
            },
            "clinicians": [
                {"identifier": c.identifier, "name": c.name, "created_at": _utc_text(c.created_at)} for c in clinicians
            ],
            "keys": [_key_json(orm, k) for _, k in sorted(keys.items())],
            "protocol_versions": [
                {
                    "name": v.name,
                    "version": v.version,
                    "content": v.content,
                    "content_sha256": v.content_sha256,
                    "created_at": _utc_text(v.created_at),
                    "signature": v.signature,
                    "signer_public_key": public.get(v.signed_by_key_id),
                }
                for _, v in sorted(versions.items())
            ],
            "assignments": [
                {
                    "global_id": a.global_id,
                    "protocol_content_sha256": versions[a.protocol_version_id].content_sha256,
                    "prescriber": prescribers.get(a.clinician_id),
                    "rrule": a.rrule,
                    "timezone": a.timezone,
                    "starts_at": _utc_text(a.starts_at),
                    "ends_at": _json_value(a.ends_at),
                    "created_at": _utc_text(a.created_at),
                    "signature": a.signature,
                    "signer_public_key": public.get(a.signed_by_key_id),
                }
                for a in assignments
            ],
            "sequence": None
            if sequence is None
            else {
                "sequence": sequence.sequence,
                "assignments_sha256": sequence.assignments_sha256,
                "signed_at": _utc_text(sequence.signed_at),
                "signature": sequence.signature,
                "signer_public_key": public.get(sequence.signed_by_key_id),
            },
        }


def _sequence(orm: Session, patient: Patient) -> PrescriptionSequence | None:
    """The patient's latest signed prescription sequence; SyncConflict if the signed rows no longer match
    it (an older signed row restored, as a database restore would): a home must not be served that
    (the server's log line of the request says why)."""
    row = orm.scalar(select(PrescriptionSequence).where(PrescriptionSequence.patient_id == patient.id))
    if row is not None and current_assignments_sha256(orm, patient.id) != row.assignments_sha256:
        raise SyncConflict(
            f"the clinic's prescriptions of this patient no longer match what a clinician last signed "
            f"(sequence {row.sequence}): a row was restored or changed outside exo-session; "
            "a clinician must sign the prescriptions again"
        )
    return row
