"""The recorder keeps every sample and event it is given, and the start-up sweep keeps crashed sessions."""

import math
import shutil
import subprocess
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select, text, update

from db.audit import record_session
from db.database import open_database
from db.errors import DatabaseUnavailableError, InvalidRecordError, NotFoundError
from db.models import AuditEntry, SafetyEventRow, SampleChunk, TherapySession
from db.models import StepResult as StepRow
from db.recorder import CHUNK_SAMPLES, SessionRecorder
from db.session_end import sweep_unfinished_sessions
from db.store import session_samples
from protocols.records import SafetyAction, SafetyEvent, SessionStatus, StepResult
from tests.db.conftest import add_admin
from tests.db.helpers import patient_and_protocol, sample


def _session(engine, session_id) -> TherapySession:
    with record_session(engine) as orm:
        return orm.get(TherapySession, session_id)


def test_samples_events_and_steps_come_back_as_recorded(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    recorder = SessionRecorder.open(
        engine,
        "p-1",
        protocol_id,
        rig="sim",
        controller="pi",
        controller_params={"kp": 2.35, "ki": 0.28},
        controlled_joints=("pip",),
    )
    for k in range(1234):
        recorder.sample(sample(k))
    recorder.event(
        SafetyEvent(
            3.2,
            "stale_sensor",
            SafetyAction.HOLD,
            "The DIP sensor stopped.",
            {"age_s": 0.3, "reading": math.nan},
            joint="dip",
        )
    )
    step = StepResult(0, 0, "hook", (0.0, 90.0, 70.0), True, 1.5, 2.25, 1.1)
    session_id = recorder.finish(SessionStatus.COMPLETED, [step])

    columns = session_samples(engine, session_id)
    assert columns["t_s"].size == 1234
    expected = [sample(k) for k in range(1234)]
    assert np.allclose(columns["t_s"], [s.t_s for s in expected], atol=5e-6)
    assert np.allclose(columns["measured_deg.mcp"], [s.measured_deg[0] for s in expected], atol=0.005)
    assert np.array_equal(np.isnan(columns["measured_deg.dip"]), [math.isnan(s.measured_deg[2]) for s in expected])
    assert np.allclose(columns["pressure_pa.proximal"], [s.pressure_pa[0] for s in expected], atol=5)

    row = _session(engine, session_id)
    assert row.status == "completed" and row.ended_at >= row.started_at
    assert row.sample_count == 1234 and row.recorded_s == pytest.approx(12.33)
    assert row.controller_params == {"kp": 2.35, "ki": 0.28}
    assert row.tracking_error_deg == pytest.approx(0.3, abs=0.01)  # pip only: measured 0.7 above target+1
    assert row.max_overshoot_deg == 2.25
    with engine.connect() as connection:
        chunks = (
            connection.execute(
                select(SampleChunk.sample_count).where(SampleChunk.session_id == session_id).order_by(SampleChunk.seq)
            )
            .scalars()
            .all()
        )
        event = connection.execute(select(SafetyEventRow)).one()
        steps = connection.execute(select(StepRow.pose)).scalars().all()
    assert chunks == [CHUNK_SAMPLES] * 12 + [34]
    assert (event.reason, event.action, event.joint, event.values) == (
        "stale_sensor",
        "hold",
        "dip",
        {"age_s": 0.3, "reading": None},
    )
    assert steps == ["hook"]


def test_the_unfinished_chunk_is_written_then_rewritten_as_it_fills(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    for k in range(60):
        recorder.sample(sample(k))
    recorder.flush()
    assert session_samples(engine, recorder.session_id)["t_s"].size == 60  # a crash now would keep these
    for k in range(60, 130):
        recorder.sample(sample(k))
    recorder.flush()
    assert session_samples(engine, recorder.session_id)["t_s"].size == 130
    recorder.finish(SessionStatus.STOPPED)
    with engine.connect() as connection:
        counts = connection.execute(select(SampleChunk.sample_count).order_by(SampleChunk.seq)).scalars().all()
    assert counts == [100, 30]


def test_a_busy_database_delays_the_writes_but_loses_nothing(tmp_path, migrated_template, admin_rows):
    shutil.copyfile(migrated_template, tmp_path / "r.db")
    url = f"sqlite:///{tmp_path / 'r.db'}"
    engine = open_database(url)
    protocol_id = patient_and_protocol(engine, add_admin(engine, admin_rows))
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    import sqlite3

    blocker = sqlite3.connect(tmp_path / "r.db", isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")  # another writer holds the database
    for k in range(250):
        recorder.sample(sample(k))  # the loop's side: returns at once whatever the database does
    with pytest.raises(DatabaseUnavailableError, match="locked"):
        recorder.flush()
    blocker.execute("ROLLBACK")
    blocker.close()
    session_id = recorder.finish(SessionStatus.COMPLETED)
    assert session_samples(engine, session_id)["t_s"].size == 250


def test_a_session_whose_recorder_died_is_interrupted_at_the_next_open(database_url, admin_rows):
    engine = open_database(database_url)
    protocol_id = patient_and_protocol(engine, add_admin(engine, admin_rows))
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    for k in range(345):
        recorder.sample(sample(k))
    recorder.flush()
    ended = subprocess.Popen(["true"])  # a pid that has ended (and been reaped): the "crashed" recorder
    ended.wait()
    with engine.begin() as connection:
        connection.execute(update(TherapySession).values(recorder_pid=ended.pid))
    engine.dispose()

    reopened = open_database(database_url)
    row = _session(reopened, recorder.session_id)
    assert row.status == "interrupted"
    assert row.sample_count == 345 and row.recorded_s == pytest.approx(3.44)
    assert (row.ended_at - row.started_at).total_seconds() == pytest.approx(3.44, abs=1e-3)
    with reopened.connect() as connection:
        actors = connection.execute(select(AuditEntry.actor).where(AuditEntry.action == "update")).scalars().all()
    assert actors == ["exo-session start-up sweep"]


def test_a_live_recording_is_not_swept(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    recorder.sample(sample(0))
    assert sweep_unfinished_sessions(engine) == []
    open_database(str(engine.url.render_as_string(hide_password=False))).dispose()
    assert _session(engine, recorder.session_id).status is None
    recorder.finish(SessionStatus.COMPLETED)
    assert _session(engine, recorder.session_id).status == "completed"


def test_a_recording_whose_process_lives_is_never_swept_however_long_it_is_quiet(engine, signer):
    """A `run` stopped with SIGSTOP (or a suspended laptop) beats no heartbeat; it is alive, and
    ends its session itself when it resumes."""
    protocol_id = patient_and_protocol(engine, signer)
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    recorder.sample(sample(0))
    recorder.flush()
    a_day_later = datetime.now(UTC) + timedelta(days=1)
    assert sweep_unfinished_sessions(engine, now=a_day_later) == []
    assert _session(engine, recorder.session_id).status is None
    recorder.finish(SessionStatus.COMPLETED)
    assert _session(engine, recorder.session_id).status == "completed"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="a process's start is read from Linux's /proc")
def test_a_recording_whose_process_id_a_later_process_took_is_swept(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    recorder.sample(sample(0))
    recorder.flush()
    long_ago = datetime(2020, 1, 1, tzinfo=UTC)  # before this process (which holds the recorder's pid) began
    with engine.begin() as connection:
        connection.execute(update(TherapySession).values(started_at=long_ago, heartbeat_at=long_ago))
    assert sweep_unfinished_sessions(engine) == [recorder.session_id]
    assert _session(engine, recorder.session_id).status == "interrupted"


def test_bad_recorder_input_is_refused(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    with pytest.raises(NotFoundError, match="patient nobody"):
        SessionRecorder.open(engine, "nobody", protocol_id)
    with pytest.raises(NotFoundError, match="protocol version 999"):
        SessionRecorder.open(engine, "p-1", 999)
    with pytest.raises(InvalidRecordError, match="controlled_joints"):
        SessionRecorder.open(engine, "p-1", protocol_id, controlled_joints=("thumb",))
    recorder = SessionRecorder.open(engine, "p-1", protocol_id)
    with pytest.raises(InvalidRecordError, match="start-up sweep"):
        recorder.finish(SessionStatus.INTERRUPTED)
    recorder.finish(SessionStatus.COMPLETED)
    with pytest.raises(InvalidRecordError, match="finished already"):
        recorder.finish(SessionStatus.COMPLETED)
    with engine.connect() as connection:
        assert connection.execute(text("SELECT count(*) FROM sessions")).scalar() == 1
