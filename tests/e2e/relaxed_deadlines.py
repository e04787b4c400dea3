"""`python -m tests.e2e.relaxed_deadlines ARGS`: `exo-session ARGS`, the real program (its signals,
terminal, output, record and exit code), with the supervisor's timing checks relaxed in this
process only: the deadline checks (tests.emulated_rigs.RELAXED_DEADLINES), the stale-reading check
and the serial link's loss timeout.

For whole-program tests whose subject is not the real-time deadline (a signal, a record, a
factory calibration): on a shared, loaded test machine a stall of the machine is a correct hold
of the product, but it makes such a test's premise void. The product keeps its strict checks for
every rig; nothing here reaches it but this process. `relaxed(*args)` is the command line and
`RELAXED_ENV` what its environment needs (this folder importable wherever it runs)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: Telemetry may stop this long before a relaxed session calls the link lost: as long as the
#: relaxed deadline's hold and stale-reading wait (tests.emulated_rigs.RELAXED_DEADLINES).
RELAXED_SILENCE_S = 2.0
RELAXED_ENV = {"PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}


def relaxed(*args: str | os.PathLike[str]) -> list[str]:
    """The command line of `exo-session ARGS` with relaxed timing checks (run it with RELAXED_ENV)."""
    return [sys.executable, "-m", "tests.e2e.relaxed_deadlines", *map(str, args)]


def relax_timing_checks() -> None:
    """Every session this process builds without a supervisor config of its own gets the relaxed one."""
    from exo_driver.real_rig import serial_link
    from exo_driver.runtime import session_builder
    from tests.emulated_rigs import RELAXED_DEADLINES

    strict = session_builder.build_executor

    def build_executor(*args, supervisor_config=None, **kwargs):
        return strict(*args, supervisor_config=supervisor_config or RELAXED_DEADLINES, **kwargs)

    session_builder.build_executor = build_executor
    serial_link.LINK_TIMEOUT_S = RELAXED_SILENCE_S


if __name__ == "__main__":
    relax_timing_checks()
    from app.cli import main  # imported after: the commands import build_executor when they run

    sys.exit(main())
