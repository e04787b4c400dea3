"""The executor: sessions on the simulated finger, on a synthetic clock."""

import dataclasses
import itertools
import math
import random
import tracemalloc

import pytest

from exo_driver.model.kinematics import DeviceModel
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.executor import Executor, SessionRefused
from exo_driver.runtime.rig_interface import RELEASED_PISTON_M
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.faults import Fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols import resolve_protocol, validate_protocol
from protocols.records import SafetyAction, SessionStatus
from tests.sinks import KeepSink


def short_standard(**changes):
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update({"repetitions": 1, "warmup_cycles": 0, "rest_s": 2, **changes})
    return validate_protocol(data, "test")


def session(protocol=None, patient=None, faults=(), end_on_trip=True, seed=2):
    clock = SyntheticClock()
    rig = SimulatedFinger(clock, patient or PATIENTS["typical"], faults=faults, seed=seed)
    keep = KeepSink()
    executor = build_executor(protocol or short_standard(), rig, clock, sinks=[keep], end_on_trip=end_on_trip)
    return executor, rig, keep


def test_a_session_ends_released_with_motors_off():
    executor, rig, keep = session()
    outcome = executor.run()
    assert outcome.status is SessionStatus.COMPLETED
    assert rig.released() and rig.motors_off
    assert all(p <= RELEASED_PISTON_M for p in keep.samples[-1].piston_m)
    assert [r.pose for r in outcome.step_results] == [s.pose for s in short_standard().steps]


def test_every_tick_is_recorded_on_the_10_ms_grid():
    executor, _, keep = session()
    outcome = executor.run()
    times = [s.t_s for s in keep.samples]
    assert len(times) == outcome.ticks
    assert all(abs(b - a - 0.01) < 1e-9 for a, b in itertools.pairwise(times))


class StallingClock(SyntheticClock):
    """Synthetic time in which the loop's process once stands still for `stall_s` (a busy machine)."""

    def __init__(self, stall_at_s: float, stall_s: float) -> None:
        super().__init__()
        self.stall_at_s, self.stall_s = stall_at_s, stall_s

    def sleep_until(self, deadline: float) -> None:
        super().sleep_until(deadline)
        if self.stall_at_s is not None and deadline >= self.stall_at_s:
            self.advance(self.stall_s)
            self.stall_at_s = None


def test_a_stalled_loop_skips_the_ticks_it_missed_and_the_supervisor_records_it():
    clock = StallingClock(stall_at_s=3.0, stall_s=0.045)
    keep = KeepSink()
    executor = build_executor(
        short_standard(), SimulatedFinger(clock, PATIENTS["typical"], seed=2), clock, sinks=[keep]
    )
    outcome = executor.run()
    assert outcome.status is SessionStatus.COMPLETED
    late = [e for e in outcome.events if e.reason == "deadline_overrun"]
    assert len(late) == 1 and late[0].action is SafetyAction.WARN and late[0].values["late_ms"] == pytest.approx(45)
    times = [s.t_s for s in keep.samples]
    gap = next(i for i, (a, b) in enumerate(itertools.pairwise(times)) if b - a > 0.015)
    assert times[gap] == pytest.approx(2.99) and times[gap + 1] == pytest.approx(3.04)  # 4 ticks skipped, none bunched
    assert all(abs(b - a - 0.01) < 1e-9 for a, b in itertools.pairwise(times[gap + 1 :]))
    before, after = keep.samples[gap], keep.samples[gap + 1]
    step = max(abs(a - b) for a, b in zip(before.target_deg, after.target_deg, strict=True))
    assert step < 0.5  # the plan resumes where it stood: no setpoint jump across the stall


def test_stop_holds_the_motors_at_the_next_tick_and_ends_stopped():
    executor, rig, keep = session()
    executor.on_tick = lambda tick: executor.stop() if tick == 500 else None
    outcome = executor.run()
    assert outcome.status is SessionStatus.STOPPED and outcome.trip_reason == "user_stop"
    stop = next(e for e in outcome.events if e.reason == "user_stop")
    assert stop.action is SafetyAction.HOLD and stop.t_s == pytest.approx(5.01)
    after = next(s for s in keep.samples if s.t_s > stop.t_s - 1e-9)
    assert all(math.isnan(u) for u in after.effort) or after.effort == (0.0, 0.0)  # released (NaN) or off
    assert rig.released()


def test_a_stop_for_another_reason_is_recorded_over_a_latched_stop_and_ends_the_session():
    """The patient app's terminal closing while a STOP waits for the person: both are on record."""
    executor, rig, _ = session()

    def on_tick(tick):
        if tick == 500:
            executor.stop()
        elif tick == 520:
            executor.stop()  # pressed again: no second event
        elif tick == 600:
            executor.stop("terminal_lost", "The screen was lost.", end=True)

    executor.on_tick = on_tick
    outcome = executor.run()
    assert [(e.reason, round(e.t_s, 2)) for e in outcome.events if e.action is SafetyAction.HOLD] == [
        ("user_stop", 5.01),
        ("terminal_lost", 6.01),
    ]
    assert outcome.status is SessionStatus.STOPPED and outcome.trip_reason == "user_stop"
    assert rig.released()


def test_pause_freezes_the_trajectory_and_resume_continues():
    executor, _, keep = session()
    executor.on_tick = lambda tick: executor.pause() if tick == 300 else (executor.resume() if tick == 500 else None)
    paused = executor.run()
    executor2, _, _ = session()
    plain = executor2.run()
    assert paused.status is SessionStatus.COMPLETED
    assert paused.duration_s == pytest.approx(plain.duration_s + 2.0, abs=0.5)  # + the release time
    held = [s for s in keep.samples if 3.05 < s.t_s < 4.95]
    assert all(s.effort == (0.0, 0.0) for s in held)
    assert len({s.target_deg for s in held}) == 1


def test_acknowledging_a_trip_returns_to_rest_and_redoes_the_repetition():
    executor, _rig, keep = session(end_on_trip=False)

    def on_tick(tick):
        if tick == 800:
            executor.stop()
        if tick == 900:
            executor.acknowledge()

    executor.on_tick = on_tick
    outcome = executor.run()
    assert outcome.status is SessionStatus.COMPLETED
    assert [e.reason for e in outcome.events] == ["user_stop"]
    restarted = [s for s in keep.samples if 9.015 < s.t_s < 9.2]  # after the acknowledging tick
    assert all(max(s.target_deg) == 0.0 and all(math.isnan(u) for u in s.effort) for s in restarted)  # releasing


def test_a_redone_repetition_keeps_one_result_per_pose_the_redone_one():
    """Acknowledging a trip redoes the repetition from its start: its poses already done are done
    again, and the record keeps one result per repetition and pose (the database refuses two)."""
    executor, _, _ = session(end_on_trip=False)
    executor.on_tick = lambda tick: (
        executor.stop() if tick == 2500 else (executor.acknowledge() if tick == 2600 else None)
    )
    outcome = executor.run()
    keys = [(r.repetition, r.step) for r in outcome.step_results]
    assert outcome.status is SessionStatus.COMPLETED
    assert len(keys) == len(set(keys)) == len(short_standard().steps)
    redone = [r for r in outcome.step_results if r.step == 0]
    assert redone[0].reached


def test_a_plan_past_a_limit_never_starts():
    protocol = short_standard()
    data = protocol.model_dump(mode="json")
    data["range_limits"]["mcp"]["max_deg"] = 86  # tabletop's 85° sits inside the guard
    with pytest.raises(SessionRefused, match=r"mcp would reach 85\.0"):
        session(validate_protocol(data, "test"))


def test_a_finger_outside_its_limits_at_the_start_does_not_move():
    contracted = dataclasses.replace(PATIENTS["contracture"])  # PIP rests at 10°
    executor, rig, _keep = session(patient=contracted)  # the limits are the protocol's; 10° PIP is inside them
    outcome = executor.run()
    assert outcome.trip_reason != "start_refused"
    executor, rig, _ = session(patient=contracted)
    executor.supervisor._trip_max = (90.0, 5.0, 80.0)  # a PIP limit of 5° + guard: 10° is outside
    outcome = executor.run()
    assert outcome.status is SessionStatus.TRIPPED and outcome.trip_reason == "start_refused"
    assert outcome.ticks == 0 and rig._channels[1].pump.piston_m == 0.0


def test_the_soft_stop_keeps_a_high_running_dip_out_of_a_trip():
    """A finger whose PIP stops early sends the distal excursion into the DIP."""
    typical = PATIENTS["typical"]
    early_pip = dataclasses.replace(
        typical, joints=(typical.joints[0], dataclasses.replace(typical.joints[1], max_deg=84.0), typical.joints[2])
    )
    executor, _rig, keep = session(patient=early_pip)
    outcome = executor.run()
    assert outcome.status is SessionStatus.COMPLETED, outcome.events
    assert not any(e.reason == "hard_limit" for e in outcome.events)
    assert max(s.true_deg[2] for s in keep.samples) < 80.0


@pytest.mark.parametrize("dip_deg", [0.0, 3.0])
def test_a_finger_whose_pip_stops_early_keeps_its_dip_within_tolerance_through_the_hold_and_the_return(dip_deg):
    """A contracture's PIP stops at 72° short of a hook fist at PIP 85°, and the tendon bends the
    DIP instead: the DIP is judged against its own target though that target never rose (its
    tendon flexes it), the soft stop turns the motor off before the overshoot trip, and the
    return to straight-hand does not begin with a pull (a fresh controller chasing the setpoint
    from PIP 72° took the DIP to 17°, with no check looking)."""
    data = short_standard(repetitions=2).model_dump(mode="json")
    data["steps"] = [{"pose": "hook-fist", "hold_s": 5, "targets": {"pip_deg": 85, "dip_deg": dip_deg}}]
    protocol = validate_protocol(data, "test")
    executor, _rig, keep = session(protocol, patient=PATIENTS["contracture"])
    outcome = executor.run()
    tolerance = protocol.overshoot_tolerance_deg
    assert max(s.true_deg[2] for s in keep.samples) <= dip_deg + tolerance + 0.5
    assert outcome.status is SessionStatus.COMPLETED and outcome.events == []
    assert [r.reached for r in outcome.step_results] == [False, False]  # the PIP stayed short, and it says so
    assert all(r.held_deg[1] < 85 - tolerance for r in outcome.step_results)


def test_a_lost_reading_holds_one_tick_then_turns_the_motors_off_and_releases():
    executor, _rig, keep = session(faults=(Fault("stall", 3.0),))
    outcome = executor.run()
    assert outcome.trip_reason == "stale_sensor"
    first = next(k for k, s in enumerate(keep.samples) if math.isnan(s.measured_deg[0]))
    assert keep.samples[first].t_s == pytest.approx(3.0, abs=0.011)
    assert keep.samples[first].effort == keep.samples[first - 1].effort != (0.0, 0.0)
    assert keep.samples[first + 1].effort == (0.0, 0.0)


class DroppingReadings:
    """The simulated finger with a seeded share of its readings lost one at a time, as over a
    busy serial link (gaps long enough to be stale are the stall fault's)."""

    def __init__(self, rig, share: float, seed: int) -> None:
        self.rig, self.share, self.rng = rig, share, random.Random(seed)
        self.dropped_last = False

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def read(self):
        reading = self.rig.read()
        self.dropped_last = not self.dropped_last and self.rng.random() < self.share
        return None if self.dropped_last else reading


def true_flexion_speeds(samples, window=5):
    """Each channel's true flexion speed (deg/s of its equivalent angle) over `window` ticks."""
    geometry = DeviceModel().geometry
    samples = [s for s in samples if s.true_deg is not None]  # a lost reading has no truth with it
    angles = [geometry.equivalent_deg(s.true_deg) for s in samples]
    return [
        (angles[k][ch] - angles[k - window][ch]) / (samples[k].t_s - samples[k - window].t_s)
        for k in range(window, len(samples))
        for ch in range(2)
    ]


@pytest.mark.parametrize("seed", range(4))
def test_a_lost_reading_now_and_then_does_not_jerk_the_finger(seed):
    """Motors off at every gap let the pump's friction grab; the breakaway at the next command
    ran the finger up to 66 deg/s, past the 60 deg/s limit (four seeds of eight tripped)."""
    clock = SyntheticClock()
    finger = SimulatedFinger(clock, PATIENTS["typical"], seed=seed)
    keep = KeepSink()
    protocol = short_standard(
        steps=[
            {"pose": "tabletop", "hold_s": 3.0},
            {"pose": "straight-fist", "hold_s": 3.0},
            {"pose": "straight-hand", "hold_s": 2.0},
        ],
        rest_s=0,
    )
    outcome = build_executor(protocol, DroppingReadings(finger, 0.05, seed), clock, sinks=[keep]).run()
    assert outcome.status is SessionStatus.COMPLETED, outcome.events
    assert sum(math.isnan(s.measured_deg[0]) for s in keep.samples) > 0.03 * len(keep.samples)
    assert max(true_flexion_speeds(keep.samples)) < 45.0  # 32-33 deg/s with no reading lost


def test_an_hour_long_plan_costs_the_executor_no_more_than_its_trajectory():
    """The longest session a protocol may plan: the executor reads the trajectory's own arrays
    and keeps nothing per sample of its own (an hour is 360 000 samples)."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=49, max_session_s=3600)
    clock = SyntheticClock()
    built = build_executor(validate_protocol(data, "test"), SimulatedFinger(clock, seed=2), clock)
    trajectory = built.plan.trajectory
    assert trajectory.duration_s > 3500
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        executor = Executor(built.rig, built.plan, built.supervisor, clock)
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert held < 100_000, f"{held / 1e6:.1f} MB held for a plan of {len(trajectory.t_s)} samples"
    assert executor.plan.trajectory is trajectory
