"""Witnesses for stalls of the machine itself: one process pinned to each CPU that only sleeps
1 ms at a time and notes every gap when it did not run, so a deadline benchmark can tell a late
tick of its own from one where the CPU it ran on stood still.

On a shared virtual machine the host pauses the guest's virtual CPUs, one at a time or all
together, for milliseconds to tens of milliseconds (seen here: idle processes pinned to the two
CPUs late by 5–11 ms at moments the other CPU ran on; both late by the same 50 ms at others;
no steal time, page fault or context switch counted). Each witness runs at the highest
real-time priority (SCHED_FIFO, above the loop's own) when allowed, so nothing in the guest, our
own threads included, can keep it waiting: a gap of its own is then its CPU not running at all.
CLOCK_MONOTONIC is shared by every process, so the witnesses' gaps and the loop's late ticks are
on one time line. A late tick that
is back within the threshold once the gaps of its CPUs are taken off lost its
time to the machine; the rest is the loop's own. Two CPUs can be on a tick's path: the one
the loop went to sleep on, whose timer wakes it, and the one it woke on.
Run alone: python -m bench.stall_witness CPU (prints its gaps as JSON when sent SIGTERM).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import time

GAP_S = 0.003  # asked to sleep 1 ms, woke this much later: the CPU was not running
_libc = ctypes.CDLL(None, use_errno=True)


def current_cpu() -> int:
    """The CPU the calling thread runs on now (glibc's sched_getcpu)."""
    return _libc.sched_getcpu()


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


def _become_witness(cpu: int) -> bool:
    """Pin this process to `cpu` and raise it to real-time priority; False if that is not allowed."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(os.sched_get_priority_max(os.SCHED_FIFO)))
    except PermissionError:
        return False
    return True


class StallWitness:
    """One witness per CPU, started before the measured loop and read after it."""

    def __init__(self) -> None:
        self._processes = {
            cpu: subprocess.Popen(
                [sys.executable, "-m", "bench.stall_witness", str(cpu)], stdout=subprocess.PIPE, text=True
            )
            for cpu in sorted(os.sched_getaffinity(0))
        }
        self.gaps: dict[int, list[tuple[float, float]]] = {}
        self.real_time = True

    def collect(self) -> None:
        for cpu, process in self._processes.items():
            process.send_signal(signal.SIGTERM)
            out, _ = process.communicate(timeout=60)
            report = json.loads(out)
            self.gaps[cpu] = [(a + 0.001, b) for a, b in report["gaps"]]  # the witness asked for 1 ms of each gap
            self.real_time &= report["real_time"]

    def explain(
        self,
        late: list[tuple[float, float, tuple[int, ...]]],
        threshold_s: float,
        reconnects: list[tuple[float, float]] = (),
    ) -> str:
        """Sort late ticks by what the witnesses saw. Each is (deadline, woke, cpus) in time.monotonic()
        seconds, with the CPUs the loop's thread used: the one it went to sleep on (its timer fires
        there) and the one it woke on. A tick back within `threshold_s` of its deadline once the time
        those CPUs stood still is taken off is the machine's. One back within it only once the other
        CPUs' stalls are taken off too may be: a thread holding the GIL there was stopped with it, or
        was not. `reconnects` are spans when the benchmark itself reconnected a lost link."""
        every_cpu = tuple(self.gaps)
        counts = {"reconnect": 0, "loop_cpus": 0, "other_cpu": 0, "own": 0}
        own = []  # each: how late, and how much of that any CPU stood still
        for d, w, cpus in late:
            if _overlap(reconnects, d, w) > 0:
                counts["reconnect"] += 1
            elif w - d - self._stalled(cpus, d, w) <= threshold_s:
                counts["loop_cpus"] += 1
            elif w - d - (stalled := self._stalled(every_cpu, d, w)) <= threshold_s:
                counts["other_cpu"] += 1
            else:
                counts["own"] += 1
                own.append(f"{1e3 * (w - d):.1f} ms late, {1e3 * stalled:.1f} ms of it stalled")
        longest = max((b - a for gaps in self.gaps.values() for a, b in gaps), default=0.0)
        priority = "real-time" if self.real_time else "normal-priority (not allowed real time: weaker evidence)"
        return (
            f"{len(late)} late: {counts['loop_cpus']} the machine's (on time once the time the loop's "
            f"CPUs stood still is taken off), {counts['other_cpu']} only once the other CPU's stalls are "
            f"taken off too (a thread holding the GIL stopped there, or not), "
            + (f"{counts['reconnect']} while the bench reconnected a lost link, " if reconnects else "")
            + f"{counts['own']} of the loop's own"
            + (f" ({'; '.join(own[:5])})" if own else "")
            + f"; the {len(self.gaps)} {priority} witnesses saw "
            f"{sum(map(len, self.gaps.values()))} stalls, longest {1e3 * longest:.0f} ms"
        )

    def _stalled(self, cpus: tuple[int, ...], deadline: float, woke: float) -> float:
        """Seconds between deadline and woke when any of `cpus` stood still (overlapping gaps counted once)."""
        spans = sorted(gap for cpu in set(cpus) for gap in self.gaps.get(cpu, []))
        merged: list[tuple[float, float]] = []
        for a, b in spans:
            if merged and a <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], b))
            else:
                merged.append((a, b))
        return _overlap(merged, deadline, woke)


def _overlap(spans, deadline: float, woke: float) -> float:
    return sum(max(0.0, min(woke, b) - max(deadline, a)) for a, b in spans)


if __name__ == "__main__":
    real_time = _become_witness(int(sys.argv[1]))
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    print(json.dumps({"real_time": real_time, "gaps": watch(running)}))
