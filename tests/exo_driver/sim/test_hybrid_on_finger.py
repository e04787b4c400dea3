"""The hybrid controller on the simulated finger, running tendon-glide-standard."""

import numpy as np
import pytest

from exo_driver.model.kinematics import FingerGeometry
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from exo_driver.testbed.experiments import excess_reversals
from protocols import build_trajectory, resolve_protocol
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


def channel_overshoot_deg(keep) -> float:
    """The report's overshoot: how far a channel (in its first joint's degrees) went past the
    pose it was flexing to, over every move and hold (the step results judge each joint, whose
    split the finger decides)."""
    segments = build_trajectory(resolve_protocol("tendon-glide-standard")).segments
    worst, previous, flexing = 0.0, (0.0, 0.0), [False, False]
    destinations = []
    for segment in segments:
        here = GEOMETRY.equivalent_deg(segment.target_deg)
        flexing = [h > p + 1e-9 or (abs(h - p) <= 1e-9 and f) for h, p, f in zip(here, previous, flexing, strict=True)]
        destinations.append((here, tuple(flexing)))
        previous = here
    for sample in keep.samples:
        here, flexing = destinations[sample.segment]
        measured = GEOMETRY.equivalent_deg(sample.measured_deg)
        for c in (0, 1):
            if flexing[c]:
                worst = max(worst, measured[c] - here[c])
    return worst


def test_the_hybrid_overshoots_no_more_than_two_percent_of_the_largest_move(runs):
    assert channel_overshoot_deg(runs["hybrid"][1]) <= 0.02 * LARGEST_MOVE_DEG
    assert channel_overshoot_deg(runs["pi"][1]) > 0.02 * LARGEST_MOVE_DEG  # PI does not


def test_the_hybrid_does_not_oscillate(runs):
    _, keep = runs["hybrid"]
    measured, target = strains(keep, until=float("inf"))
    assert [excess_reversals(target[:, c], measured[:, c], 0.01) for c in range(2)] == [0, 0]


def test_mrac_on_the_finger_is_stopped_by_the_supervisor(runs):
    outcome, _ = runs["mrac"]
    assert outcome.status is SessionStatus.TRIPPED
