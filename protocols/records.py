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
    """How one pose of one repetition went, per joint: reached means every joint was held
    within the protocol's overshoot tolerance of its target."""

    repetition: int  # 0-based
    step: int  # 0-based index into the protocol's steps
    pose: str
    target_deg: Triple
    reached: bool
    time_to_reach_s: float | None  # until every joint was first within tolerance
    max_overshoot_deg: float  # the largest excursion of any joint past its target
    mean_error_deg: float  # mean |measured − target| over the hold and the three joints
    #: The angle each joint held (the median over the hold) and its largest excursion past the
    #: target it was flexed to (≥ 0). None in sessions recorded before they were kept.
    held_deg: Triple | None = None
    past_target_deg: Triple | None = None

    @property
    def error_deg(self) -> Triple | None:
        """Held minus target, per joint: positive is further flexed than asked."""
        if self.held_deg is None:
            return None
        mcp, pip, dip = (h - t for h, t in zip(self.held_deg, self.target_deg, strict=True))
        return mcp, pip, dip


def why_not_reached(result: StepResult, tolerance_deg: float) -> str:
    """Why a step was not reached, in words: each joint held outside the tolerance, e.g. "held
    PIP 89° against 63°, DIP 0° against 47°: this finger bends its middle joint first".
    Empty when every joint was within it (or the session predates per-joint figures)."""
    error = result.error_deg
    if result.held_deg is None or error is None:
        return ""
    outside = [
        f"{joint.upper()} {held:.0f}° against {target:.0f}°"
        for joint, held, target, e in zip(JOINTS, result.held_deg, result.target_deg, error, strict=True)
        if abs(e) > tolerance_deg
    ]
    if not outside:
        return ""
    why = ""
    if error[1] > tolerance_deg and error[2] < -tolerance_deg:
        why = ": this finger bends its middle joint first"
    elif error[2] > tolerance_deg and error[1] < -tolerance_deg:
        why = ": this finger bends its end joint first"
    return "held " + ", ".join(outside) + why
