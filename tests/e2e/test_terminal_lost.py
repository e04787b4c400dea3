"""The patient app on a real terminal that goes away mid-session, as when its window is closed
under `make run`, which passes no SIGHUP on: the session is stopped, the plungers released and
the record written, and the program ends instead of running on with nobody to see it."""

import fcntl
import os
import select
import struct
import subprocess
import termios
import time

import pytest
from sqlalchemy import select as sql

from db.audit import record_session
from db.database import open_database
from db.models import SafetyEventRow, TherapySession
from tests.emulated_rigs import EXO

pytestmark = pytest.mark.wall_clock  # a real terminal, a real program, real time

HANG_S = 60.0  # only a program that has hung takes this long


def _read_until(terminal: int, text: str) -> bytes:
    """Read the screen's bytes until `text` has been drawn (the program must never block on a full pty)."""
    seen = b""
    deadline = time.monotonic() + HANG_S
    while text.encode() not in seen:
        assert time.monotonic() < deadline, f"the app never showed {text!r}; last drawn: {seen[-300:]!r}"
        if select.select([terminal], [], [], 0.2)[0]:
            seen += os.read(terminal, 65536)
    return seen


def _in_a_window(tmp_path, *args) -> tuple[subprocess.Popen, int]:
    """`exo-session ARGS` on a new terminal (110 x 36) in a session of its own with no controlling
    terminal, so that closing the window sends it no signal, as under `make run`."""
    window, terminal = os.openpty()
    fcntl.ioctl(terminal, termios.TIOCSWINSZ, struct.pack("HHHH", 36, 110, 0, 0))
    env = {**os.environ, "TERM": "xterm-256color", "EXO_SESSION_DATA_DIR": str(tmp_path)}
    app = subprocess.Popen([EXO, *args], stdin=terminal, stdout=terminal, stderr=terminal, env=env,
                           start_new_session=True)
    os.close(terminal)
    return app, window


def _exit_code(app: subprocess.Popen) -> int:
    try:
        return app.wait(timeout=HANG_S)
    finally:
        if app.poll() is None:
            app.kill()


def test_closing_the_terminal_mid_session_stops_releases_records_and_ends_the_program(tmp_path):
    url = f"sqlite:///{tmp_path / 'record.db'}"
    app, window = _in_a_window(tmp_path, "--db", url, "--demo", "--speed", "5")
    try:
        _read_until(window, "Start the next session")
        os.write(window, b"s")
        _read_until(window, "Moving to")  # the finger is on its way into the first pose
    finally:
        os.close(window)  # the window is closed
    assert _exit_code(app) == 1  # a runtime failure: the session could not go on

    engine = open_database(url)
    try:
        with record_session(engine) as orm:
            session = orm.scalars(sql(TherapySession).order_by(TherapySession.id.desc())).first()
            events = list(orm.scalars(sql(SafetyEventRow).where(SafetyEventRow.session_id == session.id)))
    finally:
        engine.dispose()
    assert session.status == "tripped" and session.sample_count > 0, [(e.reason, e.t_s, e.message) for e in events]
    (lost,) = [e for e in events if e.reason == "terminal_lost"]
    assert lost.action == "hold" and "the terminal was closed" in lost.message


def test_the_therapists_app_ends_when_its_terminal_is_closed(tmp_path):
    app, window = _in_a_window(tmp_path, "therapist", "--db", f"sqlite:///{tmp_path / 'record.db'}")
    try:
        _read_until(window, "set the clinician's passphrase")
    finally:
        os.close(window)
    assert _exit_code(app) == 1
