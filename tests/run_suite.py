"""`make test`'s pytest runs: the CPU-bound tests and the wall-clock ones at the same time.

The CPU-bound tests spread over every core (a module stays on one worker, so its shared fixtures
run once) at nice 10. The wall-clock ones (real ptys, real-time sessions: about half a core
each, mostly waiting) run one per core at normal priority, so the scheduler gives each the core
it asks for within a tick, as a patient's computer does under background work. Their report is
printed after the CPU-bound one's, not interleaved with it. Ctrl-C reaches both (they share the
terminal's process group): each stops as pytest stops, and this waits for both.

    python tests/run_suite.py [pytest arguments, e.g. a folder]

Exit status: 0 when both passed; pytest's "nothing selected" (5, arguments naming files of one
kind only) counts as passed; otherwise the first failing run's status.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

NOTHING_SELECTED = 5
CPU_BOUND_NICENESS = 10


def main(arguments: list[str]) -> int:
    pytest = [sys.executable, "-m", "pytest", "-n", "auto", "--dist", "loadfile"]
    print("--- the CPU-bound tests, at nice 10, with the wall-clock ones beside them:", flush=True)
    with tempfile.TemporaryFile("w+") as wall_log:
        wall = subprocess.Popen([*pytest, "-m", "wall_clock", *arguments], stdout=wall_log, stderr=subprocess.STDOUT)
        cpu = subprocess.Popen(
            [*pytest, "-m", "not wall_clock", *arguments], preexec_fn=lambda: os.nice(CPU_BOUND_NICENESS)
        )
        statuses = []
        for run in (cpu, wall):
            while True:
                try:
                    statuses.append(run.wait())
                    break
                except KeyboardInterrupt:  # the runs got it too: wait for them to stop
                    continue
        wall_log.seek(0)
        print("--- the wall-clock tests, run beside those:", flush=True)
        sys.stdout.write(wall_log.read())
    failed = [status for status in statuses if status not in (0, NOTHING_SELECTED)]
    return failed[0] if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
