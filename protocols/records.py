"""What a session produces, as plain data shared by the driver (producer) and the record (consumer).

exo_driver must never import db and db never exo_driver; both import these types, so a
sample or a safety event has one definition. Angles in degrees, time in seconds from the
session's start on the driver's monotonic clock, effort as PWM duty in [−1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

#: Joint order everywhere a triple of angles appears.
JOINTS: tuple[str, str, str] = ("mcp", "pip", "dip")
#: Actuator channel order everywhere a pair appears: proximal FAM spans the MCP joint,
#: distal FAM spans PIP and DIP.
CHANNELS: tuple[str, str] = ("proximal", "distal")

Triple = tuple[float, float, float]
Pair = tuple[float, float]


class SessionStatus(StrEnum):
    COMPLETED = "completed"
    STOPPED = "stopped"  # the user stopped it
    TRIPPED = "tripped"  # a safety trip ended it
    INTERRUPTED = "interrupted"  # the program died mid-session (set by the record at next start)


class SafetyAction(StrEnum):
    """Graded actions, mildest first. Everything above WARN latches until acknowledged."""

    WARN = "warn"
    HOLD = "hold"  # motor off, pistons where they are
    RELEASE = "release"  # retract the pistons to the unpressured position at limited speed
    DISABLE = "disable"  # motor off for good; the session ends


@dataclass(frozen=True, slots=True)
class Sample:
    """One control tick as it happened."""

    t_s: float
    target_deg: Triple
    measured_deg: Triple  # NaN where a sensor gave nothing
    effort: Pair  # the duty actually sent, after the supervisor's gate
    piston_m: Pair
    pressure_pa: Pair
    segment: int  # index into the trajectory's segments
    true_deg: Triple | None = None  # simulation only: the finger's real angles


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """A supervisor decision: why, with what values, and what it did."""

    t_s: float
    reason: str  # a check's name, e.g. "hard_limit", "overshoot", "stale_sensor", "user_stop"
    action: SafetyAction
    message: str  # one plain sentence for a person
    values: dict[str, float] = field(default_factory=dict)
    channel: str | None = None
    joint: str | None = None


@dataclass(frozen=True, slots=True)
class StepResult:
    """How one pose of one repetition went."""

    repetition: int  # 0-based
    step: int  # 0-based index into the protocol's steps
    pose: str
    target_deg: Triple
    reached: bool
    time_to_reach_s: float | None
    max_overshoot_deg: float
    mean_error_deg: float  # mean |measured − target| over the hold, controlled joints
