"""The caseload: two patients whose stops, pain, misses, syncs and range of motion differ, each
row with only its own patient's facts; the review that resets "since the last review"; adherence
as db/schedule.py counts it."""

from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import select, update

from db.audit import record_session
from db.caseload import caseload, mark_reviewed
from db.errors import NotFoundError
from db.models import AuditEntry, Device, PatientReview, TherapySession
from db.recorder import SessionRecorder
from db.schedule import occurrences, weekly_adherence
from db.store import add_patient, assign_protocol, get_patient, record_comfort
from protocols.records import SafetyAction, SafetyEvent, SessionStatus
from tests.db.helpers import patient_and_protocol

BERLIN = ZoneInfo("Europe/Berlin")
MONDAY = datetime(2026, 3, 23, tzinfo=BERLIN)
#: Thursday noon: Monday to Wednesday are over, Thursday's 9:00 is past but its day is not.
NOW = (MONDAY + timedelta(days=3, hours=12)).astimezone(UTC)
RULE = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"


def _at(day: int, hour: int) -> datetime:
    return (MONDAY + timedelta(days=day, hours=hour)).astimezone(UTC)


def _session(engine, patient, protocol_id, started_at, status=SessionStatus.COMPLETED, events=(), pain=None, pip=None):
    recorder = SessionRecorder.open(engine, patient, protocol_id, started_at=started_at)
    for event in events:
        recorder.event(event)
    session_id = recorder.finish(status)
    with engine.begin() as connection:  # ended ten minutes in, its summary as a rig would leave it
        connection.execute(
            update(TherapySession)
            .where(TherapySession.id == session_id)
            .values(ended_at=started_at + timedelta(minutes=10), pip_flexion_max_deg=pip)
        )
    if pain is not None:
        record_comfort(engine, session_id, pain, reported_at=started_at + timedelta(minutes=11))
    return session_id


def _two_patients(engine, signer):
    """Ann: every session done but a tripped one on Tuesday evening, pain rising, PIP flexion down
    by 10°, no device. Ben: only Monday morning done (a warning in it, not a stop), a device silent
    for four days."""
    protocol_id = patient_and_protocol(engine, signer, "p-1")
    add_patient(engine, "p-2", "Ben Example")
    for patient in ("p-1", "p-2"):
        assign_protocol(
            engine, patient, protocol_id, RULE, MONDAY.astimezone(UTC), timezone_name="Europe/Berlin", signer=signer
        )
    trip = SafetyEvent(40.0, "hard_limit", SafetyAction.RELEASE, "The finger bent too far.")
    ann = [
        (_at(0, 9), SessionStatus.COMPLETED, (), 2, 90.0),
        (_at(0, 18), SessionStatus.COMPLETED, (), 2, 90.0),
        (_at(1, 9), SessionStatus.COMPLETED, (), 2, 90.0),
        (_at(1, 18), SessionStatus.TRIPPED, (trip,), None, None),
        (_at(2, 9), SessionStatus.COMPLETED, (), 5, 80.0),
        (_at(2, 18), SessionStatus.COMPLETED, (), 6, 80.0),
        (_at(3, 9), SessionStatus.COMPLETED, (), 6, 80.0),
    ]
    for started_at, status, events, pain, pip in ann:
        _session(engine, "p-1", protocol_id, started_at, status, events, pain, pip)
    warning = SafetyEvent(12.0, "deadline_overrun", SafetyAction.WARN, "A tick was late.")
    _session(engine, "p-2", protocol_id, _at(0, 9) + timedelta(minutes=20), events=(warning,), pain=3, pip=70.0)
    with record_session(engine) as orm:
        orm.add(
            Device(
                patient_id=get_patient(engine, "p-2").id,
                label="Ben's laptop",
                token_sha256="b" * 64,
                enrolled_at=NOW - timedelta(days=5),
                last_push_at=NOW - timedelta(days=4, hours=1),
            )
        )
        orm.commit()
    return protocol_id


def test_each_row_has_its_own_patients_stops_pain_misses_sync_and_range_of_motion(engine, signer):
    _two_patients(engine, signer)
    ann, ben = caseload(engine, NOW)
    assert (ann.identifier, ben.identifier) == ("p-1", "p-2")  # Ann has more flags
    assert ann.flags == ("1 safety stop since the last review", "pain rising", "range of motion worse")
    assert [(s.reason, s.action) for s in ann.stops] == [("hard_limit", "release")]
    assert ann.stops[0].at == _at(1, 18) + timedelta(seconds=40)
    assert (ann.pain, ann.pain_means) == ("rising", (2.0, 17 / 3))
    assert ann.rom == "worse" and ann.rom_change_deg == {"pip": -10.0}
    assert (ann.week_done, ann.week_decided, ann.missed_this_week, ann.missed_since_start) == (6, 7, 1, 1)
    assert (ann.last_session_at, ann.last_session_status) == (_at(3, 9), "completed")
    assert (ann.enrolled, ann.last_sync_at) == (False, None)

    assert ben.flags == ("5 missed this week", "no sync for 4 days")
    assert ben.stops == ()  # Ann's trip is hers alone, and Ben's warning stopped nothing
    assert (ben.pain, ben.pain_means, ben.rom) == ("none", None, "none")  # one session: no trend yet
    assert (ben.week_done, ben.week_decided, ben.missed_this_week, ben.missed_since_start) == (1, 6, 5, 5)
    assert ben.adherence == 1 / 6 and ben.prescribed_since == MONDAY.date()
    assert (ben.enrolled, ben.last_sync_at) == (True, NOW - timedelta(days=4, hours=1))


def test_adherence_and_misses_are_the_schedules_own(engine, signer):
    _two_patients(engine, signer)
    for row in caseload(engine, NOW):
        items = occurrences(engine, row.identifier, MONDAY.astimezone(UTC), _at(7, 0), NOW)
        (week,) = weekly_adherence(items)
        assert (row.week_done, row.missed_this_week) == (week.done, week.overdue)
        assert row.adherence == week.ratio


def test_a_review_clears_the_stops_before_it_and_a_session_synced_after_it_counts_however_old(engine, signer):
    protocol_id = _two_patients(engine, signer)
    reviewed = NOW - timedelta(hours=1)
    assert mark_reviewed(engine, signer, "p-1", reviewed) == reviewed
    ann = next(r for r in caseload(engine, NOW) if r.identifier == "p-1")
    assert ann.stops == () and ann.reviewed_at == reviewed
    assert "pain rising" in ann.flags and not any("safety stop" in f for f in ann.flags)

    # Monday's session from the home device arrives after the review: nobody has seen its stop.
    stop = SafetyEvent(5.0, "user_stop", SafetyAction.HOLD, "You pressed STOP.")
    late = _session(engine, "p-1", protocol_id, _at(0, 12), SessionStatus.STOPPED, (stop,))
    with engine.begin() as connection:
        connection.execute(update(TherapySession).where(TherapySession.id == late).values(received_at=NOW))
    ann, ben = (next(r for r in caseload(engine, NOW) if r.identifier == p) for p in ("p-1", "p-2"))
    assert [(s.reason, s.at) for s in ann.stops] == [("user_stop", NOW)]
    assert ann.flags[0] == "1 safety stop since the last review"
    assert ben.stops == () and ben.reviewed_at is None

    with record_session(engine) as orm:
        (review,) = orm.scalars(select(PatientReview)).all()
        audit = orm.execute(
            select(AuditEntry.actor, AuditEntry.table_name, AuditEntry.action, AuditEntry.changes).where(
                AuditEntry.action == "reviewed"
            )
        ).all()
    assert review.reviewed_at == reviewed
    assert audit == [(signer.clinician, "patients", "reviewed", {"reviewed_at": reviewed.isoformat()})]


def test_a_trip_recorded_without_its_event_is_still_a_stop(engine, signer):
    protocol_id = _two_patients(engine, signer)
    _session(engine, "p-2", protocol_id, _at(3, 9), SessionStatus.TRIPPED)
    ben = next(r for r in caseload(engine, NOW) if r.identifier == "p-2")
    assert [(s.reason, s.at) for s in ben.stops] == [("tripped", _at(3, 9) + timedelta(minutes=10))]
    assert ben.flags[0] == "1 safety stop since the last review"
    assert ben.last_session_status == "tripped"


def test_a_patient_with_nothing_yet_has_an_empty_row_and_no_flags(engine, signer):
    patient_and_protocol(engine, signer, "p-9")
    (row,) = caseload(engine, NOW)
    assert row.flags == () and row.last_session_at is None and row.adherence is None
    assert (row.pain, row.rom, row.enrolled, row.prescribed_since) == ("none", "none", False, None)


def test_marking_an_unknown_patient_reviewed_is_one_line_and_writes_nothing(engine, signer):
    with pytest.raises(NotFoundError, match="patient p-404: no such patient"):
        mark_reviewed(engine, signer, "p-404", NOW)
    with record_session(engine) as orm:
        assert orm.scalars(select(PatientReview)).all() == []


def test_the_caseload_reads_each_table_once_however_many_patients(engine, signer):
    """The same statements for 12 patients as for 2: none is per patient (a clinic has hundreds)."""
    from sqlalchemy import event

    protocol_id = _two_patients(engine, signer)

    def statements() -> int:
        seen: list[str] = []
        listener = lambda *args: seen.append(args[2])  # noqa: E731 (conn, cursor, statement, ...)
        event.listen(engine, "before_cursor_execute", listener)
        try:
            caseload(engine, NOW)
        finally:
            event.remove(engine, "before_cursor_execute", listener)
        return len(seen)

    two = statements()
    for n in range(3, 13):
        add_patient(engine, f"p-{n}", f"Patient {n}")
        assign_protocol(
            engine, f"p-{n}", protocol_id, RULE, MONDAY.astimezone(UTC), timezone_name="Europe/Berlin", signer=signer
        )
        _session(engine, f"p-{n}", protocol_id, _at(0, 9), pain=n % 10, pip=80.0)
    assert len(caseload(engine, NOW)) == 12 and statements() == two
