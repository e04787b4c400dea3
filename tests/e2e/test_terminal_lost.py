"""The patient app on a real terminal that goes away mid-session, as when its window is closed
under `make run`, which passes no SIGHUP on: the session is stopped, the plungers released and
the record written, and the program ends instead of running on with nobody to see it."""

import pytest
from sqlalchemy import select as sql

from db.audit import record_session
from db.database import open_database
from db.demo import demo_signer
from db.models import SafetyEventRow, TherapySession
from tests.e2e.terminal import Window
from tests.emulated_rigs import EXO

pytestmark = pytest.mark.wall_clock  # a real terminal, a real program, real time


def _in_a_window(tmp_path, *args) -> Window:
    return Window([EXO, *args], env={"EXO_SESSION_DATA_DIR": str(tmp_path)})


def test_closing_the_terminal_mid_session_stops_releases_records_and_ends_the_program(tmp_path):
    url = f"sqlite:///{tmp_path / 'record.db'}"
    window = _in_a_window(tmp_path, "--db", url, "--demo", "--speed", "5")
    try:
        window.read_until("Start the next session")
        window.type(b"s")
        window.read_until("Moving to")  # the finger is on its way into the first pose
    finally:
        window.close()
    assert window.exit_code() == 1  # a runtime failure: the session could not go on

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
    url = f"sqlite:///{tmp_path / 'record.db'}"
    demo_signer(open_database(url))  # a clinician to log in as: the app opens only then
    window = _in_a_window(tmp_path, "therapist", "--db", url)
    try:
        window.read_until("Therapist login")
    finally:
        window.close()
    assert window.exit_code() == 1
