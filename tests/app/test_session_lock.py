"""One session at a time (app/session_lock.py): a second `exo-session run` or patient-app start
for the same patient, or on the same rig, while another program's session runs, starts nothing,
writes nothing and names the running session; another patient's session does not stop it; a
program killed while it held the lock leaves nothing behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from sqlalchemy import func, select

from app.tui.components.home import HomeScreen
from app.tui.patient_app import make_patient_app
from app.tui.settings import AppSettings
from db.audit import record_session
from db.database import open_database
from db.models import TherapySession
from tests.app.apps_support import NOW, PacedClock, Rigs, copy_database, running, text_of
from tests.cli import run_cli

RUN = ("run", "--protocol", "tendon-glide-standard", "--fast")

HOLD = """
import sys
from app.session_lock import take_session_lock
lock = take_session_lock(sys.argv[1] or None, sys.argv[2] or None, sys.argv[3], "exo-session run")
print("held", flush=True)
sys.stdin.read()  # until the test lets go (or kills this process)
"""


class Holder:
    """Another program holding a session's lock, as a running `exo-session run` does."""

    def __init__(self, record: str | None, patient: str | None, rig: str = "sim") -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-c", HOLD, record or "", patient or "", rig],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout.readline() == "held\n"  # waits until it holds the lock
        self.pid = self.process.pid

    def kill(self) -> None:
        os.kill(self.pid, signal.SIGKILL)
        self.process.wait()

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.stdin.close()
            self.process.wait()


@pytest.fixture
def holders():
    made: list[Holder] = []
    yield lambda *args, **kw: made.append(Holder(*args, **kw)) or made[-1]
    for holder in made:
        holder.close()


@pytest.fixture
def demo_db(demo_template, tmp_path) -> str:
    return copy_database(demo_template, tmp_path)


def sessions(url: str) -> int:
    engine = open_database(url)
    with record_session(engine) as orm:
        count = orm.scalar(select(func.count()).select_from(TherapySession))
    engine.dispose()
    return count


def test_a_second_run_for_the_same_patient_is_refused_and_names_the_running_one(demo_db, holders, capsys):
    holder = holders(demo_db, "demo-001")
    before = sessions(demo_db)
    ran = run_cli(capsys, *RUN, "--patient", "demo-001", "--db", demo_db)
    assert (ran.returncode, ran.stdout) == (2, "")
    assert ran.stderr.count("\n") == 1 and "Traceback" not in ran.stderr
    assert ran.stderr.startswith(
        "exo-session run: not started: a session is already running for patient demo-001: "
        "exo-session run on sim, since "
    )
    assert ran.stderr.endswith(f"(process {holder.pid})\n")
    assert sessions(demo_db) == before  # nothing written


def test_another_patients_session_does_not_stop_this_ones(demo_db, holders, capsys):
    holders(demo_db, "P-0002")
    before = sessions(demo_db)
    ran = run_cli(capsys, *RUN, "--patient", "demo-001", "--db", demo_db)
    assert ran.returncode == 0, ran.stderr
    assert sessions(demo_db) == before + 1


def test_a_program_killed_while_it_held_the_lock_leaves_the_next_start_free(demo_db, holders, capsys):
    holders(demo_db, "demo-001").kill()
    before = sessions(demo_db)
    ran = run_cli(capsys, *RUN, "--patient", "demo-001", "--db", demo_db)
    assert ran.returncode == 0, ran.stderr
    assert sessions(demo_db) == before + 1


def test_a_rig_in_use_is_refused_before_its_port_is_opened(holders, capsys, tmp_path):
    port = tmp_path / "ttyEXO"  # no such device: opening it would be another error
    holder = holders(None, None, str(port))
    ran = run_cli(capsys, "run", "--protocol", "tendon-glide-standard", "--rig", str(port))
    assert ran.returncode == 2 and ran.stderr.count("\n") == 1
    assert ran.stderr.startswith(f"exo-session run: not started: a session is already running on the rig {port}: ")
    assert ran.stderr.endswith(f"(process {holder.pid})\n")


async def test_the_patient_app_says_which_session_runs_and_starts_nothing(demo_db, holders):
    holder = holders(demo_db, "demo-001")
    engine = open_database(demo_db)
    before = sessions(demo_db)
    clock, rigs = PacedClock(), Rigs()
    app = make_patient_app(
        AppSettings(patient="demo-001"), engine=engine, rig_factory=rigs, clock_factory=lambda: clock, now=lambda: NOW
    )
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await pilot.pause()
        assert isinstance(app.screen, HomeScreen)
        problem = text_of(app, "#problem")
        assert problem.startswith("A session is already running for patient demo-001: started by exo-session run at ")
        assert problem.endswith(f"(process {holder.pid}). Let it finish, then press S again.")
        assert rigs.made == []  # the rig never started
        holder.close()  # that session ended: S starts this one
        await pilot.press("s")
        await pilot.pause()
        assert not isinstance(app.screen, HomeScreen) and len(rigs.made) == 1
    engine.dispose()
    assert sessions(demo_db) == before + 1
