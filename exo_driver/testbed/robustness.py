"""Issue 7's robustness grid: each controller on each signal under the report's hanging loads
and a ±30 % error in the plant's gain, with and without friction, judged by one verdict.

The experiments are independent, so they run in a process pool: the grid is thousands of
trials and the machines this runs on have more than one core.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

from exo_driver.testbed.experiments import (
    CONTROLLERS,
    OSCILLATION_REVERSALS,
    OVERSHOOT_LIMIT_FRACTION,
    SIGNALS,
    ExperimentConfig,
    ExperimentResult,
    run_experiment,
)

#: Section 3.3.1: the hanging loads of the quasi-static tests, "similar to the range of loads
#: expected in the tendon glide application".
REPORT_LOADS_N = (0.0, 2.93, 5.26, 7.58)
#: The true FAM's strain per volume against the nominal model: off by ±30 %.
PLANT_GAIN_ERRORS = (0.7, 1.3)


@dataclass(frozen=True)
class Condition:
    """One plant: friction or not, a hanging load, a plant-gain error."""

    friction: bool = False
    hanging_load_n: float = 0.0
    plant_gain_scale: float = 1.0

    @property
    def label(self) -> str:
        parts = ["friction" if self.friction else "no friction"]
        if self.hanging_load_n:
            parts.append(f"load {self.hanging_load_n:g} N")
        if self.plant_gain_scale != 1.0:
            parts.append(f"gain ×{self.plant_gain_scale:g}")
        return ", ".join(parts)


def conditions() -> list[Condition]:
    """Every load of the report, then each gain error, each with and without friction."""
    loads = [Condition(friction, load) for load in REPORT_LOADS_N for friction in (False, True)]
    gains = [Condition(friction, 0.0, gain) for gain in PLANT_GAIN_ERRORS for friction in (False, True)]
    return loads + gains


def grid_configs(
    trials: int,
    seed: int = 0,
    controllers: tuple[str, ...] = CONTROLLERS,
    signals: tuple[str, ...] = SIGNALS,
    plants: list[Condition] | None = None,
) -> list[ExperimentConfig]:
    base = ExperimentConfig(trials=trials, seed=seed)
    return [
        replace(
            base,
            controller=c,
            signal=s,
            friction=p.friction,
            hanging_load_n=p.hanging_load_n,
            plant_gain_scale=p.plant_gain_scale,
        )
        for p in (plants if plants is not None else conditions())
        for s in signals
        for c in controllers
    ]


def run_all(
    configs: list[ExperimentConfig], workers: int | None = None, on_result: Callable[[int], None] | None = None
) -> list[ExperimentResult]:
    """Run every experiment, in a pool of `workers` processes (None: one per core; 1: here).

    `on_result(n)` is called as the n-th result (in the order of `configs`) is in, for progress.
    """
    if workers == 1 or len(configs) == 1:
        return _collect(map(run_experiment, configs), on_result)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return _collect(pool.map(run_experiment, configs), on_result)


def _collect(done: Iterable[ExperimentResult], on_result: Callable[[int], None] | None) -> list[ExperimentResult]:
    results = []
    for result in done:
        results.append(result)
        if on_result is not None:
            on_result(len(results))
    return results


def verdict(result: ExperimentResult) -> list[str]:
    """Which of the smoothness limits a trial set fails: "overshoot", "oscillation".

    Overshoot is the mean over trials of each trial's largest x − x_d (the table's figure),
    against 2 % of the peak; oscillation is any trial with two or more reversals of direction
    that the desired strain does not have. An empty list passes.
    """
    failures = []
    limit = OVERSHOOT_LIMIT_FRACTION * result.config.amplitude
    if result.metrics["max_overshoot"] > limit:
        failures.append("overshoot")
    reversals = result.worst("excess_reversals")
    if reversals >= OSCILLATION_REVERSALS:
        failures.append("oscillation")
    return failures
