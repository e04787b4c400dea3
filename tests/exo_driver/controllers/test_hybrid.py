"""The hybrid controller's parts: the inverted nominal model, the reference model, the interface."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_driver.controllers import ChannelModel, HybridController, HybridGains
from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY
from exo_driver.testbed.experiments import ExperimentConfig, make_controller, plant_options
from exo_driver.testbed.linear_test_bed import LinearTestBed

DT = 0.01


def feed_forward_duty(model: ChannelModel, strain: float, strain_rate: float) -> float:
    strains, duty_per_rate, holding = model.tables()
    return float(np.interp(strain, strains, duty_per_rate) * strain_rate + np.interp(strain, strains, holding))


@pytest.mark.parametrize("strain_rate", [0.02, 0.1, 0.3])
def test_the_inverted_model_alone_drives_the_plant_at_the_asked_strain_rate(strain_rate):
    """Open loop, no feedback: duty from the nominal model gives the strain rate asked for."""
    model, bed = ChannelModel(), LinearTestBed(plant_options(ExperimentConfig(), None))
    bed.apply(feed_forward_duty(model, 0.0, strain_rate))  # the motor's own start-up
    start, ticks = bed.strain, int(0.15 / strain_rate / DT)
    for _ in range(ticks):
        bed.apply(feed_forward_duty(model, bed.strain, strain_rate))
    assert (bed.strain - start) / (ticks * DT) == pytest.approx(strain_rate, rel=0.03)


def test_the_holding_duty_holds_the_strain_and_a_heavier_load_needs_more():
    model, bed = ChannelModel(), LinearTestBed(plant_options(ExperimentConfig(), None))
    while bed.strain < 0.15:
        bed.apply(0.5)
    for _ in range(20):  # let the motor settle at the holding duty
        bed.apply(feed_forward_duty(model, bed.strain, 0.0))
    held = bed.strain
    for _ in range(200):
        bed.apply(feed_forward_duty(model, bed.strain, 0.0))
    assert abs(bed.strain - held) < 1e-3
    loaded = ChannelModel(load_n=7.58)
    assert feed_forward_duty(loaded, 0.15, 0.0) > feed_forward_duty(model, 0.15, 0.0) + 0.02


def test_the_controller_keeps_the_nominal_model_whatever_the_plant():
    """It may use nominal parameters only: the experiment's plant errors never reach it."""
    nominal = ChannelModel().tables()
    for config in (
        ExperimentConfig(controller="hybrid", plant_gain_scale=1.3, hanging_load_n=7.58),
        ExperimentConfig(controller="hybrid", plant_gain_scale=0.7, friction=True),
    ):
        controller = make_controller(config)
        assert all(np.array_equal(a, b) for a, b in zip(controller.model.tables(), nominal, strict=True))
        assert controller.model.load_n == 0.0
    assert (
        make_controller(ExperimentConfig(controller="hybrid", friction=True)).model.boost_duty == REPORT_BREAKAWAY_DUTY
    )


def test_a_step_becomes_a_smooth_rate_limited_trajectory_without_overshoot():
    hybrid = HybridController()
    references, rates = [], []
    for _ in range(300):
        hybrid.step(0.2, hybrid.reference, DT)  # a plant that follows perfectly
        references.append(hybrid.reference)
        rates.append(hybrid.reference_rate)
    assert np.all(np.diff(references) >= 0) and max(references) <= 0.2 + 1e-12
    assert references[-1] == pytest.approx(0.2, abs=1e-4)
    # never faster than 70 % of the duty allows at zero strain on the nominal model (0.45/s at full duty)
    assert 0.25 < max(rates) < 0.45


def test_a_ramp_passes_the_reference_model_without_lag():
    hybrid = HybridController()
    for k in range(1, 500):
        hybrid.step(0.02 * k * DT, 0.02 * k * DT, DT)
    # the plan is for the end of the tick the effort acts over: one tick ahead, no lag
    assert hybrid.reference == pytest.approx(0.02 * 500 * DT, abs=1e-6)
    assert hybrid.reference_rate == pytest.approx(0.02, rel=1e-6)
    # on the plan, the effort is the feed-forward alone
    assert hybrid.step(0.02 * 500 * DT, 0.02 * 500 * DT, DT) == pytest.approx(
        feed_forward_duty(ChannelModel(), 0.02 * 501 * DT, 0.02), rel=1e-3
    )


def test_it_starts_bumpless_from_where_the_fam_is():
    hybrid = HybridController()
    u = hybrid.step(0.1, 0.1, DT)
    assert hybrid.reference == pytest.approx(0.1)
    assert u == pytest.approx(feed_forward_duty(ChannelModel(), 0.1, 0.0), abs=1e-3)  # just the holding duty


def test_reset_forgets_the_trajectory_and_the_integral():
    hybrid = HybridController()
    for _ in range(200):
        hybrid.step(0.2, 0.1, DT)
    hybrid.reset()
    fresh = HybridController()
    assert hybrid.step(0.05, 0.0, DT) == fresh.step(0.05, 0.0, DT)


def test_nan_gives_motor_off_not_full_scale():
    assert HybridController().step(0.2, math.nan, DT) == 0.0
    assert HybridController().step(math.nan, 0.1, DT) == 0.0


def test_with_the_boost_the_controller_keeps_only_what_is_left_of_the_duty():
    boosted = HybridController(ChannelModel(boost_duty=REPORT_BREAKAWAY_DUTY))
    assert boosted.step(0.3, 0.0, DT) <= 1.0 - REPORT_BREAKAWAY_DUTY + 1e-12


def test_with_the_boost_a_tiny_effort_is_motor_off_not_a_half_duty_kick():
    """At rest near zero strain the noise would flip u's sign, and the boost makes each ±0.53."""
    boosted = HybridController(ChannelModel(boost_duty=REPORT_BREAKAWAY_DUTY))
    plain = HybridController()
    for noise in (3e-4, -3e-4, 2e-4, -4e-4):
        assert boosted.step(0.0, noise, DT) == 0.0
        assert plain.step(0.0, noise, DT) != 0.0


def test_with_the_boost_the_holding_duty_is_for_going_forward_not_for_retreating():
    boosted = HybridController(ChannelModel(boost_duty=REPORT_BREAKAWAY_DUTY))
    share = boosted._holding_share
    assert share(0.02) == 1.0 and share(0.0) == pytest.approx(0.3) and share(-0.02) == 0.0
    assert share(0.001) > share(0.0) > share(-0.001)


@pytest.mark.parametrize(
    "bad",
    [
        {"kp": 0},
        {"ki": -1},
        {"planned_duty": 1.0},
        {"error_deadband": -0.1},
        {"holding_share_at_rest": 1.5},
        {"reference_bandwidth_rad_s": math.nan},
        {"boosted_effort_deadband": -0.01},
        {"integral_gate_rate": 0},
    ],
)
def test_bad_gains_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        HybridGains(**bad)


def test_bad_nominal_models_are_refused():
    with pytest.raises(ValueError, match="boost"):
        ChannelModel(boost_duty=1.0)
    with pytest.raises(ValueError, match="load"):
        ChannelModel(load_n=-1.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-0.5, 1.0)), min_size=1, max_size=60),
    st.booleans(),
)
def test_the_effort_is_always_a_finite_duty_in_range(ticks, boosted):
    hybrid = HybridController(ChannelModel(boost_duty=REPORT_BREAKAWAY_DUTY if boosted else 0.0))
    limit = 1.0 - (REPORT_BREAKAWAY_DUTY if boosted else 0.0)
    for setpoint, measurement in ticks:
        u = hybrid.step(setpoint, measurement, DT)
        assert math.isfinite(u) and -limit <= u <= limit


def test_a_load_too_heavy_for_the_planned_duty_stops_the_plan_and_never_reverses_it():
    heavy = HybridController(ChannelModel(load_n=60.0))
    for _ in range(300):
        heavy.step(0.3, heavy.reference, DT)
    assert 0.05 < heavy.reference < 0.3 and heavy.reference_rate >= 0.0
