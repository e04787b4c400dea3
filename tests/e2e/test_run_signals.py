"""A signal to `exo-session run` is its STOP button, as README says of Ctrl-C: the motors off at the
next tick, the release, a `user_stop` event, the session ended and recorded, the summary, exit 0.
SIGTERM (a service manager) and SIGHUP (a closed terminal) do the same instead of killing the
program mid-move."""

import signal
import subprocess

import pytest
from sqlalchemy import select

from db.audit import record_session
from db.database import open_database
from db.models import SafetyEventRow, TherapySession
from tests.e2e.relaxed_deadlines import RELAXED_ENV, relaxed
from tests.e2e.terminal import Window
from tests.emulated_rigs import EXO

pytestmark = pytest.mark.wall_clock  # a real terminal, a real-time session
PASSPHRASE = "jane's long passphrase"


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda n: n.name)
def test_a_signal_stops_releases_records_and_summarises_the_session(tmp_path, number):
    url = f"sqlite:///{tmp_path / 'record.db'}"
    for command, passphrases in (
        (["clinician", "add", "ot-jane", "--name", "Jane", "--admin"], 2),
        (["patient", "add", "P-1", "--name", "Ann Example"], 1),
        (["assign", "--patient", "P-1", "--protocol", "tendon-glide-standard"], 1),
    ):
        subprocess.run(
            [EXO, *command, "--passphrase-stdin", "--db", url],
            input=f"{PASSPHRASE}\n" * passphrases,
            text=True,
            check=True,
            capture_output=True,
        )
    # The signal is the subject, not the deadline: a stall of a loaded test machine must neither
    # stop the session before the signal nor add a late-tick event (tests/e2e/relaxed_deadlines.py).
    window = Window(
        relaxed("run", "--protocol", "tendon-glide-standard", "--patient", "P-1", "--db", url),
        env={"EXO_SESSION_DATA_DIR": str(tmp_path), **RELAXED_ENV},
    )
    try:
        window.read_until("%")  # the progress line: the session is running
        window.process.send_signal(number)
        window.read_until("stopped after")
        window.read_until("user_stop")
        assert window.exit_code() == 0
    finally:
        window.close()

    engine = open_database(url)
    try:
        with record_session(engine) as orm:
            session = orm.scalars(select(TherapySession)).one()
            events = orm.scalars(select(SafetyEventRow).where(SafetyEventRow.session_id == session.id)).all()
    finally:
        engine.dispose()
    assert session.status == "stopped" and session.ended_at is not None and session.sample_count > 0
    assert [(e.reason, e.action) for e in events] == [("user_stop", "hold")]
