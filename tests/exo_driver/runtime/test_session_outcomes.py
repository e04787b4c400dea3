"""Whole sessions give the same outcome, to the last bit, as the code before the loop was made faster.

The executor, supervisor, controllers and simulated finger were rewritten for speed (issue 18:
a 10-minute session at >= 200x real time) with the promise that nothing a session does changes:
every check every tick, the same events, results and recorded samples on the same seed. There is
no slower reference path of the loop to run beside it, so each case here is held to a digest of
everything it produced, computed with the code of commit 465011a (before the rewrite):

    git archive 465011a | tar -x -C /tmp/before
    PYTHONPATH=/tmp/before python tests/exo_driver/runtime/test_session_outcomes.py

prints the table below (this file imports nothing from tests/, so it runs against either tree).
The digest covers every sample (time, target, measured and true angles, effort, pistons,
pressures, segment), every event (time, reason, action, message, values, channel, joint), every
step result and the outcome's status, ticks and trip reason, each float by its exact bits. A
change meant to alter what sessions do must regenerate the table, on purpose, and say why.
"""

from __future__ import annotations

import hashlib
import math
import sys

import pytest

from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.faults import parse_fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols import resolve_protocol, validate_protocol
from protocols.records import SafetyAction

#: case -> (status, ticks, events, digest), from the code of commit 465011a (see the docstring).
EXPECTED = {
    "pi": ("completed", 10228, 0, "8c03f225c241f53a4ef7faf1d9c9eeb6"),
    "mrac": ("completed", 10249, 0, "0ee7c5c87fd2353620dccdc651c5e197"),
    "hybrid": ("completed", 10228, 0, "233623d7e0a898bb1b78303208ba1cb5"),
    "stiff": ("completed", 10244, 0, "c7026b6dbdf65fec28b9a6371f9948da"),
    "spastic": ("tripped", 190, 1, "1e2261296fb330e9b6a2580ab387ce55"),
    "contracture": ("tripped", 230, 1, "368cf4093b498681d9279404571eb3fb"),
    "pause, stop, acknowledge, end": ("stopped", 6334, 2, "26525556ca37a5427dfaada408801ba7"),
    "spasm, acknowledged": ("completed", 13562, 6, "cd8d280127219f7e4ba48c9cdd5120c6"),
    "fault dropout@5": ("tripped", 816, 3, "31c7186d18cf1ccd5432828e0e677a51"),
    "fault stuck@5:distal": ("tripped", 1038, 1, "d92733bcf9bf2d05ee26bad287a747bc"),
    "fault spike@5": ("tripped", 816, 3, "20d7bd29ba0e1cd9f6bc1ab8cf8ceed1"),
    "fault sign-flip@5": ("tripped", 816, 3, "9c21fdc957835297b752ed604430887a"),
    "fault stall@5": ("tripped", 861, 1, "e72a585242e565dc393090394780066b"),
    "fault slip@5": ("completed", 10228, 0, "9d2f4e8560994c7ad6d19233d1bad73d"),
    "fault leak@5": ("tripped", 950, 1, "913ebf8fe6536ef17a0f466e7fa8937f"),
    "fault blocked@5": ("tripped", 879, 1, "c0b73485902b8ab2216e4b24ef663946"),
    "fault spasm@5:proximal": ("completed", 10232, 0, "f4df3bf4ad5f40705c1f72391fd7eaf1"),
}


def _bits(value: object) -> str:
    """A value as exact text: floats by their bits (NaN as one word), tuples element by element."""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else value.hex()
    if isinstance(value, tuple | list):
        return "(" + ",".join(_bits(v) for v in value) + ")"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_bits(v)}" for k, v in sorted(value.items())) + "}"
    return repr(value.value if isinstance(value, SafetyAction) else value)


class _Digest:
    """A session sink that folds every sample and event into one hash as they come."""

    def __init__(self) -> None:
        self.hash = hashlib.sha256()

    def sample(self, s) -> None:
        fields = (s.t_s, s.target_deg, s.measured_deg, s.effort, s.piston_m, s.pressure_pa, s.segment, s.true_deg)
        self.hash.update(("S" + _bits(fields)).encode())

    def event(self, e) -> None:
        self.hash.update(("E" + _bits((e.t_s, e.reason, e.action, e.message, e.values, e.channel, e.joint))).encode())


def _protocol(repetitions: int = 2):
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=repetitions)
    return validate_protocol(data, "test")


def run_case(name: str) -> tuple[str, int, int, str]:
    """One case's session: (status, ticks, number of events, digest)."""
    controller, patient, seed, faults, end_on_trip, script = CASES[name]
    clock = SyntheticClock()
    rig = SimulatedFinger(clock, PATIENTS[patient], faults=tuple(parse_fault(f) for f in faults), seed=seed)
    digest = _Digest()
    executor = build_executor(_protocol(), rig, clock, controller, sinks=[digest], end_on_trip=end_on_trip)
    if script is not None:
        executor.on_tick = lambda tick: script(executor, tick)
    outcome = executor.run()
    for r in outcome.step_results:
        fields = (r.repetition, r.step, r.pose, r.target_deg, r.reached, r.time_to_reach_s)
        digest.hash.update(("R" + _bits((*fields, r.max_overshoot_deg, r.mean_error_deg))).encode())
    digest.hash.update(("O" + _bits((outcome.status.value, outcome.duration_s, outcome.ticks))).encode())
    digest.hash.update(repr(outcome.trip_reason).encode())
    return outcome.status.value, outcome.ticks, len(outcome.events), digest.hash.hexdigest()[:32]


def _pause_then_stop(executor, tick: int) -> None:
    """A person pauses for 2 s, resumes, then presses STOP and acknowledges it: the session redoes
    the repetition (end_on_trip off); later a stop that ends the session."""
    if tick == 300:
        executor.pause()
    elif tick == 500:
        executor.resume()
    elif tick == 2500:
        executor.stop()
    elif tick == 2600:
        executor.acknowledge()
    elif tick == 6000:
        executor.stop("terminal_lost", "The screen was lost.", end=True)


def _acknowledge_trips(executor, tick: int) -> None:
    """Every trip that can be cleared is acknowledged half a second later (end_on_trip off)."""
    action = executor.supervisor.action
    if action in (SafetyAction.HOLD, SafetyAction.RELEASE) and tick % 50 == 0:
        executor.acknowledge()


#: name -> (controller, patient, seed, faults, end_on_trip, on_tick script)
CASES = {
    "pi": ("pi", "typical", 1, (), True, None),
    "mrac": ("mrac", "typical", 1, (), True, None),
    "hybrid": ("hybrid", "typical", 1, (), True, None),
    "stiff": ("pi", "stiff", 4, (), True, None),
    "spastic": ("pi", "spastic", 3, (), True, None),
    "contracture": ("pi", "contracture", 5, (), True, None),
    "pause, stop, acknowledge, end": ("pi", "typical", 2, (), False, _pause_then_stop),
    "spasm, acknowledged": ("pi", "typical", 7, ("spasm@5:proximal", "spasm@30"), False, _acknowledge_trips),
    **{
        f"fault {fault}": ("pi", "typical", 7, (fault,), True, None)
        for fault in (
            "dropout@5",
            "stuck@5:distal",
            "spike@5",
            "sign-flip@5",
            "stall@5",
            "slip@5",
            "leak@5",
            "blocked@5",
            "spasm@5:proximal",
        )
    },
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_session_does_what_it_did_before_the_loop_was_made_faster(name):
    status, ticks, events, digest = run_case(name)
    expected_status, expected_ticks, expected_events, expected_digest = EXPECTED[name]
    assert (status, ticks, events) == (expected_status, expected_ticks, expected_events)
    assert digest == expected_digest, f"{name}: the session's samples, events or results changed"


if __name__ == "__main__":
    print("EXPECTED = {")
    for case in CASES:
        print(f"    {case!r}: {run_case(case)!r},")
        sys.stdout.flush()
    print("}")
