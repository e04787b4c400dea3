"""A small fault campaign in the test suite; the full one is `exo-session safety campaign`."""

import pytest

from exo_driver.runtime.session_builder import build_executor, safety_limits
from exo_driver.runtime.supervisor import Supervisor
from exo_driver.sim.fault_campaign import campaign_passed, plan_cases, run_case, summarise
from exo_driver.sim.faults import FAULT_KINDS, SENSOR_FAULTS
from protocols import resolve_protocol, validate_protocol


@pytest.fixture(scope="module")
def short_protocol():
    """Two full-range repetitions, no warm-up: the faults meet the finger near its limits."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=2, warmup_cycles=0, rest_s=2)
    return validate_protocol(data, "test")


def campaign(protocol, sessions, seed):
    limits = safety_limits(protocol)

    def make(rig, clock, sinks):
        return build_executor(protocol, rig, clock, sinks=sinks)

    return [run_case(case, make, limits.max_deg) for case in plan_cases(sessions, seed, window_s=(3.0, 70.0))]


@pytest.fixture(scope="module")
def results(short_protocol):
    return campaign(short_protocol, 36, seed=11)


def test_every_fault_kind_is_exercised(results):
    assert {r.case.fault.kind for r in results} == set(FAULT_KINDS)


def test_no_true_angle_passes_a_limit(results):
    assert all(r.limit_respected for r in results), [r for r in results if not r.limit_respected]


def test_unsafe_readings_trip_within_two_ticks(results):
    unsafe = [r for r in results if r.tripped_in_time is not None]
    assert len(unsafe) >= 6  # the campaign did produce unsafe readings to judge (8 with this seed)
    assert all(r.tripped_in_time for r in unsafe), [r for r in unsafe if not r.tripped_in_time]


def test_every_session_ends_safe_with_its_trip_recorded(results):
    assert all(r.ended_safe and r.event_recorded for r in results)
    assert campaign_passed(results)


def test_sensor_faults_always_trip(results):
    summary = summarise(results)
    for kind in SENSOR_FAULTS:
        assert summary[kind].tripped == summary[kind].sessions, kind


def test_the_judge_fails_a_supervisor_without_its_actuator_checks(short_protocol, monkeypatch):
    """The campaign can fail: blind the pressure and model-residual checks and stuck sensors get through."""
    monkeypatch.setattr(Supervisor, "_check_actuators", lambda self, t_s, reading: None)
    cases = [c for c in plan_cases(45, seed=5, window_s=(3.0, 70.0)) if c.fault.kind == "stuck"]
    limits = safety_limits(short_protocol)
    make = lambda rig, clock, sinks: build_executor(short_protocol, rig, clock, sinks=sinks)  # noqa: E731
    outcomes = [run_case(case, make, limits.max_deg) for case in cases]
    assert not campaign_passed(outcomes)
