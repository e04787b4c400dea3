"""The controllers' robustness grid: each controller on each signal under the report's hanging
loads and a ±30 % error in the plant's gain, with and without friction, judged by one verdict.

The grid is thousands of trials. They run as numpy batches (exo_driver.testbed.batch, the same
numbers as the scalar path, which runs a batch of only a few trials faster), and a command may
spread the batches over a pool of processes, one per core it may use.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import nullcontext
from dataclasses import dataclass, replace

from exo_driver.testbed.batch import run_experiments
from exo_driver.testbed.experiments import (
    CONTROLLERS,
    OSCILLATION_REVERSALS,
    OVERSHOOT_LIMIT_FRACTION,
    SIGNALS,
    ExperimentConfig,
    ExperimentResult,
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


#: The most trials stepped in one batch: enough that numpy's cost per operation is shared by
#: many, few enough that a batch's series stay under a hundred MB or so.
BATCH_TRIALS = 400


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity, not the machine's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_all(
    configs: Sequence[ExperimentConfig],
    workers: int = 1,
    on_result: Callable[[int], None] | None = None,
    pool: Executor | None = None,
    on_batch: Callable[[list[int], list[ExperimentResult]], None] | None = None,
) -> list[ExperimentResult]:
    """Every experiment, in the order of `configs`, as numpy batches: here with `workers` 1, else
    over a pool of that many processes (`pool`, when the command has one for other work too; a
    test keeps to its own process).

    `on_result(n)` is called as results come in, n of them so far, for progress; `on_batch(indices,
    results)` with each batch's results as it ends (e.g. to draw their plots while others run).
    """
    batches = _batches(configs, workers)
    results: dict[int, ExperimentResult] = {}

    def collect(indices: list[int], done: list[ExperimentResult]) -> None:
        results.update(zip(indices, done, strict=True))
        if on_batch is not None:
            on_batch(indices, done)
        if on_result is not None:
            on_result(len(results))

    if workers == 1 or len(batches) == 1:
        for indices in batches:
            collect(indices, run_experiments([configs[i] for i in indices]))
    else:
        with nullcontext(pool) if pool is not None else ProcessPoolExecutor(max_workers=workers) as running:
            futures = {running.submit(run_experiments, [configs[i] for i in b]): b for b in batches}
            for future in as_completed(futures):
                collect(futures[future], future.result())
    return [results[i] for i in range(len(configs))]


def _batches(configs: Sequence[ExperimentConfig], workers: int) -> list[list[int]]:
    """The indices of `configs` in batches: one trial length each (a short trial in a batch of
    long ones would run on for nothing), at most BATCH_TRIALS trials where experiments can be
    split, and enough batches to keep `workers` processes busy, in proportion to their ticks."""
    by_length: dict[float, list[int]] = defaultdict(list)
    for index, config in enumerate(configs):
        by_length[config.duration].append(index)

    def cost(indices: list[int]) -> float:
        return sum(configs[i].trials * configs[i].duration for i in indices)

    total = sum(cost(indices) for indices in by_length.values()) or 1.0
    batches = []
    for indices in by_length.values():
        trials = sum(configs[i].trials for i in indices)
        count = max(math.ceil(trials / BATCH_TRIALS), math.ceil(workers * cost(indices) / total))
        count = min(count, len(indices))
        size = math.ceil(len(indices) / count)
        batches += [indices[i : i + size] for i in range(0, len(indices), size)]
    return batches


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
