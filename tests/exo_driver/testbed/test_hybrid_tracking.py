"""The hybrid controller tracks like MRAC (better, against the desired strain) and
stays as smooth as PI, over seeded noisy trials, friction or not, loaded, with a gain error.

The runs are the session's robustness grid (tests/robustness_grid.py).
"""

import pytest

from exo_driver.testbed.experiments import OVERSHOOT_LIMIT_FRACTION, REPORT_AMPLITUDE, SIGNALS
from exo_driver.testbed.robustness import conditions, verdict
from tests.robustness_grid import BASE, GRID_TRIALS, REPORT_TRIALS

OVERSHOOT_LIMIT = OVERSHOOT_LIMIT_FRACTION * REPORT_AMPLITUDE
GRID = [c for c in conditions() if c not in BASE]


@pytest.fixture(scope="module")
def base_runs(robustness_grid):
    return robustness_grid.keyed(REPORT_TRIALS)


@pytest.fixture(scope="module")
def grid_runs(robustness_grid):
    return robustness_grid.keyed(GRID_TRIALS)


@pytest.mark.parametrize("plant", BASE, ids=lambda c: c.label)
@pytest.mark.parametrize("signal", SIGNALS)
def test_hybrid_error_against_desired_is_no_higher_than_mracs(base_runs, plant, signal):
    hybrid, mrac = base_runs[plant, signal, "hybrid"], base_runs[plant, signal, "mrac"]
    assert hybrid.config.trials == REPORT_TRIALS
    assert hybrid.metrics["mean_abs_error_vs_desired"] <= mrac.metrics["mean_abs_error_vs_desired"]


@pytest.mark.parametrize("plant", BASE, ids=lambda c: c.label)
@pytest.mark.parametrize("signal", ["ramp", "sine"])
def test_on_ramp_and_sine_hybrid_beats_even_mracs_table_3_figure(base_runs, plant, signal):
    """Against the desired strain, below MRAC's error against its own slow reference model."""
    hybrid, mrac = base_runs[plant, signal, "hybrid"], base_runs[plant, signal, "mrac"]
    assert hybrid.metrics["mean_abs_error_vs_desired"] < mrac.metrics["mean_abs_error"]


@pytest.mark.parametrize("plant", BASE, ids=lambda c: c.label)
@pytest.mark.parametrize("signal", SIGNALS)
def test_hybrid_overshoots_less_than_2_percent_and_never_oscillates(base_runs, plant, signal):
    result = base_runs[plant, signal, "hybrid"]
    assert result.metrics["max_overshoot"] <= OVERSHOOT_LIMIT
    assert verdict(result) == []


@pytest.mark.parametrize("plant", BASE, ids=lambda c: c.label)
@pytest.mark.parametrize("signal", ["step", "sine"])
def test_the_oscillation_measure_catches_mrac_where_it_visibly_oscillates(base_runs, plant, signal):
    """Figure 27's overshoot-and-dip on the step, the bump in the sine's second period."""
    assert "oscillation" in verdict(base_runs[plant, signal, "mrac"])


@pytest.mark.parametrize("plant", GRID, ids=lambda c: c.label)
@pytest.mark.parametrize("signal", SIGNALS)
def test_the_same_holds_under_the_reports_loads_and_a_30_percent_gain_error(grid_runs, plant, signal):
    hybrid, mrac = grid_runs[plant, signal, "hybrid"], grid_runs[plant, signal, "mrac"]
    assert hybrid.metrics["mean_abs_error_vs_desired"] <= mrac.metrics["mean_abs_error_vs_desired"]
    assert hybrid.metrics["max_overshoot"] <= OVERSHOOT_LIMIT
    assert verdict(hybrid) == []


def test_the_grid_covers_the_reports_loads_and_both_gain_errors():
    loads = {c.hanging_load_n for c in conditions()}
    gains = {c.plant_gain_scale for c in conditions()}
    assert loads == {0.0, 2.93, 5.26, 7.58} and gains == {0.7, 1.0, 1.3}
    assert {c.friction for c in conditions()} == {False, True}
