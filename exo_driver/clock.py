"""Clocks the executor is given: real monotonic time on a rig, synthetic time in tests and --fast."""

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
