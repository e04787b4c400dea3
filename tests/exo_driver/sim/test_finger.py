"""The simulated finger: its physics, its patients and its faults."""

import math

import numpy as np
import pytest

from exo_driver.model.kinematics import DeviceModel, FingerGeometry
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.rig_interface import RELEASE, RigCommand
from exo_driver.sim.faults import Fault, FaultSpecError, parse_fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger


def finger(patient="typical", faults=(), seed=3, **kw):
    clock = SyntheticClock()
    rig = SimulatedFinger(clock, PATIENTS[patient], faults=tuple(faults), seed=seed, **kw)
    rig.start()
    return clock, rig


def drive(clock, rig, duty, seconds):
    readings = []
    for _ in range(round(seconds / 0.01)):
        clock.advance(0.01)
        readings.append(rig.read())
        rig.write(RigCommand(duty=duty))
    return readings


def test_at_rest_the_finger_is_straight_and_unpressured():
    clock, rig = finger()
    r = drive(clock, rig, (0.0, 0.0), 1.0)[-1]
    assert r.true_joint_deg == (0.0, 0.0, 0.0)
    assert max(r.pressure_pa) < 1e3
    assert all(abs(v) < 1.0 for v in r.joint_deg)


def test_the_distal_fam_flexes_the_pip_before_the_dip():
    clock, rig = finger()
    readings = drive(clock, rig, (0.0, 0.2), 3.0)
    pip = np.array([r.true_joint_deg[1] for r in readings])
    dip = np.array([r.true_joint_deg[2] for r in readings])
    started = np.argmax(dip > 2.0)
    assert pip[started] > 80.0  # the DIP only starts once the PIP is well flexed
    assert dip[-1] > 40.0


def test_the_proximal_fam_moves_only_the_mcp():
    clock, rig = finger()
    r = drive(clock, rig, (0.2, 0.0), 1.5)[-1]
    mcp, pip, dip = r.true_joint_deg
    assert mcp > 20.0 and pip == 0.0 and dip == 0.0


def test_strain_follows_volume_and_the_joints_follow_the_tendon():
    clock, rig = finger()
    drive(clock, rig, (0.15, 0.12), 1.5)
    device = DeviceModel()
    piston = [ch.pump.piston_m for ch in rig._channels]
    expected = [device.excursion_from_piston_m(p) for p in piston]
    actual = FingerGeometry().excursion_m(rig.true_joint_deg)
    assert actual == pytest.approx(expected, abs=2e-6)


def test_pressure_grows_with_flexion_and_a_stiff_finger_needs_more():
    def pressure_at(patient):
        clock, rig = finger(patient)
        return drive(clock, rig, (0.12, 0.0), 1.0)[-1]

    typical, stiff = pressure_at("typical"), pressure_at("stiff")
    assert typical.true_joint_deg[0] == pytest.approx(stiff.true_joint_deg[0], rel=0.2)
    assert stiff.pressure_pa[0] > typical.pressure_pa[0] > 20e3


def test_the_restoring_spring_extends_the_finger_on_release():
    clock, rig = finger()
    drive(clock, rig, (0.2, 0.2), 1.5)
    assert rig.true_joint_deg[0] > 20.0
    for _ in range(1500):
        clock.advance(0.01)
        rig.read()
        rig.write(RELEASE)
        if rig.released():
            break
    assert rig.released()
    assert max(rig.true_joint_deg) < 1.0


def test_release_is_slow_enough_for_a_finger():
    clock, rig = finger()
    drive(clock, rig, (0.2, 0.2), 1.5)
    previous = rig.true_joint_deg
    fastest = 0.0
    for _ in range(1500):
        clock.advance(0.01)
        rig.read()
        rig.write(RELEASE)
        now = rig.true_joint_deg
        fastest = max(fastest, max(abs(a - b) for a, b in zip(now, previous, strict=True)) / 0.01)
        previous = now
    assert fastest < 100.0


def test_the_watchdog_stops_the_motors_when_commands_stop():
    clock, rig = finger()
    drive(clock, rig, (0.3, 0.0), 0.5)
    for _ in range(50):  # reads continue, commands do not
        clock.advance(0.01)
        rig.read()
    piston = rig._channels[0].pump.piston_m
    for _ in range(50):
        clock.advance(0.01)
        rig.read()
    assert rig._channels[0].pump.piston_m == pytest.approx(piston, abs=1e-5)


def test_a_contracture_keeps_the_joint_flexed_at_rest_and_stops_it_early():
    clock, rig = finger("contracture")
    r = drive(clock, rig, (0.0, 0.0), 0.2)[-1]
    assert r.true_joint_deg[1] == pytest.approx(10.0)
    stiff_end = drive(clock, rig, (0.0, 0.25), 3.0)[-1]
    clock, rig = finger("typical")
    free = drive(clock, rig, (0.0, 0.25), 3.0)[-1]
    # The same push, until the pump stalls: the contracted joints stop 15-25° short.
    assert free.true_joint_deg[1] - stiff_end.true_joint_deg[1] > 15.0
    assert free.true_joint_deg[2] - stiff_end.true_joint_deg[2] > 15.0


def test_spasticity_resists_fast_flexion_more_than_slow():
    def peak_pressure(patient, duty):
        clock, rig = finger(patient)
        return max(r.pressure_pa[0] for r in drive(clock, rig, (duty, 0.0), 0.8))

    assert peak_pressure("spastic", 0.4) - peak_pressure("typical", 0.4) > 2 * (
        peak_pressure("spastic", 0.05) - peak_pressure("typical", 0.05)
    )


def test_patients_vary_with_the_seed():
    a = PATIENTS["typical"].varied(np.random.default_rng(1))
    b = PATIENTS["typical"].varied(np.random.default_rng(2))
    assert a != b and a == PATIENTS["typical"].varied(np.random.default_rng(1))


@pytest.mark.parametrize(
    "kind, check",
    [
        ("dropout", lambda before, after: math.isnan(after.joint_deg[1]) and not math.isnan(after.joint_deg[0])),
        (
            "stuck",
            lambda before, after: (
                after.joint_deg[1] == before.joint_deg[1] and after.true_joint_deg[1] > before.true_joint_deg[1] + 5
            ),
        ),
        ("sign-flip", lambda before, after: after.joint_deg[1] < -5.0),
    ],
)
def test_sensor_faults_corrupt_the_distal_readings(kind, check):
    clock, rig = finger(faults=[Fault(kind, 0.5, "distal")])
    readings = drive(clock, rig, (0.0, 0.3), 1.2)
    assert check(readings[49], readings[-1])


def test_a_spike_is_one_reading():
    clock, rig = finger(faults=[Fault("spike", 0.5, "proximal")])
    readings = drive(clock, rig, (0.0, 0.0), 1.0)
    jumps = [r.t_s for r in readings if abs(r.joint_deg[0] - r.true_joint_deg[0]) > 10]
    assert jumps == [pytest.approx(0.5)]


def test_a_stall_goes_quiet_both_ways():
    clock, rig = finger(faults=[Fault("stall", 0.5)])
    readings = drive(clock, rig, (0.3, 0.3), 1.2)
    missing = [i for i, r in enumerate(readings) if r is None]
    assert len(missing) == 50 and missing[0] == 49


def test_blocked_pump_does_not_move():
    clock, rig = finger(faults=[Fault("blocked", 0.0, "distal")])
    r = drive(clock, rig, (0.3, 0.3), 1.0)[-1]
    assert r.piston_m[1] == pytest.approx(0.0, abs=1e-5) and r.piston_m[0] > 1e-3


def test_a_leak_makes_the_finger_fall_behind_the_plunger():
    clock, rig = finger(faults=[Fault("leak", 0.0, "proximal")])
    drive(clock, rig, (0.2, 0.0), 1.0)
    drive(clock, rig, (0.0, 0.0), 3.0)
    device = DeviceModel()
    predicted = device.excursion_from_piston_m(rig._channels[0].pump.piston_m)
    actual = FingerGeometry().excursion_m(rig.true_joint_deg)[0]
    assert predicted - actual > 0.3e-3


def test_a_spasm_spikes_the_pressure():
    clock, rig = finger(faults=[Fault("spasm", 1.0, "proximal")])
    readings = drive(clock, rig, (0.1, 0.0), 2.0)
    assert max(r.pressure_pa[0] for r in readings[100:]) > 2 * readings[95].pressure_pa[0]


def test_fault_grammar():
    assert parse_fault("stuck@12.5:distal") == Fault("stuck", 12.5, "distal")
    assert parse_fault("stall@3") == Fault("stall", 3.0, None)
    for bad in ("stuck", "melt@3", "stuck@soon", "stuck@3:thumb", "stuck@-1"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)
