"""What the patient app reads from the record: today's schedule, the last session, this week's
adherence, the next session to run, and the history. Read-only, except `seed_demo`.

Days and times are the patient's local ones: the time zone of their newest assignment (the
schedule is expanded in it), UTC when they have none. `now` is injected so tests and
snapshots see a fixed day.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from zoneinfo import ZoneInfo

from protocols import Protocol, ProtocolError, validate_protocol

DEMO_PATIENT = "demo-001"
DEMO_SESSIONS = 12
#: What the app does first on a record with no patient to open (first_start).
ENROL, FETCH = "enrol", "fetch"


@dataclass(frozen=True)
class TodayItem:
    local_time: str  # "14:00"
    state: str  # due | overdue | done
    protocol: str  # "tendon-glide-standard v1"


@dataclass(frozen=True)
class LastSession:
    local_start: str  # "Mon 11 Jan 14:05"
    status: str
    minutes: float
    poses_reached: int | None
    poses_total: int | None
    pain: int | None


@dataclass(frozen=True)
class NextSession:
    protocol: Protocol | None
    scheduled_at: datetime | None  # the occurrence it fulfils (UTC), None for an extra session
    problem: str | None = None  # why it cannot start (one plain line)


@dataclass(frozen=True)
class SyncState:
    """The home record's sync with its clinic, as its link says (db.sync)."""

    last_sync_local: str | None  # "today at 09:12", "yesterday at 19:40", "on Mon 5 Jan at 09:12"; None: never
    failed: bool  # the last try did not get through (it is tried again later)
    revoked: bool  # the clinic no longer accepts this device
    refused: bool = False  # the clinic was reached and refused a session or the prescriptions


@dataclass(frozen=True)
class HomeData:
    patient_name: str
    local_hour: int
    today: list[TodayItem]
    last: LastSession | None
    week_done: int
    week_missed: int
    week_to_come: int
    next: NextSession
    sync: SyncState | None = None  # None: the record has no clinic (a demo, or the clinic's own)


@dataclass(frozen=True)
class HistoryRow:
    local_start: str
    status: str
    minutes: float | None
    flexion_max_deg: dict[str, float | None]
    pain: int | None


def local_day_bounds(day: date, zone: ZoneInfo) -> tuple[datetime, datetime]:
    start = datetime.combine(day, time(0), tzinfo=zone)
    return start.astimezone(UTC), (start + timedelta(days=1)).astimezone(UTC)


def _protocol_of(version) -> tuple[Protocol | None, str | None]:
    try:
        return validate_protocol(version.content, f"{version.name} v{version.version}"), None
    except ProtocolError:
        return None, (
            f"The prescription {version.name} v{version.version} cannot be run by this "
            "version of the program. Please call your therapist."
        )


def home_data(engine, patient_id: str, now: datetime) -> HomeData:
    from db import get_patient, patient_assignments, patient_sessions
    from db.schedule import DONE, occurrences, patient_zone

    patient = get_patient(engine, patient_id)
    assignments = patient_assignments(engine, patient_id)
    zone = patient_zone(engine, patient_id)
    today_local = now.astimezone(zone).date()
    day_start, day_end = local_day_bounds(today_local, zone)
    monday = today_local - timedelta(days=today_local.weekday())
    week_start, _ = local_day_bounds(monday, zone)
    _, week_end = local_day_bounds(monday + timedelta(days=6), zone)
    by_id = {a.id: a for a in assignments}
    today = occurrences(engine, patient_id, day_start, day_end, now)
    week = occurrences(engine, patient_id, week_start, week_end, now)
    items = [
        TodayItem(o.due_at.astimezone(zone).strftime("%H:%M"), o.state, _version_label(by_id[o.assignment_id]))
        for o in today
    ]
    sessions = [s for s in patient_sessions(engine, patient_id) if s.status is not None]
    last = _last_session(engine, sessions[-1], zone) if sessions else None
    pending = [o for o in today if o.state != DONE]
    from db.schedule import DUE, OVERDUE

    counts = {state: sum(o.state == state for o in week) for state in (DONE, OVERDUE, DUE)}
    return HomeData(
        patient.name,
        now.astimezone(zone).hour,
        items,
        last,
        counts[DONE],
        counts[OVERDUE],
        counts[DUE],
        _next_session(assignments, pending, now),
        sync_state(engine, now, zone),
    )


def sync_state(engine, now: datetime, zone: ZoneInfo) -> SyncState | None:
    """What the record's clinic link (db.sync's row) says of the last sync; None without one."""
    from sqlalchemy.orm import Session

    from db.models import SYNC_UNREACHABLE, ClinicLink

    with Session(engine) as orm:
        link = orm.get(ClinicLink, 1)
    if link is None:
        return None
    synced = None
    if link.last_sync_at is not None:
        local, today = link.last_sync_at.astimezone(zone), now.astimezone(zone).date()
        days = (today - local.date()).days
        on = "today" if days == 0 else "yesterday" if days == 1 else f"on {local:%a} {local.day} {local:%b}"
        synced = f"{on} at {local:%H:%M}"
    failed = link.last_error is not None
    refused = failed and not link.revoked_at and not link.last_error.startswith(SYNC_UNREACHABLE)
    return SyncState(synced, failed, link.revoked_at is not None, refused)


def _version_label(assignment) -> str:
    version = assignment.protocol_version
    return f"{version.name} v{version.version}"


def _next_session(assignments, pending, now: datetime) -> NextSession:
    by_id = {a.id: a for a in assignments}
    if pending:
        assignment = by_id[pending[0].assignment_id]
        protocol, problem = _protocol_of(assignment.protocol_version)
        return NextSession(protocol, pending[0].due_at, problem)
    in_force = [a for a in assignments if a.starts_at <= now and (a.ends_at is None or a.ends_at > now)]
    if not in_force:
        return NextSession(None, None, "No exercise is prescribed for you yet. Please call your therapist.")
    protocol, problem = _protocol_of(in_force[-1].protocol_version)
    return NextSession(protocol, None, problem)


def _last_session(engine, session, zone: ZoneInfo) -> LastSession:
    from sqlalchemy import case, func, select

    from db.models import StepResult

    with engine.connect() as connection:
        reached, total = connection.execute(
            select(func.sum(case((StepResult.reached, 1), else_=0)), func.count(StepResult.id)).where(
                StepResult.session_id == session.id
            )
        ).one()
    # The session's own length (its samples' time, as the history shows it); the wall clock's span
    # only for a session without one (swept before its summary was written).
    seconds = session.recorded_s
    if seconds is None:
        seconds = ((session.ended_at or session.started_at) - session.started_at).total_seconds()
    minutes = seconds / 60.0
    return LastSession(
        session.started_at.astimezone(zone).strftime("%a %d %b %H:%M"),
        session.status,
        minutes,
        int(reached) if total else None,
        int(total) if total else None,
        session.comfort.pain if session.comfort else None,
    )


def history_rows(engine, patient_id: str, now: datetime) -> tuple[list[HistoryRow], list]:
    """Past sessions as rows, newest first, and their progress figures (db.progress), oldest first."""
    from db.progress import patient_progress
    from db.schedule import patient_zone

    zone = patient_zone(engine, patient_id)
    far_past = datetime(1970, 1, 1, tzinfo=UTC)
    progress = patient_progress(engine, patient_id, far_past, now + timedelta(days=1), now=now, adherence=False)
    rows = [
        HistoryRow(
            s.started_at.astimezone(zone).strftime("%a %d %b %H:%M"),
            s.status or "recording",
            None if s.recorded_s is None else s.recorded_s / 60.0,
            s.flexion_max_deg,
            s.pain,
        )
        for s in reversed(progress.sessions)
    ]
    return rows, progress.sessions


def _linked_patient(engine) -> str | None:
    """The patient of the record's clinic link (read from the model, loaded already), None without one."""
    from sqlalchemy import select

    from db.models import ClinicLink

    with engine.connect() as connection:
        return connection.scalar(select(ClinicLink.patient_identifier))


def first_start(engine, wanted: str | None, demo: bool) -> str | None:
    """What a record with no patient to open needs first: ENROL (a fresh install: no patient, no
    clinician, no clinic link, none asked for, no --demo), FETCH (linked, but its patient's first
    sync failed: only the fetch is left), or None (open a patient as resolve_patient says: a
    clinic's new record, with clinicians and no patient yet, is told to add one)."""
    from sqlalchemy import exists, select

    from db.identifiers import identifiers_match, same_identifier
    from db.models import ClinicianKey, Patient

    if demo:
        return None
    linked = _linked_patient(engine)
    with engine.connect() as connection:
        if linked is not None:
            if wanted and not identifiers_match(wanted, linked):
                return None  # as asked: the record says whether it has them
            present = connection.scalar(select(exists().where(same_identifier(Patient.identifier, linked))))
            return None if present else FETCH
        if wanted:
            return None
        someone = select(exists().where(Patient.id.is_not(None))).union_all(
            select(exists().where(ClinicianKey.id.is_not(None)))
        )
        return None if any(connection.scalars(someone)) else ENROL


def resolve_patient(engine, wanted: str | None, demo: bool) -> str:
    """The patient to open: the one asked for, else (with --demo) the demo patient, else the clinic
    link's, else the only one."""
    from db import list_patients
    from db.errors import InvalidRecordError

    if wanted:
        return wanted
    patients = list_patients(engine)
    if demo:
        return DEMO_PATIENT
    linked = _linked_patient(engine)
    if linked is not None:
        return linked
    if len(patients) == 1:
        return patients[0].identifier
    if not patients:
        raise InvalidRecordError("no patient in the record: add one (`exo-session patient add`), or start with --demo")
    raise InvalidRecordError(
        f"{len(patients)} patients in the record: choose one with --patient ID "
        f"({', '.join(p.identifier for p in patients[:5])}{', ...' if len(patients) > 5 else ''})"
    )


def seed_demo(engine, patient_id: str, now: datetime) -> bool:
    """Demo data for `patient_id` unless they exist already: four days of history up to today.

    A demo record made before prescriptions were signed gets its demo clinician now, who signs them.
    """
    from db import list_patients
    from db.accounts import is_set_up
    from db.identifiers import identifiers_match

    patients = list_patients(engine)
    if any(identifiers_match(p.identifier, patient_id) for p in patients):
        if not is_set_up(engine) and all(identifiers_match(p.identifier, patient_id) for p in patients):
            from db.demo import demo_signer

            demo_signer(engine, patient_id)
        return False
    from db.demo import DEMO_TIMEZONE, generate_demo  # scipy: only when there is demo data to make

    zone = ZoneInfo(DEMO_TIMEZONE)
    first_day = now.astimezone(zone).date() - timedelta(days=DEMO_SESSIONS // 3)
    generate_demo(
        engine,
        DEMO_SESSIONS,
        seed=0,
        patient_identifier=patient_id,
        start=datetime.combine(first_day, time(0), tzinfo=zone),
    )
    return True
