"""The batch path gives the scalar path's numbers: same seeds, same plants, every metric.

The scalar `run_experiment` is the reference. The batch does the same arithmetic on arrays, so
the agreement asked for (1e-9 strain) is in fact exact; the tests hold it to 1e-9.
"""

from dataclasses import replace

import numpy as np
import pytest

from exo_driver.testbed.batch import BATCH_FROM_TRIALS, run_experiment_batch, run_experiments, run_experiments_batch
from exo_driver.testbed.experiments import (
    CONTROLLERS,
    MAX_LAG_S,
    SIGNALS,
    ExperimentConfig,
    desired_strain,
    lag_seconds,
    run_experiment,
)
from exo_driver.testbed.robustness import conditions

TOLERANCE = 1e-9
NINE = [(c, s) for c in CONTROLLERS for s in SIGNALS]


def assert_same_result(batch, scalar):
    assert batch.config == scalar.config
    assert len(batch.trials) == len(scalar.trials) == scalar.config.trials
    for b, s in zip(batch.trials, scalar.trials, strict=True):
        assert np.array_equal(b.t, s.t) and np.array_equal(b.desired, s.desired)
        for name in ("strain", "u", "reference"):
            b_series, s_series = getattr(b, name), getattr(s, name)
            assert (b_series is None) == (s_series is None), name
            if s_series is not None:
                assert b_series.shape == s_series.shape
                assert np.max(np.abs(b_series - s_series)) <= TOLERANCE, name
    for b_metrics, s_metrics in [
        (batch.metrics, scalar.metrics),
        (batch.metrics_std, scalar.metrics_std),
        *zip(batch.trial_metrics, scalar.trial_metrics, strict=True),
    ]:
        assert b_metrics.keys() == s_metrics.keys()
        for name, value in s_metrics.items():
            if value is None:
                assert b_metrics[name] is None, name
            else:
                assert b_metrics[name] == pytest.approx(value, rel=0, abs=TOLERANCE), name


def test_an_array_of_normal_draws_is_the_same_as_successive_single_draws():
    """The batch draws each trial's sensor noise as one array; the scalar test bed, a draw a tick."""
    seed, sigma, ticks = 2_718_281_828, 3e-4, 4000
    single = np.random.default_rng(seed)
    one_by_one = np.array([float(single.normal(0.0, sigma)) for _ in range(ticks)])
    at_once = np.random.default_rng(seed).normal(0.0, sigma, size=ticks)
    assert np.array_equal(at_once, one_by_one)
    assert np.array_equal(np.random.default_rng(seed).normal(0.0, sigma, size=2 * ticks)[:ticks], one_by_one)


def nine(trials, friction):
    return [ExperimentConfig(controller=c, signal=s, trials=trials, friction=friction, seed=11) for c, s in NINE]


#: The nine experiments noise-free (one trial, the report's simulation), then with three noisy
#: trials without and with friction: 27 experiments of three lengths in one batch.
CONFIGS = nine(1, False) + nine(3, False) + nine(3, True)


@pytest.fixture(scope="module")
def batch_results():
    return dict(zip(CONFIGS, run_experiments_batch(CONFIGS), strict=True))


@pytest.mark.parametrize(
    "config", CONFIGS, ids=lambda c: f"{c.controller}-{c.signal}-{c.trials}-{'friction' if c.friction else 'smooth'}"
)
def test_each_of_the_nine_experiments_matches_the_scalar_path(batch_results, config):
    assert_same_result(batch_results[config], run_experiment(config))


def grid_sample():
    """Every plant of the robustness grid, each with another controller and signal."""
    return [
        ExperimentConfig(
            controller=NINE[k % 9][0],
            signal=NINE[k % 9][1],
            trials=2,
            seed=k,
            friction=p.friction,
            hanging_load_n=p.hanging_load_n,
            plant_gain_scale=p.plant_gain_scale,
        )
        for k, p in enumerate(conditions())
    ]


def test_the_robustness_grids_plants_match_the_scalar_path():
    configs = grid_sample()
    assert {(c.hanging_load_n, c.plant_gain_scale, c.friction) for c in configs} == {
        (p.hanging_load_n, p.plant_gain_scale, p.friction) for p in conditions()
    }
    for batch, config in zip(run_experiments_batch(configs), configs, strict=True):
        assert_same_result(batch, run_experiment(config))


def test_one_experiment_alone_matches_too():
    config = ExperimentConfig(
        controller="hybrid", signal="ramp", trials=4, seed=3, friction=True, hanging_load_n=5.26, duration_s=6.0
    )
    assert_same_result(run_experiment_batch(config), run_experiment(config))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("trials", 0, "trials must be at least 1, got 0"),
        ("controller", "pid", "unknown controller 'pid': choose one of pi, mrac, hybrid"),
    ],
)
def test_a_bad_config_is_refused_with_the_scalar_paths_message(field, value, message):
    config = ExperimentConfig(**{field: value})
    with pytest.raises(ValueError, match=message):
        run_experiment(config)
    with pytest.raises(ValueError, match=message):
        run_experiment_batch(config)
    with pytest.raises(ValueError, match=message):
        run_experiments([config])


@pytest.mark.parametrize("trials", [1, BATCH_FROM_TRIALS - 1, BATCH_FROM_TRIALS])
def test_the_path_chosen_by_the_number_of_trials_gives_the_scalar_numbers(trials):
    """`sim` and the grids take the scalar path for a few trials (faster there), else the batch."""
    config = ExperimentConfig(controller="mrac", signal="ramp", trials=trials, seed=5, friction=True, duration_s=3.0)
    (result,) = run_experiments([config])
    assert_same_result(result, run_experiment(config))


def direct_lag_cost(desired, response, shifts):
    """The least-squares cost of each shift, summed directly (the definition)."""
    n = len(desired)
    return np.array([np.mean((response[s:] - desired[: n - s]) ** 2) for s in shifts])


@pytest.mark.parametrize("signal", SIGNALS)
def test_the_lag_found_by_fft_is_the_direct_least_squares_one(signal):
    t = np.arange(4000) * 0.01
    rng = np.random.default_rng(3)
    for delay in rng.uniform(0.0, 2.0, 8):
        desired = desired_strain(signal, t)
        response = desired_strain(signal, t - delay) + rng.normal(0.0, 3e-4, t.size)
        shifts = np.arange(0, int(MAX_LAG_S / 0.01) + 1)
        cost = direct_lag_cost(desired, response, shifts)
        k = int(np.argmin(cost))
        c0, c1, c2 = cost[k - 1 : k + 2]
        expected = (k + 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2)) * 0.01
        assert lag_seconds(desired, response, 0.01) == pytest.approx(expected, abs=1e-9)
        assert abs(expected - delay) < 0.02  # and it finds the delay put in


#: Every branch of the batch's arithmetic: friction (stuck, breaking away, the boost), a load, a
#: plant-gain error, a saturating PI with anti-windup, MRAC from the simulation's gains.
EXACT_CONFIGS = [
    ExperimentConfig(controller="pi", signal="step", trials=2, seed=1, kp=40.0, ki=80.0, anti_windup=True),
    ExperimentConfig(controller="pi", signal="ramp", trials=2, seed=2, friction=True, hanging_load_n=5.26),
    ExperimentConfig(controller="mrac", signal="sine", trials=2, seed=3, mrac_initial_gains="simulation"),
    ExperimentConfig(controller="hybrid", signal="step", trials=2, seed=4, friction=True, plant_gain_scale=0.8),
    ExperimentConfig(controller="hybrid", signal="sine", trials=1, hanging_load_n=10.0),
]


def test_the_batch_series_are_the_scalar_paths_to_the_last_bit():
    """The batch keeps the scalar path's operations in their order, so its numbers are identical."""
    configs = [replace(c, duration_s=8.0) for c in EXACT_CONFIGS]
    for batch, config in zip(run_experiments_batch(configs), configs, strict=True):
        for b, s in zip(batch.trials, run_experiment(config).trials, strict=True):
            assert np.array_equal(b.strain, s.strain) and np.array_equal(b.u, s.u)
            assert (b.reference is None) == (s.reference is None)
            assert b.reference is None or np.array_equal(b.reference, s.reference)
