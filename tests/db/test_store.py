"""Patients, protocol versions, assignments, comfort, and the audit log of every change."""

from datetime import date, datetime, timezone

import pytest
from sqlalchemy import select

from db.audit import record_session
from db.errors import InvalidRecordError, NotFoundError
from db.models import AuditEntry, ProtocolVersion
from db.recorder import SessionRecorder
from db.store import (
    add_patient, assign_protocol, get_patient, list_patients, record_comfort, store_protocol_version,
)
from protocols.records import SessionStatus

from tests.db.helpers import PROTOCOL, patient_and_protocol


def _audit(engine):
    with record_session(engine) as orm:
        return [(a.actor, a.table_name, a.action, a.changes) for a in orm.scalars(select(AuditEntry).order_by(AuditEntry.id))]


def test_patients_are_kept_with_their_details(engine):
    add_patient(engine, "p-2", "Ben Example", date(1950, 2, 3), "right", "after repair")
    add_patient(engine, "p-1", "Ann Example")
    assert [p.identifier for p in list_patients(engine)] == ["p-1", "p-2"]
    ben = get_patient(engine, "p-2")
    assert (ben.birth_date, ben.affected_hand, ben.notes) == (date(1950, 2, 3), "right", "after repair")
    assert ben.created_at.tzinfo == timezone.utc


@pytest.mark.parametrize("kwargs, message", [
    ({"identifier": "has space"}, "patient ID"),
    ({"identifier": ""}, "patient ID"),
    ({"name": "  "}, "name"),
    ({"affected_hand": "both"}, "hand"),
    ({"birth_date": date(2999, 1, 1)}, "future"),
])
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


def test_the_same_protocol_content_is_one_row_and_an_edit_needs_a_new_version(engine):
    first = store_protocol_version(engine, PROTOCOL["name"], 1, PROTOCOL)
    again = store_protocol_version(engine, PROTOCOL["name"], 1, dict(reversed(list(PROTOCOL.items()))))
    assert again.id == first.id and len(first.content_sha256) == 64
    edited = PROTOCOL | {"steps": [{"pose": "hook", "hold_s": 6.0}]}
    with pytest.raises(InvalidRecordError, match="new version"):
        store_protocol_version(engine, PROTOCOL["name"], 1, edited)
    second = store_protocol_version(engine, PROTOCOL["name"], 2, edited | {"version": 2})
    assert second.id != first.id


def test_a_stored_protocol_version_cannot_be_changed(engine):
    store_protocol_version(engine, PROTOCOL["name"], 1, PROTOCOL)
    with record_session(engine) as orm:
        row = orm.scalar(select(ProtocolVersion))
        row.content = {"changed": True}
        with pytest.raises(InvalidRecordError, match="immutable"):
            orm.commit()


def test_every_change_is_in_the_audit_log_with_its_actor(engine):
    protocol_id = patient_and_protocol(engine)
    assign_protocol(engine, "p-1", protocol_id, "FREQ=DAILY;BYHOUR=9", datetime(2026, 3, 1, tzinfo=timezone.utc),
                    timezone_name="Europe/Berlin", actor="dr-who")
    recorder = SessionRecorder.open(engine, "p-1", protocol_id, actor="patient-app")
    session_id = recorder.finish(SessionStatus.STOPPED)
    record_comfort(engine, session_id, 4, "a bit sore", actor="patient-app")
    entries = _audit(engine)
    assert [(actor, table, action) for actor, table, action, _ in entries] == [
        ("test-clinician", "patients", "insert"),
        ("test-clinician", "protocol_versions", "insert"),
        ("dr-who", "assignments", "insert"),
        ("patient-app", "sessions", "insert"),
        ("patient-app", "sessions", "update"),
        ("patient-app", "comfort_reports", "insert"),
    ]
    assert entries[0][3]["name"] == "Ann Example"
    assert entries[4][3]["status"] == {"old": None, "new": "stopped"}


def test_bad_schedules_and_comfort_reports_are_refused(engine):
    protocol_id = patient_and_protocol(engine)
    start = datetime(2026, 3, 1, tzinfo=timezone.utc)
    with pytest.raises(InvalidRecordError, match="rrule"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=SOMETIMES", start)
    with pytest.raises(InvalidRecordError, match="time zone"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=DAILY", start, timezone_name="Mars/Olympus")
    with pytest.raises(InvalidRecordError, match="not after"):
        assign_protocol(engine, "p-1", protocol_id, "FREQ=DAILY", start, ends_at=start)
    with pytest.raises(NotFoundError, match="protocol version 42"):
        assign_protocol(engine, "p-1", 42, "FREQ=DAILY", start)
    session_id = SessionRecorder.open(engine, "p-1", protocol_id).finish(SessionStatus.COMPLETED)
    for pain in (-1, 11, 3.5, True):
        with pytest.raises(InvalidRecordError, match="pain"):
            record_comfort(engine, session_id, pain)
    with pytest.raises(NotFoundError, match="session 999"):
        record_comfort(engine, 999, 3)
