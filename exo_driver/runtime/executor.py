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
from typing import Any, Protocol

import numpy as np

from exo_driver.controllers import Controller
from exo_driver.model.kinematics import CHANNEL_JOINTS, DeviceModel, FingerGeometry
from exo_driver.runtime.clock import Clock
from exo_driver.runtime.rig_interface import MOTORS_OFF, RELEASE, RELEASED_PISTON_M, Rig, RigCommand, RigReading
from exo_driver.runtime.supervisor import SafetyLimits, Supervisor, Verdict
from protocols.records import JOINTS, Pair, SafetyAction, SafetyEvent, Sample, SessionStatus, StepResult, Triple
from protocols.trajectory import Trajectory

CONTROL_PERIOD_S = 0.01
#: After the session (or a trip) the pistons must be back at rest within this time.
RELEASE_TIMEOUT_S = 15.0
#: Released means this many consecutive readings at rest (noise cannot end a release early).
RELEASED_TICKS = 5
#: A channel target at or below this FAM strain is the rest pose.
REST_STRAIN = 1e-4
#: Soft stop: within this many degrees of a joint's hard-limit trip, or of where the overshoot
#: check trips (its step's target plus the tolerance, flexing), its channel flexes no further.
SOFT_STOP_DEG = 1.0
#: However long a session pauses or waits for a person after a trip, it ends this long after its plan.
WAITING_ALLOWANCE_S = 1800.0
_NAN3: Triple = (math.nan, math.nan, math.nan)
_NAN2: Pair = (math.nan, math.nan)
_REST: Triple = (0.0, 0.0, 0.0)
#: Rows of the trajectory turned into Python floats at a time: a row at a time costs the loop
#: a numpy call per tick, the whole trajectory at once a copy of it; a block is neither.
_ROWS_PER_BLOCK = 1024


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
    target_deg: Triple
    start_t: float
    directions: tuple[int, int, int]  # per joint, the direction of the move to this pose
    reached_t: float | None = None
    past: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # per joint, the furthest past the target
    held: list[Triple] = field(default_factory=list)  # the readings of the hold
    last: Triple | None = None  # the newest reading (a step without a hold is judged on it)


@dataclass
class _Loop:
    """The loop's own state between ticks."""

    n: int
    phase: str = "running"  # running | returning (to rest, then redo the repetition) | finishing | done
    status: SessionStatus | None = None
    k: int = 0  # index into the trajectory
    tick: int = 0
    restart_k: int = 0
    phase_started: float = 0.0
    released_ticks: int = 0
    trip_reason: str | None = None
    tracker: _StepTracker | None = None
    results: list[StepResult] = field(default_factory=list)
    events: list[SafetyEvent] = field(default_factory=list)

    def begin(self, phase: str, t: float, status: SessionStatus | None = None) -> None:
        self.phase, self.phase_started, self.released_ticks = phase, t, 0
        if status is not None:
            self.status = status


@dataclass
class _Controls:
    """Requests from other threads; plain attributes, read once per tick."""

    stop: tuple[str, str, bool] | None = None  # (reason, message, end too) of a requested stop
    pause: bool = False
    resume: bool = False
    acknowledge: bool = False
    end: bool = False


@dataclass
class ExecutorPlan:
    """A trajectory and the limits it must respect."""

    trajectory: Trajectory
    limits: SafetyLimits
    controllers: Sequence[Controller]
    device: DeviceModel = field(default_factory=DeviceModel)


class Executor:
    def __init__(
        self,
        rig: Rig,
        plan: ExecutorPlan,
        supervisor: Supervisor,
        clock: Clock,
        sinks: Sequence[SessionSink] = (),
        end_on_trip: bool = True,
        on_tick: Callable[[int], None] | None = None,
    ) -> None:
        self.rig, self.plan, self.supervisor, self.clock = rig, plan, supervisor, clock
        self.sinks = list(sinks)
        self.end_on_trip = end_on_trip
        self.on_tick = on_tick
        trajectory = plan.trajectory
        # Per sample, only the trajectory's own arrays (read-only views: nothing copied per
        # sample); what a segment moves to is kept once per segment.
        self._targets = _read_only(np.asarray(trajectory.targets_deg, dtype=float))
        self._segment_index = _read_only(np.asarray(trajectory.segment_index))
        self._segments = trajectory.segments
        self._destination, self._approach, self._joint_approach = _destinations(plan.device, trajectory)
        self._block_start = -_ROWS_PER_BLOCK  # the block of rows converted: none yet
        self._block_targets: list[float] = []  # the block's rows one after another (MCP, PIP, DIP, MCP, ...)
        self._block_segments: list[int] = []
        geometry = plan.device.geometry
        self._channel_strain = geometry.channel_strain
        #: Per segment, per channel, its joints and the reading at which each one's soft stop begins.
        self._soft_stops = _soft_stops(
            supervisor.flexion_trip_deg, plan.limits.overshoot_tolerance_deg, self._destination, self._joint_approach
        )
        self._rest_soft_stops = _soft_stops(supervisor.flexion_trip_deg, 0.0, [_REST], [(0, 0, 0)])[0]
        #: Per channel, the soft stops under which its motor is off, if any (cleared when it extends).
        self._soft_stopped: list[_SoftStops | None] = [None, None]
        self.controls = _Controls()
        self.latest: Sample | None = None
        #: The step result made last (read by a screen on another thread: one reference, swapped whole).
        self.last_step: StepResult | None = None
        self.progress = 0.0
        self.paused = False
        check_plan(self._targets, plan.limits, supervisor.limit_guard_deg, plan.device.geometry)

    def move_of(self, segment: int) -> tuple[Triple, tuple[int, int, int]]:
        """The pose trajectory segment `segment` moves to or holds, and each joint's direction
        of motion there (+1 flexing, −1 extending, 0 not moved yet): what overshoot is judged by."""
        return self._destination[segment], self._joint_approach[segment]

    # -- controls from other threads --------------------------------------------------------

    def stop(
        self, reason: str = "user_stop", message: str = "Stopped at the user's request.", end: bool = False
    ) -> None:
        """STOP: motors off at the next tick, latched as `reason` (the person's STOP unless told
        otherwise). A stop for another reason is recorded even over a trip already latched.
        With `end`, the same tick also ends the session (as `end()`): one request, so the loop
        cannot see the end without the stop and finish the session as if nothing had tripped."""
        self.controls.stop = (reason, message, end)

    def pause(self) -> None:
        self.controls.pause = True

    def resume(self) -> None:
        """Continue where the pause froze the plan. The controllers start afresh: an integral
        kept from before the pause would make the stuck pump break away with a jump."""
        self.controls.resume = True
        self.controls.pause = False

    def acknowledge(self) -> None:
        """After a hold or release trip: clear it, return to rest and redo the repetition."""
        self.controls.acknowledge = True

    def end(self) -> None:
        """End the session now (after a trip, or instead of resuming a stop)."""
        self.controls.end = True

    # -- the loop ---------------------------------------------------------------------------

    def run(self) -> SessionOutcome:
        """Run the session to its end; always returns with the rig stopped."""
        rig, supervisor, clock = self.rig, self.supervisor, self.clock
        loop = _Loop(n=len(self._targets))
        rig.start()
        start = clock.now()
        refusal = supervisor.check_start(0.0, rig.read())
        if refusal:
            supervisor.escalate(0.0, "start_refused", SafetyAction.HOLD, f"Not started: {refusal}.")
            self._emit(loop.events)
            rig.stop()
            return SessionOutcome(SessionStatus.TRIPPED, [], loop.events, 0.0, 0, "start_refused")
        for c in self.plan.controllers:
            c.reset()
        time_limit_s = float(self.plan.trajectory.duration_s) + WAITING_ALLOWANCE_S
        while loop.phase != "done":
            loop.tick += 1
            deadline = start + loop.tick * CONTROL_PERIOD_S
            clock.sleep_until(deadline)
            t = loop.tick * CONTROL_PERIOD_S
            lateness = clock.now() - deadline
            if lateness > 0.0:
                supervisor.report_lateness(t, lateness)
            if lateness >= CONTROL_PERIOD_S:
                # Woke past later deadlines too: skip those ticks rather than run them back to back.
                # A burst of ticks a few microseconds apart, each stepping the controllers by a
                # full period against readings that have not moved, winds the efforts up.
                loop.tick += int(lateness / CONTROL_PERIOD_S)
                t = loop.tick * CONTROL_PERIOD_S
            if t > time_limit_s and loop.phase != "finishing":
                supervisor.escalate(
                    t,
                    "session_time_limit",
                    SafetyAction.HOLD,
                    "The session ran far past its plan (paused or waiting too long) and was ended.",
                )
            self._tick(loop, t, rig.read())
            if self.on_tick is not None:
                self.on_tick(loop.tick)
        if loop.tracker is not None and loop.status is SessionStatus.COMPLETED:
            self._step_done(loop.tracker, loop.results)
        rig.stop()
        self._emit(loop.events)
        assert loop.status is not None, "the loop is done only after finishing, which sets the status"
        return SessionOutcome(
            loop.status, loop.results, loop.events, loop.tick * CONTROL_PERIOD_S, loop.tick, loop.trip_reason
        )

    def _tick(self, loop: _Loop, t: float, reading: RigReading | None) -> None:
        supervisor, controls = self.supervisor, self.controls
        if controls.stop is not None:
            reason, message, end = controls.stop
            if supervisor.action is None or reason != "user_stop":
                supervisor.request_stop(t, reason, message)
            if end:
                controls.end = True
        index = min(loop.k, loop.n - 1)
        offset = index - self._block_start
        if not 0 <= offset < _ROWS_PER_BLOCK:
            self._load_block(index)
            offset = 0
        segment = self._block_segments[offset]
        if loop.phase == "running":
            row = 3 * offset
            mcp, pip, dip = self._block_targets[row : row + 3]
            target = supervisor.clamp_target(t, (mcp, pip, dip))
            destination, approach = self._destination[segment], self._approach[segment]
            joint_approach, soft_stops = self._joint_approach[segment], self._soft_stops[segment]
        else:  # returning to rest or finishing: the target is the straight hand
            target, destination, approach = _REST, _REST, (0, 0)
            joint_approach, soft_stops = (0, 0, 0), self._rest_soft_stops
        verdict = supervisor.check(
            t,
            reading,
            target,
            destination,
            approach,
            link_lost=getattr(self.rig, "link_lost", False),
            joint_approach=joint_approach,
        )
        action = supervisor.action
        latched = action is not None and action is not SafetyAction.WARN
        if latched and loop.trip_reason is None:
            loop.trip_reason = next((e.reason for e in supervisor.events if e.action is not SafetyAction.WARN), None)
        self.paused = controls.pause and loop.phase == "running" and not latched
        if controls.resume:
            controls.resume = False
            self._soft_stopped = [None, None]  # judged afresh from where the finger is
            for c in self.plan.controllers:
                c.reset()
        command = self._command(loop, t, reading, target, verdict, latched, soft_stops, approach)
        self.rig.write(command)
        self._record(loop, t, reading, target, command, segment)
        if loop.phase == "running" and not latched and not self.paused:
            if reading is not None:
                loop.tracker = self._track(loop.tracker, segment, t, reading, loop.results)
            loop.k += 1
            self.progress = min(1.0, loop.k / loop.n)
            if loop.k >= loop.n:
                loop.begin("finishing", t, SessionStatus.COMPLETED)
        if loop.phase in ("returning", "finishing"):
            self._follow_release(loop, t, reading, action)

    def _command(
        self,
        loop: _Loop,
        t: float,
        reading: RigReading | None,
        target: Triple,
        verdict: Verdict,
        latched: bool,
        soft_stops: _SoftStops,
        approach: tuple[int, int],
    ) -> RigCommand:
        supervisor, controls = self.supervisor, self.controls
        if loop.phase != "running":
            return MOTORS_OFF if supervisor.action is SafetyAction.DISABLE else RELEASE
        if latched:
            if controls.acknowledge and supervisor.acknowledge():
                controls.acknowledge, controls.stop = False, None
                loop.restart_k = self._restart_index(min(loop.k, loop.n - 1))
                loop.begin("returning", t)
                return RELEASE
            if self.end_on_trip or controls.end or supervisor.action is SafetyAction.DISABLE:
                loop.begin(
                    "finishing", t, SessionStatus.STOPPED if loop.trip_reason == "user_stop" else SessionStatus.TRIPPED
                )
                return MOTORS_OFF if supervisor.action is SafetyAction.DISABLE else RELEASE
            return supervisor.gate((0.0, 0.0), verdict)  # waiting for a person: hold or release
        if controls.end:
            loop.begin("finishing", t, SessionStatus.STOPPED)
            return RELEASE
        if self.paused or not verdict.use_readings or reading is None:
            return supervisor.gate((0.0, 0.0), verdict)
        return supervisor.gate(self._control(target, reading, CONTROL_PERIOD_S, soft_stops, approach), verdict)

    def _follow_release(self, loop: _Loop, t: float, reading: RigReading | None, action: SafetyAction | None) -> None:
        """Count readings at rest; finish, or resume the repetition, once the finger is released."""
        at_rest = reading is not None and all(p <= RELEASED_PISTON_M for p in reading.piston_m)
        loop.released_ticks = loop.released_ticks + 1 if at_rest else 0
        done = loop.released_ticks >= RELEASED_TICKS
        if loop.phase == "finishing":
            if action is SafetyAction.DISABLE or done:
                loop.phase = "done"
            elif t - loop.phase_started > RELEASE_TIMEOUT_S:
                self.supervisor.escalate(
                    t,
                    "release_timeout",
                    SafetyAction.DISABLE,
                    "The pressure could not be released in time; the motors are off.",
                )
                self._emit(loop.events)
                loop.phase = "done"
        elif self.supervisor.action not in (None, SafetyAction.WARN):
            loop.phase = "running"  # a new trip while returning: wait for the person again
        elif done:
            loop.phase, loop.k, loop.tracker = "running", loop.restart_k, None
            # The repetition is done again from its start: the new attempt's results replace the old.
            redone = self._segments[int(self._segment_index[loop.restart_k])].repetition
            loop.results = [r for r in loop.results if r.repetition != redone]
            self._soft_stopped = [None, None]  # the redone repetition starts with no channel off
            for c in self.plan.controllers:
                c.reset()

    def _record(
        self, loop: _Loop, t: float, reading: RigReading | None, target: Triple, command: RigCommand, segment: int
    ) -> None:
        effort = command.duty if not command.release else _NAN2
        if reading is not None:
            sample = Sample(
                t,
                target,
                reading.joint_deg,
                effort,
                reading.piston_m,
                reading.pressure_pa,
                segment,
                reading.true_joint_deg,
            )
        else:
            sample = Sample(t, target, _NAN3, effort, _NAN2, _NAN2, segment, None)
        self.latest = sample
        for sink in self.sinks:
            sink.sample(sample)
        if self.supervisor.events:
            self._emit(loop.events)

    def _load_block(self, index: int) -> None:
        """Turn the block of trajectory rows holding `index` into Python numbers."""
        start = index - index % _ROWS_PER_BLOCK
        end = start + _ROWS_PER_BLOCK
        self._block_start = start
        self._block_targets = self._targets[start:end].ravel().tolist()
        self._block_segments = self._segment_index[start:end].tolist()

    # -- helpers -----------------------------------------------------------------------------

    def _control(
        self, target: Triple, reading: RigReading, dt: float, soft_stops: _SoftStops, approach: tuple[int, int]
    ) -> Pair:
        """One controller step per channel, in FAM strain.

        Soft stop: when a joint comes within SOFT_STOP_DEG of its hard-limit trip, or of its
        overshoot trip (the DIP of a finger whose PIP stops early runs ahead in a full fist: one
        tendon bends both), its channel's motor is off, with its controller reset, instead of
        flexing on into a trip that would end the session (a controller merely asked to hold
        there keeps its integral's push). It stays off through the moves after it until the
        channel is asked to extend below where it is, or a new flexing move's own stops allow
        more: the return from a soft-stopped pose must not begin with a pull. The step then
        reads "not reached", with the joint.

        A channel whose plunger is at rest and which is asked to rest, or to pull back
        further, is idle: the FAM can only pull, so a controller chasing a reading a hair
        below its target (a sensor offset, a contracture's slack tendon) would only wind its
        integral and retract the plunger into slack, then jerk when the next pose starts.
        """
        joint_deg = reading.joint_deg
        wanted = self._channel_strain(target)
        measured = self._channel_strain(joint_deg)
        stopped = self._soft_stopped
        effort = [0.0, 0.0]
        piston_m = reading.piston_m
        for c, controller in enumerate(self.plan.controllers):
            exceeded = any(joint_deg[j] > stop for j, stop in soft_stops[c])
            if wanted[c] <= measured[c]:
                stopped[c] = None
            elif stopped[c] is not None and stopped[c] is not soft_stops and not (approach[c] > 0 and not exceeded):
                stopped[c] = soft_stops  # a new move that is not a flexing one within its stops: still off
            elif stopped[c] is not soft_stops:
                stopped[c] = soft_stops if exceeded else None
            if stopped[c] is not None:
                controller.reset()
                continue
            u = controller.step(wanted[c], measured[c], dt)
            if piston_m[c] <= RELEASED_PISTON_M and (u < 0.0 or wanted[c] <= REST_STRAIN):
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

    def _track(
        self, tracker: _StepTracker | None, segment_index: int, t: float, reading: RigReading, results: list[StepResult]
    ) -> _StepTracker | None:
        """Per pose and repetition, per joint: when every joint was first within tolerance, how
        far each went past the target it was flexed to, and the readings of the hold."""
        segment = self._segments[segment_index]
        if segment.step is None or segment.pose is None:  # a rest or a return to straight-hand
            if tracker is not None:
                self._step_done(tracker, results)
            return None
        if tracker is None or tracker.repetition != segment.repetition or tracker.step != segment.step:
            if tracker is not None:
                self._step_done(tracker, results)
            tracker = _StepTracker(
                segment.repetition,
                segment.step,
                segment.pose,
                segment.target_deg,
                t,
                directions=self._joint_approach[segment_index],
            )
        tolerance = self.plan.limits.overshoot_tolerance_deg
        angles = reading.joint_deg
        within = True
        for j, (angle, goal, direction) in enumerate(zip(angles, tracker.target_deg, tracker.directions, strict=True)):
            # Past means further flexed than a pose the joint is flexed to (the FAMs only pull);
            # a joint not moved yet rests where the finger holds it (a contracture's PIP at 10°).
            past = angle - goal
            if direction > 0 and past > tracker.past[j]:
                tracker.past[j] = past
            within = within and abs(angle - goal) <= tolerance
        if within and tracker.reached_t is None:
            tracker.reached_t = t
        tracker.last = angles
        if segment.kind == "hold":
            tracker.held.append(angles)
        return tracker

    def _step_done(self, tracker: _StepTracker, results: list[StepResult]) -> None:
        results.append(self._result(tracker))
        self.last_step = results[-1]

    def _result(self, tracker: _StepTracker) -> StepResult:
        """The step's figures: each joint's held angle is its median over the hold (the reading
        at the end of the move for a step without one); reached when all are within tolerance
        (for a step without a hold: at the end or at any tick of its move, together)."""
        tolerance = self.plan.limits.overshoot_tolerance_deg
        readings = tracker.held or ([tracker.last] if tracker.last is not None else [])
        target = tracker.target_deg
        if readings:
            mcp, pip, dip = (float(v) for v in np.nanmedian(np.array(readings, dtype=float), axis=0))
            held: Triple | None = (round(mcp, 3), round(pip, 3), round(dip, 3))
        else:
            held = None
        reached = held is not None and all(abs(h - g) <= tolerance for h, g in zip(held, target, strict=True))
        if not tracker.held:  # a step without a hold: every joint within tolerance at some tick of its move
            reached = reached or tracker.reached_t is not None
        past_mcp, past_pip, past_dip = (round(p, 3) for p in tracker.past)
        if tracker.held:
            errors = np.abs(np.array(tracker.held, dtype=float) - np.array(target))
            mean_error = round(float(np.nanmean(errors)), 3)
        else:
            mean_error = math.nan
        return StepResult(
            repetition=tracker.repetition,
            step=tracker.step,
            pose=tracker.pose,
            target_deg=target,
            reached=reached,
            time_to_reach_s=None if tracker.reached_t is None else round(tracker.reached_t - tracker.start_t, 3),
            max_overshoot_deg=max(past_mcp, past_pip, past_dip),
            mean_error_deg=mean_error,
            held_deg=held,
            past_target_deg=(past_mcp, past_pip, past_dip),
        )


def check_plan(targets_deg: np.ndarray, limits: SafetyLimits, guard_deg: Triple, geometry: FingerGeometry) -> None:
    """Refuse a plan that would carry a joint past its limit, or to where the hard limit trips.

    Judged on where the joints are predicted to go (`FingerGeometry.predicted_joint_deg`),
    not only on the targets: one distal FAM cannot place the PIP and DIP independently.
    """
    predicted = geometry.predicted_joint_deg(targets_deg)
    for j, name in enumerate(JOINTS):
        row = int(np.argmax(predicted[:, j]))
        highest, asked = float(predicted[row, j]), float(targets_deg[row, j])
        if highest > limits.max_deg[j] - guard_deg[j]:
            why = (
                ""
                if abs(highest - asked) < 0.05
                else (
                    f" (its target is {asked:g}°, but this finger flexes the PIP before the DIP, so the "
                    f"distal targets ask for that much PIP)"
                )
            )
            raise SessionRefused(
                f"{name} would reach {highest:.1f}°{why}, within {guard_deg[j]:.1f}° of (or past) its "
                f"{limits.max_deg[j]:g}° limit, where the supervisor stops the session; lower the targets or widen the limit"
            )
        lowest = float(np.min(targets_deg[:, j]))
        if lowest < limits.min_deg[j]:
            raise SessionRefused(f"{name} target {lowest:g}° is below its {limits.min_deg[j]:g}° limit")


def _read_only(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


def _destinations(
    device: DeviceModel, trajectory: Trajectory
) -> tuple[list[Triple], list[tuple[int, int]], list[tuple[int, int, int]]]:
    """Per segment: the pose it moves to or holds, per channel the direction of that move
    (+1 flexing, −1 extending, 0 not moved yet), and the same per joint, where a joint whose
    channel flexes counts as flexing. A hold, and a joint or channel the move leaves where it
    was, keeps its last direction.

    Overshoot is judged against these, not against the moving setpoint: a finger that lags
    a setpoint which then turns back has not gone past anything.
    """
    r = device.geometry.moment_arm_m

    def excursion(pose: Triple) -> Pair:
        return (r[0] * pose[0], r[1] * pose[1] + r[2] * pose[2])

    def directions(here: Sequence[float], previous: Sequence[float], last: Sequence[int]) -> list[int]:
        moved = [0 if abs(h - p) < 1e-12 else (1 if h > p else -1) for h, p in zip(here, previous, strict=True)]
        return [m or d for m, d in zip(moved, last, strict=True)]

    destinations: list[Triple] = []
    channel_directions: list[tuple[int, int]] = []
    joint_directions: list[tuple[int, int, int]] = []
    previous, previous_pose = excursion(_REST), _REST
    channel, joint = [0, 0], [0, 0, 0]
    alike: dict[tuple[int, ...], Any] = {}
    for segment in trajectory.segments:
        here = excursion(segment.target_deg)
        channel = directions(here, previous, channel)
        joint = directions(segment.target_deg, previous_pose, joint)
        # A joint its channel's tendon is flexing is flexed too, whatever its own target does
        # (a DIP asked to stay at 0 while the tendon bends the PIP): judged as flexing.
        judged = [1 if channel[c] > 0 else d for c, d in zip((0, 1, 1), joint, strict=True)]
        destinations.append(segment.target_deg)
        # One tuple per distinct value (there are a few): an hour's plan has thousands of segments.
        channel_directions.append(alike.setdefault((channel[0], channel[1]), (channel[0], channel[1])))
        joint_directions.append(alike.setdefault((judged[0], judged[1], judged[2]), (judged[0], judged[1], judged[2])))
        previous, previous_pose = here, segment.target_deg
    return destinations, channel_directions, joint_directions


#: Per channel, (joint index, reading at which that joint's soft stop begins) for its joints.
_SoftStops = tuple[tuple[tuple[int, float], ...], ...]


def _soft_stops(
    flexion_trip_deg: Sequence[float],
    tolerance_deg: float,
    destinations: Sequence[Triple],
    joint_directions: Sequence[tuple[int, int, int]],
) -> list[_SoftStops]:
    """Per segment, where each joint's channel stops flexing: SOFT_STOP_DEG inside the hard-limit
    trip, and for a joint moving to its target, inside that target plus the tolerance. Segments
    alike (a move and its hold, every repetition's) share one value."""
    stops: list[_SoftStops] = []
    alike: dict[tuple[Triple, tuple[int, int, int]], _SoftStops] = {}
    for destination, directions in zip(destinations, joint_directions, strict=True):
        key = (destination, directions)
        if key not in alike:
            highest = [
                min(trip, goal + tolerance_deg) if direction > 0 else trip
                for trip, goal, direction in zip(flexion_trip_deg, destination, directions, strict=True)
            ]
            alike[key] = tuple(tuple((j, highest[j] - SOFT_STOP_DEG) for j in joints) for joints in CHANNEL_JOINTS)
        stops.append(alike[key])
    return stops
