"""Trajectory properties the executor and the patient rely on."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings

from protocols import RATE_HZ, Protocol, Step, build_trajectory, planned_duration_s, resolve_protocol, validate_protocol
from protocols.finger_path import along_path, distal_excursion_deg
from protocols.models import MIN_JERK_PEAK_SPEED_FACTOR
from protocols.records import JOINTS
from protocols.trajectory import minimum_jerk
from tests.protocols.strategies import protocol_data
from tests.protocols.test_models import EXAMPLE, changed

SPEED_SLACK = 1 + 1e-9  # floating-point rounding only


def limits_of(protocol: Protocol) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.array([protocol.range_limits.of(j).min_deg for j in JOINTS]),
        np.array([protocol.range_limits.of(j).max_deg for j in JOINTS]),
    )


def speed_cap_of(protocol: Protocol, step: int | None) -> float:
    given_cap = protocol.steps[step].max_speed_deg_s if step is not None else None
    return given_cap if given_cap is not None else protocol.max_joint_speed_deg_s


def check_trajectory(protocol: Protocol, rate_hz: int = RATE_HZ) -> None:
    """Every property a trajectory promises, on one protocol."""
    trajectory = build_trajectory(protocol, rate_hz)
    t, x, index, segments = trajectory.t_s, trajectory.targets_deg, trajectory.segment_index, trajectory.segments
    n = len(t)
    assert x.shape == (n, 3) and x.dtype == np.float64 and index.dtype == np.int32

    # the grid, the start and the end
    assert t[0] == 0 and np.allclose(np.diff(t), 1 / rate_hz) and trajectory.duration_s == pytest.approx(t[-1])
    assert trajectory.duration_s <= protocol.max_session_s
    assert trajectory.duration_s == pytest.approx(planned_duration_s(protocol, rate_hz))
    assert np.array_equal(x[0], [0, 0, 0]) and np.array_equal(x[-1], [0, 0, 0])

    # bookkeeping: contiguous, non-empty segments covering every sample exactly once
    assert segments[0].start_index == 0 and segments[-1].stop_index == n
    for before, after in itertools.pairwise(segments):
        assert before.stop_index == after.start_index
    coverage = np.zeros(n, dtype=int)
    for number, segment in enumerate(segments):
        assert segment.stop_index > segment.start_index
        assert np.all(index[segment.start_index : segment.stop_index] == number)
        coverage[segment.start_index : segment.stop_index] += 1
    assert np.all(coverage == 1)

    # the speed caps, on the grid's finite differences
    speed = np.abs(np.diff(x, axis=0)) * rate_hz
    assert speed.max() <= protocol.max_joint_speed_deg_s * SPEED_SLACK
    for segment in segments:
        moving = speed[segment.start_index : min(segment.stop_index, n - 1)]
        if segment.kind == "transition":
            assert moving.max(initial=0) <= speed_cap_of(protocol, segment.step) * SPEED_SLACK
        else:  # holds and rests stand still, at their target
            assert np.all(x[segment.start_index : segment.stop_index] == segment.target_deg)
            assert moving.max(initial=0) == 0

    # smooth: each transition leaves and arrives at (nearly) zero speed, as a minimum-jerk curve does
    for segment in segments:
        if segment.kind == "transition":
            samples = segment.stop_index - segment.start_index - (segment.stop_index == n)  # the closing sample
            start = x[segment.start_index]
            distance = np.abs(np.array(segment.target_deg) - start)
            end = segment.start_index + samples  # where the curve reaches its target
            first_step = np.abs(x[segment.start_index + 1] - start)
            last_step = np.abs(np.array(segment.target_deg) - x[end - 1])
            bound = distance * minimum_jerk(np.array(1 / samples)) + 1e-9
            assert np.all(first_step <= bound) and np.all(last_step <= bound)
            assert np.allclose(x[segment.stop_index] if segment.stop_index < n else x[-1], segment.target_deg)

    # rests at straight-hand between repetitions; holds and transitions carry their step
    for segment in segments:
        if segment.kind == "rest":
            assert segment.step is None and segment.pose is None and segment.target_deg == (0, 0, 0)
        elif segment.step is None:  # a return to straight-hand before a rest or at the end
            assert segment.kind == "transition" and segment.pose == "straight-hand" and segment.target_deg == (0, 0, 0)
        else:
            assert segment.pose == protocol.steps[segment.step].pose

    # every repetition runs every step in order, each to its warm-up share of the target along
    # the finger's path (each tendon that share of its excursion)
    visited = [(s.repetition, s.step) for s in segments if s.step is not None and s.kind == "transition"]
    assert visited == [(r, i) for r in range(protocol.repetitions) for i in range(len(protocol.steps))]
    for segment in segments:
        if segment.step is not None:
            full = np.array(protocol.steps[segment.step].target_deg)
            mcp, pip, dip = (float(v) for v in full)
            fraction = protocol.warmup_fraction(segment.repetition)
            assert np.allclose(segment.target_deg, along_path((mcp, pip, dip), fraction))

    # the defence-in-depth clamp never acts on a validated protocol
    low, high = limits_of(protocol)
    assert np.all(x >= low) and np.all(x <= high)


@settings(max_examples=60, deadline=None)
@given(protocol_data())
def test_random_valid_protocols_give_trajectories_with_every_property(data):
    check_trajectory(validate_protocol(data, "random"))


@pytest.mark.parametrize("name", ["tendon-glide-standard", "tendon-glide-gentle"])
def test_builtin_trajectories_have_every_property(name):
    check_trajectory(resolve_protocol(name))


def test_a_coarser_grid_keeps_the_properties():
    check_trajectory(resolve_protocol("tendon-glide-standard"), rate_hz=20)


def test_warm_up_widens_each_tendon_cycle_by_cycle_along_the_finger_path_then_stays():
    protocol = validate_protocol(changed("warmup_cycles", 3), "p.toml")  # hook fist PIP 95, DIP 65
    trajectory = build_trajectory(protocol)
    peaks = [
        trajectory.targets_deg[
            [i for i, s in enumerate(trajectory.segment_index) if trajectory.segments[s].repetition == r]
        ].max(axis=0)
        for r in range(protocol.repetitions)
    ]
    full = distal_excursion_deg(95, 65)
    excursions = [distal_excursion_deg(p[1], p[2]) for p in peaks]
    assert excursions[:5] == pytest.approx([full / 4, full * 2 / 4, full * 3 / 4, full, full], abs=1e-9)
    assert all(b >= a for a, b in itertools.pairwise(excursions))
    # the first two warm-up hook fists are the PIP alone (the DIP waits until the PIP nears its
    # end range), the third bends the DIP a little, the full ones are the pose asked
    assert [round(p[2]) for p in peaks[:5]] == [0, 0, 9, 65, 65]
    assert peaks[3][1] == pytest.approx(95)


def test_a_transition_time_is_kept_when_the_speed_allows_and_lengthened_when_not():
    slow = validate_protocol(changed("steps.0.transition_s", 10), "p.toml")
    fast = validate_protocol(changed("steps.0.transition_s", 1), "p.toml")  # 43 deg in 1 s: 82 deg/s peak
    first = lambda p: build_trajectory(p).segments[0]  # noqa: E731 - a one-line helper
    slow_move, fast_move = first(slow), first(fast)
    assert slow_move.kind == "transition" and slow_move.stop_index - slow_move.start_index == 10 * RATE_HZ
    pip_warm = fast_move.target_deg[1]
    needed = MIN_JERK_PEAK_SPEED_FACTOR * pip_warm / fast.max_joint_speed_deg_s
    assert fast_move.stop_index - fast_move.start_index == math.ceil(needed * RATE_HZ)


def test_a_speed_only_step_moves_as_fast_as_its_cap_allows_set_by_the_farthest_joint():
    data = changed("steps.0.transition_s", None)
    del data["steps"][0]["transition_s"]
    data["steps"][0]["max_speed_deg_s"] = 20
    data["warmup_cycles"] = 0
    protocol = validate_protocol(data, "p.toml")
    trajectory = build_trajectory(protocol)
    move = trajectory.segments[0]
    speed = np.abs(np.diff(trajectory.targets_deg[move.start_index : move.stop_index + 1], axis=0)) * RATE_HZ
    assert speed[:, 1].max() == pytest.approx(20, rel=0.01)  # pip moves farthest (95 deg) and sets the pace
    assert speed[:, 2].max() < speed[:, 1].max()  # dip (65 deg) moves in the same time, so slower
    assert move.stop_index - move.start_index == math.ceil(MIN_JERK_PEAK_SPEED_FACTOR * 95 / 20 * RATE_HZ)


def test_the_clamp_guards_against_an_unvalidated_protocol():
    valid = validate_protocol(EXAMPLE, "p.toml")
    rogue_step = Step.model_construct(
        pose="full-fist", hold_s=2.0, transition_s=None, max_speed_deg_s=None, targets=None
    )  # full fist: pip 95, dip 70
    limits = valid.range_limits.model_copy(update={"pip": valid.range_limits.pip.model_copy(update={"max_deg": 60.0})})
    rogue = valid.model_copy(update={"steps": (rogue_step,), "range_limits": limits, "warmup_cycles": 0})
    trajectory = build_trajectory(rogue)
    assert trajectory.targets_deg[:, 1].max() == 60.0
    assert trajectory.segments[0].target_deg == (85.0, 60.0, 70.0)


def test_a_trajectory_cannot_be_edited_by_its_users():
    trajectory = build_trajectory(validate_protocol(EXAMPLE, "p.toml"))
    with pytest.raises(ValueError):
        trajectory.targets_deg[0, 0] = 10.0


def test_the_standard_protocol_runs_the_clinical_order_and_fits_its_limit():
    protocol = resolve_protocol("tendon-glide-standard")
    assert [s.pose for s in protocol.steps] == [
        "hook-fist",
        "straight-hand",
        "tabletop",
        "straight-fist",
        "full-fist",
        "straight-hand",
    ]
    assert protocol.repetitions == 10 and all(s.hold_s == 5 for s in protocol.steps)
    assert build_trajectory(protocol).duration_s <= protocol.max_session_s


def test_the_gentle_protocol_is_gentler_than_the_standard_in_every_respect():
    standard, gentle = resolve_protocol("tendon-glide-standard"), resolve_protocol("tendon-glide-gentle")
    for joint in JOINTS:
        assert gentle.range_limits.of(joint).max_deg < standard.range_limits.of(joint).max_deg
    assert gentle.max_joint_speed_deg_s < standard.max_joint_speed_deg_s
    assert gentle.repetitions < standard.repetitions and gentle.warmup_cycles > standard.warmup_cycles
    assert min(s.hold_s for s in gentle.steps) >= max(s.hold_s for s in standard.steps)
    # The MCP and PIP glides only (docs/protocols.md): every gentle pose is a standard one, smaller.
    standard_targets = {s.pose: s.target_deg for s in standard.steps}
    assert [s.pose for s in gentle.steps] == ["tabletop", "straight-hand", "straight-fist", "straight-hand"]
    for g in gentle.steps:
        assert all(a <= b for a, b in zip(g.target_deg, standard_targets[g.pose], strict=True))
    peak = lambda p: (np.abs(np.diff(build_trajectory(p).targets_deg, axis=0)) * RATE_HZ).max()  # noqa: E731
    assert peak(gentle) < peak(standard)


def test_a_warm_up_never_asks_a_joint_more_than_the_full_repetition():
    """The path holds PIP 90° with DIP 20° as PIP 92°, DIP 17° (within the tolerance); part of
    the way there it would put the PIP above 90° before the DIP moves: the warm-up stops at 90°."""
    data = changed("warmup_cycles", 10)
    data["steps"][0]["targets"] = {"pip_deg": 90, "dip_deg": 20}
    data["range_limits"]["pip"]["max_deg"] = 90
    protocol = validate_protocol(data, "p.toml")
    for segment in build_trajectory(protocol).segments:
        if segment.step == 0:
            assert all(w <= f + 1e-9 for w, f in zip(segment.target_deg, (0, 90, 20), strict=True)), segment
