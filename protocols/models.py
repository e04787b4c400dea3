"""A tendon-glide protocol as a therapist writes it, validated strictly and immutable once made;
and its plan, which the validation times and protocols.trajectory fills in on the control grid.

Strict mode: text where a number belongs, a true/false where a count belongs and a
fraction where a whole number belongs are refused, never coerced; NaN and infinities are
refused; unknown fields are refused. A target outside the protocol's own range limits is an
error, never silently clamped. Every rule and its reason is in docs/protocols.md.

The plan: the session starts at straight-hand, and for each repetition moves to each step's
target (a warm-up cycle part of the way along the finger's path) and holds it; between repetitions it returns to straight-hand
and rests; it ends back at straight-hand. Each move is timed so that no joint passes its speed
cap on a minimum-jerk curve. Every target is clamped to the range limits as defence in depth
(validation already refused targets outside them, so for a valid protocol the clamp never acts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from protocols.errors import rule_violation
from protocols.finger_path import along_path, off_path
from protocols.poses import PHYSIOLOGICAL_LIMITS_DEG, POSE_DEFAULTS_DEG, STRAIGHT_HAND, STRAIGHT_HAND_DEG, PoseName
from protocols.records import JOINTS, Triple

#: No session may be planned longer than an hour, whatever its max_session_s.
LONGEST_SESSION_S = 3600.0
#: A therapist raises the version at every change: a million is more than a career's edits, and
#: far inside the record's version column (a 32-bit integer on PostgreSQL).
HIGHEST_VERSION = 1_000_000
#: The control grid's rate: setpoints and samples per second.
RATE_HZ = 100
#: No transition is shorter than this, even one that moves nothing: the shortest a therapist may write.
MIN_TRANSITION_S = 0.5
#: Peak speed of a minimum-jerk move over distance D in time T is 1.875 D / T (at T/2).
MIN_JERK_PEAK_SPEED_FACTOR = 1.875

SegmentKind = Literal["transition", "hold", "rest"]


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)


McpDeg = Annotated[float, Field(ge=PHYSIOLOGICAL_LIMITS_DEG["mcp"][0], le=PHYSIOLOGICAL_LIMITS_DEG["mcp"][1])]
PipDeg = Annotated[float, Field(ge=PHYSIOLOGICAL_LIMITS_DEG["pip"][0], le=PHYSIOLOGICAL_LIMITS_DEG["pip"][1])]
DipDeg = Annotated[float, Field(ge=PHYSIOLOGICAL_LIMITS_DEG["dip"][0], le=PHYSIOLOGICAL_LIMITS_DEG["dip"][1])]


class JointRange(_Strict):
    """The therapist's limits for one joint, inside the physiological bounds of its subclass."""

    min_deg: float
    max_deg: float

    @model_validator(mode="after")
    def _ordered_around_straight(self) -> JointRange:
        if not self.min_deg < self.max_deg:
            raise rule_violation(
                "max_deg", f"{self.max_deg:g} deg is not above min_deg {self.min_deg:g} deg; allowed: min_deg < max_deg"
            )
        if self.min_deg > STRAIGHT_HAND_DEG[0]:
            raise rule_violation(
                "min_deg",
                f"{self.min_deg:g} deg leaves out straight-hand (0 deg), where every "
                "session starts, rests and ends; allowed: min_deg <= 0",
            )
        if self.max_deg <= STRAIGHT_HAND_DEG[0]:
            raise rule_violation("max_deg", f"{self.max_deg:g} deg allows no flexion; allowed: max_deg > 0")
        return self


class McpRange(JointRange):
    min_deg: McpDeg
    max_deg: McpDeg


class PipRange(JointRange):
    min_deg: PipDeg
    max_deg: PipDeg


class DipRange(JointRange):
    min_deg: DipDeg
    max_deg: DipDeg


class RangeLimits(_Strict):
    """Per-joint limits no target may pass; the supervisor trips on measured angles beyond them."""

    mcp: McpRange
    pip: PipRange
    dip: DipRange

    def of(self, joint: str) -> JointRange:
        ranges: dict[str, JointRange] = {"mcp": self.mcp, "pip": self.pip, "dip": self.dip}
        return ranges[joint]


class JointTargets(_Strict):
    """Per-joint overrides of a pose's default target; a joint left out keeps the default."""

    mcp_deg: McpDeg | None = None
    pip_deg: PipDeg | None = None
    dip_deg: DipDeg | None = None


class Step(_Strict):
    """Move to a pose, then hold it. The transition is timed by `transition_s`, by
    `max_speed_deg_s`, or (neither given) by the protocol's `max_joint_speed_deg_s`."""

    pose: PoseName = Field(description="the pose to move to")
    hold_s: Annotated[float, Field(ge=0, le=120)] = Field(description="how long the pose is held, seconds")
    transition_s: Annotated[float, Field(ge=0.5, le=60)] | None = Field(
        None, description="how long the move takes, seconds; lengthened where it would pass the speed cap"
    )
    max_speed_deg_s: Annotated[float, Field(ge=5, le=90)] | None = Field(
        None, description="peak joint speed of the move, degrees per second, at most max_joint_speed_deg_s"
    )
    targets: JointTargets | None = Field(None, description="per-joint overrides of the pose's default target")

    @model_validator(mode="after")
    def _one_timing(self) -> Step:
        if self.transition_s is not None and self.max_speed_deg_s is not None:
            raise rule_violation(
                "max_speed_deg_s", "give transition_s or max_speed_deg_s, not both; allowed: one of them, or neither"
            )
        return self

    def overrides(self, joint: str) -> bool:
        """Whether this step sets `joint`'s target itself rather than taking the pose's default."""
        return self.targets is not None and getattr(self.targets, f"{joint}_deg") is not None

    @property
    def target_deg(self) -> Triple:
        """The pose's default target with this step's overrides, (mcp, pip, dip)."""
        overrides = self.targets or JointTargets()
        default = POSE_DEFAULTS_DEG[self.pose]
        mcp, pip, dip = (
            d if o is None else o
            for d, o in zip(default, (overrides.mcp_deg, overrides.pip_deg, overrides.dip_deg), strict=True)
        )
        return mcp, pip, dip


class Protocol(_Strict):
    """A whole session: `repetitions` passes through `steps`, rests between them."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[a-z0-9]+(-[a-z0-9]+)*$")] = Field(
        description="slug: lowercase letters, digits and single hyphens"
    )
    version: Annotated[int, Field(ge=1, le=HIGHEST_VERSION)] = Field(
        description="raised by the therapist at every change"
    )
    description: Annotated[str, Field(max_length=500)] = ""
    repetitions: Annotated[int, Field(ge=1, le=50)] = Field(description="passes through the steps")
    rest_s: Annotated[float, Field(ge=0, le=300)] = Field(
        description="rest at straight-hand between repetitions, seconds"
    )
    warmup_cycles: Annotated[int, Field(ge=0, le=50)] = Field(
        description="first repetitions with a reduced range, at most repetitions; cycle k of N pulls each tendon (k+1)/(N+1) of the way"
    )
    overshoot_tolerance_deg: Annotated[float, Field(ge=0.5, le=20)] = Field(
        description="how far a measured angle may pass its target before the supervisor trips, degrees"
    )
    max_session_s: Annotated[float, Field(ge=60, le=LONGEST_SESSION_S)] = Field(
        description="the planned session must fit in this, seconds"
    )
    max_joint_speed_deg_s: Annotated[float, Field(ge=5, le=90)] = Field(
        30.0, description="peak speed of any joint in any move, degrees per second"
    )
    range_limits: RangeLimits = Field(description="per-joint limits no target may pass")
    steps: Annotated[tuple[Step, ...], Field(min_length=1, max_length=20, strict=False)] = Field(
        description="the poses of one repetition, in order"
    )

    def warmup_fraction(self, repetition: int) -> float:
        """How far from straight-hand towards each target repetition `repetition` (0-based) goes.

        Warm-up cycle k of N pulls each tendon (k + 1)/(N + 1) of its excursion, a linear
        widening as a CPM machine's, with the PIP and DIP where the finger's path puts them
        (protocols/finger_path.py); every later repetition goes the whole way.
        """
        if repetition < self.warmup_cycles:
            return (repetition + 1) / (self.warmup_cycles + 1)
        return 1.0

    @model_validator(mode="after")
    def _consistent(self) -> Protocol:
        if self.warmup_cycles > self.repetitions:
            raise rule_violation(
                "warmup_cycles",
                f"{self.warmup_cycles} is more than repetitions ({self.repetitions}); allowed: 0 to {self.repetitions}",
            )
        for index, step in enumerate(self.steps):
            self._check_step(index, step)
        planned_s = planned_duration_s(self)
        if planned_s > self.max_session_s:
            remedy = (
                f"max_session_s of at least {planned_s:g} s, or " if planned_s <= LONGEST_SESSION_S else ""
            ) + "fewer repetitions or shorter holds, rests and transitions"
            raise rule_violation(
                "max_session_s",
                f"the planned session takes {planned_s:g} s, more than "
                f"max_session_s {self.max_session_s:g} s; allowed: {remedy}",
            )
        return self

    def _check_step(self, index: int, step: Step) -> None:
        if step.max_speed_deg_s is not None and step.max_speed_deg_s > self.max_joint_speed_deg_s:
            raise rule_violation(
                f"steps[{index}].max_speed_deg_s",
                f"{step.max_speed_deg_s:g} deg/s is above the protocol's max_joint_speed_deg_s "
                f"{self.max_joint_speed_deg_s:g} deg/s; allowed: a number from 5 to "
                f"{self.max_joint_speed_deg_s:g} deg/s",
            )
        for joint, target in zip(JOINTS, step.target_deg, strict=True):
            limits = self.range_limits.of(joint)
            if limits.min_deg <= target <= limits.max_deg:
                continue
            span = f"{limits.min_deg:g} to {limits.max_deg:g} deg"
            if step.overrides(joint):
                raise rule_violation(
                    f"steps[{index}].targets.{joint}_deg",
                    f"{target:g} deg is outside range_limits.{joint}; allowed: {span}",
                )
            raise rule_violation(
                f"steps[{index}].pose",
                f"{step.pose}'s default {joint} target {target:g} deg is outside "
                f"range_limits.{joint}; allowed: set steps[{index}].targets.{joint}_deg "
                f"within {span}, or widen range_limits.{joint}",
            )
        self._check_on_path(index, step)

    def _check_on_path(self, index: int, step: Step) -> None:
        """Refuse a PIP/DIP target the nominal finger would hold past it by more than the
        tolerance (protocols/finger_path.py): one tendon bends both joints, the finger decides how."""
        tolerance = self.overshoot_tolerance_deg
        highest = (self.range_limits.pip.max_deg, self.range_limits.dip.max_deg)
        off = off_path(step.target_deg, tolerance, highest)
        if off is None:
            return
        _, pip, dip = off.predicted
        field = f"steps[{index}].targets" if step.overrides("pip") or step.overrides("dip") else f"steps[{index}].pose"
        asked_pip, asked_dip = step.target_deg[1:]
        gentler = (
            ""
            if off.gentler is None
            else f", or bending neither joint further than asked: pip_deg = {off.gentler[0]:g}, dip_deg = {off.gentler[1]:g}"
        )
        raise rule_violation(
            field,
            f"{step.pose} asks PIP {asked_pip:g} deg with DIP {asked_dip:g} deg, which one tendon bends together: "
            f"this finger would hold PIP at {pip:.0f} deg and DIP at {dip:.0f} deg, its {off.joint.upper()} "
            f"{off.past_deg:.1f} deg past the target (tolerance {tolerance:g} deg); allowed: a target on the "
            f"finger's path, the nearest pip_deg = {off.nearest[0]:g}, dip_deg = {off.nearest[1]:g}{gentler}",
        )


def protocol_json_schema() -> dict[str, Any]:
    """The JSON Schema of a protocol file's content (shapes and bounds; the loader adds the
    cross-field rules: ordering, warm-up, targets inside range limits, duration)."""
    return Protocol.model_json_schema()


@dataclass(frozen=True)
class Piece:
    """One move, hold or rest of the plan, as long as it lasts on the control grid."""

    kind: SegmentKind
    repetition: int
    step: int | None
    pose: str | None
    samples: int
    start_deg: Triple
    target_deg: Triple


def _transition_time_s(distance_deg: float, step: Step | None, protocol: Protocol) -> float:
    """How long a move over `distance_deg` (the farthest-moving joint) takes.

    A step's `max_speed_deg_s`, else the protocol's `max_joint_speed_deg_s`, caps the peak
    speed; a step's `transition_s` is a wish that the cap may lengthen, never shorten.
    """
    if step is not None and step.max_speed_deg_s is not None:
        cap, wanted = step.max_speed_deg_s, MIN_TRANSITION_S
    else:
        cap = protocol.max_joint_speed_deg_s
        wanted = step.transition_s if step is not None and step.transition_s is not None else MIN_TRANSITION_S
    return max(wanted, MIN_JERK_PEAK_SPEED_FACTOR * distance_deg / cap)


def planned_duration_s(protocol: Protocol, rate_hz: int = RATE_HZ) -> float:
    """The session's length on the grid, without building it (validation uses this)."""
    return sum(piece.samples for piece in plan(protocol, rate_hz)) / rate_hz


def plan(protocol: Protocol, rate_hz: int = RATE_HZ) -> list[Piece]:
    """The session's moves, holds and rests in order, each with its length in samples."""
    low = np.array([protocol.range_limits.of(j).min_deg for j in JOINTS])
    high = np.array([protocol.range_limits.of(j).max_deg for j in JOINTS])
    straight = np.array(STRAIGHT_HAND_DEG)

    def clamped(target: np.ndarray) -> Triple:
        mcp, pip, dip = (float(v) for v in np.clip(target, low, high))
        return mcp, pip, dip

    home = clamped(straight)
    pieces: list[Piece] = []
    position = home

    def move(to: Triple, repetition: int, index: int | None, pose: str, step: Step | None) -> None:
        nonlocal position
        distance = max(abs(a - b) for a, b in zip(to, position, strict=True))
        samples = math.ceil(_transition_time_s(distance, step, protocol) * rate_hz)  # up: never faster than the cap
        pieces.append(Piece("transition", repetition, index, pose, samples, position, to))
        position = to

    rest_samples = round(protocol.rest_s * rate_hz)
    for repetition in range(protocol.repetitions):
        if repetition > 0 and rest_samples > 0:
            if position != home:
                move(home, repetition - 1, None, STRAIGHT_HAND, None)
            pieces.append(Piece("rest", repetition - 1, None, None, rest_samples, home, home))
        fraction = protocol.warmup_fraction(repetition)
        for index, step in enumerate(protocol.steps):
            target = clamped(np.array(along_path(step.target_deg, fraction)))
            move(target, repetition, index, step.pose, step)
            hold_samples = round(step.hold_s * rate_hz)
            if hold_samples > 0:
                pieces.append(Piece("hold", repetition, index, step.pose, hold_samples, target, target))
    if position != home:
        move(home, protocol.repetitions - 1, None, STRAIGHT_HAND, None)
    return pieces
