"""The safety supervisor: sees every reading and every command; a controller cannot talk around it.

Each tick the executor asks `check()` for a verdict on the newest reading and the target,
then passes the controller's effort through `gate()`, which is the only way a command reaches
the rig. Trips are graded (warn → hold → release → disable) and latched: a trip never clears
by itself; `acknowledge()` clears a hold or a release (never a disable) once a person has
seen it. Every decision is a `SafetyEvent` with its reason, its values and the action taken.
Checks act on a single tick's evidence (two for a missing reading) so an unsafe reading trips
within two control ticks of becoming visible. Over one missing reading the last command is held,
as any sample-and-hold loop does; the motors are off from the second.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from exo_driver.model.kinematics import CHANNEL_JOINTS, DeviceModel
from exo_driver.runtime.rig_interface import MOTORS_OFF, RELEASE, RigCommand, RigReading
from protocols.records import CHANNELS, JOINTS, Pair, SafetyAction, SafetyEvent, Triple

_SEVERITY = {SafetyAction.WARN: 0, SafetyAction.HOLD: 1, SafetyAction.RELEASE: 2, SafetyAction.DISABLE: 3}


@dataclass(frozen=True)
class SafetyLimits:
    """The protocol's limits, in degrees: what this patient's therapist allowed."""

    min_deg: Triple
    max_deg: Triple
    overshoot_tolerance_deg: float
    max_joint_speed_deg_s: float


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds of the checks (docs/safety.md gives the reasoning for each)."""

    #: The hard range limit trips inside the therapist's limit by the largest sensor error the
    #: model-residual check lets through at that joint (residual_limit_m / moment arm) plus
    #: this margin (a tick of motion and the calibration error), so the true angle cannot pass
    #: the limit even while a sensor lies.
    limit_guard_margin_deg: float = 1.0
    #: A flex reading outside this span is not a finger.
    sensor_span_deg: tuple[float, float] = (-30.0, 150.0)
    #: More than this change in one 10 ms tick (800 deg/s) is a sensor fault, not motion.
    implausible_step_deg: float = 8.0
    #: Each channel's flexion speed (as its first joint's angle) may reach this multiple of the
    #: protocol's speed cap, never less than the floor. The FAMs only pull: extension is the
    #: spring's, after a release or a stick-slip of the pump, and is bounded per joint below.
    speed_margin: float = 2.0
    speed_floor_deg_s: float = 60.0
    #: No single joint may move faster than this. The DIP is observed, not driven: it runs
    #: ahead of the PIP when the finger extends, so it gets a bound of its own, still far
    #: below a runaway pump (≥ 260 deg/s at the MCP).
    joint_speed_limit_deg_s: float = 150.0
    speed_window_ticks: int = 5
    #: A reading bit-identical this many ticks while its plunger moved this far is frozen.
    frozen_ticks: int = 10
    frozen_piston_m: float = 0.3e-3
    #: Reverse-on-load: syringe pressure above this releases (a finger resisting, a jam).
    reverse_on_load_pa: float = 250e3
    #: Flex-sensor excursion against plunger-volume excursion, per channel (m of tendon).
    residual_limit_m: float = 0.15e-3
    #: The residual is averaged over this many readings: one plunger-potentiometer count
    #: (12.7 µm) is worth ~35 µm of tendon, so single readings are too noisy to judge.
    residual_window_ticks: int = 4
    #: Blocked pump: |effort| at least this for this many ticks with the plunger this still.
    blocked_effort: float = 0.9
    blocked_ticks: int = 25
    blocked_piston_m: float = 0.05e-3
    #: Consecutive ticks without a new reading before the trip. A serial link at the loop's own
    #: rate can miss one tick, or two, under load.
    stale_ticks: int = 3
    #: For this many of them the last command is held, as the firmware holds it between commands;
    #: then the motors are off until a reading comes. Turning them off at the first gap lets the
    #: pump's friction grab, and the breakaway when the next command comes can outrun the speed
    #: limit. One tick of held motion is within limit_guard_margin_deg, so the limits still hold.
    hold_missing_ticks: int = 1
    #: A tick later than this is recorded; later than the hold level stops the motors.
    deadline_warn_s: float = 0.005
    deadline_hold_s: float = 0.05


@dataclass(frozen=True, slots=True)
class Verdict:
    action: SafetyAction | None  # the latched action in force, None when all is well
    use_readings: bool  # False: no trustworthy reading this tick, the controller must not run
    reading_missing: bool = False  # no new reading this tick: the gate holds or stops


#: Every verdict there can be, built once: a verdict is a frozen value, and building one per
#: tick cost the loop more than some of its checks.
_VERDICTS = {
    (action, use, missing): Verdict(action, use, missing)
    for action in (None, *SafetyAction)
    for use in (False, True)
    for missing in (False, True)
}


class Supervisor:
    def __init__(
        self, limits: SafetyLimits, device: DeviceModel | None = None, config: SupervisorConfig | None = None
    ) -> None:
        self.limits = limits
        self.device = device or DeviceModel()
        self.config = config or SupervisorConfig()
        c = self.config
        self._speed_limit = max(c.speed_floor_deg_s, c.speed_margin * limits.max_joint_speed_deg_s)
        self.limit_guard_deg = limit_guard_deg(self.device, c)
        #: Per joint, the reading at which the flexion hard limit trips.
        self.flexion_trip_deg = tuple(m - g for m, g in zip(limits.max_deg, self.limit_guard_deg, strict=True))
        self._trip_max = self.flexion_trip_deg
        self._trip_min = tuple(m - c.limit_guard_margin_deg for m in limits.min_deg)
        self.action: SafetyAction | None = None
        self.events: list[SafetyEvent] = []
        # Windows of recent values as bounded deques: the oldest falls out as the newest comes in.
        kept = c.frozen_ticks + 1
        self._history: deque[Triple] = deque(maxlen=kept)  # recent valid flex readings, newest last
        # Their rig timestamps: readings can arrive late or not at all.
        self._history_t: deque[float] = deque(maxlen=kept)
        self._pistons: deque[Pair] = deque(maxlen=max(c.frozen_ticks, c.blocked_ticks) + 1)
        #: Commands gated so far (counted up to the blocked window) and, per channel, how many of
        #: the newest in a row had |duty| >= blocked_effort: "the last blocked_ticks efforts were
        #: all that strong" is exactly "the run is at least blocked_ticks long".
        self._efforts_seen = 0
        self._strong_efforts = [0, 0]
        self._blocked_effort, self._blocked_ticks = c.blocked_effort, c.blocked_ticks
        self._missing_ticks = 0
        self._last_command = MOTORS_OFF  # the last duty command gated through: held over a missing reading
        self._identical_ticks = [0, 0, 0]
        self._slack_excursion_m: Pair | None = None
        window = c.residual_window_ticks
        self._residuals: tuple[deque[float], deque[float]] = (
            deque(maxlen=window or None),
            deque(maxlen=window or None),
        )
        self._tripped_reasons: set[str] = set()
        # Per tick constants and bound methods, looked up once.
        self._excursion_m = self.device.geometry.excursion_m
        self._equivalent_deg = self.device.geometry.equivalent_deg
        self._excursion_from_piston_m = self.device.excursion_from_piston_m
        self._destination: Triple | None = None  # the destination whose equivalent angles are cached
        self._destination_eq: Pair = (0.0, 0.0)

    # -- what the executor calls -----------------------------------------------------------

    def check(
        self,
        t_s: float,
        reading: RigReading | None,
        target_deg: Triple,
        destination_deg: Triple,
        approach: tuple[int, int],
        link_lost: bool = False,
        joint_approach: tuple[int, int, int] | None = None,
    ) -> Verdict:
        """Judge the newest reading; trips latch and are recorded.

        `target_deg` is this tick's setpoint; `destination_deg` the pose the current move
        goes to (or holds) and `approach` per channel its direction (+1 flexing, −1
        extending, 0 none yet): overshoot means past a destination it is flexed to.
        `joint_approach` is the same per joint (default: each joint its channel's), for the
        overshoot check of each joint on its own.
        """
        if link_lost:
            self._trip(t_s, "link_lost", SafetyAction.DISABLE, "The connection to the device was lost.")
            return _VERDICTS[self.action, False, False]
        if reading is None:
            self._missing_ticks += 1
            if self._missing_ticks >= self.config.stale_ticks:
                self._trip(
                    t_s,
                    "stale_sensor",
                    SafetyAction.RELEASE,
                    "The device stopped sending readings.",
                    {"missing_ticks": self._missing_ticks},
                )
            return _VERDICTS[self.action, False, True]
        self._missing_ticks = 0
        if not self._sensors_plausible(t_s, reading):
            return _VERDICTS[self.action, False, False]
        if joint_approach is None:
            joint_approach = (approach[0], approach[1], approach[1])
        self._check_motion(t_s, reading, destination_deg, approach, joint_approach)
        self._check_actuators(t_s, reading)
        self._history.append(reading.joint_deg)
        self._history_t.append(reading.t_s)
        self._pistons.append(reading.piston_m)
        return _VERDICTS[self.action, True, False]

    def gate(self, effort: Pair, verdict: Verdict) -> RigCommand:
        """The command that reaches the rig: the effort only when nothing is latched."""
        action = self.action
        if action is None or action is SafetyAction.WARN:
            if verdict.reading_missing:
                held = self._missing_ticks <= self.config.hold_missing_ticks
                command = self._last_command if held else MOTORS_OFF
            elif not verdict.use_readings:
                command = MOTORS_OFF
            else:
                command = RigCommand(duty=(_clip(effort[0]), _clip(effort[1])))
        else:
            command = RELEASE if action is SafetyAction.RELEASE else MOTORS_OFF
        self._last_command = command if not command.release else MOTORS_OFF
        # The blocked check judges what the motors got, a held command too.
        duty, strong, threshold = command.duty, self._strong_efforts, self._blocked_effort
        strong[0] = strong[0] + 1 if abs(duty[0]) >= threshold else 0
        strong[1] = strong[1] + 1 if abs(duty[1]) >= threshold else 0
        if self._efforts_seen < self._blocked_ticks:
            self._efforts_seen += 1
        return command

    def clamp_target(self, t_s: float, target_deg: Triple) -> Triple:
        """Targets never leave the protocol's range; one outside is clamped and recorded."""
        lo, hi = self.limits.min_deg, self.limits.max_deg
        mcp, pip, dip = target_deg
        if lo[0] <= mcp <= hi[0] and lo[1] <= pip <= hi[1] and lo[2] <= dip <= hi[2]:
            return (mcp, pip, dip)  # the usual case: inside the limits, nothing to clamp
        clamped = (min(max(mcp, lo[0]), hi[0]), min(max(pip, lo[1]), hi[1]), min(max(dip, lo[2]), hi[2]))
        if clamped != tuple(target_deg):
            self._trip(
                t_s,
                "target_outside_limits",
                SafetyAction.WARN,
                "A target outside the protocol's limits was clamped to them.",
                {f"{JOINTS[j]}_target_deg": v for j, v in enumerate(target_deg)},
            )
        return clamped

    def request_stop(
        self, t_s: float, reason: str = "user_stop", message: str = "Stopped at the user's request."
    ) -> None:
        self._trip(t_s, reason, SafetyAction.HOLD, message)

    def report_lateness(self, t_s: float, lateness_s: float) -> None:
        c = self.config
        if lateness_s > c.deadline_hold_s:
            self._trip(
                t_s,
                "deadline_overrun",
                SafetyAction.HOLD,
                "The control loop fell behind; the motors were stopped.",
                {"late_ms": lateness_s * 1e3},
            )
        elif lateness_s > c.deadline_warn_s:
            self._record(
                t_s, "deadline_overrun", SafetyAction.WARN, "A control tick ran late.", {"late_ms": lateness_s * 1e3}
            )

    def escalate(
        self, t_s: float, reason: str, action: SafetyAction, message: str, values: dict[str, float] | None = None
    ) -> None:
        """A trip decided outside the per-tick checks (e.g. a release that cannot finish)."""
        self._trip(t_s, reason, action, message, values or {})

    def acknowledge(self) -> bool:
        """A person has seen the trip: clear a hold or release. A disable stays."""
        if self.action is SafetyAction.DISABLE:
            return False
        self.action = None
        self._tripped_reasons.clear()
        self._history.clear()
        self._history_t.clear()
        for recent in self._residuals:
            recent.clear()
        self._missing_ticks = 0
        self._last_command = MOTORS_OFF
        self._identical_ticks = [0, 0, 0]
        return True

    def drain_events(self) -> list[SafetyEvent]:
        events, self.events = self.events, []
        return events

    def check_start(self, t_s: float, reading: RigReading | None) -> str | None:
        """Before anything moves: the finger must be readable and inside its limits."""
        if reading is None:
            return "the device sent no reading"
        for j, name in enumerate(JOINTS):
            value = reading.joint_deg[j]
            if value != value:
                return f"the {name.upper()} sensor gives no reading"
            if value > self._trip_max[j] or value < self._trip_min[j]:
                return (
                    f"the {name.upper()} joint reads {value:.1f}°, outside its limits "
                    f"{self.limits.min_deg[j]:g}° to {self.limits.max_deg[j]:g}°"
                )
        self._slack_excursion_m = self.device.geometry.excursion_m(reading.joint_deg)
        return None

    # -- checks ----------------------------------------------------------------------------

    # Each check first asks, in a few comparisons, whether anything is wrong at all; only then
    # does it walk the joints or channels one by one to trip, in the same order, with the same
    # values. Every check still runs every tick: the fast test is the check itself.

    def _sensors_plausible(self, t_s: float, reading: RigReading) -> bool:
        c = self.config
        last = self._history[-1] if self._history else None
        # A jump is judged per 10 ms of rig time: after missed readings a finger moved further.
        ticks = max(1.0, (reading.t_s - self._history_t[-1]) / 0.01) if last is not None else 1.0
        mcp, pip, dip = reading.joint_deg
        low, high = c.sensor_span_deg
        # NaN fails every comparison, so a missing reading fails here too.
        plausible = low <= mcp <= high and low <= pip <= high and low <= dip <= high
        if plausible and last is not None:
            step = c.implausible_step_deg * ticks
            plausible = abs(mcp - last[0]) <= step and abs(pip - last[1]) <= step and abs(dip - last[2]) <= step
        if not plausible and not self._judge_each_sensor(t_s, reading, last, ticks):
            return False
        ok = True
        if self._pistons:
            identical = self._identical_ticks
            if last is None:
                identical[0] = identical[1] = identical[2] = 0
            else:
                identical[0] = identical[0] + 1 if mcp == last[0] else 0
                identical[1] = identical[1] + 1 if pip == last[1] else 0
                identical[2] = identical[2] + 1 if dip == last[2] else 0
            frozen = c.frozen_ticks
            if identical[0] >= frozen or identical[1] >= frozen or identical[2] >= frozen:
                for j, value in enumerate(reading.joint_deg):
                    if identical[j] >= frozen:
                        channel = 0 if j == 0 else 1
                        moved = abs(reading.piston_m[channel] - self._pistons[-frozen][channel])
                        if moved > c.frozen_piston_m:
                            self._trip(
                                t_s,
                                "frozen_sensor",
                                SafetyAction.RELEASE,
                                f"The {JOINTS[j].upper()} sensor stopped changing while the finger moved.",
                                {"reading_deg": value, "piston_moved_mm": moved * 1e3},
                                joint=JOINTS[j],
                            )
                            ok = False
        return ok

    def _judge_each_sensor(self, t_s: float, reading: RigReading, last: Triple | None, ticks: float) -> bool:
        """Per joint: a missing, impossible or jumping reading trips. False if any did."""
        c = self.config
        ok = True
        for j, value in enumerate(reading.joint_deg):
            name = JOINTS[j]
            if value != value:
                self._trip(
                    t_s,
                    "missing_sensor",
                    SafetyAction.RELEASE,
                    f"The {name.upper()} sensor stopped giving readings.",
                    joint=name,
                )
                ok = False
            elif not c.sensor_span_deg[0] <= value <= c.sensor_span_deg[1]:
                self._trip(
                    t_s,
                    "implausible_sensor",
                    SafetyAction.RELEASE,
                    f"The {name.upper()} sensor reads an impossible angle.",
                    {"reading_deg": value},
                    joint=name,
                )
                ok = False
            elif last is not None and abs(value - last[j]) > c.implausible_step_deg * ticks:
                self._trip(
                    t_s,
                    "implausible_sensor",
                    SafetyAction.RELEASE,
                    f"The {name.upper()} sensor jumped further than a finger can move.",
                    {"reading_deg": value, "previous_deg": last[j]},
                    joint=name,
                )
                ok = False
        return ok

    def _check_motion(
        self,
        t_s: float,
        reading: RigReading,
        destination_deg: Triple,
        approach: tuple[int, int],
        joint_approach: tuple[int, int, int],
    ) -> None:
        c, limits = self.config, self.limits
        angles = reading.joint_deg
        mcp, pip, dip = angles
        high, low = self._trip_max, self._trip_min
        if not (low[0] <= mcp <= high[0] and low[1] <= pip <= high[1] and low[2] <= dip <= high[2]):
            for j, value in enumerate(angles):
                name = JOINTS[j]
                if value > high[j]:
                    self._trip(
                        t_s,
                        "hard_limit",
                        SafetyAction.RELEASE,
                        f"The {name.upper()} joint reached its flexion limit.",
                        {"reading_deg": value, "limit_deg": limits.max_deg[j]},
                        joint=name,
                    )
                elif value < low[j]:
                    self._trip(
                        t_s,
                        "hard_limit",
                        SafetyAction.HOLD,
                        f"The {name.upper()} joint went past its extension limit.",
                        {"reading_deg": value, "limit_deg": limits.min_deg[j]},
                        joint=name,
                    )
        equivalent_deg = self._equivalent_deg
        measured_eq = equivalent_deg(angles)
        if destination_deg is not self._destination:  # a new move: its pose in channel degrees, once
            self._destination, self._destination_eq = destination_deg, equivalent_deg(destination_deg)
        target_eq = self._destination_eq
        tolerance = limits.overshoot_tolerance_deg
        # Overshoot is past a pose the finger is being flexed to: the FAMs only pull. Below a
        # pose it extends to is the spring's (and a finger that fell short of the last pose is
        # below the next one from the start); the extension hard limit bounds it.
        for ch in (0, 1):
            if approach[ch] > 0:
                past = measured_eq[ch] - target_eq[ch]
                if past > tolerance:
                    self._trip(
                        t_s,
                        "overshoot",
                        SafetyAction.HOLD,
                        f"The finger moved past its target by more than {tolerance:g}°.",
                        {"past_target_deg": past, "tolerance_deg": tolerance},
                        channel=CHANNELS[ch],
                        joint=JOINTS[CHANNEL_JOINTS[ch][0]],
                    )
        # Each joint against its own target too: the distal channel's excursion can be right
        # while its PIP is far past its target and its DIP short (one tendon bends both).
        for j in (0, 1, 2):
            if joint_approach[j] > 0:
                past = angles[j] - destination_deg[j]
                if past > tolerance:
                    name = JOINTS[j]
                    self._trip(
                        t_s,
                        "overshoot",
                        SafetyAction.HOLD,
                        f"The {name.upper()} joint moved past its target by more than {tolerance:g}°.",
                        {"past_target_deg": past, "tolerance_deg": tolerance, "reading_deg": angles[j]},
                        joint=name,
                    )
        n = c.speed_window_ticks
        if len(self._history) >= n:
            oldest = self._history[-n]
            window_s = max(reading.t_s - self._history_t[-n], n * 0.01)  # rig time, not the count of readings
            speeds = (
                abs(mcp - oldest[0]) / window_s,
                abs(pip - oldest[1]) / window_s,
                abs(dip - oldest[2]) / window_s,
            )
            limit = c.joint_speed_limit_deg_s
            if speeds[0] > limit or speeds[1] > limit or speeds[2] > limit:
                for j, speed in enumerate(speeds):
                    if speed > limit:
                        self._trip(
                            t_s,
                            "joint_speed",
                            SafetyAction.HOLD,
                            f"The {JOINTS[j].upper()} joint moved faster than allowed.",
                            {"speed_deg_s": speed, "limit_deg_s": limit},
                            joint=JOINTS[j],
                        )
            oldest_eq = equivalent_deg(oldest)
            for ch in (0, 1):
                speed = (measured_eq[ch] - oldest_eq[ch]) / window_s  # flexing only: extension is the spring's
                if speed > self._speed_limit:
                    self._trip(
                        t_s,
                        "joint_speed",
                        SafetyAction.HOLD,
                        "The finger moved faster than allowed.",
                        {"speed_deg_s": speed, "limit_deg_s": self._speed_limit},
                        channel=CHANNELS[ch],
                    )

    def _check_actuators(self, t_s: float, reading: RigReading) -> None:
        c = self.config
        pressures = reading.pressure_pa
        if pressures[0] > c.reverse_on_load_pa or pressures[1] > c.reverse_on_load_pa:
            for ch, pressure in enumerate(pressures):
                if pressure > c.reverse_on_load_pa:
                    self._trip(
                        t_s,
                        "reverse_on_load",
                        SafetyAction.RELEASE,
                        "The finger pushed back hard, so the device let go.",
                        {"pressure_kpa": pressure / 1e3, "limit_kpa": c.reverse_on_load_pa / 1e3},
                        channel=CHANNELS[ch],
                    )
        excursion = self._excursion_m(reading.joint_deg)
        slack = self._slack_excursion_m or (0.0, 0.0)
        pistons = reading.piston_m
        for ch in (0, 1):
            expected = max(self._excursion_from_piston_m(pistons[ch]), slack[ch])
            recent = self._residuals[ch]
            recent.append(excursion[ch] - expected)  # the window is a bounded deque
            residual = sum(recent) / len(recent)
            if abs(residual) > c.residual_limit_m:
                self._trip(
                    t_s,
                    "model_residual",
                    SafetyAction.RELEASE,
                    "The flex sensors and the pump disagree about where the finger is: a sensor may be wrong, or fluid is leaking.",
                    {"residual_mm": residual * 1e3, "limit_mm": c.residual_limit_m * 1e3},
                    channel=CHANNELS[ch],
                )
        n = c.blocked_ticks
        if self._efforts_seen >= n and len(self._pistons) >= n:
            strong = self._strong_efforts
            for ch in (0, 1):
                if strong[ch] >= n:  # the last n efforts on this channel were all that strong
                    moved = abs(pistons[ch] - self._pistons[-n][ch])
                    if moved < c.blocked_piston_m:
                        self._trip(
                            t_s,
                            "blocked_actuator",
                            SafetyAction.DISABLE,
                            "The pump is pushing but not moving: it may be jammed.",
                            {"piston_moved_mm": moved * 1e3},
                            channel=CHANNELS[ch],
                        )

    # -- latching and recording ---------------------------------------------------------------

    def _trip(
        self,
        t_s: float,
        reason: str,
        action: SafetyAction,
        message: str,
        values: dict[str, float] | None = None,
        channel: str | None = None,
        joint: str | None = None,
    ) -> None:
        key = f"{reason}:{channel}:{joint}"
        current = _SEVERITY[self.action] if self.action else -1
        if key in self._tripped_reasons and _SEVERITY[action] <= current:
            return  # already latched for this reason; don't flood the record
        self._tripped_reasons.add(key)
        if _SEVERITY[action] > current:
            self.action = action
        self._record(t_s, reason, action, message, values or {}, channel, joint)

    def _record(
        self,
        t_s: float,
        reason: str,
        action: SafetyAction,
        message: str,
        values: dict[str, float] | None = None,
        channel: str | None = None,
        joint: str | None = None,
    ) -> None:
        self.events.append(
            SafetyEvent(
                t_s=t_s,
                reason=reason,
                action=action,
                message=message,
                values={k: float(v) for k, v in (values or {}).items()},
                channel=channel,
                joint=joint,
            )
        )


def limit_guard_deg(device: DeviceModel, config: SupervisorConfig) -> Triple:
    """Per joint, how far inside its flexion limit the hard-limit check trips (degrees)."""
    mcp, pip, dip = (
        math.degrees(config.residual_limit_m / r) + config.limit_guard_margin_deg for r in device.geometry.moment_arm_m
    )
    return mcp, pip, dip


def _clip(u: float) -> float:
    if u != u:
        return 0.0
    return 1.0 if u > 1.0 else -1.0 if u < -1.0 else u
