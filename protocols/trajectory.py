"""A protocol as setpoints on the control grid: what the executor feeds the controller each tick.

The protocol's plan (protocols.models.plan: its moves, holds and rests, each as long as it
lasts) filled in sample by sample. Transitions are minimum-jerk (quintic) curves, zero
velocity and acceleration at both ends; holds and rests stay at their target.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from protocols.models import RATE_HZ, Protocol, SegmentKind, plan
from protocols.records import Triple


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


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Share of the way covered at normalised time tau in [0, 1]: 10τ³ − 15τ⁴ + 6τ⁵."""
    share: np.ndarray = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))  # named: numpy 2.4's stubs type the product as Any
    return share


def build_trajectory(protocol: Protocol, rate_hz: int = RATE_HZ) -> Trajectory:
    pieces = plan(protocol, rate_hz)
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
        for p, start in zip(pieces, starts, strict=True)
    ]
    segments[-1] = replace(segments[-1], stop_index=total)  # the closing sample
    t_s = np.arange(total) / rate_hz
    for array in (t_s, targets, segment_index):
        array.flags.writeable = False  # shared by the control loop and the UI: nobody edits it
    return Trajectory(t_s, targets, segment_index, tuple(segments), (total - 1) / rate_hz)
