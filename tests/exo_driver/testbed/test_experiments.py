"""The report's results (sections 4.5–4.7) reproduced on the simulated test bed."""

import numpy as np
import pytest

from exo_driver.testbed.experiments import (
    SIGNALS,
    ExperimentConfig,
    LinearTestBed,
    desired_strain,
    plant_options,
    run_experiment,
    run_trial,
    tracking_metrics,
)


@pytest.fixture(scope="module")
def report_runs():
    """Friction-free, report parameters, noise-free: the report's own simulation."""
    return {(c, s): run_experiment(ExperimentConfig(controller=c, signal=s)) for c in ("pi", "mrac") for s in SIGNALS}


def test_signals_are_the_reports():
    t = np.array([0.0, 0.01, 5.0, 10.0, 15.0, 20.0])
    assert list(desired_strain("step", t)) == [0.0, 0.2, 0.2, 0.2, 0.2, 0.2]
    assert desired_strain("ramp", t) == pytest.approx([0.0, 0.0002, 0.1, 0.2, 0.2, 0.2])
    assert desired_strain("sine", t) == pytest.approx(0.1 * (1 - np.cos(0.1 * np.pi * t)))


def test_pi_step_settles_within_two_percent_and_stays_to_20_s(report_runs):
    trial = report_runs["pi", "step"].trials[0]
    assert trial.t[-1] == pytest.approx(19.99)
    settled = trial.t >= report_runs["pi", "step"].metrics["settling_time_s"]
    assert settled.sum() > 100  # settled well before the end, not on the last sample
    assert np.all(np.abs(trial.strain[settled] - 0.2) <= 0.004)


@pytest.mark.parametrize("signal", ["ramp", "sine"])
def test_pi_lags_ramp_and_sine_by_about_the_reports_0_8_s(report_runs, signal):
    assert 0.3 <= report_runs["pi", signal].metrics["lag_s"] <= 1.5


@pytest.mark.parametrize("signal", SIGNALS)
def test_mrac_tracks_with_less_error_than_pi_as_table_3(report_runs, signal):
    assert report_runs["mrac", signal].metrics["mean_abs_error"] < report_runs["pi", signal].metrics["mean_abs_error"]


def test_mrac_with_experimental_gains_overshoots_at_the_start_like_figure_27(report_runs):
    trial = report_runs["mrac", "step"].trials[0]
    early = trial.t < 1.0
    overshoot = trial.strain[early] - trial.reference[early]
    assert overshoot.max() > 0.03  # well above the reference model in the first second
    late = trial.t > 5.0
    assert np.max(np.abs(trial.strain[late] - trial.reference[late])) < 0.01  # then it tracks
    gentle = run_experiment(ExperimentConfig(controller="mrac", signal="step", mrac_initial_gains="simulation"))
    assert (
        gentle.metrics["max_overshoot_vs_reference"] < report_runs["mrac", "step"].metrics["max_overshoot_vs_reference"]
    )


def test_mrac_error_against_desired_is_reported_too(report_runs):
    """Against the desired strain MRAC pays for its slow reference model (a 2 s lag)."""
    m = report_runs["mrac", "ramp"].metrics
    assert m["mean_abs_error_vs_desired"] > m["mean_abs_error"]
    assert m["lag_s"] == pytest.approx(2.0, abs=0.3)


def test_friction_with_the_boost_still_tracks_and_sticks_at_the_sine_peak():
    smooth = run_experiment(ExperimentConfig(controller="pi", signal="sine"))
    rough = run_experiment(ExperimentConfig(controller="pi", signal="sine", friction=True))
    assert rough.metrics["mean_abs_error"] < 0.03
    trial = rough.trials[0]
    near_peak = (trial.t > 10.5) & (trial.t < 12.0)
    assert np.ptp(trial.strain[near_peak]) < np.ptp(smooth.trials[0].strain[near_peak])  # sticking


def test_trials_are_seeded_spread_and_reproducible():
    config = ExperimentConfig(controller="pi", signal="ramp", trials=4, seed=7, duration_s=5.0)
    a, b = run_experiment(config), run_experiment(config)
    assert np.array_equal(a.trials[2].strain, b.trials[2].strain)
    assert not np.array_equal(a.trials[0].strain, a.trials[1].strain)
    assert a.metrics_std["mean_abs_error"] > 0
    other = run_experiment(ExperimentConfig(controller="pi", signal="ramp", trials=4, seed=8, duration_s=5.0))
    assert not np.array_equal(a.trials[0].strain, other.trials[0].strain)
    spread = a.std_series()["strain"]
    assert 0 < spread.mean() < 0.005  # the report's σ is 0.001–0.003


def test_a_heavier_load_needs_more_effort_for_the_same_strain():
    light = run_experiment(ExperimentConfig(controller="pi", signal="step"))
    heavy = run_experiment(ExperimentConfig(controller="pi", signal="step", hanging_load_n=7.58))
    assert heavy.trials[0].u[-1] > light.trials[0].u[-1]
    assert heavy.metrics["final_value"] == pytest.approx(0.2, abs=0.004)


def test_metrics_definitions_on_a_synthetic_trial():
    from exo_driver.testbed.experiments import Trial

    t = np.arange(0, 20, 0.01)
    desired = desired_strain("ramp", t)
    lagged = desired_strain("ramp", t - 0.8)
    lagged = np.clip(lagged, 0, None)
    assert tracking_metrics(Trial("ramp", t, desired, lagged, np.zeros_like(t)))["lag_s"] == pytest.approx(
        0.8, abs=0.02
    )
    m = tracking_metrics(Trial("ramp", t, desired, lagged + 0.001, np.zeros_like(t)))
    assert m["max_overshoot"] == pytest.approx(0.001)
    assert m["final_value"] == pytest.approx(0.201)
    # inside the 0.004 band once 0.001 + 0.2 - lagged <= 0.004, i.e. lagged >= 0.195 at t = 0.8 + 9.75 s
    assert m["settling_time_s"] == pytest.approx(10.55, abs=0.015)


def test_the_plant_inverse_stays_exact_along_a_trajectory():
    bed = LinearTestBed(plant_options(ExperimentConfig(), None))
    for k in range(300):
        bed.apply(0.5 if k < 100 else -0.6)
        if bed.volume_change_m3 > 0:
            assert bed.strain == pytest.approx(bed.fam.strain_from_volume(bed.volume_change_m3), abs=1e-9)


def test_the_noise_free_trial_is_deterministic():
    config = ExperimentConfig(controller="mrac", signal="sine", duration_s=3.0)
    assert np.array_equal(run_trial(config).strain, run_trial(config).strain)
