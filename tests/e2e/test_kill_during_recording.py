"""kill -9 during a real-time recording: the file is sound, the session interrupted, and every
sample committed before the kill kept, the unfinished chunk's too: what is lost is only what came
after the writer's last commit (db/recorder.py: a flush interval, not a chunk of about a second)."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from db.audit import record_session
from db.database import open_database
from db.models import TherapySession
from db.recorder import CHUNK_SAMPLES
from db.store import session_samples
from tests.db.helpers import committed_samples
from tests.e2e.terminal import HANG_S

pytestmark = pytest.mark.wall_clock  # a real-time recording

ROOT = Path(__file__).resolve().parents[2]


def test_kill_9_keeps_every_committed_sample_and_the_file_sound(tmp_path):
    database, start_file = tmp_path / "record.db", tmp_path / "started"
    producer = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("record_in_real_time.py")), str(database), str(start_file)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + HANG_S
    while True:  # until a commit beyond the first chunk that holds an unfinished chunk: kill at once
        assert producer.poll() is None, producer.stderr.read().decode()
        assert time.monotonic() < deadline, "the writer never committed an unfinished second chunk"
        committed = committed_samples(database) if start_file.exists() else 0
        if committed > CHUNK_SAMPLES and committed % CHUNK_SAMPLES:
            break
        time.sleep(0.05)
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
    # from the first sample on, none missing (the codec keeps t_s to 10 µs)
    assert np.allclose(samples["t_s"], 0.01 * np.arange(samples["t_s"].size), rtol=0, atol=1e-5)
    print(f"recorded for {recorded_for:.3f} s, last sample at {last_t:.3f} s: {recorded_for - last_t:.3f} s lost")
    assert last_t <= recorded_for + 0.05, (last_t, recorded_for)
