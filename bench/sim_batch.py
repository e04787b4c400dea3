"""The test bed's trials as a numpy batch against today's scalar path, in one process.

30 seeded trials of each of the nine experiments (3 controllers × 3 signals), as `sim --all
--trials 30` runs them: the scalar `run_experiment` one experiment after another, the batch
one experiment at a time (`run_experiment_batch`) and all nine in one batch
(`run_experiments_batch`). Goal: the nine in one batch at least 10x faster than the scalar
path, every metric the same (the largest difference is printed). One noise-free trial both
ways, which `sim` runs on the scalar path (below BATCH_FROM_TRIALS). Then the whole command,
`exo-session sim --all --trials 30` with its nine plots, three times: goal under 5 s.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from exo_driver.testbed.batch import BATCH_FROM_TRIALS, run_experiment_batch, run_experiments_batch
from exo_driver.testbed.experiments import CONTROLLERS, SIGNALS, ExperimentConfig, ExperimentResult, run_experiment

TRIALS = 30


def largest_metric_difference(a: ExperimentResult, b: ExperimentResult) -> float:
    """Over the mean, the spread and every trial's metrics; inf where one is None and the other not."""
    largest = 0.0
    for x, y in [
        (a.metrics, b.metrics),
        (a.metrics_std, b.metrics_std),
        *zip(a.trial_metrics, b.trial_metrics, strict=True),
    ]:
        for name, value in x.items():
            other = y[name]
            if (value is None) != (other is None):
                return float("inf")
            if value is not None:
                largest = max(largest, abs(value - other))
    return largest


def timed(run):
    start = time.perf_counter()
    result = run()
    return result, time.perf_counter() - start


def main() -> None:
    configs = [ExperimentConfig(controller=c, signal=s, trials=TRIALS) for c in CONTROLLERS for s in SIGNALS]
    print(f"test bed, {TRIALS} seeded noisy trials of each of the nine experiments, friction-free")
    print(f"  {'experiment':<14}{'scalar':>10}{'batch':>10}{'ratio':>8}   largest metric difference")
    scalar_total = single_total = 0.0
    scalar_results = []
    for config in configs:
        scalar, scalar_s = timed(lambda config=config: run_experiment(config))
        single, single_s = timed(lambda config=config: run_experiment_batch(config))
        scalar_results.append(scalar)
        scalar_total, single_total = scalar_total + scalar_s, single_total + single_s
        name = f"{config.controller} {config.signal}"
        print(
            f"  {name:<14}{scalar_s:>9.2f}s{single_s:>9.2f}s{scalar_s / single_s:>7.1f}x   "
            f"{largest_metric_difference(single, scalar):.1e}"
        )
    together, together_s = timed(lambda: run_experiments_batch(configs))
    difference = max(largest_metric_difference(b, s) for b, s in zip(together, scalar_results, strict=True))
    ratio = scalar_total / together_s
    print(f"  scalar, one experiment after another: {scalar_total:7.2f} s")
    print(f"  batch, one experiment at a time:      {single_total:7.2f} s   {scalar_total / single_total:5.1f}x faster")
    print(
        f"  batch, all nine at once:              {together_s:7.2f} s   {ratio:5.1f}x faster "
        f"(goal >= 10x: {'met' if ratio >= 10 else 'NOT met'})"
    )
    print(
        f"  largest metric difference, all nine at once against the scalar path: {difference:.1e} "
        f"(goal <= 1e-9: {'met' if difference <= 1e-9 else 'NOT met'})"
    )
    one = ExperimentConfig(controller="pi", signal="step")
    scalar_s, batch_s = timed(lambda: run_experiment(one))[1], timed(lambda: run_experiment_batch(one))[1]
    print(
        f"  one noise-free trial: scalar {scalar_s:.3f} s, a batch of one {batch_s:.3f} s "
        f"(sim takes the scalar path below {BATCH_FROM_TRIALS} trials)"
    )
    command = [str(Path(sys.executable).with_name("exo-session")), "sim", "--all", "--trials", str(TRIALS)]
    with tempfile.TemporaryDirectory() as folder:
        runs = [
            timed(lambda: subprocess.run([*command, "--out-dir", folder], check=True, capture_output=True))[1]
            for _ in range(3)
        ]
    print(
        f"  `exo-session sim --all --trials {TRIALS}`, plots included, three runs: "
        f"{', '.join(f'{s:.2f} s' for s in runs)} (goal < 5 s: {'met' if max(runs) < 5 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
