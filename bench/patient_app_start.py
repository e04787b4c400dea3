"""Start of the patient app: from process start to its first screen painted (goal < 1.0 s).

Each run is a fresh `python` process that builds the app the way `exo-session` does
(settings, record opened and migrated, patient resolved) and runs it headless; the app
notes the moment it is ready (its first screen painted) and the process prints the time
from its own start. The peer is `exo-session --help` in a fresh process, start to exit:
the cost of starting the command line at all.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 1.0
RUNS = 5

CHILD = r"""
import sys, time
spawned = float(sys.argv[2])
from app.commands.patient_app_start import settings_from
from app.parser import build_parser
from app.tui.patient_app import make_patient_app

args = build_parser().parse_args(["--db", sys.argv[1], "--demo"])
app = make_patient_app(settings_from(args))

async def report(pilot):
    await pilot.pause()
    print(f"{app.ready_at - spawned:.4f}", flush=True)
    app.exit()

app.run(headless=True, auto_pilot=report, size=(100, 32))
"""


def _process_start_to_paint(db_url: str) -> float:
    """Wall time from spawning the process to the app's first screen (interpreter start included)."""
    out = subprocess.run(
        [sys.executable, "-c", CHILD, db_url, repr(time.time())], capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def _help_time() -> float:
    exo = str(Path(sys.executable).with_name("exo-session"))
    spawned = time.perf_counter()
    subprocess.run([exo, "--help"], capture_output=True, check=True)
    return time.perf_counter() - spawned


def main() -> None:
    print("patient app start: process start to first screen painted")
    with tempfile.TemporaryDirectory() as folder:
        db_url = f"sqlite:///{folder}/bench.db"
        _process_start_to_paint(db_url)  # the first run seeds the demo record; not counted
        app_runs = [_process_start_to_paint(db_url) for _ in range(RUNS)]
    help_runs = [_help_time() for _ in range(RUNS)]
    to_paint = statistics.median(app_runs)
    help_s = statistics.median(help_runs)
    print(
        f"  patient app, spawn to first screen:   {to_paint:.3f} s median of {RUNS} (best {min(app_runs):.3f} s)"
        f"  goal < {GOAL_S:.1f} s: {'met' if to_paint < GOAL_S else 'NOT met'}"
    )
    print(f"  peer: exo-session --help, spawn to exit: {help_s:.3f} s median of {RUNS}")
    print(f"  ratio app / --help: {to_paint / help_s:.2f}")


if __name__ == "__main__":
    main()
