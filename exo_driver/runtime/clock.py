"""Clocks the executor is given: real monotonic time on a rig, synthetic time in tests and --fast,
and scaled time for a lively demo (the simulated finger at several times real speed)."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic scale."""

    def sleep_until(self, deadline: float) -> None:
        """Return at `deadline` (or at once if it has passed)."""


#: The most and the least of a tick that `WallPacer` spins (its window); and how fast the window
#: shrinks again after a long oversleep widened it (3 % a tick: about 1 s at 100 Hz from the most
#: to the least). Chosen with bench/pacing.py: at 100 Hz 1.3 % of a core, on time as the 1 ms spin.
SPIN_MOST_S = 0.001
SPIN_LEAST_S = 0.00005
SPIN_DECAY = 0.97
#: How far the window reaches past the longest oversleep it last saw.
SPIN_MARGIN = 1.5


class WallPacer:
    """Wakes at a wall-clock deadline: sleeps to the start of a short window before it, then spins
    through the window. A sleep wakes late by the host's timer slack and scheduling (about 0.1 ms
    on a quiet Linux host, more under load), so the window follows the oversleeps it sees: widened
    at once to SPIN_MARGIN × the latest, shrinking slowly, from SPIN_LEAST_S to SPIN_MOST_S (a
    fixed 1 ms spun a tenth of a core at 100 Hz; bench/pacing.py measures both)."""

    def __init__(self) -> None:
        self.window_s = SPIN_MOST_S

    def wait_until(self, deadline: float) -> float:
        """Return at `deadline` on time.monotonic (at once if it has passed); the time it returned."""
        remaining = deadline - time.monotonic()
        if remaining > self.window_s:
            wake = deadline - self.window_s
            time.sleep(remaining - self.window_s)
            overslept = time.monotonic() - wake
            self.window_s = min(SPIN_MOST_S, max(SPIN_LEAST_S, SPIN_MARGIN * overslept, SPIN_DECAY * self.window_s))
        while (now := time.monotonic()) < deadline:
            pass
        return now


class MonotonicClock:
    """Wall-clock pacing for a real session: `time.monotonic`, and `WallPacer`'s sleep."""

    def __init__(self) -> None:
        self._pacer = WallPacer()

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        self._pacer.wait_until(deadline)


class ScaledClock:
    """Synthetic time paced by the wall clock at `speed` times real time, for a simulated rig only.

    Session time moves only when the loop sleeps, as with `SyntheticClock`, and a sleep to a
    deadline takes (deadline − now) / speed of real time. So the simulated finger advances
    exactly one control period per tick however the host is loaded: a few wall milliseconds
    lost to another thread, multiplied by the speed, would otherwise look like a long overrun
    or a jump of the finger. When the host falls behind, session time waits for it. Speed 1
    is real time for a simulation; a real rig runs on `MonotonicClock`, where lateness is real.
    """

    def __init__(self, speed: float = 1.0) -> None:
        if not (speed > 0 and speed != float("inf")):
            raise ValueError(f"clock speed must be a finite number above 0, got {speed}")
        self.speed = speed
        self._now = 0.0
        self._wall_start = time.monotonic()
        self._pacer = WallPacer()

    def now(self) -> float:
        return self._now

    def sleep_until(self, deadline: float) -> None:
        if deadline <= self._now:
            return
        wall_deadline = self._wall_start + deadline / self.speed
        overrun = self._pacer.wait_until(wall_deadline) - wall_deadline
        self._wall_start += overrun  # woke late (or was behind): the pace resumes from here
        self._now = deadline


class SyntheticClock:
    """Time that moves only when the loop sleeps: runs sessions as fast as the CPU allows."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = start

    def now(self) -> float:
        return self._now

    def sleep_until(self, deadline: float) -> None:
        if deadline > self._now:
            self._now = deadline

    def advance(self, seconds: float) -> None:
        self._now += seconds
