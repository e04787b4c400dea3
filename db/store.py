"""Writing and reading the record's people and prescriptions: patients, clinicians, protocol
versions, assignments, comfort reports. Every write is audited under its actor (db/audit.py).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from datetime import UTC, date, datetime, time
from typing import Any
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import selectinload

from db import spool
from db.audit import record_session
from db.engine import IDENTIFIER_LOCK_KEY, begin_writing, translate_database_error
from db.errors import DatabaseUnavailableError, InvalidRecordError, NotFoundError, RecordError, quoted
from db.identifiers import find_identified, refuse_taken_identifier
from db.models import (
    Assignment,
    Clinician,
    ComfortReport,
    Patient,
    ProtocolVersion,
    SampleChunk,
    TherapySession,
    new_global_id,
)
from db.pending import PendingWrites
from db.prescriptions import (
    Signer,
    content_sha256,
    key_problem,
    sign_assignment,
    sign_prescription_sequence,
    sign_protocol_version,
)
from db.samples import Columns, concatenate, decode_chunk
from db.schedule_rules import check_rule, schedule_in_words

IDENTIFIER = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
HANDS = ("left", "right")


def check_identifier(identifier: str, what: str = "patient ID") -> str:
    if not IDENTIFIER.fullmatch(identifier or ""):
        raise InvalidRecordError(
            f"{what} {quoted(identifier or '')}: use 1 to 64 letters, digits, '.', '_' or '-', starting with a "
            "letter or digit"
        )
    return identifier


def check_name(name: str) -> str:
    """A person's name, stripped: 1 to 200 characters, one at least that shows (not only zero-width
    spaces, joiners or bidi marks, which strip() keeps and a screen shows as nothing)."""
    name = (name or "").strip()
    if not 1 <= len(name) <= 200 or not any(ch.isprintable() and not ch.isspace() for ch in name):
        raise InvalidRecordError(f"name {quoted(name)}: give 1 to 200 characters, not only invisible ones")
    return name


def _check_details(name: str, birth_date: date | None, affected_hand: str | None) -> str:
    """A patient's name (stripped), after checking it, the hand and the birth date."""
    if affected_hand is not None and affected_hand not in HANDS:
        raise InvalidRecordError(f"hand {affected_hand!r}: choose left or right")
    if birth_date is not None and birth_date > date.today():
        raise InvalidRecordError(f"birth date {birth_date.isoformat()} is in the future")
    return check_name(name)


def add_patient(
    engine: Engine,
    identifier: str,
    name: str,
    birth_date: date | None = None,
    affected_hand: str | None = None,
    notes: str | None = None,
    actor: str | None = None,
) -> Patient:
    check_identifier(identifier)
    name = _check_details(name, birth_date, affected_hand)
    with record_session(engine, actor) as orm:
        begin_writing(orm.connection(), IDENTIFIER_LOCK_KEY)  # one writer between the look and the insert
        refuse_taken_identifier(orm, Patient, identifier)
        patient = Patient(
            identifier=identifier,
            name=name,
            birth_date=birth_date,
            affected_hand=affected_hand,
            notes=notes or None,
            created_at=datetime.now(UTC),
        )
        orm.add(patient)
        try:
            orm.commit()
        except IntegrityError:  # another program added it in between
            raise InvalidRecordError(f"patient {identifier} exists already") from None
        return patient


def get_patient(engine: Engine, identifier: str) -> Patient:
    with record_session(engine) as orm:
        patient = find_identified(orm, Patient, identifier)
    if patient is None:
        raise NotFoundError(f"patient {identifier}: no such patient (see `exo-session patient list`)")
    return patient


def update_patient(
    engine: Engine,
    identifier: str,
    name: str,
    birth_date: date | None = None,
    affected_hand: str | None = None,
    notes: str | None = None,
    actor: str | None = None,
) -> Patient:
    """Change a patient's details (the identifier stays: sessions and exports refer to it)."""
    name = _check_details(name, birth_date, affected_hand)
    with record_session(engine, actor) as orm:
        patient = find_identified(orm, Patient, identifier)
        if patient is None:
            raise NotFoundError(f"patient {identifier}: no such patient")
        patient.name, patient.birth_date, patient.affected_hand = name, birth_date, affected_hand
        patient.notes = notes or None
        orm.commit()
        return patient


def list_patients(engine: Engine) -> list[Patient]:
    with record_session(engine) as orm:
        return list(orm.scalars(select(Patient).order_by(Patient.identifier)))


def list_clinicians(engine: Engine) -> list[Clinician]:
    with record_session(engine) as orm:
        return list(orm.scalars(select(Clinician).order_by(Clinician.identifier)))


def get_clinician(engine: Engine, identifier: str) -> Clinician:
    with record_session(engine) as orm:
        clinician = find_identified(orm, Clinician, identifier)
    if clinician is None:
        raise NotFoundError(f"clinician {identifier}: no such clinician")
    return clinician


def store_protocol_version(
    engine: Engine,
    name: str,
    version: int,
    content: Mapping[str, Any],
    *,
    signer: Signer,
) -> ProtocolVersion:
    """Store a validated protocol (e.g. `json.loads(protocol.model_dump_json())`) as an immutable
    version, signed by `signer` (a stored version keeps its first signature).

    The same name, version and content again returns the existing row; the same name and
    version with other content is refused: an edit must carry a new version number. A get or
    insert: when another program stores the same content between our look and our insert (two
    sessions of a new protocol starting at once), its row is the one returned.
    """
    if not isinstance(version, int) or version < 1:
        raise InvalidRecordError(f"protocol {name}: version {version!r} must be a whole number from 1")
    digest = content_sha256(name, version, content)
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        existing = _stored_version(orm, name, version, digest)
        if existing is not None:
            return existing
        row = _signed_version(name, version, content, digest, signer)
        orm.add(row)
        try:
            orm.commit()
        except IntegrityError:  # stored by another program in between: theirs, or a clash, as above
            orm.rollback()
            existing = _stored_version(orm, name, version, digest)
            if existing is None:
                raise
            return existing
        return row


def _stored_version(orm, name: str, version: int, digest: str) -> ProtocolVersion | None:
    """The row of this name and version, None if there is none; InvalidRecordError if it holds other content.

    One query: the digest covers the name and version, so no other row can hold this content
    (two queries would race with a program storing it between them).
    """
    stored = orm.scalar(select(ProtocolVersion).where(ProtocolVersion.name == name, ProtocolVersion.version == version))
    if stored is not None and stored.content_sha256 != digest:
        raise InvalidRecordError(
            f"protocol {name} version {version} is stored already with other content: give the edit a new version"
        )
    return stored


def protocol_versions(engine: Engine, name: str | None = None) -> list[ProtocolVersion]:
    with record_session(engine) as orm:
        query = select(ProtocolVersion).order_by(ProtocolVersion.name, ProtocolVersion.version)
        if name is not None:
            query = query.where(ProtocolVersion.name == name)
        return list(orm.scalars(query))


def check_timezone(name: str) -> ZoneInfo:
    try:
        return ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError, OSError):  # OSError: a name too long to be a file's
        raise InvalidRecordError(
            f"time zone {quoted(name)}: not an IANA zone name such as Europe/Paris or UTC"
        ) from None


def assign_protocol(
    engine: Engine,
    patient_identifier: str,
    protocol_version_id: int,
    rrule: str,
    starts_at: datetime,
    ends_at: datetime | None = None,
    timezone_name: str = "UTC",
    *,
    signer: Signer,
) -> Assignment:
    """Prescribe a protocol version on an RFC 5545 RRULE (e.g. "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0"),
    signed by `signer`, its prescriber.

    The rule is expanded in `timezone_name` from `starts_at` (the DTSTART), so "9:00" stays
    9:00 local time across daylight-saving changes. The same prescription again while one is
    in force is refused: the patient would be asked for every session twice.
    """
    patient = get_patient(engine, patient_identifier)
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        row = _new_assignment(orm, patient, protocol_version_id, rrule, starts_at, ends_at, timezone_name, signer)
        sign_prescription_sequence(orm, patient.id, signer)
        orm.commit()
        return row


def prescribe_protocol(
    engine: Engine,
    patient_identifier: str,
    name: str,
    version: int,
    content: Mapping[str, Any],
    rrule: str,
    starts_at: datetime,
    ends_at: datetime | None = None,
    timezone_name: str = "UTC",
    *,
    signer: Signer,
) -> Assignment:
    """Store a validated protocol's version (if new) and assign it, as `assign_protocol` does, in one
    transaction: an assignment the record refuses leaves no protocol version behind either."""
    patient = get_patient(engine, patient_identifier)
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        stored = _version_row(orm, name, version, content, signer)
        row = _new_assignment(orm, patient, stored.id, rrule, starts_at, ends_at, timezone_name, signer)
        sign_prescription_sequence(orm, patient.id, signer)
        orm.commit()
        return row


def _version_row(orm, name: str, version: int, content: Mapping[str, Any], signer: Signer) -> ProtocolVersion:
    """The stored row of this protocol version, added to `orm` and flushed if new (not committed)."""
    digest = content_sha256(name, version, content)
    existing = orm.scalar(select(ProtocolVersion).where(ProtocolVersion.content_sha256 == digest))
    if existing is not None:
        return existing
    if orm.scalar(select(ProtocolVersion.id).where(ProtocolVersion.name == name, ProtocolVersion.version == version)):
        raise InvalidRecordError(
            f"protocol {name} version {version} is stored already with other content: give the edit a new version"
        )
    row = _signed_version(name, version, content, digest, signer)
    orm.add(row)
    orm.flush()
    return row


def _signed_version(
    name: str, version: int, content: Mapping[str, Any], digest: str, signer: Signer
) -> ProtocolVersion:
    """A new protocol version row (a plain-JSON copy of `content`), signed by `signer`."""
    row = ProtocolVersion(
        name=name,
        version=version,
        content=json.loads(json.dumps(content)),
        content_sha256=digest,
        created_at=datetime.now(UTC),
    )
    sign_protocol_version(row, signer)
    return row


def end_assignment(
    engine: Engine, assignment_id: int, first_day_without: date, *, signer: Signer, now: datetime | None = None
) -> Assignment:
    """End a prescription: no session is due from `first_day_without` (a day in its zone) on.

    The row stays, its end set (an audited update), so what was due before stays in the record
    as it was: the end is never before now (ending today keeps today's earlier sessions) nor
    before the prescription's start (ending one not begun withdraws it).
    """
    now = now or datetime.now(UTC)
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        row = _assignment(orm, assignment_id)
        zone = ZoneInfo(row.timezone)
        today = now.astimezone(zone).date()
        if first_day_without < today:
            raise InvalidRecordError(
                f"end of assignment {assignment_id}: {first_day_without.isoformat()} is in the "
                f"past; allowed: today, {today.isoformat()}, or later"
            )
        ends_at = max(datetime.combine(first_day_without, time(0), tzinfo=zone), now, row.starts_at)
        _refuse_ended(row, ends_at)
        row.ends_at = ends_at.astimezone(UTC)
        sign_assignment(orm, row, signer)
        sign_prescription_sequence(orm, row.patient_id, signer)
        orm.commit()
        return row


def change_assignment(
    engine: Engine,
    assignment_id: int,
    protocol_version_id: int,
    rrule: str,
    starts_at: datetime,
    ends_at: datetime | None = None,
    timezone_name: str = "UTC",
    *,
    signer: Signer,
    now: datetime | None = None,
) -> Assignment:
    """Change a prescription from `starts_at` on: the old one ends there and the new one starts
    there, in one audited write. Both rows stay; a change never reaches back before now."""
    now = now or datetime.now(UTC)
    if starts_at < now:
        raise InvalidRecordError(
            f"change of assignment {assignment_id}: it would start {starts_at.isoformat()}, "
            "before now; allowed: from now on (what was due until now stays as it was)"
        )
    with record_session(engine, signer.clinician) as orm:
        check_signer(orm, signer)
        old = _assignment(orm, assignment_id)
        _refuse_ended(old, starts_at)
        old.ends_at = max(starts_at, old.starts_at).astimezone(UTC)
        sign_assignment(orm, old, signer)
        row = _new_assignment(orm, old.patient, protocol_version_id, rrule, starts_at, ends_at, timezone_name, signer)
        sign_prescription_sequence(orm, old.patient_id, signer)
        orm.commit()
        return row


def check_signer(orm, signer: Signer) -> None:
    """Refuse to sign with a key the record does not trust: the patient's app would refuse what it signs."""
    problem = key_problem(orm, signer.key_id)
    if problem is not None:
        raise InvalidRecordError(f"clinician {signer.clinician} cannot sign prescriptions in this record: {problem}")


def _assignment(orm, assignment_id: int) -> Assignment:
    row = orm.get(Assignment, assignment_id)
    if row is None:
        raise NotFoundError(f"assignment {assignment_id}: no such assignment")
    return row


def _refuse_ended(row: Assignment, ends_at: datetime) -> None:
    """Refuse to move an end later: an ended prescription is history (assign a new one instead)."""
    if row.ends_at is not None and row.ends_at <= ends_at:
        ended = row.ends_at.astimezone(ZoneInfo(row.timezone))
        raise InvalidRecordError(
            f"assignment {row.id} ends already on {ended:%Y-%m-%d %H:%M} ({row.timezone}); "
            "allowed: an earlier end, or a new assignment"
        )


def _new_assignment(
    orm,
    patient: Patient,
    protocol_version_id: int,
    rrule: str,
    starts_at: datetime,
    ends_at: datetime | None,
    timezone_name: str,
    signer: Signer,
) -> Assignment:
    """A checked assignment row prescribed and signed by `signer`, added to `orm` (not committed)."""
    check_timezone(timezone_name)
    if ends_at is not None and ends_at <= starts_at:
        raise InvalidRecordError(f"assignment end {ends_at.isoformat()} is not after its start {starts_at.isoformat()}")
    check_rule(rrule, starts_at, ends_at, timezone_name)
    version = orm.get(ProtocolVersion, protocol_version_id)
    if version is None:
        raise NotFoundError(f"protocol version {protocol_version_id}: no such protocol version")
    clinician_id = orm.scalar(select(Clinician.id).where(Clinician.identifier == signer.clinician))
    for same in orm.scalars(
        select(Assignment).where(
            Assignment.patient_id == patient.id,
            Assignment.protocol_version_id == protocol_version_id,
            Assignment.timezone == timezone_name,
        )
    ):
        if _rule_text(same.rrule) == _rule_text(rrule) and _overlap(same, starts_at, ends_at):
            words = schedule_in_words(same.rrule, same.starts_at, same.ends_at, same.timezone)
            raise InvalidRecordError(
                f"patient {patient.identifier} has this prescription already: assignment "
                f"{same.id}, {version.name} v{version.version} {words}; end or change that one "
                "instead"
            )
    row = Assignment(
        global_id=new_global_id(),
        patient_id=patient.id,
        protocol_version_id=protocol_version_id,
        clinician_id=clinician_id,
        rrule=rrule,
        timezone=timezone_name,
        starts_at=starts_at,
        ends_at=ends_at,
        created_at=datetime.now(UTC),
    )
    orm.add(row)
    sign_assignment(orm, row, signer)
    return row


def _rule_text(rule: str) -> str:
    return rule.strip().upper().removeprefix("RRULE:")


def _overlap(row: Assignment, starts_at: datetime, ends_at: datetime | None) -> bool:
    """Whether the assignment is in force at some time in [starts_at, ends_at)."""
    row_end = row.ends_at
    if row_end is not None and (row_end <= row.starts_at or row_end <= starts_at):
        return False
    return ends_at is None or row.starts_at < ends_at


def record_comfort(
    engine: Engine,
    session_id: int,
    pain: int,
    note: str | None = None,
    reported_at: datetime | None = None,
    actor: str | None = None,
) -> bool:
    """The patient's pain after a session, 0 (none) to 10 (worst imaginable), and an optional note.

    A record that cannot take it now (busy past the lock's wait, full, read-only) gets it kept
    in a spool file, stored at the next open (db/spool.py): the patient said it once. True when
    it is in the record now, False when it is kept for the next open; a RecordError when neither.
    """
    if isinstance(pain, bool) or not isinstance(pain, int) or not 0 <= pain <= 10:
        raise InvalidRecordError(f"pain {pain!r}: give a whole number from 0 (no pain) to 10 (worst pain)")
    with record_session(engine, actor) as orm:
        session = orm.get(TherapySession, session_id)
        if session is None:
            raise NotFoundError(f"session {session_id}: no such session")
        if orm.scalar(select(ComfortReport.id).where(ComfortReport.session_id == session_id)) is not None:
            raise InvalidRecordError(f"session {session_id} has a comfort report already")
        row = ComfortReport(
            session_id=session_id, pain=pain, note=note or None, reported_at=reported_at or datetime.now(UTC)
        )
        orm.add(row)
        try:
            orm.commit()
        except DBAPIError as error:
            orm.rollback()
            _keep_comfort(engine, session, row, actor, translate_database_error(engine, error))
            return False
        return True


def _keep_comfort(
    engine: Engine, session: TherapySession, row: ComfortReport, actor: str | None, error: RecordError
) -> None:
    """Keep a comfort report the record could not take in a spool file; `error` if it cannot be kept either."""
    if not isinstance(error, DatabaseUnavailableError):
        raise error
    comfort = {"pain": row.pain, "note": row.note, "reported_at": row.reported_at}
    try:
        spool.write_spool(engine, PendingWrites(session.id, session.started_at, actor, comfort=comfort), "comfort")
    except OSError:
        raise error from None


def patient_sessions(
    engine: Engine,
    identifier: str,
    start: datetime | None = None,
    end: datetime | None = None,
) -> list[TherapySession]:
    """The patient's sessions started in [start, end), oldest first, comfort reports loaded."""
    patient = get_patient(engine, identifier)
    query = (
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id)
        .options(selectinload(TherapySession.comfort), selectinload(TherapySession.protocol_version))
        .order_by(TherapySession.started_at, TherapySession.id)
    )
    if start is not None:
        query = query.where(TherapySession.started_at >= start)
    if end is not None:
        query = query.where(TherapySession.started_at < end)
    with record_session(engine) as orm:
        return list(orm.scalars(query))


def session_samples(engine: Engine, session_id: int) -> Columns:
    """All samples of a session, decoded: one float64 array per channel (see db/samples.py)."""
    with engine.connect() as connection:
        rows = connection.execute(
            select(SampleChunk.data, SampleChunk.channels, SampleChunk.sample_count, SampleChunk.t_start_s)
            .where(SampleChunk.session_id == session_id)
            .order_by(SampleChunk.seq)
        ).all()
    return concatenate([decode_chunk(*row) for row in rows])


def patient_assignments(engine: Engine, identifier: str) -> list[Assignment]:
    """The patient's assignments, oldest first, with their protocol versions loaded."""
    patient = get_patient(engine, identifier)
    with record_session(engine) as orm:
        return list(
            orm.scalars(
                select(Assignment)
                .where(Assignment.patient_id == patient.id)
                .options(selectinload(Assignment.protocol_version))
                .order_by(Assignment.id)
            )
        )
