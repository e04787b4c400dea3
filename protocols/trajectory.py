"""A protocol as setpoints on the control grid: what the executor feeds the controller each tick.

The session starts at straight-hand, and for each repetition moves to each step's target
(scaled by the warm-up) and holds it; between repetitions it returns to straight-hand and
rests; it ends back at straight-hand. Transitions are minimum-jerk (quintic) curves, zero
velocity and acceleration at both ends, timed so no joint passes its speed cap. Every target
is clamped to the range limits as defence in depth (validation already refused targets
outside them, so for a valid protocol the clamp never acts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from protocols.poses import STRAIGHT_HAND, STRAIGHT_HAND_DEG
from protocols.records import JOINTS, Triple

if TYPE_CHECKING:
    from protocols.models import Protocol, Step

RATE_HZ = 100
#: No transition is shorter than this, even one that moves nothing: the shortest a therapist may write.
MIN_TRANSITION_S = 0.5
#: Peak speed of a minimum-jerk move over distance D in time T is 1.875 D / T (at T/2).
MIN_JERK_PEAK_SPEED_FACTOR = 1.875

SegmentKind = Literal["transition", "hold", "rest"]


@dataclass(frozen=True)
class Segment:
    kind: SegmentKind
    repetition: int  # 0-based
    step: int | None  # 0-based index into protocol.steps; None for a rest and the returns to straight-hand
    pose: str | None  # the pose moved to or held; None for a rest
    start_index: int  # first sample of the segment (inclusive)
    stop_index: int  # exclusive
    target_deg: Triple  # the pose target this segment moves to or holds, after warm-up scaling and clamping


@dataclass(frozen=True)
class Trajectory:
    t_s: np.ndarray  # (N,) float64: 0, 0.01, 0.02, ...
    targets_deg: np.ndarray  # (N, 3) float64, columns mcp, pip, dip
    segment_index: np.ndarray  # (N,) int32 index into segments
    segments: tuple[Segment, ...]
    duration_s: float  # the time of the last sample


@dataclass(frozen=True)
class _Piece:
    """A segment before it is placed on the grid."""

    kind: SegmentKind
    repetition: int
    step: int | None
    pose: str | None
    samples: int
    start_deg: Triple
    target_deg: Triple


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Share of the way covered at normalised time tau in [0, 1]: 10τ³ − 15τ⁴ + 6τ⁵."""
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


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
    return sum(piece.samples for piece in _pieces(protocol, rate_hz)) / rate_hz


def build_trajectory(protocol: Protocol, rate_hz: int = RATE_HZ) -> Trajectory:
    pieces = _pieces(protocol, rate_hz)
    lengths = np.array([p.samples for p in pieces], dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    total = int(lengths.sum()) + 1  # the closing sample, back at straight-hand
    segment_index = np.repeat(np.arange(len(pieces), dtype=np.int32), lengths)
    segment_index = np.append(segment_index, np.int32(len(pieces) - 1))

    begin = np.array([p.start_deg for p in pieces])
    end = np.array([p.target_deg for p in pieces])
    local = np.arange(total) - starts[segment_index]
    tau = local / lengths[segment_index]  # in [0, 1); 1 only at the closing sample. Holds and rests: begin == end
    targets = begin[segment_index] + (end - begin)[segment_index] * minimum_jerk(tau)[:, None]

    segments = [
        Segment(p.kind, p.repetition, p.step, p.pose, int(start), int(start + p.samples), p.target_deg)
        for p, start in zip(pieces, starts)
    ]
    segments[-1] = replace(segments[-1], stop_index=total)  # the closing sample
    t_s = np.arange(total) / rate_hz
    for array in (t_s, targets, segment_index):
        array.flags.writeable = False  # shared by the control loop and the UI: nobody edits it
    return Trajectory(t_s, targets, segment_index, tuple(segments), (total - 1) / rate_hz)


def _pieces(protocol: Protocol, rate_hz: int) -> list[_Piece]:
    low = np.array([protocol.range_limits.of(j).min_deg for j in JOINTS])
    high = np.array([protocol.range_limits.of(j).max_deg for j in JOINTS])
    straight = np.array(STRAIGHT_HAND_DEG)

    def clamped(target: np.ndarray) -> Triple:
        return tuple(float(v) for v in np.clip(target, low, high))  # type: ignore[return-value]

    home = clamped(straight)
    pieces: list[_Piece] = []
    position = home

    def move(to: Triple, repetition: int, index: int | None, pose: str, step: Step | None) -> None:
        nonlocal position
        distance = max(abs(a - b) for a, b in zip(to, position))
        samples = math.ceil(_transition_time_s(distance, step, protocol) * rate_hz)  # up: never faster than the cap
        pieces.append(_Piece("transition", repetition, index, pose, samples, position, to))
        position = to

    rest_samples = round(protocol.rest_s * rate_hz)
    for repetition in range(protocol.repetitions):
        if repetition > 0 and rest_samples > 0:
            if position != home:
                move(home, repetition - 1, None, STRAIGHT_HAND, None)
            pieces.append(_Piece("rest", repetition - 1, None, None, rest_samples, home, home))
        fraction = protocol.warmup_fraction(repetition)
        for index, step in enumerate(protocol.steps):
            target = clamped(straight + fraction * (np.array(step.target_deg) - straight))
            move(target, repetition, index, step.pose, step)
            hold_samples = round(step.hold_s * rate_hz)
            if hold_samples > 0:
                pieces.append(_Piece("hold", repetition, index, step.pose, hold_samples, target, target))
    if position != home:
        move(home, protocol.repetitions - 1, None, STRAIGHT_HAND, None)
    return pieces
