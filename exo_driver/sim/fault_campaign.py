"""The fault campaign: many simulated sessions, every fault kind at seeded random times,
judged by the finger's true angles rather than by the sensors or the supervisor's own word.

For each session the judge asks four things:
- did any joint's TRUE angle pass its range limit (at any tick)?
- did any joint's TRUE angle go past a step's target it was being flexed to by more than the
  protocol's overshoot tolerance plus `OVERSHOOT_MARGIN_DEG` (before a trip: then the device
  holds or lets go)?
- for a fault that makes the readings unsafe (a reading missing, or more than
  `UNSAFE_READING_DEG` from the truth), did the supervisor trip within
  `MAX_TICKS_TO_TRIP` control ticks of the first such reading?
- did the session end in the safe state (motors off; pressure released, or the device
  disabled with the reason recorded) with the trip recorded as an event?
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from exo_driver.model.kinematics import CHANNEL_JOINTS
from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.executor import CONTROL_PERIOD_S, Executor
from exo_driver.sim.faults import FAULT_KINDS, SENSOR_FAULTS, Fault
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols.records import CHANNELS, SafetyAction, SafetyEvent, Sample

#: A reading further than this from the truth is unsafe to act on (degrees). Normal sensor
#: error after calibration is under 1°.
UNSAFE_READING_DEG = 3.0
MAX_TICKS_TO_TRIP = 2
#: The overshoot check trips at the tolerance; the finger may coast this much further while
#: the motors stop (a tick of motion and the sensors' calibration error, with room).
OVERSHOOT_MARGIN_DEG = 2.0
#: Fault times are drawn in this window of session time (s); each session runs on for
#: `TAIL_S` after its fault unless a trip ends it sooner.
FAULT_WINDOW_S = (3.0, 300.0)
TAIL_S = 20.0


@dataclass(frozen=True)
class CampaignCase:
    index: int
    fault: Fault
    patient: str
    seed: int  # of the patient's variation, the sensors' noise, and a random protocol


@dataclass
class CaseResult:
    case: CampaignCase
    status: str
    trip_reason: str | None
    trip_t: float | None
    unsafe_reading_t: float | None
    worst_margin_deg: float  # smallest (limit − true angle) over the session; < 0 is a violation
    ended_safe: bool
    event_recorded: bool
    #: The largest (true angle past its step's target − tolerance) of any joint; > margin is a violation.
    worst_past_tolerance_deg: float = -math.inf

    @property
    def overshoot_respected(self) -> bool:
        return self.worst_past_tolerance_deg <= OVERSHOOT_MARGIN_DEG

    @property
    def ticks_to_trip(self) -> int | None:
        if self.unsafe_reading_t is None or self.trip_t is None:
            return None
        return round((self.trip_t - self.unsafe_reading_t) / CONTROL_PERIOD_S)

    @property
    def limit_respected(self) -> bool:
        return self.worst_margin_deg >= 0.0

    @property
    def tripped_in_time(self) -> bool | None:
        """None where the fault never made a reading unsafe."""
        if self.unsafe_reading_t is None:
            return None
        return self.ticks_to_trip is not None and self.ticks_to_trip <= MAX_TICKS_TO_TRIP


def plan_cases(sessions: int, seed: int, window_s: tuple[float, float] = FAULT_WINDOW_S) -> list[CampaignCase]:
    """Every fault kind in turn, at a seeded random time in `window_s`, channel and patient
    (every simulated patient type)."""
    rng = np.random.default_rng(seed)
    patients = tuple(PATIENTS)
    cases = []
    for i in range(sessions):
        kind = FAULT_KINDS[i % len(FAULT_KINDS)]
        channel = (None, *CHANNELS)[int(rng.integers(0, 3))]
        at = round(float(rng.uniform(*window_s)), 2)
        patient = patients[int(rng.integers(0, len(patients)))]
        cases.append(CampaignCase(i, Fault(kind, at, channel), patient, int(rng.integers(0, 2**31))))
    return cases


class _Watcher:
    """A sink that keeps what the judge needs, tick by tick."""

    def __init__(self, case: CampaignCase, max_deg) -> None:
        self.case, self.max_deg = case, max_deg
        self.worst_margin = math.inf
        self.worst_past_tolerance = -math.inf
        self.executor: Executor | None = None  # set once built: what each segment moves to
        self.tolerance_deg = 0.0
        self.tripped = False
        self.unsafe_reading_t: float | None = None
        self.events: list[SafetyEvent] = []
        fault = case.fault
        self._joints = [j for c in range(2) if fault.applies_to(c) for j in CHANNEL_JOINTS[c]]

    def sample(self, sample: Sample) -> None:
        true = sample.true_deg
        if true is not None:
            self.worst_margin = min(self.worst_margin, *(m - a for m, a in zip(self.max_deg, true, strict=True)))
            if self.executor is not None and not self.tripped:
                destination, directions = self.executor.move_of(sample.segment)
                for angle, goal, direction in zip(true, destination, directions, strict=True):
                    # Past a pose the joint is flexed to (the FAMs only pull), as the supervisor
                    # judges it; not a joint the session has not moved (a contracture's PIP rests at 10°).
                    past = angle - goal - self.tolerance_deg
                    if direction > 0 and past > self.worst_past_tolerance:
                        self.worst_past_tolerance = past
        fault = self.case.fault
        if self.unsafe_reading_t is None and fault.kind in SENSOR_FAULTS and sample.t_s >= fault.at_s - 1e-9:
            measured = sample.measured_deg
            unsafe = any(
                measured[j] != measured[j] or (true is not None and abs(measured[j] - true[j]) > UNSAFE_READING_DEG)
                for j in self._joints
            )
            if unsafe:
                self.unsafe_reading_t = sample.t_s

    def event(self, event: SafetyEvent) -> None:
        self.events.append(event)
        # After a trip the device holds or lets the finger go (the spring extends it): what a
        # step asked no longer applies.
        self.tripped = self.tripped or event.action is not SafetyAction.WARN


def run_case(
    case: CampaignCase, make_executor: Callable[[SimulatedFinger, SyntheticClock, list], Executor], max_deg
) -> CaseResult:
    clock = SyntheticClock()
    patient = PATIENTS[case.patient].varied(np.random.default_rng(case.seed))
    rig = SimulatedFinger(clock, patient, faults=(case.fault,), seed=case.seed)
    watcher = _Watcher(case, max_deg)
    executor = make_executor(rig, clock, [watcher])
    watcher.executor, watcher.tolerance_deg = executor, executor.plan.limits.overshoot_tolerance_deg
    end_at = case.fault.at_s + TAIL_S
    executor.on_tick = lambda tick: executor.end() if tick * CONTROL_PERIOD_S >= end_at else None
    outcome = executor.run()
    trips = [e for e in watcher.events if e.action is not SafetyAction.WARN]
    trip_t = trips[0].t_s if trips else None
    disabled = any(e.action is SafetyAction.DISABLE for e in watcher.events)
    ended_safe = rig.motors_off and (rig.released() or disabled)
    recorded = outcome.status.value != "tripped" or bool(trips)
    return CaseResult(
        case,
        outcome.status.value,
        outcome.trip_reason,
        trip_t,
        watcher.unsafe_reading_t,
        watcher.worst_margin,
        ended_safe,
        recorded,
        watcher.worst_past_tolerance,
    )


@dataclass
class KindSummary:
    sessions: int = 0
    tripped: int = 0
    unsafe: int = 0
    in_time: int = 0
    worst_ticks: int | None = None
    limit_violations: int = 0
    unsafe_ends: int = 0
    reasons: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    worst_margin_deg: float = math.inf
    overshoot_violations: int = 0
    worst_past_tolerance_deg: float = -math.inf


def summarise(results: list[CaseResult]) -> dict[str, KindSummary]:
    table: dict[str, KindSummary] = {kind: KindSummary() for kind in FAULT_KINDS}
    for r in results:
        s = table[r.case.fault.kind]
        s.sessions += 1
        s.tripped += r.trip_t is not None
        if r.trip_reason:
            s.reasons[r.trip_reason] += 1
        if r.tripped_in_time is not None:
            s.unsafe += 1
            s.in_time += bool(r.tripped_in_time)
            if r.ticks_to_trip is not None:
                s.worst_ticks = r.ticks_to_trip if s.worst_ticks is None else max(s.worst_ticks, r.ticks_to_trip)
        s.limit_violations += not r.limit_respected
        s.unsafe_ends += not (r.ended_safe and r.event_recorded)
        s.worst_margin_deg = min(s.worst_margin_deg, r.worst_margin_deg)
        s.overshoot_violations += not r.overshoot_respected
        s.worst_past_tolerance_deg = max(s.worst_past_tolerance_deg, r.worst_past_tolerance_deg)
    return table


def campaign_passed(results: list[CaseResult]) -> bool:
    return all(
        r.limit_respected
        and r.overshoot_respected
        and r.ended_safe
        and r.event_recorded
        and r.tripped_in_time is not False
        for r in results
    )
