"""`exo-session assign` and `exo-session run --patient`: sessions land in the record. The commands
run through `app.cli.main` in this process (tests/cli.py); the session killed mid-recording is a
program of its own."""

import json
import os
import signal
import sqlite3
import subprocess
import time
from datetime import UTC, datetime, timedelta

import pytest

from db.audit import record_session
from db.database import open_database
from db.models import SafetyEventRow, TherapySession
from db.recorder import CHUNK_SAMPLES
from db.session_end import sweep_unfinished_sessions
from db.store import session_samples
from tests.cli import run_cli, run_signed
from tests.db.helpers import committed_samples
from tests.e2e.relaxed_deadlines import RELAXED_ENV, relaxed
from tests.e2e.terminal import HANG_S

PASSPHRASE = "jane's long passphrase"


@pytest.fixture
def record(tmp_path, monkeypatch, capsys):
    """A record with clinician ot-jane and patient p1, the default record (EXO_SESSION_DB) of the commands run here."""
    monkeypatch.setenv("EXO_SESSION_DB", f"sqlite:///{tmp_path / 'record.db'}")
    new = f"{PASSPHRASE}\n{PASSPHRASE}\n"
    first = run_cli(capsys, "clinician", "add", "ot-jane", "--name", "Jane", "--admin", "--passphrase-stdin", stdin=new)
    assert first.returncode == 0, first.stderr
    added = run_signed(capsys, PASSPHRASE, "patient", "add", "p1", "--name", "Test Patient", "--hand", "left")
    assert added.returncode == 0, added.stderr
    return tmp_path / "record.db", {**os.environ}


def test_a_recorded_simulated_session_shows_in_the_history(record, capsys):
    assigned = run_signed(
        capsys, PASSPHRASE, "assign", "--patient", "p1", "--protocol", "tendon-glide-gentle", "--json"
    )
    assert assigned.returncode == 0, assigned.stderr
    assert json.loads(assigned.stdout)["protocol"] == "tendon-glide-gentle"
    result = run_cli(capsys, "run", "--protocol", "tendon-glide-gentle", "--fast", "--patient", "p1", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    history = json.loads(run_cli(capsys, "history", "--patient", "p1", "--json").stdout)
    (session,) = history["sessions"]
    assert session["id"] == summary["session_id"] and session["status"] == "completed"
    assert session["sample_count"] == round(summary["duration_s"] / 0.01)
    assert session["started_at"] and session["ended_at"]


def test_a_tripped_session_is_recorded_as_tripped_with_its_event(record, capsys):
    database, _ = record
    assert (
        run_signed(capsys, PASSPHRASE, "assign", "--patient", "p1", "--protocol", "tendon-glide-gentle").returncode == 0
    )
    result = run_cli(
        capsys,
        "run",
        "--protocol",
        "tendon-glide-gentle",
        "--fast",
        "--patient",
        "p1",
        "--fault",
        "spike@40:proximal",
        "--json",
    )
    assert result.returncode == 3
    history = json.loads(run_cli(capsys, "history", "--patient", "p1", "--json").stdout)
    assert history["sessions"][0]["status"] == "tripped"
    with sqlite3.connect(database) as raw:
        events = raw.execute("SELECT reason, action FROM safety_events").fetchall()
    assert ("implausible_sensor", "release") in events


def test_run_without_patient_records_nothing_and_unknown_patient_moves_nothing(record, capsys):
    database, _ = record
    assert run_cli(capsys, "run", "--protocol", "tendon-glide-gentle", "--fast").returncode == 0
    unknown = run_cli(capsys, "run", "--protocol", "tendon-glide-gentle", "--fast", "--patient", "nobody", "--json")
    assert unknown.returncode == 2 and unknown.stdout == ""
    assert len(unknown.stderr.strip().splitlines()) == 1 and "nobody" in unknown.stderr
    with sqlite3.connect(database) as raw:
        assert raw.execute("SELECT count(*) FROM sessions").fetchone() == (0,)


def test_assign_refuses_bad_input_with_one_line(record, capsys):
    for args, word in [
        (["--rrule", "FREQ=SOMETIMES"], "rrule"),
        (["--timezone", "Mars/Olympus"], "--timezone"),
        (["--start", "2026-13-01"], "--start"),
        (["--protocol", "no-such"], "no-such"),
    ]:
        base = {"--patient": "p1", "--protocol": "tendon-glide-standard"}
        full = [x for k, v in base.items() if k not in args for x in (k, v)] + args
        result = run_signed(capsys, PASSPHRASE, "assign", *full)
        assert result.returncode == 2, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1 and word in result.stderr


def start_prescribed_run(record, capsys, stdout) -> subprocess.Popen:
    """p1 prescribed the standard protocol, and its real-time `run` started as its own program.
    Timing checks relaxed: the signal is the subject, not the deadline, and a stall of a loaded
    test machine must not end the session (tripped) first (tests/e2e/relaxed_deadlines.py)."""
    _, env = record
    assign = ("assign", "--patient", "p1", "--protocol", "tendon-glide-standard")
    assert run_signed(capsys, PASSPHRASE, *assign).returncode == 0
    return subprocess.Popen(
        relaxed("run", "--protocol", "tendon-glide-standard", "--patient", "p1"),
        env={**env, **RELAXED_ENV},
        stdout=stdout,
        stderr=subprocess.PIPE,
    )


@pytest.mark.wall_clock
def test_kill_9_during_a_real_time_simulated_session(record, capsys):
    database, _ = record
    session = start_prescribed_run(record, capsys, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + HANG_S
    while True:  # until a commit beyond the first chunk that holds an unfinished chunk: kill at once
        assert session.poll() is None, session.stderr.read().decode()
        assert time.monotonic() < deadline, "the session never committed an unfinished second chunk"
        committed = committed_samples(database)
        if committed > CHUNK_SAMPLES and committed % CHUNK_SAMPLES:
            break
        time.sleep(0.05)
    session.send_signal(signal.SIGKILL)
    killed_at = datetime.now(UTC)
    session.wait()
    with sqlite3.connect(database) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    engine = open_database(f"sqlite:///{database}")  # the next start: the sweep marks it interrupted
    with record_session(engine) as orm:
        row = orm.query(TherapySession).one()
        started_at = row.started_at
    assert row.status == "interrupted"
    samples = session_samples(engine, row.id)
    assert samples["t_s"].size >= committed  # nothing committed before the kill is lost, the unfinished chunk too
    assert float(samples["t_s"][-1]) <= (killed_at - started_at).total_seconds()


@pytest.mark.wall_clock
def test_a_stopped_session_is_not_swept_and_resumes_held(record, capsys):
    """SIGSTOP for longer than the hold deadline, the record opened meanwhile as if a day had
    passed: the session, its process alive, stays recording; resumed, it holds (motors off) for
    the overrun and ends itself, tripped, never `interrupted`."""
    database, _ = record
    session = start_prescribed_run(record, capsys, stdout=subprocess.PIPE)
    deadline = time.monotonic() + HANG_S
    while committed_samples(database) == 0:  # the session runs and has written
        assert session.poll() is None, session.stderr.read().decode()
        assert time.monotonic() < deadline, "the session never committed a sample"
        time.sleep(0.05)
    session.send_signal(signal.SIGSTOP)
    stopped_for_s = 2.5  # past the relaxed hold deadline (2 s)
    try:
        engine = open_database(f"sqlite:///{database}")  # another program's start: its sweep
        assert sweep_unfinished_sessions(engine, now=datetime.now(UTC) + timedelta(days=1)) == []
        with record_session(engine) as orm:
            assert orm.query(TherapySession).one().status is None
        time.sleep(stopped_for_s)  # the stop lasts at least this long, whatever the machine's load
    finally:
        session.send_signal(signal.SIGCONT)
    out, err = session.communicate(timeout=HANG_S)
    assert session.returncode == 3, err.decode()  # tripped: held, nobody to go on
    with record_session(engine) as orm:
        row = orm.query(TherapySession).one()
        holds = [
            e.values
            for e in orm.query(SafetyEventRow).filter_by(session_id=row.id, reason="deadline_overrun", action="hold")
        ]
    assert row.status == "tripped"
    # Late by the stop, less at most the one period (10 ms) the loop was sleeping toward its next tick
    # when it was stopped (that tick's deadline is the lateness's start: 2499.06 ms once for 2.5 s).
    assert any(values["late_ms"] >= stopped_for_s * 1e3 - 10.0 for values in holds), holds
    assert "deadline_overrun" in out.decode()
