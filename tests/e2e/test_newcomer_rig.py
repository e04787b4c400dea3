"""A newcomer's session over the emulated rig with the README's commands only: no calibration
of their own, so the rig's factory calibration (read at the handshake) is what makes it run."""

import os
import re
import subprocess

import pytest

from tests.e2e.relaxed_deadlines import RELAXED_ENV, relaxed
from tests.e2e.short_protocols import short_protocol_file
from tests.emulated_rigs import EXO

pytestmark = pytest.mark.wall_clock  # a real-time session over a pty


@pytest.fixture
def two_short_steps(tmp_path):
    """A pose and back: a session of about 13 seconds."""
    return short_protocol_file(tmp_path / "two-steps.toml", {"tabletop": 1.0, "straight-hand": 1.0})


@pytest.fixture
def emulate():
    """`exo-session rig emulate` exactly as the README gives it (no seed); yields its device."""
    process = subprocess.Popen([EXO, "rig", "emulate"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    path = process.stdout.readline().strip()
    assert path.startswith("/dev/"), process.stderr.read() if process.poll() is not None else path
    yield path
    process.terminate()
    assert process.wait(timeout=10) == 0


def test_run_over_a_fresh_emulator_completes_with_no_calibration_of_ones_own(
    emulate, two_short_steps, private_data_dir
):
    assert not (private_data_dir / "calibration").exists()
    # The factory calibration is the subject, not the deadline nor the link's timing: a stall of a
    # loaded test machine must not stop the session (tests/e2e/relaxed_deadlines.py).
    result = subprocess.run(
        relaxed("run", "--rig", emulate, "--protocol", two_short_steps),
        env={**os.environ, **RELAXED_ENV},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert re.search(rf"on {re.escape(emulate)}: completed after \d+\.\d s", result.stdout), result.stdout
    assert "poses reached: 2 of 2" in result.stdout
    # A tick late is recorded as a warning; on this shared test machine that is the machine's
    # stalls (docs/benchmarks.md). Any other event is a finding.
    events = result.stdout.partition("safety events:\n")[2].splitlines()
    late_tick = r" +\d+\.\d\d s  warn +deadline_overrun +A control tick ran late\."
    assert all(re.fullmatch(late_tick, event) for event in events), events
    assert not (private_data_dir / "calibration").exists()  # nothing of the user's was needed or made
