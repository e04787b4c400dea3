"""The supervisor against scripted readings: each check, its action, latching and clearing."""

import math

import pytest

from exo_driver.runtime.rig_interface import MOTORS_OFF, RELEASE, RigCommand, RigReading
from exo_driver.runtime.supervisor import SafetyLimits, Supervisor, SupervisorConfig
from protocols.records import SafetyAction

LIMITS = SafetyLimits(
    min_deg=(0.0, 0.0, 0.0), max_deg=(90.0, 100.0, 80.0), overshoot_tolerance_deg=5.0, max_joint_speed_deg_s=30.0
)
HOLD_POSE = (40.0, 40.0, 10.0)


def reading(joints=HOLD_POSE, piston=None, pressure=(50e3, 50e3), t=0.0):
    if piston is None:  # pistons consistent with the joints, so the model residual is quiet
        piston = pistons_for(joints)
    return RigReading(t_s=t, joint_deg=tuple(joints), piston_m=tuple(piston), pressure_pa=tuple(pressure))


def pistons_for(joints):
    from exo_driver.model.kinematics import DeviceModel

    device = DeviceModel()
    excursion = device.geometry.excursion_m(joints)
    out = []
    for target in excursion:
        lo, hi = 0.0, 0.0089
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if device.excursion_from_piston_m(mid) < target else (lo, mid)
        out.append(0.5 * (lo + hi))
    return out


@pytest.fixture
def sup():
    s = Supervisor(LIMITS)
    assert s.check_start(0.0, reading((0.0, 0.0, 0.0))) is None
    return s


def feed(sup, joints=HOLD_POSE, destination=HOLD_POSE, approach=(1, 1), ticks=1, t0=0.01, joint_approach=None, **kw):
    verdict = None
    for k in range(ticks):
        verdict = sup.check(
            t0 + 0.01 * k, reading(joints, **kw), joints, destination, approach, joint_approach=joint_approach
        )
    return verdict


def reasons(sup):
    return [(e.reason, e.action) for e in sup.drain_events()]


def test_quiet_readings_pass_the_effort_through(sup):
    verdict = feed(sup, ticks=20)
    assert verdict.action is None and verdict.use_readings
    assert sup.gate((0.3, -0.2), verdict) == RigCommand(duty=(0.3, -0.2))
    assert reasons(sup) == []


def test_the_gate_clips_and_refuses_nan(sup):
    verdict = feed(sup)
    assert sup.gate((5.0, math.nan), verdict) == RigCommand(duty=(1.0, 0.0))


def test_flexion_past_the_hard_limit_releases_and_latches(sup):
    feed(sup, joints=(89.5, 40.0, 10.0), destination=(85.0, 40.0, 10.0))
    assert sup.action is SafetyAction.RELEASE
    assert reasons(sup)[0] == ("hard_limit", SafetyAction.RELEASE)
    verdict = feed(sup, t0=0.02, ticks=50)  # back to normal readings: still latched
    assert sup.gate((0.5, 0.5), verdict) == RELEASE


def test_past_the_extension_limit_holds(sup):
    feed(sup, joints=(-1.5, 0.0, 0.0), destination=(0.0, 0.0, 0.0), approach=(-1, -1))
    assert ("hard_limit", SafetyAction.HOLD) in reasons(sup)
    assert sup.action in (SafetyAction.HOLD, SafetyAction.RELEASE)  # the model residual may see it too


def test_overshoot_is_past_the_destination_in_the_direction_of_approach(sup):
    feed(sup, joints=(46.0, 40.0, 10.0), destination=(40.0, 40.0, 10.0), approach=(1, 1))
    assert ("overshoot", SafetyAction.HOLD) in reasons(sup)


def test_each_joint_is_judged_against_its_own_target(sup):
    # The distal channel's excursion is on target (PIP 95 + DIP 40 ≈ PIP 80 + DIP 68), the PIP is not.
    feed(sup, joints=(0.0, 95.0, 40.0), destination=(0.0, 80.0, 67.5), approach=(0, 1), joint_approach=(0, 1, 1))
    assert [(e.reason, e.joint, e.channel) for e in sup.events] == [("overshoot", "pip", None)]


def test_a_joint_short_of_the_last_pose_is_not_past_the_next_lower_one(sup):
    # A stiff finger's DIP held 40 against 70; the next pose asks 65: extending, it is short, not past.
    feed(sup, joints=(0.0, 95.0, 40.0), destination=(0.0, 95.0, 65.0), approach=(0, -1), joint_approach=(0, 1, -1))
    assert sup.action is None


def test_lagging_behind_a_destination_is_not_overshoot(sup):
    # Extending towards 0 while still at 40: the finger lags, it has not gone past anything.
    feed(sup, joints=(40.0, 40.0, 10.0), destination=(0.0, 0.0, 0.0), approach=(-1, -1), ticks=5)
    assert sup.action is None


def test_a_missing_reading_holds_the_last_command_the_next_stops_the_motors_the_third_trips(sup):
    verdict = feed(sup)
    assert sup.gate((0.5, 0.4), verdict) == RigCommand(duty=(0.5, 0.4))
    first = sup.check(0.02, None, HOLD_POSE, HOLD_POSE, (1, 1))
    assert first.action is None and sup.gate((0.9, 0.9), first) == RigCommand(duty=(0.5, 0.4))
    second = sup.check(0.03, None, HOLD_POSE, HOLD_POSE, (1, 1))
    assert second.action is None and sup.gate((0.9, 0.9), second) == MOTORS_OFF
    third = sup.check(0.04, None, HOLD_POSE, HOLD_POSE, (1, 1))
    assert third.action is SafetyAction.RELEASE and sup.gate((0.9, 0.9), third) == RELEASE
    assert reasons(sup) == [("stale_sensor", SafetyAction.RELEASE)]


def test_a_reading_gap_after_a_trip_is_acknowledged_holds_nothing_from_before(sup):
    sup.gate((0.5, 0.4), feed(sup))
    sup.request_stop(0.02)
    sup.gate((0.5, 0.4), feed(sup, t0=0.03))
    assert sup.acknowledge()
    assert sup.gate((0.5, 0.4), sup.check(0.04, None, HOLD_POSE, HOLD_POSE, (1, 1))) == MOTORS_OFF


def test_nan_sensor_releases_at_once(sup):
    verdict = feed(sup, joints=(40.0, math.nan, 10.0), piston=pistons_for(HOLD_POSE))
    assert verdict.action is SafetyAction.RELEASE and not verdict.use_readings
    assert reasons(sup)[0] == ("missing_sensor", SafetyAction.RELEASE)


def test_a_jump_no_finger_can_make_is_a_sensor_fault(sup):
    feed(sup)
    feed(sup, joints=(40.0, 75.0, 10.0), piston=pistons_for(HOLD_POSE), t0=0.02)
    assert ("implausible_sensor", SafetyAction.RELEASE) in reasons(sup)


def test_an_impossible_angle_is_a_sensor_fault(sup):
    feed(sup, joints=(40.0, -45.0, 10.0), piston=pistons_for(HOLD_POSE))
    assert ("implausible_sensor", SafetyAction.RELEASE) in reasons(sup)


def test_a_frozen_sensor_while_the_pump_moves_is_caught(sup):
    config = SupervisorConfig()
    piston = pistons_for(HOLD_POSE)
    for k in range(config.frozen_ticks + 2):
        moving = (piston[0], piston[1] + 0.0001 * k)  # distal plunger moves 0.1 mm a tick
        # Keep the model residual quiet by letting the DIP follow; the PIP reading is frozen.
        sup.check(
            0.01 * (k + 1),
            RigReading(0.0, (40.0, 40.0, 10.0 + 0.2 * k), tuple(moving), (50e3, 50e3)),
            HOLD_POSE,
            HOLD_POSE,
            (1, 1),
        )
    assert any(e.reason == "frozen_sensor" and e.joint == "pip" for e in sup.drain_events())


def test_pressure_above_reverse_on_load_releases(sup):
    feed(sup, pressure=(50e3, 260e3))
    events = sup.drain_events()
    assert [(e.reason, e.action, e.channel) for e in events] == [("reverse_on_load", SafetyAction.RELEASE, "distal")]
    assert events[0].values["pressure_kpa"] == pytest.approx(260.0)


def test_model_residual_catches_a_leak(sup):
    piston = pistons_for(HOLD_POSE)
    feed(sup, piston=(piston[0] + 0.001, piston[1]))  # the plunger pushed 1 mm more than the finger shows
    assert ("model_residual", SafetyAction.RELEASE) in reasons(sup)


def test_speed_limits(sup):
    feed(sup, joints=(20.0, 20.0, 5.0), ticks=5)
    for k in range(6):  # MCP 7°/tick = 700°/s over the window... but below the jump check
        joints = (20.0 + 7.0 * k, 20.0, 5.0)
        feed(sup, joints=joints, destination=(90, 20, 5), t0=0.1 + 0.01 * k)
    assert ("joint_speed", SafetyAction.HOLD) in reasons(sup)


def test_blocked_pump_disables(sup):
    config = SupervisorConfig()
    for k in range(config.blocked_ticks + 2):
        verdict = feed(sup, t0=0.01 * (k + 1))
        sup.gate((1.0, 0.2), verdict)
    assert ("blocked_actuator", SafetyAction.DISABLE) in reasons(sup)
    assert not sup.acknowledge()  # a disable never clears
    assert sup.action is SafetyAction.DISABLE


def test_a_blocked_pump_is_caught_on_time_through_a_missing_reading(sup):
    """The held command still pushes against the jam, so the gap does not restart the count."""
    config = SupervisorConfig()
    for k in range(config.blocked_ticks + 2):
        t = 0.01 * (k + 1)
        if k == 10:  # no reading: the executor runs no controller and asks for nothing
            sup.gate((0.0, 0.0), sup.check(t, None, HOLD_POSE, HOLD_POSE, (1, 1)))
        else:
            sup.gate((1.0, 0.2), feed(sup, t0=t))
    assert ("blocked_actuator", SafetyAction.DISABLE) in reasons(sup)


def test_link_loss_disables(sup):
    verdict = sup.check(0.01, None, HOLD_POSE, HOLD_POSE, (1, 1), link_lost=True)
    assert verdict.action is SafetyAction.DISABLE
    assert reasons(sup) == [("link_lost", SafetyAction.DISABLE)]


def test_user_stop_holds_until_acknowledged(sup):
    sup.request_stop(0.5)
    verdict = feed(sup, ticks=100)
    assert sup.gate((0.4, 0.4), verdict) == MOTORS_OFF
    assert sup.acknowledge()
    verdict = feed(sup, t0=2.0)
    assert sup.gate((0.4, 0.4), verdict) == RigCommand(duty=(0.4, 0.4))


def test_graded_actions_only_escalate(sup):
    sup.request_stop(0.1)
    feed(sup, pressure=(300e3, 0.0))
    assert sup.action is SafetyAction.RELEASE
    sup.request_stop(0.2)  # a milder trip later does not soften the latched one
    assert sup.action is SafetyAction.RELEASE


def test_a_latched_reason_is_recorded_once(sup):
    feed(sup, pressure=(300e3, 0.0), ticks=30)
    assert reasons(sup) == [("reverse_on_load", SafetyAction.RELEASE)]


def test_deadline_overruns(sup):
    sup.report_lateness(1.0, 0.008)
    assert sup.action is None
    sup.report_lateness(1.01, 0.08)
    assert sup.action is SafetyAction.HOLD
    assert [r for r, _ in reasons(sup)] == ["deadline_overrun", "deadline_overrun"]


def test_targets_outside_the_limits_are_clamped_and_recorded(sup):
    assert sup.clamp_target(0.0, (95.0, 50.0, -3.0)) == (90.0, 50.0, 0.0)
    assert reasons(sup) == [("target_outside_limits", SafetyAction.WARN)]


def test_start_is_refused_outside_the_limits():
    sup = Supervisor(LIMITS)
    assert "MCP" in sup.check_start(0.0, reading((95.0, 0.0, 0.0)))
    assert "no reading" in sup.check_start(0.0, None)
