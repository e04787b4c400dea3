"""The real-time executor: runs one session's trajectory through the controllers and the supervisor.

Every 10 ms on the injected clock: read the rig, let the supervisor judge the reading, step
one controller per channel (in FAM strain, the unit the report's gains are tuned in), pass
the effort through the supervisor's gate, write the command, hand a `Sample` and any
`SafetyEvent`s to the sinks. The loop owns its thread; other threads talk to it only through
`stop()`, `pause()`, `resume()`, `acknowledge()` and `end()`, and read `latest` and `progress`.
A session always ends in the safe state: pressure released (unless the device is disabled),
motors off, `rig.stop()` called.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from exo_driver.clock import Clock
from exo_driver.controllers import Controller
from exo_driver.kinematics import DeviceModel
from exo_driver.rig import MOTORS_OFF, RELEASE, RELEASED_PISTON_M, Rig, RigReading
from exo_driver.supervisor import SafetyLimits, Supervisor
from protocols.records import JOINTS, SafetyAction, SafetyEvent, Sample, SessionStatus, StepResult

CONTROL_PERIOD_S = 0.01
#: After the session (or a trip) the pistons must be back at rest within this time.
RELEASE_TIMEOUT_S = 15.0
#: Released means this many consecutive readings at rest (noise cannot end a release early).
RELEASED_TICKS = 5
#: A channel target at or below this FAM strain is the rest pose.
REST_STRAIN = 1e-4
_NAN3 = (math.nan, math.nan, math.nan)


class SessionSink(Protocol):
    """Receives the session as it happens. Called from the control thread: must not block."""

    def sample(self, sample: Sample) -> None: ...

    def event(self, event: SafetyEvent) -> None: ...


class SessionRefused(ValueError):
    """The plan would move a joint past its limits: nothing was started."""


@dataclass
class SessionOutcome:
    status: SessionStatus
    step_results: list[StepResult]
    events: list[SafetyEvent]
    duration_s: float
    ticks: int
    trip_reason: str | None = None


@dataclass
class _StepTracker:
    repetition: int
    step: int
    pose: str
    target_deg: tuple[float, float, float]
    start_t: float
    reached_t: float | None = None
    max_overshoot: float = 0.0
    hold_error_sum: float = 0.0
    hold_ticks: int = 0
    reached_in_hold: bool = False
    goal_eq: tuple[float, float] = (0.0, 0.0)


@dataclass
class _Controls:
    """Requests from other threads; plain attributes, read once per tick."""

    stop: bool = False
    pause: bool = False
    acknowledge: bool = False
    end: bool = False


@dataclass
class ExecutorPlan:
    """A trajectory (protocols.trajectory.Trajectory) and the limits it must respect."""

    trajectory: object
    limits: SafetyLimits
    controllers: Sequence[Controller]
    device: DeviceModel = field(default_factory=DeviceModel)


class Executor:
    def __init__(self, rig: Rig, plan: ExecutorPlan, supervisor: Supervisor, clock: Clock,
                 sinks: Sequence[SessionSink] = (), end_on_trip: bool = True,
                 on_tick: Callable[[int], None] | None = None) -> None:
        self.rig, self.plan, self.supervisor, self.clock = rig, plan, supervisor, clock
        self.sinks = list(sinks)
        self.end_on_trip = end_on_trip
        self.on_tick = on_tick
        trajectory = plan.trajectory
        self._targets = np.asarray(trajectory.targets_deg, dtype=float)
        self._segment_index = np.asarray(trajectory.segment_index)
        self._segments = trajectory.segments
        self._destination, self._approach = _destinations(plan.device, trajectory)
        self._targets_list = [tuple(map(float, row)) for row in self._targets]
        self.controls = _Controls()
        self.latest: Sample | None = None
        self.progress = 0.0
        self.paused = False
        check_plan(self._targets, plan.limits, supervisor.limit_guard_deg, plan.device.geometry)

    # -- controls from other threads --------------------------------------------------------

    def stop(self) -> None:
        """STOP: motors off at the next tick, latched as a user stop."""
        self.controls.stop = True

    def pause(self) -> None:
        self.controls.pause = True

    def resume(self) -> None:
        self.controls.pause = False

    def acknowledge(self) -> None:
        """After a hold or release trip: clear it, return to rest and redo the repetition."""
        self.controls.acknowledge = True

    def end(self) -> None:
        """End the session now (after a trip, or instead of resuming a stop)."""
        self.controls.end = True

    # -- the loop ---------------------------------------------------------------------------

    def run(self) -> SessionOutcome:
        rig, supervisor, clock, dt = self.rig, self.supervisor, self.clock, CONTROL_PERIOD_S
        controllers = self.plan.controllers
        geometry = self.plan.device.geometry
        events: list[SafetyEvent] = []
        results: list[StepResult] = []
        rig.start()
        start = clock.now()
        first = rig.read()
        refusal = supervisor.check_start(0.0, first)
        if refusal:
            supervisor.escalate(0.0, "start_refused", SafetyAction.HOLD, f"Not started: {refusal}.")
            self._emit(events)
            rig.stop()
            return SessionOutcome(SessionStatus.TRIPPED, results, events, 0.0, 0, "start_refused")
        for c in controllers:
            c.reset()
        n = len(self._targets_list)
        k = 0
        tick = 0
        tracker: _StepTracker | None = None
        finishing: SessionStatus | None = None
        finish_started = 0.0
        trip_reason: str | None = None
        reading: RigReading | None = first
        released_ticks = 0
        while True:
            tick += 1
            deadline = start + tick * dt
            clock.sleep_until(deadline)
            t = tick * dt
            lateness = clock.now() - deadline
            if lateness > 0.0:
                supervisor.report_lateness(t, lateness)
            reading = rig.read()
            controls = self.controls
            if controls.stop and supervisor.action is None:
                supervisor.request_stop(t)
            index = min(k, n - 1)
            if finishing is None:
                target = supervisor.clamp_target(t, self._targets_list[index])
                destination, approach = self._destination[index], self._approach[index]
            else:
                target, destination, approach = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0, 0)
            verdict = supervisor.check(t, reading, target, destination, approach,
                                       link_lost=getattr(rig, "link_lost", False))
            action = supervisor.action
            if trip_reason is None and action is not None and action is not SafetyAction.WARN:
                trip_reason = next((e.reason for e in supervisor.events if e.action is not SafetyAction.WARN), None)
            self.paused = controls.pause and finishing is None and action is None
            if finishing is not None:
                command = MOTORS_OFF if action is SafetyAction.DISABLE else RELEASE
                effort = (0.0, 0.0)
            elif action is not None and action is not SafetyAction.WARN:
                effort = (0.0, 0.0)
                command = supervisor.gate(effort, verdict)
                if controls.acknowledge and supervisor.acknowledge():
                    controls.acknowledge = controls.stop = False
                    k = self._restart_index(index)
                    for c in controllers:
                        c.reset()
                    command = RELEASE  # return to rest before redoing the repetition
                    tracker = None
                elif self.end_on_trip or controls.end or action is SafetyAction.DISABLE:
                    finishing = SessionStatus.STOPPED if trip_reason == "user_stop" else SessionStatus.TRIPPED
                    finish_started = t
            elif self.paused or not verdict.use_readings:
                effort = (0.0, 0.0)
                command = supervisor.gate(effort, verdict)
            else:
                effort = self._control(target, reading, dt)
                command = supervisor.gate(effort, verdict)
            if controls.end and finishing is None:
                finishing = SessionStatus.STOPPED
                finish_started = t
            rig.write(command)
            sample = Sample(
                t_s=t,
                target_deg=target,
                measured_deg=reading.joint_deg if reading is not None else _NAN3,
                effort=command.duty if not command.release else (math.nan, math.nan),
                piston_m=reading.piston_m if reading is not None else (math.nan, math.nan),
                pressure_pa=reading.pressure_pa if reading is not None else (math.nan, math.nan),
                segment=int(self._segment_index[index]),
                true_deg=reading.true_joint_deg if reading is not None else None,
            )
            self.latest = sample
            for sink in self.sinks:
                sink.sample(sample)
            self._emit(events)
            if finishing is None and reading is not None and action is None:
                tracker = self._track(tracker, index, t, reading, target, results)
            if finishing is None and action is None and not self.paused:
                k += 1
                self.progress = min(1.0, k / n)
                if k >= n:
                    finishing = SessionStatus.COMPLETED
                    finish_started = t
            if self.on_tick is not None:
                self.on_tick(tick)
            if finishing is not None:
                at_rest = reading is not None and all(p <= RELEASED_PISTON_M for p in reading.piston_m)
                released_ticks = released_ticks + 1 if at_rest else 0
                if action is SafetyAction.DISABLE or released_ticks >= RELEASED_TICKS:
                    break
                if t - finish_started > RELEASE_TIMEOUT_S:
                    supervisor.escalate(t, "release_timeout", SafetyAction.DISABLE,
                                        "The pressure could not be released in time; the motors are off.")
                    self._emit(events)
                    break
        if tracker is not None and finishing is SessionStatus.COMPLETED:
            results.append(self._result(tracker))
        rig.stop()
        self._emit(events)
        return SessionOutcome(finishing, results, events, tick * dt, tick, trip_reason)

    # -- helpers -----------------------------------------------------------------------------

    def _control(self, target, reading: RigReading, dt: float) -> tuple[float, float]:
        """One controller step per channel, in FAM strain.

        A channel whose plunger is at rest and which is asked to rest, or to pull back
        further, is idle: the FAM can only pull, so a controller chasing a reading a hair
        below its target (a sensor offset, a contracture's slack tendon) would only wind its
        integral and retract the plunger into slack, then jerk when the next pose starts.
        """
        geometry = self.plan.device.geometry
        wanted = geometry.channel_strain(target)
        measured = geometry.channel_strain(reading.joint_deg)
        effort = [0.0, 0.0]
        for c, controller in enumerate(self.plan.controllers):
            u = controller.step(wanted[c], measured[c], dt)
            if reading.piston_m[c] <= RELEASED_PISTON_M and (u < 0.0 or wanted[c] <= REST_STRAIN):
                controller.reset()  # at rest and asked to pull back further: nothing to do
            else:
                effort[c] = u
        return effort[0], effort[1]

    def _emit(self, collected: list[SafetyEvent]) -> None:
        for event in self.supervisor.drain_events():
            collected.append(event)
            for sink in self.sinks:
                sink.event(event)

    def _restart_index(self, index: int) -> int:
        repetition = self._segments[int(self._segment_index[index])].repetition
        for segment in self._segments:
            if segment.repetition == repetition:
                return segment.start_index
        return 0

    def _track(self, tracker: _StepTracker | None, index: int, t: float, reading: RigReading,
               target, results: list[StepResult]) -> _StepTracker | None:
        """Per pose and repetition: reached?, when, overshoot and error (channel-equivalent degrees)."""
        segment = self._segments[int(self._segment_index[index])]
        if segment.step is None:
            if tracker is not None:
                results.append(self._result(tracker))
            return None
        key = (segment.repetition, segment.step)
        if tracker is None or (tracker.repetition, tracker.step) != key:
            if tracker is not None:
                results.append(self._result(tracker))
            target = tuple(segment.target_deg)
            tracker = _StepTracker(segment.repetition, segment.step, segment.pose, target, t,
                                   goal_eq=self.plan.device.geometry.equivalent_deg(target))
        geometry = self.plan.device.geometry
        tolerance = self.plan.limits.overshoot_tolerance_deg
        measured = geometry.equivalent_deg(reading.joint_deg)
        goal = tracker.goal_eq
        errors = [abs(measured[c] - goal[c]) for c in range(2)]
        approach = self._approach[index]
        for c in range(2):
            if approach[c]:
                tracker.max_overshoot = max(tracker.max_overshoot, approach[c] * (measured[c] - goal[c]))
        within = all(e <= tolerance for e in errors)
        if within and tracker.reached_t is None:
            tracker.reached_t = t
        if segment.kind == "hold":
            tracker.hold_error_sum += 0.5 * (errors[0] + errors[1])
            tracker.hold_ticks += 1
            tracker.reached_in_hold = tracker.reached_in_hold or within
        return tracker

    @staticmethod
    def _result(tracker: _StepTracker) -> StepResult:
        reached = tracker.reached_in_hold or (tracker.hold_ticks == 0 and tracker.reached_t is not None)
        return StepResult(
            repetition=tracker.repetition,
            step=tracker.step,
            pose=tracker.pose,
            target_deg=tracker.target_deg,
            reached=reached,
            time_to_reach_s=None if tracker.reached_t is None else round(tracker.reached_t - tracker.start_t, 3),
            max_overshoot_deg=round(max(0.0, tracker.max_overshoot), 3),
            mean_error_deg=round(tracker.hold_error_sum / tracker.hold_ticks, 3) if tracker.hold_ticks else math.nan,
        )


def check_plan(targets_deg: np.ndarray, limits: SafetyLimits, guard_deg, geometry) -> None:
    """Refuse a plan that would carry a joint past its limit, or to where the hard limit trips.

    Judged on where the joints are predicted to go (`FingerGeometry.predicted_joint_deg`),
    not only on the targets: one distal FAM cannot place the PIP and DIP independently.
    """
    predicted = geometry.predicted_joint_deg(targets_deg)
    for j, name in enumerate(JOINTS):
        row = int(np.argmax(predicted[:, j]))
        highest, asked = float(predicted[row, j]), float(targets_deg[row, j])
        if highest > limits.max_deg[j] - guard_deg[j]:
            why = "" if abs(highest - asked) < 0.05 else (
                f" (its target is {asked:g}°, but this finger flexes the PIP before the DIP, so the "
                f"distal targets ask for that much PIP)")
            raise SessionRefused(
                f"{name} would reach {highest:.1f}°{why}, within {guard_deg[j]:.1f}° of (or past) its "
                f"{limits.max_deg[j]:g}° limit, where the supervisor stops the session; lower the targets or widen the limit"
            )
        lowest = float(np.min(targets_deg[:, j]))
        if lowest < limits.min_deg[j]:
            raise SessionRefused(f"{name} target {lowest:g}° is below its {limits.min_deg[j]:g}° limit")


def _destinations(device: DeviceModel, trajectory) -> tuple[list[tuple[float, float, float]], list[tuple[int, int]]]:
    """Per sample: the pose its segment moves to or holds, and per channel the direction of
    that move (+1 flexing, −1 extending, 0 not moved yet). A hold keeps its approach's direction.

    Overshoot is judged against these, not against the moving setpoint: a finger that lags
    a setpoint which then turns back has not gone past anything.
    """
    r = device.geometry.moment_arm_m

    def excursion(pose) -> tuple[float, float]:
        return (r[0] * pose[0], r[1] * pose[1] + r[2] * pose[2])

    per_segment_dest, per_segment_dir = [], []
    previous = excursion((0.0, 0.0, 0.0))
    direction = (0, 0)
    for segment in trajectory.segments:
        here = excursion(segment.target_deg)
        moved = tuple(0 if abs(h - p) < 1e-12 else (1 if h > p else -1) for h, p in zip(here, previous))
        direction = tuple(m if m else d for m, d in zip(moved, direction))
        per_segment_dest.append(tuple(map(float, segment.target_deg)))
        per_segment_dir.append(direction)
        previous = here
    index = np.asarray(trajectory.segment_index)
    return [per_segment_dest[i] for i in index], [per_segment_dir[i] for i in index]
