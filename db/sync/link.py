"""The home record's clinic link: enrolment's result, the token, the pinned keys, each sync noted."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import (
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import log_event, record_session
from db.device_token import load_token, save_token
from db.engine import begin_writing
from db.errors import InvalidRecordError
from db.identifiers import same_identifier
from db.models import (
    ClinicianKey,
    Patient,
    TherapySession,
)
from db.models import ClinicLink as ClinicLinkRow
from db.store import check_identifier
from db.sync.wire import (
    SYNC_ACTOR,
)


@dataclass(frozen=True)
class ClinicLink:
    """The home record's clinic: where it is, this device's token, the pinned CA and root key, the last sync."""

    server_url: str
    ca_pem: str | None
    #: None: its file (db/device_token.py) is not there: the record was moved, or copied, without it.
    device_token: str | None
    patient_identifier: str
    root_public_key: str
    enrolled_at: datetime
    last_sync_at: datetime | None
    last_attempt_at: datetime | None
    last_error: str | None
    revoked_at: datetime | None


# --- home: the link -------------------------------------------------------------------------------


def _link_value(row: ClinicLinkRow, device_token: str | None) -> ClinicLink:
    return ClinicLink(
        row.server_url,
        row.ca_pem,
        device_token,
        row.patient_identifier,
        row.root_public_key,
        row.enrolled_at,
        row.last_sync_at,
        row.last_attempt_at,
        row.last_error,
        row.revoked_at,
    )


def link_clinic(
    engine: Engine,
    server_url: str,
    device_token: str,
    ca_pem: str | None,
    patient_identifier: str,
    root_public_key: str,
    now: datetime | None = None,
) -> ClinicLink:
    """Make this home record the clinic's device for one patient (enrolment; again after a new one).

    Refused on a record holding another patient's sessions, or clinicians' keys of its own: its
    prescriptions would then be trusted from two roots. The token is kept out of the record, in
    its owner's file (db/device_token.py): no backup or export carries it.
    """
    now = now or datetime.now(UTC)
    check_identifier(patient_identifier)
    if not server_url or not device_token or not root_public_key:
        raise InvalidRecordError("clinic link: the server URL, the device token and the root key are all required")
    with record_session(engine, SYNC_ACTOR) as orm:
        begin_writing(orm.connection())
        _refuse_link(orm, patient_identifier, root_public_key)
        row = orm.get(ClinicLinkRow, 1)
        if row is None:
            row = ClinicLinkRow(id=1)
            orm.add(row)
        save_token(engine.url, device_token)  # before the link is committed: a link never lacks its token
        row.server_url, row.device_token, row.ca_pem = server_url, "", ca_pem
        row.patient_identifier, row.root_public_key, row.enrolled_at = patient_identifier, root_public_key, now
        row.last_sync_at = row.last_attempt_at = row.last_error = row.revoked_at = None
        orm.flush()
        log_event(orm, row, "link", {"server_url": server_url, "patient": patient_identifier})
        orm.commit()
        return _link_value(row, device_token)


def check_linkable(engine: Engine) -> None:
    """Refuse, before an enrolment code is redeemed, a record that no clinic patient's link could take
    (sessions of two patients, clinicians of its own): the code would be used up for nothing."""
    with Session(engine) as orm:
        row = orm.get(ClinicLinkRow, 1)
        patients = orm.scalars(
            select(Patient.identifier).join(TherapySession, TherapySession.patient_id == Patient.id).distinct().limit(2)
        ).all()
        if len(patients) > 1:
            raise InvalidRecordError(
                f"this record holds sessions of patients {patients[0]} and {patients[1]}: "
                "enrol a record of one patient's own (e.g. --db sqlite:///home.db)"
            )
        patient = row.patient_identifier if row is not None else (patients[0] if patients else None)
        _refuse_link(orm, patient, row.root_public_key if row is not None else None)


def _refuse_link(orm: Session, patient_identifier: str | None, root_public_key: str | None) -> None:
    """InvalidRecordError if this record cannot be the clinic's device for the patient under the root
    (None: not known yet, before the code is redeemed; then only what refuses any patient, any root)."""
    if patient_identifier is not None:
        other = orm.scalar(
            select(Patient.identifier)
            .join(TherapySession, TherapySession.patient_id == Patient.id)
            .where(~same_identifier(Patient.identifier, patient_identifier))
            .limit(1)
        )
        if other is not None:
            raise InvalidRecordError(
                f"this record holds sessions of patient {other}: enrol a record of patient "
                f"{patient_identifier}'s own (e.g. --db sqlite:///home.db)"
            )
    roots = select(ClinicianKey.public_key).where(ClinicianKey.trusted_by_key_id.is_(None))
    if root_public_key is not None:
        roots = roots.where(ClinicianKey.public_key != root_public_key)
    if orm.scalar(roots.limit(1)) is not None:
        raise InvalidRecordError(
            "this record has clinicians of its own: a home record takes its prescriptions from the clinic only; "
            "enrol a record of its own (e.g. --db sqlite:///home.db)"
        )
    row = orm.get(ClinicLinkRow, 1)
    if row is not None and patient_identifier is not None and row.patient_identifier != patient_identifier:
        raise InvalidRecordError(
            f"this record is linked to the clinic for patient {row.patient_identifier}, not {patient_identifier}"
        )


def clinic_link(engine: Engine) -> ClinicLink | None:
    with Session(engine) as orm:
        row = orm.get(ClinicLinkRow, 1)
        return _link_value(row, load_token(engine.url)) if row is not None else None


def _linked(orm: Session) -> ClinicLinkRow:
    row = orm.get(ClinicLinkRow, 1)
    if row is None:
        raise InvalidRecordError(
            "this record is not linked to a clinic: enrol it (exo-session enrol --server URL --code CODE)"
        )
    return row


def note_sync(engine: Engine, at: datetime, error: str | None = None, revoked: bool = False) -> None:
    """Note a sync attempt: a success (`error` None) is the last sync; `revoked`: the clinic refused the token."""
    with Session(engine) as orm:
        row = _linked(orm)
        row.last_attempt_at = at
        if error is None:
            row.last_sync_at, row.last_error = at, None
        else:
            row.last_error = error
        if revoked and row.revoked_at is None:
            row.revoked_at = at
        orm.commit()
