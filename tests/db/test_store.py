"""Patients, protocol versions, assignments, comfort, and the audit log of every change."""

from datetime import UTC, date, datetime
from zoneinfo import ZoneInfo

import pytest
from sqlalchemy import select

from db.audit import record_session
from db.errors import InvalidRecordError, NotFoundError
from db.models import AuditEntry, ProtocolVersion
from db.recorder import SessionRecorder
from db.store import (
    add_patient,
    assign_protocol,
    change_assignment,
    end_assignment,
    get_patient,
    list_patients,
    patient_assignments,
    record_comfort,
    store_protocol_version,
)
from protocols.records import SessionStatus
from tests.db.conftest import ADMIN
from tests.db.helpers import PROTOCOL, patient_and_protocol


def _audit(engine):
    with record_session(engine) as orm:
        return [
            (a.actor, a.table_name, a.action, a.changes)
            for a in orm.scalars(select(AuditEntry).order_by(AuditEntry.id))
        ]


def test_patients_are_kept_with_their_details(engine):
    add_patient(engine, "p-2", "Ben Example", date(1950, 2, 3), "right", "after repair")
    add_patient(engine, "p-1", "Ann Example")
    assert [p.identifier for p in list_patients(engine)] == ["p-1", "p-2"]
    ben = get_patient(engine, "p-2")
    assert (ben.birth_date, ben.affected_hand, ben.notes) == (date(1950, 2, 3), "right", "after repair")
    assert ben.created_at.tzinfo == UTC


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"identifier": "has space"}, "patient ID"),
        ({"identifier": ""}, "patient ID"),
        ({"name": "  "}, "name"),
        ({"affected_hand": "both"}, "hand"),
        ({"birth_date": date(2999, 1, 1)}, "future"),
    ],
)
def test_bad_patient_details_are_refused(engine, kwargs, message):
    with pytest.raises(InvalidRecordError, match=message):
        add_patient(engine, **({"identifier": "p-1", "name": "Ann"} | kwargs))
    assert list_patients(engine) == []


def test_a_patient_id_is_unique(engine):
    add_patient(engine, "p-1", "Ann Example")
    with pytest.raises(InvalidRecordError, match="exists already"):
        add_patient(engine, "p-1", "Someone Else")
    with pytest.raises(NotFoundError, match="no such patient"):
        get_patient(engine, "p-9")


def test_the_same_protocol_content_is_one_row_and_an_edit_needs_a_new_version(engine, signer):
    first = store_protocol_version(engine, PROTOCOL["name"], 1, PROTOCOL, signer=signer)
    again = store_protocol_version(engine, PROTOCOL["name"], 1, dict(reversed(list(PROTOCOL.items()))), signer=signer)
    assert again.id == first.id and len(first.content_sha256) == 64
    edited = PROTOCOL | {"steps": [{"pose": "hook", "hold_s": 6.0}]}
    with pytest.raises(InvalidRecordError, match="new version"):
        store_protocol_version(engine, PROTOCOL["name"], 1, edited, signer=signer)
    second = store_protocol_version(engine, PROTOCOL["name"], 2, edited | {"version": 2}, signer=signer)
    assert second.id != first.id


def test_a_stored_protocol_version_cannot_be_changed(engine, signer):
    store_protocol_version(engine, PROTOCOL["name"], 1, PROTOCOL, signer=signer)
    with record_session(engine) as orm:
        row = orm.scalar(select(ProtocolVersion))
        row.content = {"changed": True}
        with pytest.raises(InvalidRecordError, match="immutable"):
            orm.commit()


def test_every_change_is_in_the_audit_log_with_its_actor(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=9",
        datetime(2026, 3, 1, tzinfo=UTC),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    recorder = SessionRecorder.open(engine, "p-1", protocol_id, actor="patient-app")
    session_id = recorder.finish(SessionStatus.STOPPED)
    record_comfort(engine, session_id, 4, "a bit sore", actor="patient-app")
    entries = _audit(engine)
    assert [(actor, table, action) for actor, table, action, _ in entries] == [
        ("test-clinician", "patients", "insert"),
        (ADMIN, "protocol_versions", "insert"),
        (ADMIN, "assignments", "insert"),
        ("patient-app", "sessions", "insert"),
        ("patient-app", "sessions", "update"),
        ("patient-app", "comfort_reports", "insert"),
    ]
    assert entries[0][3]["name"] == "Ann Example"
    assert entries[4][3]["status"] == {"old": None, "new": "stopped"}


def test_bad_schedules_and_comfort_reports_are_refused(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    start = datetime(2026, 3, 1, tzinfo=UTC)
    with pytest.raises(InvalidRecordError, match="rrule"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=SOMETIMES", start, signer=signer)
    with pytest.raises(InvalidRecordError, match="time zone"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=DAILY", start, timezone_name="Mars/Olympus", signer=signer)
    with pytest.raises(InvalidRecordError, match="not after"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=DAILY", start, ends_at=start, signer=signer)
    with pytest.raises(NotFoundError, match="protocol version 42"):
        assign_protocol(engine, "p-1", 42, "FREQ=DAILY", start, signer=signer)
    session_id = SessionRecorder.open(engine, "p-1", protocol_id).finish(SessionStatus.COMPLETED)
    for pain in (-1, 11, 3.5, True):
        with pytest.raises(InvalidRecordError, match="pain"):
            record_comfort(engine, session_id, pain)
    with pytest.raises(NotFoundError, match="session 999"):
        record_comfort(engine, 999, 3)


DAILY = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
BERLIN_TZ = ZoneInfo("Europe/Berlin")
BERLIN_NOON = datetime(2026, 3, 10, 11, tzinfo=UTC)  # Tuesday 12:00 in Berlin


def _prescribed(engine, signer, rule=DAILY, start=datetime(2026, 3, 1, tzinfo=UTC), **kwargs):
    protocol_id = patient_and_protocol(engine, signer)
    row = assign_protocol(
        engine, "p-1", protocol_id, rule, start, timezone_name="Europe/Berlin", **kwargs, signer=signer
    )
    return protocol_id, row


def test_a_prescription_in_force_is_not_made_twice(engine, signer):
    protocol_id, first = _prescribed(engine, signer)
    with pytest.raises(InvalidRecordError, match=f"has this prescription already.*assignment {first.id}"):
        assign_protocol(
            engine,
            "p-1",
            protocol_id,
            " rrule:" + DAILY.lower(),
            datetime(2026, 3, 5, tzinfo=UTC),
            timezone_name="Europe/Berlin",
            signer=signer,
        )
    other_times = assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=10",
        datetime(2026, 3, 5, tzinfo=UTC),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    assert [a.id for a in patient_assignments(engine, "p-1")] == [first.id, other_times.id]


def test_a_prescription_ends_from_a_day_kept_as_history_and_audited(engine, signer):
    protocol_id, row = _prescribed(engine, signer)
    ended = end_assignment(engine, row.id, date(2026, 3, 12), now=BERLIN_NOON, signer=signer)
    assert ended.ends_at == datetime(2026, 3, 11, 23, tzinfo=UTC)  # Berlin midnight, 12 March
    (stored,) = patient_assignments(engine, "p-1")
    assert (stored.rrule, stored.starts_at, stored.ends_at) == (DAILY, row.starts_at, ended.ends_at)
    assert _audit(engine)[-1][:3] == (ADMIN, "assignments", "update")
    assert _audit(engine)[-1][3]["ends_at"]["old"] is None
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        DAILY,
        datetime(2026, 3, 12, tzinfo=BERLIN_TZ),
        timezone_name="Europe/Berlin",
        signer=signer,
    )


def test_ending_today_keeps_what_was_due_before_now(engine, signer):
    _, row = _prescribed(engine, signer)
    ended = end_assignment(engine, row.id, date(2026, 3, 10), now=BERLIN_NOON, signer=signer)
    assert ended.ends_at == BERLIN_NOON


@pytest.mark.parametrize(
    "day, message",
    [
        (date(2026, 3, 9), "2026-03-09 is in the past; allowed: today, 2026-03-10, or later"),
        (date(2026, 3, 20), "ends already on"),
    ],
)
def test_an_end_that_would_rewrite_the_record_is_refused(engine, signer, day, message):
    _, row = _prescribed(engine, signer)
    end_assignment(engine, row.id, date(2026, 3, 15), now=BERLIN_NOON, signer=signer)
    with pytest.raises(InvalidRecordError, match=message):
        end_assignment(engine, row.id, day, now=BERLIN_NOON, signer=signer)
    assert patient_assignments(engine, "p-1")[0].ends_at == datetime(2026, 3, 14, 23, tzinfo=UTC)
    with pytest.raises(NotFoundError, match="assignment 99"):
        end_assignment(engine, 99, date(2026, 3, 15), now=BERLIN_NOON, signer=signer)


def test_a_change_ends_the_old_prescription_where_the_new_one_starts_in_one_audited_write(engine, signer):
    protocol_id, old = _prescribed(engine, signer)
    starts = datetime(2026, 3, 11, tzinfo=BERLIN_TZ)
    new = change_assignment(
        engine,
        old.id,
        protocol_id,
        "FREQ=DAILY;BYHOUR=10",
        starts,
        None,
        "Europe/Berlin",
        now=BERLIN_NOON,
        signer=signer,
    )
    first, second = patient_assignments(engine, "p-1")
    assert (first.id, first.rrule, first.ends_at) == (old.id, DAILY, starts)
    assert (second.id, second.rrule, second.starts_at, second.ends_at) == (new.id, "FREQ=DAILY;BYHOUR=10", starts, None)
    assert [(actor, action) for actor, table, action, _ in _audit(engine) if table == "assignments"][-2:] == [
        (ADMIN, "update"),
        (ADMIN, "insert"),
    ]


def test_a_change_from_before_now_or_of_an_ended_prescription_is_refused_and_changes_nothing(engine, signer):
    protocol_id, old = _prescribed(engine, signer)
    with pytest.raises(InvalidRecordError, match="before now"):
        change_assignment(
            engine,
            old.id,
            protocol_id,
            "FREQ=DAILY;BYHOUR=10",
            datetime(2026, 3, 10, tzinfo=BERLIN_TZ),
            None,
            "Europe/Berlin",
            now=BERLIN_NOON,
            signer=signer,
        )
    with pytest.raises(InvalidRecordError, match="rrule"):
        change_assignment(
            engine,
            old.id,
            protocol_id,
            "FREQ=SOMETIMES",
            datetime(2026, 3, 11, tzinfo=BERLIN_TZ),
            None,
            "Europe/Berlin",
            now=BERLIN_NOON,
            signer=signer,
        )
    other = assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=10",
        datetime(2026, 3, 1, tzinfo=UTC),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    with pytest.raises(
        InvalidRecordError, match=f"assignment {other.id}, tendon-glide-standard v1 once a day at 10:00"
    ):
        change_assignment(
            engine,
            old.id,
            protocol_id,
            "FREQ=DAILY;BYHOUR=10",
            datetime(2026, 3, 11, tzinfo=BERLIN_TZ),
            None,
            "Europe/Berlin",
            now=BERLIN_NOON,
            signer=signer,
        )
    assert patient_assignments(engine, "p-1")[0].ends_at is None
    end_assignment(engine, other.id, date(2026, 3, 10), now=BERLIN_NOON, signer=signer)
    end_assignment(engine, old.id, date(2026, 3, 10), now=BERLIN_NOON, signer=signer)
    with pytest.raises(InvalidRecordError, match="ends already"):
        change_assignment(
            engine,
            old.id,
            protocol_id,
            "FREQ=DAILY;BYHOUR=10",
            datetime(2026, 3, 11, tzinfo=BERLIN_TZ),
            None,
            "Europe/Berlin",
            now=BERLIN_NOON,
            signer=signer,
        )
    assert [a.ends_at for a in patient_assignments(engine, "p-1")] == [BERLIN_NOON, BERLIN_NOON]
