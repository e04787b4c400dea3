"""The syringe pump: motor physics, friction, slip and end stops."""

import math

import pytest

from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY, PumpParameters, SyringePump, boosted_duty


def run(pump: SyringePump, duty: float, seconds: float, pressure_pa: float = 0.0) -> None:
    for _ in range(round(seconds / pump.substep_s)):
        pump.substep(duty, pressure_pa)


def test_unloaded_motor_reaches_the_back_emf_speed():
    p = PumpParameters()
    pump = SyringePump(p)
    run(pump, 1.0, 1.0)
    ideal = (
        p.supply_v
        * p.torque_constant_nm_per_a
        / (p.torque_constant_nm_per_a * p.back_emf_v_s_per_rad + p.resistance_ohm * p.damping_nm_s_per_rad)
    )
    assert pump.speed_rad_s == pytest.approx(ideal, rel=1e-3)
    assert pump.piston_speed_m_s == pytest.approx(ideal * p.lead_m_per_rev / (2 * math.pi), rel=1e-3)


def test_exact_discretisation_does_not_depend_on_the_substep():
    coarse, fine = SyringePump(substep_s=1e-3), SyringePump(substep_s=1e-4)
    run(coarse, 0.6, 0.5, 50e3)
    run(fine, 0.6, 0.5, 50e3)
    assert coarse.piston_m == pytest.approx(fine.piston_m, rel=1e-9)


def test_pressure_pushes_the_unpowered_plunger_back():
    pump = SyringePump()
    pump.reset(piston_m=0.01)
    run(pump, 0.0, 0.5, 100e3)
    assert pump.piston_m < 0.01


def test_dry_friction_needs_the_reports_breakaway_duty():
    params = PumpParameters().with_report_friction()
    below, above = SyringePump(params), SyringePump(params)
    run(below, REPORT_BREAKAWAY_DUTY - 0.02, 1.0)
    run(above, REPORT_BREAKAWAY_DUTY + 0.02, 1.0)
    assert below.piston_m == 0.0
    assert above.piston_m > 1e-4


def test_friction_holds_the_plunger_against_moderate_pressure():
    pump = SyringePump(PumpParameters().with_report_friction())
    pump.reset(piston_m=0.01)
    run(pump, 0.0, 1.0, 100e3)
    assert pump.piston_m == 0.01


def test_slip_creeps_the_plunger_back_under_pressure():
    pump = SyringePump(PumpParameters(slip_m_per_s_per_pa=1e-9).with_report_friction())
    pump.reset(piston_m=0.01)
    run(pump, 0.0, 1.0, 100e3)
    assert pump.piston_m == pytest.approx(0.01 - 1e-9 * 100e3 * 1.0, rel=1e-6)


def test_end_stops_hold():
    p = PumpParameters()
    pump = SyringePump(p)
    run(pump, 1.0, 10.0)
    assert pump.piston_m == p.stroke_max_m
    run(pump, -1.0, 20.0)
    assert pump.piston_m == p.stroke_min_m


def test_nan_duty_means_motor_off_and_excess_is_clipped():
    a, b = SyringePump(), SyringePump()
    run(a, float("nan"), 0.2)
    assert a.piston_m == 0.0
    run(a, 5.0, 0.2)
    run(b, 1.0, 0.2)
    assert a.piston_m == pytest.approx(b.piston_m)


def test_boost_adds_in_the_direction_of_the_effort():
    assert boosted_duty(0.2) == pytest.approx(0.73)
    assert boosted_duty(-0.2) == pytest.approx(-0.73)
    assert boosted_duty(0.9) == 1.0
    assert boosted_duty(0.0) == 0.0
    assert boosted_duty(float("nan")) == 0.0
