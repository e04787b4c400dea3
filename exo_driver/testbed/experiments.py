"""The report's control experiments (section 4.4) on the simulated linear test bed.

A trial drives the test bed with one controller along one desired signal at 100 Hz and
records the series; an experiment repeats the trial with seeded variation (sensor noise,
a few per cent of plant spread) like the report's 30 trials, and summarises them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from exo_driver.controllers import (
    MRAC_EXPERIMENT_GAINS,
    MRAC_SIMULATION_GAINS,
    ChannelModel,
    Controller,
    HybridController,
    MRACController,
    PIController,
)
from exo_driver.controllers.pi import REPORT_KI, REPORT_KP
from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY, boosted_duty
from exo_driver.testbed.linear_test_bed import LinearTestBed, TestBedOptions

Signal = Literal["step", "ramp", "sine"]
SIGNALS: tuple[Signal, ...] = ("step", "ramp", "sine")
CONTROLLERS = ("pi", "mrac", "hybrid")
CONTROL_PERIOD_S = 0.01
#: Section 4.4: the step starts at t = 0.01 s.
STEP_TIME_S = 0.01
#: Trial lengths of appendix A.1 (20 s, 20 s and 40 s, the sine two full periods).
DURATION_S: dict[str, float] = {"step": 20.0, "ramp": 20.0, "sine": 40.0}
REPORT_AMPLITUDE = 0.2
#: Table 3: mean absolute error (PI against desired, MRAC against its reference model).
REPORT_TABLE_3 = {
    ("pi", "ramp"): 0.0137,
    ("mrac", "ramp"): 0.0045,
    ("pi", "step"): 0.0102,
    ("mrac", "step"): 0.0034,
    ("pi", "sine"): 0.0197,
    ("mrac", "sine"): 0.0106,
}
#: Trial-to-trial spread when trials > 1: sensor noise (strain) and plant spread (fraction).
TRIAL_SENSOR_NOISE = 3e-4
TRIAL_PLANT_SPREAD = 0.05
#: Largest lag searched for (s); a lag at this bound means "at least this much".
MAX_LAG_S = 5.0
SETTLING_BAND = 0.02
#: Oscillation measure: a reversal of direction counts once the strain has come back this far
#: from its last extreme (1 % of the report's 0.2 stroke, ~20σ of the smoothed sensor noise).
REVERSAL_HYSTERESIS = 0.002
#: The strain is smoothed over this window (s) before reversals are counted (sensor noise).
REVERSAL_SMOOTHING_S = 0.1
#: A trial oscillates when it has this many reversals the desired signal does not have: a
#: swing there and back again. One (an overshoot that returns) is the overshoot limit's job.
OSCILLATION_REVERSALS = 2
#: The smoothness limit on overshoot: 2 % of the peak desired strain (0.004 for the report's 0.2).
OVERSHOOT_LIMIT_FRACTION = 0.02


def desired_strain(signal: Signal, t, amplitude: float = REPORT_AMPLITUDE):
    """Section 4.4's signals, scaled so that `amplitude` is the peak (0.2 in the report)."""
    t = np.asarray(t, dtype=float)
    if signal == "step":
        return np.where(t >= STEP_TIME_S - 1e-12, amplitude, 0.0)
    if signal == "ramp":
        return np.minimum(t * amplitude / 10.0, amplitude)  # slope 0.02/s for 0.2
    if signal == "sine":
        return 0.5 * amplitude * (1.0 - np.cos(0.1 * math.pi * t))
    raise ValueError(f"unknown signal {signal!r}: choose one of {', '.join(SIGNALS)}")


@dataclass(frozen=True)
class ExperimentConfig:
    controller: str = "pi"
    signal: Signal = "step"
    trials: int = 1
    seed: int = 0
    kp: float = REPORT_KP
    ki: float = REPORT_KI
    anti_windup: bool = False
    mrac_initial_gains: Literal["simulation", "experiment"] = "experiment"
    #: The realistic rig: dry friction in the pump and the firmware's 0.53 boost.
    friction: bool = False
    amplitude: float = REPORT_AMPLITUDE
    hanging_load_n: float = 0.0
    #: The true FAM's strain per volume against the nominal model every controller assumes.
    plant_gain_scale: float = 1.0
    duration_s: float | None = None

    @property
    def duration(self) -> float:
        return self.duration_s if self.duration_s is not None else DURATION_S[self.signal]


@dataclass
class Trial:
    signal: Signal
    t: np.ndarray
    desired: np.ndarray
    strain: np.ndarray
    u: np.ndarray
    reference: np.ndarray | None = None


@dataclass
class ExperimentResult:
    config: ExperimentConfig
    trials: list[Trial]
    trial_metrics: list[dict[str, float | None]]
    metrics: dict[str, float | None] = field(default_factory=dict)
    metrics_std: dict[str, float | None] = field(default_factory=dict)

    def worst(self, name: str) -> float | None:
        """The largest value of metric `name` over the trials (None if a trial has none)."""
        values = [m[name] for m in self.trial_metrics]
        return None if any(v is None for v in values) else float(max(values))

    def mean_series(self) -> dict[str, np.ndarray]:
        """Per-sample mean over trials of every recorded series."""
        return self._reduce(np.mean)

    def std_series(self) -> dict[str, np.ndarray]:
        return self._reduce(np.std)

    def _reduce(self, how) -> dict[str, np.ndarray]:
        first = self.trials[0]
        out = {"t": first.t, "desired": first.desired}
        for name in ("strain", "u", "reference"):
            if getattr(first, name) is not None:
                out[name] = how(np.stack([getattr(tr, name) for tr in self.trials]), axis=0)
        return out


def make_controller(config: ExperimentConfig) -> Controller:
    if config.controller == "pi":
        return PIController(config.kp, config.ki, anti_windup=config.anti_windup)
    if config.controller == "mrac":
        gains = MRAC_EXPERIMENT_GAINS if config.mrac_initial_gains == "experiment" else MRAC_SIMULATION_GAINS
        return MRACController(gains)
    if config.controller == "hybrid":
        return HybridController(ChannelModel(boost_duty=REPORT_BREAKAWAY_DUTY if config.friction else 0.0))
    raise ValueError(f"unknown controller {config.controller!r}: choose one of {', '.join(CONTROLLERS)}")


def plant_options(config: ExperimentConfig, rng: np.random.Generator | None) -> TestBedOptions:
    """The plant of one trial: the report's, or (with `rng`) one drawn with seeded spread."""
    options = TestBedOptions(hanging_load_n=config.hanging_load_n, strain_per_volume_scale=config.plant_gain_scale)
    pump = options.pump.with_report_friction() if config.friction else options.pump
    if rng is None:
        return replace(options, pump=pump)

    def spread(value: float) -> float:
        return value * (1.0 + rng.uniform(-TRIAL_PLANT_SPREAD, TRIAL_PLANT_SPREAD))

    pump = replace(
        pump,
        coulomb_friction_nm=spread(pump.coulomb_friction_nm),
        damping_nm_s_per_rad=spread(pump.damping_nm_s_per_rad),
    )
    return replace(
        options,
        pump=pump,
        elastic_pressure_pa_per_strain=spread(options.elastic_pressure_pa_per_strain),
        sensor_noise=TRIAL_SENSOR_NOISE,
        quantise=True,
    )


def run_trial(config: ExperimentConfig, trial_seed: int | None = None) -> Trial:
    """One closed-loop trial; `trial_seed` None is the report's noise-free simulation."""
    rng = None if trial_seed is None else np.random.default_rng(trial_seed)
    bed = LinearTestBed(plant_options(config, rng), seed=trial_seed)
    controller = make_controller(config)
    n = round(config.duration / CONTROL_PERIOD_S)
    t = np.arange(n) * CONTROL_PERIOD_S
    desired = desired_strain(config.signal, t, config.amplitude)
    strain, effort = np.empty(n), np.empty(n)
    reference = np.empty(n) if isinstance(controller, MRACController) else None
    boost = REPORT_BREAKAWAY_DUTY if config.friction else 0.0
    for k in range(n):
        measured = bed.measure()
        u = controller.step(float(desired[k]), measured, CONTROL_PERIOD_S)
        strain[k], effort[k] = measured, u
        if reference is not None:
            reference[k] = controller.reference
        bed.apply(boosted_duty(u, boost) if boost else u)
    return Trial(config.signal, t, desired, strain, effort, reference)


def run_experiment(config: ExperimentConfig) -> ExperimentResult:
    if config.trials < 1:
        raise ValueError(f"trials must be at least 1, got {config.trials}")
    if config.trials == 1:
        trials = [run_trial(config)]
    else:
        seeds = np.random.SeedSequence(config.seed).generate_state(config.trials)
        trials = [run_trial(config, int(s)) for s in seeds]
    return summarise(config, trials)


def summarise(config: ExperimentConfig, trials: list[Trial]) -> ExperimentResult:
    """Per-trial metrics and their mean and spread over the trials (None where a trial has none)."""
    per_trial = [tracking_metrics(tr, config.amplitude) for tr in trials]
    result = ExperimentResult(config, trials, per_trial)
    for name in per_trial[0]:
        values = [m[name] for m in per_trial]
        known = [v for v in values if v is not None]
        settled_all = len(known) == len(values)
        result.metrics[name] = float(np.mean(known)) if settled_all else None
        result.metrics_std[name] = float(np.std(known)) if settled_all else None
    return result


def tracking_metrics(trial: Trial, amplitude: float = REPORT_AMPLITUDE) -> dict[str, float | None]:
    """The response characteristics of one trial (definitions in docs/models.md).

    Errors are taken on the sensor reading, as the report's were.
    """
    t, desired, strain = trial.t, trial.desired, trial.strain
    target = trial.reference if trial.reference is not None else desired
    dt = float(t[1] - t[0])
    error = strain - desired
    band = SETTLING_BAND * amplitude
    outside = np.nonzero(np.abs(error) > band)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] == len(t) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    tail = max(1, round(0.5 / dt))
    metrics: dict[str, float | None] = {
        "mean_abs_error": float(np.mean(np.abs(strain - target))),
        "mean_abs_error_vs_desired": float(np.mean(np.abs(error))),
        "lag_s": delay_time(t, desired, strain) if trial.signal == "step" else lag_seconds(desired, strain, dt),
        "max_overshoot": float(max(0.0, np.max(error))),
        "final_value": float(np.mean(strain[-tail:])),
        "settling_time_s": settling,
        "excess_reversals": float(excess_reversals(desired, strain, dt)),
    }
    if trial.reference is not None:
        metrics["max_overshoot_vs_reference"] = float(max(0.0, np.max(strain - trial.reference)))
    return metrics


def direction_reversals(series: np.ndarray, hysteresis: float = REVERSAL_HYSTERESIS) -> int:
    """How often `series` turns back by more than `hysteresis` from its last extreme.

    A peak–valley count with hysteresis: noise and stick–slip steps smaller than the
    hysteresis never count, a swing back of more than it always does.
    """
    values = np.asarray(series, dtype=float).tolist()  # plain floats: the loop runs four times faster
    reversals, direction = 0, 0  # direction: +1 rising, −1 falling, 0 not yet known
    high = low = values[0]
    for value in values:
        if direction >= 0 and value < high - hysteresis:
            reversals += direction
            direction, low = -1, value
        elif direction <= 0 and value > low + hysteresis:
            reversals -= direction
            direction, high = 1, value
        elif value > high:  # low <= high always, so at most one of these holds
            high = value
        elif value < low:
            low = value
    return reversals


def excess_reversals(desired: np.ndarray, strain: np.ndarray, dt: float) -> int:
    """Oscillation: reversals of the (smoothed) strain that the desired signal does not have.

    0 for a response that moves only where and as often as the desired strain does (none for
    the step and the ramp, three for the 40 s sine); each visible wobble adds two.
    """
    window = max(1, round(REVERSAL_SMOOTHING_S / dt))
    smoothed = np.convolve(strain, np.ones(window) / window, mode="valid")
    return direction_reversals(smoothed) - direction_reversals(desired)


def delay_time(t: np.ndarray, desired: np.ndarray, response: np.ndarray) -> float | None:
    """A step's lag: from the step until the response first reaches half of it (Ogata's t_d)."""
    start = int(np.argmax(desired > 0))
    half = 0.5 * float(desired[-1])
    reached = np.nonzero(response[start:] >= half)[0]
    return float(t[start + reached[0]] - t[start]) if reached.size else None


def lag_seconds(desired: np.ndarray, response: np.ndarray, dt: float) -> float:
    """The delay τ that best aligns response(t) with desired(t − τ), least squares.

    Searched on the sample grid up to MAX_LAG_S and refined by a parabola through the
    best three shifts, so the answer is not quantised to the 10 ms grid.
    """
    n = len(desired)
    last = min(int(MAX_LAG_S / dt), n // 2)
    shifts = np.arange(0, last + 1)
    # mean((response[s:] - desired[:n-s])**2) for every shift at once: the squares as running
    # sums, the cross term as one correlation by FFT (exact to about 1e-12 of the direct sums).
    size = 1 << (2 * n - 1).bit_length()
    spectrum = np.fft.rfft(response, size) * np.conj(np.fft.rfft(desired, size))
    cross = np.fft.irfft(spectrum, size)[: last + 1]
    response_squares = np.cumsum((response**2)[::-1])[::-1][shifts]
    desired_squares = np.cumsum(desired**2)[n - 1 - shifts]
    cost = (response_squares - 2 * cross + desired_squares) / (n - shifts)
    k = int(np.argmin(cost))
    offset = 0.0
    if 0 < k < len(cost) - 1:
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        curvature = c0 - 2 * c1 + c2
        if curvature > 0:
            offset = 0.5 * (c0 - c2) / curvature
    return float((k + offset) * dt)
