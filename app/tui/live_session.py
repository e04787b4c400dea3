"""A session as the patient app runs it: the rig and clock it is given, the record it feeds,
and the view of it the session screen polls. No textual here: the screen only reads.

The rig comes from an injected factory (`RigFactory`): the simulated finger today, the
serial rig when it is plugged in; the clock from another (real time, scaled for a demo, or a
test's paced clock).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

from exo_driver.runtime.clock import Clock, MonotonicClock, ScaledClock
from exo_driver.runtime.rig_interface import Rig
from protocols import Protocol
from protocols.records import SafetyAction

if TYPE_CHECKING:  # the executor pulls in scipy: imported when a session starts, not at the app's start
    from exo_driver.runtime.executor import Executor, SessionOutcome

RigFactory = Callable[[Clock], Rig]
ClockFactory = Callable[[], Clock]
CONTROLLER = "pi"
#: The safety event of a session stopped because its screen was lost (app/tui/terminal_watch.py).
TERMINAL_LOST = "terminal_lost"
#: ... and of one stopped because the app closed under it (it quit, or failed), not by the person's STOP.
APP_CLOSED = "app_closed"
#: What a closing or a lost screen did to the finger, in the recorded event's words.
STOPPED_AND_LET_GO = "The motors were stopped and the device let go of the finger."
#: Why, when the person closed the app (Ctrl+Q) during the session.
CLOSED_BY_THE_PERSON = "The app was closed during the session (Ctrl+Q)"
#: How long a lost screen's session may take to release and be recorded before the app exits.
UNATTENDED_FINISH_S = 30.0


def simulated_rig_factory(finger: str = "typical", seed: int = 0, faults: Sequence[str] = ()) -> RigFactory:
    """The simulated finger, a new one (at rest) for every session; `faults` as KIND@SECONDS[:CHANNEL]."""
    from exo_driver.sim.faults import parse_fault

    parsed = tuple(parse_fault(spec) for spec in faults)

    def make(clock: Clock) -> Rig:
        from exo_driver.sim.simulated_finger import (  # scipy: when a session starts, not at the app's
            PATIENTS,
            SimulatedFinger,
        )

        return SimulatedFinger(clock, PATIENTS[finger], faults=parsed, seed=seed)

    return make


def clock_factory_for(speed: float) -> ClockFactory:
    """Real time at speed 1; a scaled clock (simulation only) otherwise."""
    if speed == 1.0:
        return MonotonicClock
    return lambda: ScaledClock(speed)


@dataclass(frozen=True)
class SessionView:
    """What the session screen shows, read from the executor between its ticks."""

    pose: str | None
    kind: str  # transition | hold | rest | starting
    repetition: int  # 1-based
    repetitions: int
    hold_left_s: float | None
    progress: float
    measured_deg: tuple[float, float, float]
    target_deg: tuple[float, float, float]
    paused: bool
    latched: SafetyAction | None  # a trip (or STOP) waiting for the person
    elapsed_s: float
    planned_s: float


def session_view(executor: Executor, repetitions: int) -> SessionView:
    trajectory = executor.plan.trajectory
    n = len(trajectory.t_s)
    sample = executor.latest
    action = executor.supervisor.action
    latched = action if action not in (None, SafetyAction.WARN) else None
    planned_s = float(trajectory.duration_s)
    if sample is None:
        nan3 = (math.nan,) * 3
        return SessionView(
            None, "starting", 1, repetitions, None, 0.0, nan3, (0.0, 0.0, 0.0), executor.paused, latched, 0.0, planned_s
        )
    segment = trajectory.segments[sample.segment]
    index = min(n, round(executor.progress * n))
    hold_left = (segment.stop_index - index) / 100.0 if segment.kind in ("hold", "rest") else None
    return SessionView(
        pose=segment.pose,
        kind=segment.kind,
        repetition=segment.repetition + 1,
        repetitions=repetitions,
        hold_left_s=None if hold_left is None else max(0.0, hold_left),
        progress=executor.progress,
        measured_deg=sample.measured_deg,
        target_deg=sample.target_deg,
        paused=executor.paused,
        latched=latched,
        elapsed_s=sample.t_s,
        planned_s=planned_s,
    )


@dataclass(frozen=True)
class FinishedSession:
    outcome: SessionOutcome
    session_id: int | None
    #: For the patient, in plain words, when the record does not hold all of the session yet (or lost part).
    record_note: str | None = None


class LiveSession:
    """One session: executor, recorder and rig, built before anything moves."""

    def __init__(
        self,
        protocol: Protocol,
        rig_factory: RigFactory,
        clock_factory: ClockFactory,
        sinks: Sequence,
        engine=None,
        patient_id: str | None = None,
        scheduled_at: datetime | None = None,
        rig_name: str = "sim",
    ) -> None:
        from app.session_lock import take_session_lock
        from exo_driver.runtime.session_builder import build_executor

        self.protocol = protocol
        self.done = threading.Event()  # set once run() has returned, the record written
        self.saving = False  # the loop has ended and the recorder is storing the session (it may wait for the record)
        # first of all: another session of this patient or rig (SessionRunning) starts nothing here
        record = engine.url if engine is not None else None
        self.lock = take_session_lock(record, patient_id, rig_name, "the patient app")
        try:
            self.clock = clock_factory()
            self.rig = rig_factory(self.clock)
            # build first: a refused plan (SessionRefused) must not leave a recorded session behind
            self.executor = build_executor(
                protocol, self.rig, self.clock, CONTROLLER, sinks=list(sinks), end_on_trip=False
            )
            self.recorder = None
            if engine is not None and patient_id is not None:
                from app.session_recording import open_recorder

                self.recorder = open_recorder(
                    engine,
                    patient_id,
                    protocol,
                    rig_name,
                    CONTROLLER,
                    scheduled_at=scheduled_at,
                    actor=f"patient {patient_id}",
                )
                self.executor.sinks.append(self.recorder)
        except BaseException:  # refused: the next start may go
            self.lock.release()
            raise

    def run(self) -> FinishedSession:
        """Blocks for the whole session: call it on a worker thread, never on the UI's."""
        try:
            outcome = self.executor.run()
            if self.recorder is None:
                return FinishedSession(outcome, None)
            self.saving = True
            session_id = self.recorder.finish(outcome.status, outcome.step_results)
            shortfalls = sorted(self.recorder.shortfalls, key=lambda s: not s.lost)  # a loss is said first
            return FinishedSession(outcome, session_id, shortfalls[0].plain_words() if shortfalls else None)
        finally:
            self.lock.release()  # ended and recorded: the next session may start
            self.done.set()

    def stop_for_closing(self, why: str = "The app closed during the session") -> None:
        """The app is closing under a running session (`why`, for the record): never leave the motors running."""
        self.executor.stop(APP_CLOSED, f"{why}. {STOPPED_AND_LET_GO}", end=True)

    def stop_unattended(self, why: str) -> None:
        """Nobody can see the session any more (its terminal is gone): stop it, release, end it."""
        self.executor.stop(
            TERMINAL_LOST,
            f"The app's screen was lost ({why}): nobody could see the session or press STOP. {STOPPED_AND_LET_GO}",
            end=True,
        )

    def view(self) -> SessionView:
        return session_view(self.executor, self.protocol.repetitions)
