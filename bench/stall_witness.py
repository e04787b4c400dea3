"""A witness for machine-wide stalls: a separate process that only sleeps 1 ms at a time and
notes every gap when it did not run, so a deadline benchmark can tell a late tick of its own
from one where the whole machine stood still.

On a shared virtual machine the guest is sometimes paused by its host for tens of
milliseconds (seen here: two idle processes late by the same 50 ms at the same instant, with
no steal time, page fault or context switch counted). CLOCK_MONOTONIC is shared by every
process, so the witness's gaps and the loop's late ticks are on one time line. A late tick
that is back within the threshold once the witness's gaps are taken off lost its time to the
machine; the rest is the loop's own.
Run alone: python -m bench.stall_witness (prints its gaps as JSON when sent SIGTERM).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

GAP_S = 0.003  # asked to sleep 1 ms, woke this much later: the process was not running


def watch(running: list[bool]) -> list[tuple[float, float]]:
    gaps = []
    before = time.monotonic()
    while running[0]:
        time.sleep(0.001)
        after = time.monotonic()
        if after - before > GAP_S:
            gaps.append((before, after))
        before = after
    return gaps


class StallWitness:
    """The witness process, started before the measured loop and read after it."""

    def __init__(self) -> None:
        self._process = subprocess.Popen([sys.executable, "-m", "bench.stall_witness"], stdout=subprocess.PIPE,
                                         text=True)
        self.gaps: list[tuple[float, float]] = []

    def collect(self) -> None:
        self._process.send_signal(signal.SIGTERM)
        out, _ = self._process.communicate(timeout=60)
        self.gaps = [tuple(gap) for gap in json.loads(out)]

    def explain(self, late: list[tuple[float, float]], threshold_s: float,
                reconnects: list[tuple[float, float]] = ()) -> str:
        """How many late ticks, each (deadline, woke) in time.monotonic() seconds, the machine explains:
        those still within `threshold_s` of their deadline once the time the witness stood still
        too is taken off. `reconnects` are spans when the benchmark itself reconnected a lost link."""
        def overlap(spans, deadline, woke) -> float:
            return sum(max(0.0, min(woke, b) - max(deadline, a)) for a, b in spans)

        stalls = [(a + 0.001, b) for a, b in self.gaps]  # the witness asked for 1 ms of each gap itself
        by_reconnect = sum(overlap(reconnects, d, w) > 0 for d, w in late)
        by_machine = sum(overlap(reconnects, d, w) == 0 and w - d - overlap(stalls, d, w) <= threshold_s
                         for d, w in late)
        return (f"{len(late)} late: {by_machine} within {1e3 * threshold_s:g} ms once the time a witness process "
                f"stood still too is taken off (the machine's), "
                + (f"{by_reconnect} while the bench reconnected a lost link, " if reconnects else "")
                + f"{len(late) - by_machine - by_reconnect} of the loop's own; the witness saw {len(self.gaps)} "
                f"stalls, longest {1e3 * max((b - a for a, b in stalls), default=0):.0f} ms")


if __name__ == "__main__":
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    print(json.dumps(watch(running)))
