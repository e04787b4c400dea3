"""The README's quick start as a new user meets it: `make run` with its default arguments, from a
folder with no .demo, in a real terminal: the home screen, S starts a session, Esc stops it, E
ends it, a pain rating, the summary, home again, Q quits with exit code 0; and the record holds
the session with its stop and the rating."""

import subprocess
from pathlib import Path

import pytest
from sqlalchemy import select

from db.audit import record_session
from db.database import open_database
from db.models import ComfortReport, SafetyEventRow, TherapySession
from tests.e2e.terminal import Window

pytestmark = pytest.mark.wall_clock  # a real terminal, a real program, real time

ROOT = Path(__file__).resolve().parents[2]
ESC = b"\x1b"
ENTER = b"\r"


@pytest.fixture
def fresh_folder(tmp_path):
    """A folder holding the project's Makefile and its installed environment and no .demo, as a
    new clone after `make` has installed it (the links keep the installation's time stamps)."""
    folder = tmp_path / "clone"
    folder.mkdir()
    for name in ("Makefile", "pyproject.toml", "requirements", ".venv"):
        (folder / name).symlink_to(ROOT / name)
    dry_run = subprocess.run(["make", "-n", "run"], cwd=folder, capture_output=True, text=True, check=True).stdout
    assert "pip install" not in dry_run, "the environment is out of date: run `make test` (or make) first"
    return folder


def test_make_run_as_the_readme_gives_it(fresh_folder, tmp_path):
    window = Window(
        ["make", "run"], cwd=fresh_folder, env={"EXO_SESSION_DATA_DIR": str(tmp_path / "data")}, columns=100, rows=32
    )
    try:
        window.read_until("Start the next session")
        window.type(b"s")
        window.read_until("STOP:")
        window.read_until("Repetition 1 of")
        window.type(ESC)
        window.read_until("You pressed STOP")
        window.type(b"e")
        window.read_until("How much pain")
        window.type(b"2")
        window.type(ENTER)
        window.read_until("Home")  # the summary's one key
        window.type(ENTER)
        window.read_until("Start the next session")
        window.type(b"q")
        assert window.exit_code() == 0
    finally:
        if window.process.poll() is None:
            window.process.kill()
        window.close()

    demo = fresh_folder / ".demo"
    left = [f"exo-session.db{end}" for end in ("-wal", "-shm") if (demo / f"exo-session.db{end}").exists()]
    assert left == []  # the app closed the record: SQLite folded its -wal back in
    engine = open_database(f"sqlite:///{demo / 'exo-session.db'}")
    try:
        with record_session(engine) as orm:
            session = orm.scalars(select(TherapySession).order_by(TherapySession.id.desc())).first()
            reasons = orm.scalars(select(SafetyEventRow.reason).where(SafetyEventRow.session_id == session.id)).all()
            pain = orm.scalar(select(ComfortReport.pain).where(ComfortReport.session_id == session.id))
    finally:
        engine.dispose()
    assert session.status == "stopped" and session.sample_count > 0
    assert "user_stop" in reasons and pain == 2
