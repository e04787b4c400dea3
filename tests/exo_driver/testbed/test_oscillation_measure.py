"""The oscillation measure: reversals of direction that the desired strain does not have."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_driver.testbed.experiments import REVERSAL_HYSTERESIS, direction_reversals, excess_reversals

DT = 0.01
T = np.arange(0, 20, DT)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 0.01), min_size=2, max_size=200), st.booleans())
def test_a_monotone_signal_never_reverses(steps, falling):
    series = np.cumsum(steps) * (-1 if falling else 1)
    assert direction_reversals(series) == 0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sensor_noise_and_potentiometer_steps_do_not_count(seed):
    rng = np.random.default_rng(seed)
    quantum = 2.35e-4  # one potentiometer step in strain
    held = 0.2 + np.round(rng.normal(0.0, 3e-4, T.size) / quantum) * quantum
    assert excess_reversals(np.full(T.size, 0.2), held, DT) == 0


def test_each_swing_back_beyond_the_hysteresis_counts():
    sine = 0.1 * (1 - np.cos(0.1 * np.pi * np.arange(0, 40, DT)))
    assert direction_reversals(sine) == 3  # peak, trough, peak
    small = 0.2 + 0.4 * REVERSAL_HYSTERESIS * np.sin(2 * np.pi * T)
    assert direction_reversals(small) == 0


def test_mracs_overshoot_and_dip_is_an_oscillation_a_single_return_is_not():
    desired = np.where(T >= 0.01, 0.2, 0.0)
    wobble = 0.2 * (1 - np.exp(-2 * T) * np.cos(4 * T))  # overshoots, dips back, rises again
    assert excess_reversals(desired, wobble, DT) >= 2
    returning = 0.2 * (1 - np.exp(-3 * T)) + 0.004 * np.exp(-((T - 2) ** 2))  # one bump above, then back
    assert excess_reversals(desired, returning, DT) == 1
    smooth = 0.2 * (1 - np.exp(-3 * T))
    assert excess_reversals(desired, smooth, DT) == 0
