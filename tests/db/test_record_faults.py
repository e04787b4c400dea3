"""The record under faults: every write path, each real failure, what the user sees, and what
is in the record afterwards (docs/record.md, "What the recorder guarantees").

The write paths: the session start, sample chunks, safety events, step results, the session
end, the comfort report. The faults (tests/db/faults.py): locked, disk full, read-only. A kill
mid-write is tests/e2e/test_kill_during_recording.py.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sqlite3
import stat
import threading
import tomllib
from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy import func, select, text

import app.session_recording
from app.cli import main
from db import engine as record_engine
from db import recorder as recorder_module
from db.audit import record_session
from db.database import open_database
from db.engine import translate_database_error
from db.errors import DatabaseBusyError, RecordRefusedError, SessionNotInRecordError
from db.models import ComfortReport, SafetyEventRow, TherapySession
from db.models import StepResult as StepRow
from db.recorder import SessionRecorder
from db.store import add_patient, prescribe_protocol, record_comfort, session_samples
from protocols import validate_protocol
from protocols.records import SafetyAction, SafetyEvent, SessionStatus, StepResult
from tests.db.conftest import add_admin
from tests.db.faults import FAULTS, RecordFaults
from tests.db.helpers import patient_and_protocol, sample

#: A short session (about 25 s of samples, some 2,500) so that each case runs in a moment.
DRILL = """\
name = "fault-drill"
version = 1
repetitions = 2
rest_s = 1
warmup_cycles = 0
overshoot_tolerance_deg = 3
max_session_s = 120
max_joint_speed_deg_s = 30

[range_limits]
mcp = { min_deg = 0, max_deg = 90 }
pip = { min_deg = 0, max_deg = 100 }
dip = { min_deg = 0, max_deg = 80 }

[[steps]]
pose = "hook-fist"
hold_s = 2
targets = { pip_deg = 95 }

[[steps]]
pose = "straight-hand"
hold_s = 2
"""


def prescribe_drill(engine, signer, patient="p-1"):
    """The drill, prescribed (signed) to `patient` since long ago: `run --patient` runs only a prescription."""
    content = json.loads(validate_protocol(tomllib.loads(DRILL), "drill").model_dump_json())
    prescribe_protocol(
        engine, patient, "fault-drill", 1, content, "FREQ=DAILY", datetime(2020, 1, 1, tzinfo=UTC), signer=signer
    )


#: Enough samples for 30 chunks: more than the free room of the file's pages, so a full disk bites.
SAMPLES = 3000


@pytest.fixture
def record(tmp_path, monkeypatch, migrated_template, admin_rows):
    """A SQLite record with patient p-1, prescribed the drill, quick to find locked (100 ms), and its faults."""
    monkeypatch.setattr(record_engine, "SQLITE_BUSY_TIMEOUT_MS", 100)
    monkeypatch.setattr(recorder_module, "FINISH_PATIENCE_S", 0.5, raising=False)
    path = tmp_path / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}")
    signer = add_admin(engine, admin_rows)
    protocol_id = patient_and_protocol(engine, signer)
    prescribe_drill(engine, signer)
    _vacuum(path)
    faults = RecordFaults(path)
    yield engine, protocol_id, faults
    faults.close()
    engine.dispose()


def _vacuum(path: Path) -> None:
    """No free pages left in the file (a migration's table copies leave some): a full disk then
    bites at the first page the session needs, as the fault cases mean it to."""
    connection = sqlite3.connect(path, isolation_level=None)
    connection.execute("VACUUM")
    connection.close()


def _rows(engine, session_id):
    with record_session(engine) as orm:
        session = orm.get(TherapySession, session_id)
        events = orm.scalar(
            select(func.count()).select_from(SafetyEventRow).where(SafetyEventRow.session_id == session_id)
        )
        steps = orm.scalar(select(func.count()).select_from(StepRow).where(StepRow.session_id == session_id))
        comfort = orm.scalar(select(ComfortReport).where(ComfortReport.session_id == session_id))
    return session, events, steps, comfort


def _reopened(engine):
    """The record as the next command opens it (the spool replayed, the sweep done)."""
    engine.dispose()
    return open_database(engine.url.render_as_string(hide_password=False))


def _spools(engine) -> list[Path]:
    return sorted(Path(engine.url.database).parent.glob("*.spool-*"))


EVENT = SafetyEvent(
    1.5, "stale_sensor", SafetyAction.HOLD, "The DIP sensor stopped.", {"age_s": 0.3, "reading": math.nan}, joint="dip"
)
STEPS = [
    StepResult(0, 0, "hook-fist", (0.0, 90.0, 65.0), True, 1.5, 2.25, 1.1),
    StepResult(0, 1, "straight-hand", (0.0, 0.0, 0.0), True, 1.2, 0.5, 0.8),
]
PATHS = ("sample chunks", "safety events", "step results", "session end")


def _record_with_fault_at(engine, protocol_id, faults, fault, path):
    """A session whose writes before `path` are stored and whose writes from `path` on meet `fault`."""
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    if path == "sample chunks":
        faults.inject(fault)
    for k in range(SAMPLES):
        recorder.sample(sample(k))
    if path != "sample chunks":
        recorder.flush()
    if path == "safety events":
        faults.inject(fault)
    recorder.event(EVENT)
    if path not in ("sample chunks", "safety events"):
        recorder.flush()
        faults.inject(fault)
    session_id = recorder.finish(SessionStatus.COMPLETED, STEPS if path != "session end" else [])
    return recorder, session_id


@pytest.mark.parametrize("fault", FAULTS)
@pytest.mark.parametrize("path", PATHS)
def test_a_fault_at_any_write_keeps_every_sample_and_event_for_the_next_open(record, fault, path):
    engine, protocol_id, faults = record
    recorder, session_id = _record_with_fault_at(engine, protocol_id, faults, fault, path)
    faults.lift()
    shortfalls = recorder.shortfalls
    if shortfalls:  # what the user reads: one line, where it is kept and when it will be stored
        (shortfall,) = shortfalls
        line = shortfall.line()
        assert "\n" not in line and not shortfall.lost
        assert ("the record was busy" if fault == "locked" else "the record could not be written") in line
        assert f"kept in {shortfall.kept_in}" in line and "will be stored the next time" in line
        assert shortfall.kept_in.exists() and _spools(engine) == [shortfall.kept_in]
    else:  # the fault did not touch this write (a full disk when no new page was needed): stored now
        assert _rows(engine, session_id)[0].status == "completed"
    print(f"{fault} at {path}: {shortfalls[0].line() if shortfalls else 'stored at once'}")

    engine = _reopened(engine)
    session, events, steps, _ = _rows(engine, session_id)
    assert session.status == "completed" and session.ended_at is not None
    assert session.sample_count == SAMPLES and session_samples(engine, session_id)["t_s"].size == SAMPLES
    assert events == 1 and steps == (0 if path == "session end" else 2)
    assert session.max_overshoot_deg == (None if path == "session end" else 2.25)
    assert _spools(engine) == []
    engine.dispose()


@pytest.mark.parametrize("fault", ("locked", "read-only"))
def test_locked_and_read_only_records_refuse_every_write_so_the_session_is_kept(record, fault):
    engine, protocol_id, faults = record
    recorder, _ = _record_with_fault_at(engine, protocol_id, faults, fault, "sample chunks")
    (shortfall,) = recorder.shortfalls
    words = shortfall.line()
    assert f"{SAMPLES:,} samples, 1 safety event, 2 step results and the session's end are kept in" in words


def test_a_full_disk_under_the_samples_is_said_with_the_databases_own_words(record):
    engine, protocol_id, faults = record
    recorder, _ = _record_with_fault_at(engine, protocol_id, faults, "disk full", "sample chunks")
    (shortfall,) = recorder.shortfalls
    assert "could not be written (database or disk is full)" in shortfall.line()


def test_a_record_replaced_while_the_session_runs_keeps_the_session_in_a_spool_for_a_person(record):
    """Before: the writer thread died with a NotThisRecord traceback and `finish` raised it, the rest
    of the session in memory only (what a backup restored onto the record mid-session does)."""
    engine, protocol_id, _ = record
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    for k in range(SAMPLES // 2):
        recorder.sample(sample(k))
    recorder.flush()
    with engine.begin() as c:  # the record as a backup from before the session left it
        for table in ("sample_chunks", "safety_events", "sessions"):
            column = "id" if table == "sessions" else "session_id"
            c.execute(text(f"DELETE FROM {table} WHERE {column} = :id"), {"id": recorder.session_id})
    for k in range(SAMPLES // 2, SAMPLES):
        recorder.sample(sample(k))
    recorder.event(EVENT)
    with pytest.raises(SessionNotInRecordError, match="no longer holds session"):
        recorder.flush()
    recorder.finish(SessionStatus.COMPLETED, STEPS)

    (shortfall,) = recorder.shortfalls
    line = shortfall.line()
    assert "no longer holds session" in line and "for a person to look at" in line and "will be stored" not in line
    assert "replaced while your session ran" in shortfall.plain_words()
    assert shortfall.kept_in.exists() and _spools(engine) == [shortfall.kept_in]
    engine = _reopened(engine)  # the next open leaves it where it is
    assert _spools(engine) == [shortfall.kept_in] and _rows(engine, recorder.session_id)[0] is None
    engine.dispose()


def test_a_lock_lifted_while_the_recorder_waits_at_the_end_stores_everything_with_nothing_spooled(record, monkeypatch):
    engine, protocol_id, faults = record
    monkeypatch.setattr(recorder_module, "FINISH_PATIENCE_S", 60.0, raising=False)
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    faults.inject("locked")
    for k in range(SAMPLES):
        recorder.sample(sample(k))
    threading.Timer(1.0, faults.lift).start()  # ten waits for the lock (100 ms each) into the end
    session_id = recorder.finish(SessionStatus.COMPLETED, STEPS)
    assert recorder.shortfalls == [] and _spools(engine) == []
    session, _events, steps, _ = _rows(engine, session_id)
    assert session.status == "completed" and session.sample_count == SAMPLES and steps == 2


def test_the_spool_is_replayed_once_even_if_the_replay_is_repeated(record):
    engine, protocol_id, faults = record
    recorder, session_id = _record_with_fault_at(engine, protocol_id, faults, "locked", "safety events")
    faults.lift()
    (shortfall,) = recorder.shortfalls
    copy = shortfall.kept_in.with_name("copy")
    shutil.copy(shortfall.kept_in, copy)
    engine = _reopened(engine)
    copy.rename(shortfall.kept_in)  # as if the replaying program died between its commit and deleting the file
    engine = _reopened(engine)
    session, events, steps, _ = _rows(engine, session_id)
    assert (session.sample_count, events, steps) == (SAMPLES, 1, 2)
    assert session_samples(engine, session_id)["t_s"].size == SAMPLES
    assert _spools(engine) == []
    engine.dispose()


def test_a_spool_is_written_whole_or_not_at_all_and_a_torn_one_is_left_alone(record):
    engine, protocol_id, faults = record
    recorder, session_id = _record_with_fault_at(engine, protocol_id, faults, "read-only", "session end")
    faults.lift()
    (shortfall,) = recorder.shortfalls
    document = json.loads(shortfall.kept_in.read_text())
    assert (document["format"], document["format_version"]) == ("exo-session spool", 1)
    assert document["writes"]["session_id"] == session_id and document["writes"]["end"][0] == "completed"
    torn = shortfall.kept_in.with_name(shortfall.kept_in.name + ".partial")
    shortfall.kept_in.rename(torn)  # what a kill during the spool's write leaves: the temporary, never the name
    torn.write_text(torn.read_text()[:100])
    engine = _reopened(engine)
    # Nothing is read from a torn file: the session stays as the record had it (this process, its
    # recorder, lives on; a dead one's would be swept to interrupted), with every sample stored before.
    assert _rows(engine, session_id)[0].status is None and torn.exists()
    assert session_samples(engine, session_id)["t_s"].size == SAMPLES
    engine.dispose()


def test_a_spool_that_cannot_be_written_says_exactly_what_was_not_kept(record, monkeypatch):
    engine, protocol_id, faults = record

    def no_room(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder_module.spool, "write_spool", no_room)
    recorder, _ = _record_with_fault_at(engine, protocol_id, faults, "locked", "sample chunks")
    (shortfall,) = recorder.shortfalls
    line = shortfall.line()
    assert shortfall.lost and shortfall.kept_in is None
    assert "No space left on device" in line and "were not kept" in line
    assert f"{SAMPLES:,} samples, 1 safety event, 2 step results and the session's end" in line


def test_a_record_still_read_only_at_the_next_open_opens_and_keeps_the_spool_for_the_one_after(record):
    engine, protocol_id, faults = record
    recorder, session_id = _record_with_fault_at(engine, protocol_id, faults, "read-only", "step results")
    (shortfall,) = recorder.shortfalls
    engine = _reopened(engine)  # still read-only: the history can be read, the spool waits
    assert _rows(engine, session_id)[0].status is None and shortfall.kept_in.exists()
    faults.lift()
    engine = _reopened(engine)
    assert _rows(engine, session_id)[0].status == "completed" and not shortfall.kept_in.exists()
    engine.dispose()


def test_a_spool_the_record_refuses_is_left_for_a_person_and_never_stops_the_record_opening(record):
    from db.pending import PendingWrites
    from db.spool import write_spool

    engine, protocol_id, _ = record
    session_id = SessionRecorder.open(engine, "p-1", protocol_id).finish(SessionStatus.COMPLETED)
    with record_session(engine) as orm:
        started_at = orm.get(TherapySession, session_id).started_at
    bad = PendingWrites(session_id, started_at, "test", comfort={"pain": 11, "note": None, "reported_at": started_at})
    path = write_spool(engine, bad, "comfort")  # pain 11: the record's check refuses it
    engine = _reopened(engine)
    assert path.exists() and _rows(engine, session_id)[3] is None
    engine.dispose()


@pytest.mark.parametrize("fault", FAULTS)
def test_a_comfort_report_the_record_cannot_take_is_kept_and_stored_at_the_next_open(record, fault):
    engine, protocol_id, faults = record
    session_id = SessionRecorder.open(engine, "p-1", protocol_id).finish(SessionStatus.COMPLETED)
    faults.inject(fault)
    record_comfort(engine, session_id, 4, "a little sore")
    faults.lift()
    engine = _reopened(engine)
    comfort = _rows(engine, session_id)[3]
    assert (comfort.pain, comfort.note) == (4, "a little sore")
    assert _spools(engine) == []
    engine.dispose()


# --- an integrity failure is our bug: the session still ends, and says what it could not keep ---------


def test_a_refused_step_result_ends_the_session_with_the_rest_and_names_what_was_not_kept(record):
    engine, protocol_id, _ = record
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    for k in range(250):
        recorder.sample(sample(k))
    twice = [STEPS[0], STEPS[1], STEPS[0]]  # the same pose and repetition twice: the unique key refuses it
    session_id = recorder.finish(SessionStatus.STOPPED, twice)
    session, _, steps, _ = _rows(engine, session_id)
    assert session.status == "stopped" and session.sample_count == 250 and steps == 2
    (shortfall,) = recorder.shortfalls
    line = shortfall.line()
    assert shortfall.lost and "1 of 3 step results were not kept" in line and "UNIQUE constraint failed" in line
    assert "fault in exo-session" in line and "cannot use the database" not in line


def test_an_integrity_error_is_translated_as_our_fault_not_an_unavailable_database(engine, signer):
    from sqlalchemy.exc import IntegrityError

    patient_and_protocol(engine, signer)
    with pytest.raises(IntegrityError) as caught, engine.begin() as connection:
        connection.exec_driver_sql(
            "INSERT INTO patients (identifier, name, created_at) SELECT identifier, name, created_at FROM patients"
        )
    error = translate_database_error(engine, caught.value)
    assert isinstance(error, RecordRefusedError) and not error.bad_input
    assert "refused" in str(error) and "fault in exo-session" in str(error) and "cannot use" not in str(error)


def test_a_locked_record_is_translated_as_busy(record):
    engine, protocol_id, faults = record
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    faults.inject("locked")
    recorder.sample(sample(0))
    with pytest.raises(DatabaseBusyError, match="locked by another program"):
        recorder.flush()
    faults.lift()
    recorder.finish(SessionStatus.COMPLETED)


# --- what the user of `exo-session run --patient` sees -------------------------------------------


@pytest.fixture
def drill(tmp_path):
    path = tmp_path / "drill.toml"
    path.write_text(DRILL)
    return path


def _run(drill, engine, capsys, *more):
    url = engine.url.render_as_string(hide_password=False)
    code = main(["run", "--protocol", str(drill), "--fast", "--patient", "p-1", "--json", "--db", url, *more])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out.strip() else None), err


def _counting_recorder(monkeypatch, on_start=lambda recorder: None):
    """What the loop gave the recorder, counted as it gave it; `on_start` runs once the session is stored."""
    produced = {"samples": 0, "events": 0, "recorder": None}
    real = app.session_recording.open_recorder

    def open_recorder(*args, **kwargs):
        recorder = real(*args, **kwargs)
        add_sample, add_event = recorder.sample, recorder.event

        def counted_sample(s):
            produced["samples"] += 1
            add_sample(s)

        def counted_event(e):
            produced["events"] += 1
            add_event(e)

        recorder.sample, recorder.event = counted_sample, counted_event
        produced["recorder"] = recorder
        on_start(recorder)
        return recorder

    monkeypatch.setattr(app.session_recording, "open_recorder", open_recorder)
    return produced


def _everything_in_the_record(engine, summary, produced):
    engine = _reopened(engine)
    session, events, steps, _ = _rows(engine, summary["session_id"])
    assert session.status == summary["status"]
    assert session.sample_count == produced["samples"] > 2000
    assert session_samples(engine, session.id)["t_s"].size == produced["samples"]
    assert events == produced["events"] == len(summary["events"]) and steps == len(summary["steps"]) == 4
    assert _spools(engine) == []
    engine.dispose()


def test_run_with_the_record_locked_for_seconds_as_it_ends_waits_and_stores_every_sample(
    tmp_path, drill, capsys, monkeypatch, migrated_template, admin_rows
):
    """The issue's case: another program held the write lock for 8 s as `run --fast` ended."""
    path = tmp_path / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}")
    add_patient(engine, "p-1", "Ann Example")
    prescribe_drill(engine, add_admin(engine, admin_rows))
    faults = RecordFaults(path)

    def lock_for_a_while(recorder):
        faults.inject("locked")
        real_finish = recorder.finish

        def finish(*args):  # the lock is let go 3 s into the end: longer than one wait for the lock (2 s)
            threading.Timer(3.0, faults.lift).start()
            return real_finish(*args)

        recorder.finish = finish

    produced = _counting_recorder(monkeypatch, lock_for_a_while)
    try:
        code, summary, err = _run(drill, engine, capsys)
    finally:
        faults.close()
    assert code == 0 and err == "", err
    assert produced["recorder"].shortfalls == []
    _everything_in_the_record(engine, summary, produced)


@pytest.mark.parametrize("fault", FAULTS)
def test_run_whose_record_fails_during_the_session_exits_normally_with_one_line_and_loses_nothing(
    record, drill, capsys, monkeypatch, fault
):
    engine, _, faults = record
    produced = _counting_recorder(monkeypatch, lambda recorder: faults.inject(fault))
    code, summary, err = _run(drill, engine, capsys)
    faults.lift()
    assert code == 0 and summary["status"] == "completed", err
    (line,) = err.splitlines()
    kept = produced["recorder"].shortfalls[0].kept_in
    assert line.startswith("exo-session run: ") and f"kept in {kept}" in line
    stored = session_samples(engine, summary["session_id"])["t_s"].size  # before the fault (a full disk: some)
    assert f"{produced['samples'] - stored:,} samples" in line and "the session's end" in line
    print(f"{fault}: {stored} samples stored, then: {line}")
    _everything_in_the_record(engine, summary, produced)


def test_a_tripped_run_whose_record_is_busy_still_exits_3(record, drill, capsys, monkeypatch):
    engine, _, faults = record
    produced = _counting_recorder(monkeypatch, lambda recorder: faults.inject("locked"))
    code, summary, err = _run(drill, engine, capsys, "--fault", "dropout@6")
    faults.lift()
    assert code == 3 and summary["status"] == "tripped" and "the record was busy" in err
    engine = _reopened(engine)
    session, events, _, _ = _rows(engine, summary["session_id"])
    assert session.status == "tripped" and events == produced["events"] > 0
    assert session.sample_count == produced["samples"]
    engine.dispose()


@pytest.mark.parametrize("fault", ("locked", "read-only"))
def test_run_on_a_record_that_cannot_take_the_session_start_moves_nothing(record, drill, capsys, fault):
    engine, _, faults = record
    faults.inject(fault)
    code, summary, err = _run(drill, engine, capsys)
    faults.lift()
    assert code == 1 and summary is None  # no summary: the session never started
    (line,) = err.splitlines()
    assert line.startswith("exo-session: ") and "database error" not in line
    assert ("locked by another program" if fault == "locked" else "attempt to write a readonly database") in line
    with engine.connect() as connection:
        assert connection.execute(select(func.count()).select_from(TherapySession)).scalar() == 0


def test_run_with_a_refused_step_result_ends_the_session_and_exits_1_naming_what_was_lost(
    record, drill, capsys, monkeypatch
):
    engine, _, _ = record

    def finish_twice(recorder):
        real_finish = recorder.finish
        recorder.finish = lambda status, steps: real_finish(status, [*steps, steps[0]])  # a bug of ours, planted

    _counting_recorder(monkeypatch, finish_twice)
    code, summary, err = _run(drill, engine, capsys)
    assert code == 1 and summary["status"] == "completed"
    (line,) = err.splitlines()
    assert "1 of 5 step results were not kept" in line and "fault in exo-session" in line
    session, _, steps, _ = _rows(engine, summary["session_id"])
    assert session.status == "completed" and steps == 4


# --- the patient app ---------------------------------------------------------------------------


def test_the_patient_app_tells_the_patient_in_plain_words_where_a_busy_records_session_is(record, drill):
    from app.tui.live_session import LiveSession, simulated_rig_factory
    from exo_driver.runtime.clock import SyntheticClock
    from protocols import resolve_protocol

    engine, _, faults = record
    live = LiveSession(resolve_protocol(str(drill)), simulated_rig_factory(), SyntheticClock, [], engine, "p-1")
    faults.inject("locked")
    finished = live.run()
    faults.lift()
    assert finished.session_id is not None
    note = finished.record_note
    assert "kept on this computer" in note and "next time the app starts" in note
    assert "spool" not in note and "exception" not in note.lower()
    engine = _reopened(engine)
    assert _rows(engine, finished.session_id)[0].status == finished.outcome.status.value
    engine.dispose()


# --- PostgreSQL: the spool lives in the user data folder, named by the server's URL -------------------


def test_on_postgresql_a_read_only_database_keeps_the_session_in_the_data_folder_until_the_next_open(
    postgres_server, migrated_postgres_template, private_data_dir, admin_rows
):
    import psycopg

    from tests.conftest import new_postgres_database

    url = new_postgres_database(postgres_server, migrated_postgres_template)
    engine = open_database(url)
    protocol_id = patient_and_protocol(engine, add_admin(engine, admin_rows))
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    for k in range(SAMPLES):
        recorder.sample(sample(k))
    recorder.event(EVENT)

    def read_only(on: bool) -> None:  # for every new connection to the database: a server-side setting
        with psycopg.connect(
            host=postgres_server["socket_dir"],
            port=postgres_server["port"],
            user=postgres_server["user"],
            dbname="postgres",
            autocommit=True,
        ) as admin:
            admin.execute(
                f'ALTER DATABASE "{engine.url.database}" SET default_transaction_read_only = {"on" if on else "off"}'
            )
        engine.dispose()  # the pool's connections are new from here

    read_only(True)
    session_id = recorder.finish(SessionStatus.COMPLETED, STEPS)
    (shortfall,) = recorder.shortfalls
    assert shortfall.kept_in.parent == private_data_dir / "spool"
    assert "read-only transaction" in shortfall.line() and "the session's end" in shortfall.line()
    read_only(False)
    engine = open_database(url)
    session, events, steps, _ = _rows(engine, session_id)
    assert (session.status, session.sample_count, events, steps) == ("completed", SAMPLES, 1, 2)
    assert session_samples(engine, session_id)["t_s"].size == SAMPLES
    assert not shortfall.kept_in.exists()
    engine.dispose()


def test_a_spool_is_its_owner_s_alone_whatever_the_umask(record):
    """It holds the session's samples and events, as the record does: 0600 under umask 000 too."""
    engine, protocol_id, faults = record
    previous = os.umask(0o000)
    try:
        recorder, _ = _record_with_fault_at(engine, protocol_id, faults, "read-only", "session end")
    finally:
        os.umask(previous)
    faults.lift()
    (shortfall,) = recorder.shortfalls
    assert stat.S_IMODE(shortfall.kept_in.stat().st_mode) == 0o600
    engine.dispose()
