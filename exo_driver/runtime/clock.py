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


class MonotonicClock:
    """Wall-clock pacing for a real session: `time.monotonic` and a sleep that wakes early and spins."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining > 0.002:
            time.sleep(remaining - 0.001)
        while time.monotonic() < deadline:
            pass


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

    def now(self) -> float:
        return self._now

    def sleep_until(self, deadline: float) -> None:
        if deadline <= self._now:
            return
        wall_deadline = self._wall_start + deadline / self.speed
        remaining = wall_deadline - time.monotonic()
        if remaining > 0.002:
            time.sleep(remaining - 0.001)
        while (overrun := time.monotonic() - wall_deadline) < 0.0:
            pass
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
