"""The interface every position controller offers to the test bed and the executor."""

from __future__ import annotations

from typing import Protocol


class Controller(Protocol):
    """Maps a setpoint and a measurement (both strain) to a PWM duty in [−1, 1].

    `dt` is explicit so the caller's clock, real or synthetic, is the only clock.
    """

    def reset(self) -> None: ...

    def step(self, setpoint: float, measurement: float, dt: float) -> float: ...


def saturate(u: float, limit: float = 1.0) -> float:
    """Clamp to ±limit; a NaN effort becomes 0 (motor off), never a full-scale command."""
    if u != u:
        return 0.0
    return limit if u > limit else -limit if u < -limit else u
