"""The record's stamp (db/changes.py): a session begun, ended, rated or synced changes its
patient's stamp and nobody else's; reading changes nothing."""

from datetime import UTC, datetime

from sqlalchemy import update

from db.caseload import caseload
from db.changes import changed_patients, record_stamp
from db.models import TherapySession
from db.recorder import SessionRecorder
from db.store import add_patient, record_comfort
from protocols.records import SessionStatus
from tests.db.helpers import patient_and_protocol

NOW = datetime(2026, 3, 26, 12, tzinfo=UTC)


def test_a_session_changes_its_patients_stamp_at_each_step_and_no_one_elses(engine, signer):
    protocol_id = patient_and_protocol(engine, signer, "p-1")
    add_patient(engine, "p-2", "Ben Example")
    before = record_stamp(engine)
    caseload(engine, NOW)
    assert changed_patients(before, record_stamp(engine)) == frozenset()  # reading is no change

    recorder = SessionRecorder.open(engine, "p-1", protocol_id, started_at=NOW)
    begun = record_stamp(engine)
    assert changed_patients(before, begun) == {"p-1"}
    session_id = recorder.finish(SessionStatus.COMPLETED)
    ended = record_stamp(engine)
    assert changed_patients(begun, ended) == {"p-1"}
    record_comfort(engine, session_id, 3)
    rated = record_stamp(engine)
    assert changed_patients(ended, rated) == {"p-1"}
    with engine.begin() as connection:  # what a sync's completed push writes of a session it brought
        connection.execute(update(TherapySession).values(received_at=NOW))
    assert changed_patients(rated, record_stamp(engine)) == {"p-1"}

    add_patient(engine, "p-3", "Cara Example")
    assert changed_patients(rated, record_stamp(engine)) == {"p-1", "p-3"}
