"""The robustness grid's experiments, run once per test process for every test that judges them.

The hybrid controller's tests (tests/exo_driver/testbed) read the report's 30 trials of MRAC and
the hybrid on the two base plants, and GRID_TRIALS trials of both on every other plant of the
grid: one call of `run_all`, which steps each trial length as one batch.
"""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from exo_driver.testbed.experiments import ExperimentResult
from exo_driver.testbed.robustness import Condition, conditions, grid_configs, run_all

#: The report's 30 trials, for the base plant without and with friction.
REPORT_TRIALS = 30
#: Fewer for every plant of the grid, to keep the suite quick; `exo-session compare` runs 30.
GRID_TRIALS = 3
BASE = (Condition(friction=False), Condition(friction=True))


class RobustnessGrid:
    """The grid's results by their experiment."""

    def __init__(self, results: Sequence[ExperimentResult]) -> None:
        self._results = {r.config: r for r in results}

    def keyed(self, trials: int) -> dict[tuple[Condition, str, str], ExperimentResult]:
        """The runs of `trials` trials by (plant, signal, controller)."""
        return {
            (Condition(c.friction, c.hanging_load_n, c.plant_gain_scale), c.signal, c.controller): r
            for c, r in self._results.items()
            if c.trials == trials
        }


@pytest.fixture(scope="session")
def robustness_grid() -> RobustnessGrid:
    report = grid_configs(REPORT_TRIALS, controllers=("mrac", "hybrid"), plants=list(BASE))
    grid = [c for c in conditions() if c not in BASE]
    return RobustnessGrid(run_all(report + grid_configs(GRID_TRIALS, controllers=("mrac", "hybrid"), plants=grid)))
