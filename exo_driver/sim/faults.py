"""Faults to inject into the simulated finger: what breaks, when, on which channel.

Each fault is scheduled (a start time in session seconds) and its magnitudes are drawn from
a seeded generator, so a fault campaign is reproducible. Parsing lives here so the command
line and the campaign share one grammar: KIND@SECONDS[:CHANNEL].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols.records import CHANNELS

#: Sensor faults corrupt what the host reads; actuator faults change what the finger does.
SENSOR_FAULTS = ("dropout", "stuck", "spike", "sign-flip", "stall")
ACTUATOR_FAULTS = ("slip", "leak", "blocked", "spasm")
FAULT_KINDS = ("dropout", "stuck", "spike", "sign-flip", "slip", "leak", "blocked", "stall", "spasm")

#: How long each fault lasts once it starts (None: to the end of the session).
DEFAULT_DURATION_S: dict[str, float | None] = {
    "dropout": None,
    "stuck": None,
    "spike": 0.01,  # one reading (one control period)
    "sign-flip": None,
    "stall": 0.5,  # the link goes quiet for half a second
    "slip": None,
    "leak": None,
    "blocked": None,
    "spasm": 1.5,
}


class FaultSpecError(ValueError):
    """A --fault value that does not parse; the message says what is allowed."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float
    channel: str | None = None  # None: both channels
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise FaultSpecError(f"unknown fault kind {self.kind!r}; choose from {', '.join(FAULT_KINDS)}")
        if self.channel is not None and self.channel not in CHANNELS:
            raise FaultSpecError(f"unknown channel {self.channel!r}; choose proximal or distal")
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise FaultSpecError(f"fault time must be a number of seconds >= 0, got {self.at_s}")

    @property
    def lasts_s(self) -> float | None:
        return self.duration_s if self.duration_s is not None else DEFAULT_DURATION_S[self.kind]

    def active(self, t_s: float) -> bool:
        if t_s < self.at_s - 1e-9:  # session times are sums of 10 ms ticks: allow their rounding
            return False
        lasts = self.lasts_s
        return lasts is None or t_s < self.at_s + lasts - 1e-9

    def applies_to(self, channel: int) -> bool:
        return self.channel is None or self.channel == CHANNELS[channel]

    def __str__(self) -> str:
        return f"{self.kind}@{self.at_s:g}" + (f":{self.channel}" if self.channel else "")


def parse_fault(text: str) -> Fault:
    """`KIND@SECONDS[:CHANNEL]`, e.g. `stuck@12.5:distal`."""
    kind, at, rest = text.partition("@")
    if not at:
        raise FaultSpecError(f"expected KIND@SECONDS[:CHANNEL], e.g. stuck@12.5:distal, got {text!r}")
    seconds, colon, channel = rest.partition(":")
    if colon and not channel.strip():
        raise FaultSpecError(f"no channel after ':' in {text!r}; give proximal or distal, or no ':' for both")
    try:
        at_s = float(seconds)
    except ValueError:
        raise FaultSpecError(f"fault time must be a number of seconds, got {seconds!r} in {text!r}") from None
    return Fault(kind.strip(), at_s, channel.strip() or None)
