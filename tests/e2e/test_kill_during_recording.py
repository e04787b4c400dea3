"""kill -9 during a real-time recording: the file is sound, the session interrupted, every chunk
committed before the kill kept, and at most ~1 s lost."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from db.audit import record_session
from db.database import open_database
from db.models import TherapySession
from db.store import session_samples

pytestmark = pytest.mark.wall_clock  # a real-time recording, killed after a wall-clock wait

ROOT = Path(__file__).resolve().parents[2]
RECORD_SECONDS = 3.0


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    database, start_file = tmp_path / "record.db", tmp_path / "started"
    producer = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("record_in_real_time.py")), str(database), str(start_file)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while not start_file.exists():
        assert producer.poll() is None, producer.stderr.read().decode()
        assert time.monotonic() < deadline, "the producer never started recording"
        time.sleep(0.05)
    time.sleep(RECORD_SECONDS)
    committed = _committed_samples(database)  # read beside the writer (WAL): what is in the record now
    producer.send_signal(signal.SIGKILL)
    killed_at = time.time()
    producer.wait()  # reaped: its pid is gone
    assert producer.returncode == -signal.SIGKILL
    recorded_for = killed_at - float(start_file.read_text())

    with sqlite3.connect(database) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchall() == [("ok",)]

    engine = open_database(f"sqlite:///{database}")
    with record_session(engine) as orm:
        session = orm.query(TherapySession).one()
    assert session.status == "interrupted"
    samples = session_samples(engine, session.id)
    last_t = float(samples["t_s"][-1])
    assert samples["t_s"].size == session.sample_count > 100
    assert samples["t_s"].size >= committed  # nothing committed before the kill is lost
    print(f"recorded for {recorded_for:.3f} s, last sample at {last_t:.3f} s: {recorded_for - last_t:.3f} s lost")
    assert recorded_for - 1.0 <= last_t <= recorded_for + 0.05, (last_t, recorded_for)


def _committed_samples(database: Path) -> int:
    with sqlite3.connect(database) as raw:
        return raw.execute("SELECT coalesce(sum(sample_count), 0) FROM sample_chunks").fetchone()[0]
