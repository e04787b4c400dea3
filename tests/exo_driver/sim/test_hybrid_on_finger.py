"""The hybrid controller on the simulated finger, running tendon-glide-standard."""

import numpy as np
import pytest

from exo_driver.model.kinematics import FingerGeometry
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from exo_driver.testbed.experiments import excess_reversals
from protocols import resolve_protocol
from protocols.records import SessionStatus
from tests.sinks import KeepSink

GEOMETRY = FingerGeometry()
#: MRAC trips on this finger (it oscillates); errors are compared where all three ran.
COMPARED_S = 160.0
LARGEST_MOVE_DEG = 85.0


@pytest.fixture(scope="module")
def runs():
    protocol = resolve_protocol("tendon-glide-standard")
    out = {}
    for name in ("pi", "mrac", "hybrid"):
        clock = SyntheticClock()
        keep = KeepSink()
        outcome = build_executor(protocol, SimulatedFinger(clock, seed=0), clock, name, sinks=[keep]).run()
        out[name] = (outcome, keep)
    return out


def strains(keep, until=COMPARED_S):
    rows = [s for s in keep.samples if s.t_s < until]
    measured = np.array([GEOMETRY.channel_strain(s.measured_deg) for s in rows])
    target = np.array([GEOMETRY.channel_strain(s.target_deg) for s in rows])
    return measured, target


def test_the_hybrid_completes_the_standard_protocol_reaching_every_pose(runs):
    outcome, keep = runs["hybrid"]
    assert outcome.status is SessionStatus.COMPLETED and keep.events == []
    assert all(r.reached for r in outcome.step_results) and len(outcome.step_results) == 60


def test_the_hybrid_tracks_with_no_more_error_than_mrac_or_pi(runs):
    errors = {name: np.abs(np.subtract(*strains(keep))).mean(axis=0) for name, (_, keep) in runs.items()}
    assert np.all(errors["hybrid"] <= errors["mrac"])
    assert np.all(errors["hybrid"] <= errors["pi"])


def test_the_hybrid_overshoots_no_more_than_two_percent_of_the_largest_move(runs):
    outcome, _ = runs["hybrid"]
    assert max(r.max_overshoot_deg for r in outcome.step_results) <= 0.02 * LARGEST_MOVE_DEG
    pi_outcome, _ = runs["pi"]
    assert max(r.max_overshoot_deg for r in pi_outcome.step_results) > 0.02 * LARGEST_MOVE_DEG  # PI does not


def test_the_hybrid_does_not_oscillate(runs):
    _, keep = runs["hybrid"]
    measured, target = strains(keep, until=float("inf"))
    assert [excess_reversals(target[:, c], measured[:, c], 0.01) for c in range(2)] == [0, 0]


def test_mrac_on_the_finger_is_stopped_by_the_supervisor(runs):
    outcome, _ = runs["mrac"]
    assert outcome.status is SessionStatus.TRIPPED
