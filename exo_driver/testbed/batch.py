"""The experiments' trials as one numpy batch: `run_experiment` without a Python loop per trial.

All the trials of one or many experiments are stepped together, tick by tick, the plant and
the controllers on arrays (one trial per element). Each trial is seeded and drawn exactly as
`run_trial` does it, and the arithmetic is the scalar path's, so the results are the same
numbers; the scalar path (`experiments.run_experiment`) stays the reference the tests hold
this one to. Experiments of different lengths run as separate batches. A few trials run
faster one by one on the scalar path (`run_experiments` chooses).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exo_driver.controllers import MRAC_EXPERIMENT_GAINS, MRAC_SIMULATION_GAINS
from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY
from exo_driver.testbed.batch_constants import ONE, ZERO
from exo_driver.testbed.batch_controllers import BatchHybrid, BatchMRAC, BatchPI
from exo_driver.testbed.batch_plant import BatchTestBed
from exo_driver.testbed.experiments import (
    CONTROL_PERIOD_S,
    CONTROLLERS,
    ExperimentConfig,
    ExperimentResult,
    Trial,
    desired_strain,
    plant_options,
    run_experiment,
    summarise,
)

#: From this many trials in all a batch is faster than the scalar path trial by trial: a batch's
#: tick costs numpy's per-operation overhead whatever its width, about ten scalar trials' worth
#: (bench sim-batch prints both for one trial).
BATCH_FROM_TRIALS = 10


def run_experiments(configs: Sequence[ExperimentConfig]) -> list[ExperimentResult]:
    """`run_experiment` of each config, by the faster path for their number of trials; both give
    the same numbers (tests/exo_driver/testbed/test_batch.py holds them to it)."""
    if sum(config.trials for config in configs) < BATCH_FROM_TRIALS:
        for config in configs:
            _check(config)
        return [run_experiment(config) for config in configs]
    return run_experiments_batch(configs)


def run_experiment_batch(config: ExperimentConfig) -> ExperimentResult:
    """`run_experiment`, its trials stepped as one batch."""
    return run_experiments_batch([config])[0]


def run_experiments_batch(configs: Sequence[ExperimentConfig]) -> list[ExperimentResult]:
    """`run_experiment` of each config, in order, all their trials in one batch.

    A trial shorter than the longest runs on with the others and its extra ticks are dropped:
    the cost of a tick is mostly numpy's per-operation overhead, nearly the same for more trials.
    """
    for config in configs:
        _check(config)
    return [summarise(config, trials) for config, trials in zip(configs, _run_batch(list(configs)), strict=True)]


@dataclass(frozen=True)
class _Slot:
    """One trial of the batch: its experiment (by index) and seed (None: noise-free)."""

    experiment: int
    seed: int | None


def _run_batch(configs: list[ExperimentConfig]) -> list[list[Trial]]:
    """Every trial of `configs` stepped together; the trials per config."""
    # Trials of one controller kind are adjacent, so each controller steps a slice (a view).
    slots = sorted(
        (_Slot(e, seed) for e, config in enumerate(configs) for seed in _trial_seeds(config)),
        key=lambda slot: CONTROLLERS.index(configs[slot.experiment].controller),
    )
    slot_configs = [configs[slot.experiment] for slot in slots]
    n = max(map(_ticks, configs))
    t = np.arange(n) * CONTROL_PERIOD_S
    desired = [desired_strain(c.signal, t, c.amplitude) for c in configs]
    setpoints = np.stack([desired[slot.experiment] for slot in slots], axis=1)
    options = [
        plant_options(c, None if s.seed is None else np.random.default_rng(s.seed))
        for c, s in zip(slot_configs, slots, strict=True)
    ]
    bed = BatchTestBed(options, [s.seed for s in slots], n)
    controllers = _controllers(slot_configs)
    boost = np.array([REPORT_BREAKAWAY_DUTY if c.friction else 0.0 for c in slot_configs])
    strain, effort = np.empty((n, len(slots))), np.empty((n, len(slots)))
    mrac = next((where for where, c in controllers if isinstance(c, BatchMRAC)), None)
    reference = np.empty((n, mrac.stop - mrac.start)) if mrac is not None else None
    u = np.empty(len(slots))
    boosted = bool(boost.any())
    for k in range(n):
        measured = bed.measure(k)
        for where, controller in controllers:
            u[where] = controller.step(setpoints[k, where], measured[where], CONTROL_PERIOD_S)
            if where is mrac:
                reference[k] = controller.reference
        strain[k], effort[k] = measured, u
        bed.apply(_boosted_duty(u, boost) if boosted else u)
    per_config: list[list[Trial]] = [[] for _ in configs]
    # One time and one desired series per experiment, shared by its trials (and so pickled once).
    shared = [(t[: _ticks(c)], desired[e][: _ticks(c)]) for e, c in enumerate(configs)]
    for column, slot in enumerate(slots):
        config, own = configs[slot.experiment], _ticks(configs[slot.experiment])
        is_mrac = mrac is not None and mrac.start <= column < mrac.stop
        ref = reference[:own, column - mrac.start].copy() if is_mrac else None
        times, wanted = shared[slot.experiment]
        per_config[slot.experiment].append(
            Trial(config.signal, times, wanted, strain[:own, column].copy(), effort[:own, column].copy(), ref)
        )
    return per_config


def _controllers(configs: list[ExperimentConfig]) -> list[tuple[slice, BatchPI | BatchMRAC | BatchHybrid]]:
    """One batch controller per controller kind, over its slice of the (sorted) trials."""
    out: list[tuple[slice, BatchPI | BatchMRAC | BatchHybrid]] = []
    kinds = [c.controller for c in configs]
    for kind in CONTROLLERS:
        if kind not in kinds:
            continue
        where = slice(kinds.index(kind), len(kinds) - kinds[::-1].index(kind))
        group = configs[where]
        if kind == "pi":
            controller: BatchPI | BatchMRAC | BatchHybrid = BatchPI(
                np.array([c.kp for c in group]),
                np.array([c.ki for c in group]),
                np.array([c.anti_windup for c in group]),
            )
        elif kind == "mrac":
            controller = BatchMRAC(
                [
                    MRAC_EXPERIMENT_GAINS if c.mrac_initial_gains == "experiment" else MRAC_SIMULATION_GAINS
                    for c in group
                ]
            )
        else:
            controller = BatchHybrid(np.array([REPORT_BREAKAWAY_DUTY if c.friction else 0.0 for c in group]))
        out.append((where, controller))
    return out


def _boosted_duty(u: np.ndarray, boost: np.ndarray) -> np.ndarray:
    """`pump.boosted_duty` per trial; a trial without a boost gets its effort unchanged."""
    boosted = np.copysign(np.minimum(ONE, np.abs(u) + boost), u)
    np.copyto(boosted, ZERO, where=(u == ZERO) | np.isnan(u))
    np.copyto(boosted, u, where=boost == ZERO)
    return boosted


def _trial_seeds(config: ExperimentConfig) -> list[int | None]:
    """As `run_experiment`: one noise-free trial, or one seed per trial from the config's seed."""
    if config.trials == 1:
        return [None]
    return [int(s) for s in np.random.SeedSequence(config.seed).generate_state(config.trials)]


def _ticks(config: ExperimentConfig) -> int:
    return round(config.duration / CONTROL_PERIOD_S)


def _check(config: ExperimentConfig) -> None:
    if config.trials < 1:
        raise ValueError(f"trials must be at least 1, got {config.trials}")
    if config.controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {config.controller!r}: choose one of {', '.join(CONTROLLERS)}")
