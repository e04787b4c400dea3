"""Building a 20-minute protocol's 100 Hz trajectory: ours against scipy's BPoly.from_derivatives.

The peer is the same curve built the general way: a piecewise quintic through the segment
boundaries with zero velocity and acceleration at each (exactly a minimum-jerk move, and a
constant during holds and rests), evaluated on the same grid. Both are timed in this
process, interleaved, best of several repeats. Goal: ours well under 100 ms, the two curves
equal to 1e-9 deg.
"""

from __future__ import annotations

import timeit

import numpy as np

from protocols import build_trajectory, planned_duration_s, resolve_protocol, validate_protocol

REPEATS = 7
SESSION_S = 20 * 60


def twenty_minute_protocol():
    """The standard protocol with as many repetitions as fill 20 minutes."""
    standard = resolve_protocol("tendon-glide-standard")
    data = {**standard.model_dump(exclude_none=True), "max_session_s": 3600}
    repetitions = max(
        r
        for r in range(standard.warmup_cycles, 51)
        if planned_duration_s(validate_protocol({**data, "repetitions": r}, "bench")) <= SESSION_S
    )
    return validate_protocol({**data, "repetitions": repetitions, "max_session_s": SESSION_S}, "bench")


def scipy_trajectory(knots_s: np.ndarray, knot_deg: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    from scipy.interpolate import BPoly

    zeros = np.zeros(3)
    curve = BPoly.from_derivatives(knots_s, [np.array([angle, zeros, zeros]) for angle in knot_deg])
    return curve(t_s)


def main() -> None:
    protocol = twenty_minute_protocol()
    reference = build_trajectory(protocol)
    boundaries = [s.start_index for s in reference.segments] + [len(reference.t_s) - 1]
    knots_s = np.array(boundaries) / 100.0
    knot_deg = reference.targets_deg[boundaries]

    best_ours = best_peer = float("inf")
    for _ in range(REPEATS):
        best_ours = min(best_ours, timeit.timeit(lambda: build_trajectory(protocol), number=1))
        best_peer = min(best_peer, timeit.timeit(lambda: scipy_trajectory(knots_s, knot_deg, reference.t_s), number=1))
    validate_s = min(timeit.repeat(lambda: validate_protocol(protocol.model_dump(), "bench"), number=1, repeat=REPEATS))
    difference = np.abs(scipy_trajectory(knots_s, knot_deg, reference.t_s) - reference.targets_deg).max()

    print(
        f"trajectory of {protocol.repetitions} repetitions of tendon-glide-standard: {reference.duration_s:.0f} s, "
        f"{len(reference.t_s)} samples, {len(reference.segments)} segments; best of {REPEATS}"
    )
    print(
        f"  ours  build_trajectory:          {best_ours * 1e3:7.2f} ms (goal < 100 ms: {'met' if best_ours < 0.1 else 'NOT met'})"
    )
    print(f"  scipy BPoly.from_derivatives:    {best_peer * 1e3:7.2f} ms")
    print(
        f"  ratio: ours {best_peer / best_ours:.1f}x the peer's speed; largest difference {difference:.1e} deg "
        f"(goal <= 1e-9: {'met' if difference <= 1e-9 else 'NOT met'})"
    )
    print(f"  validating the protocol (includes planning its duration): {validate_s * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
