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
        self._history: list[Triple] = []  # recent valid flex readings, newest last
        self._history_t: list[float] = []  # their rig timestamps: readings can arrive late or not at all
        self._pistons: list[Pair] = []
        self._efforts: list[Pair] = []
        self._missing_ticks = 0
        self._last_command = MOTORS_OFF  # the last duty command gated through: held over a missing reading
        self._identical_ticks = [0, 0, 0]
        self._slack_excursion_m: Pair | None = None
        self._residuals: tuple[list[float], list[float]] = ([], [])
        self._tripped_reasons: set[str] = set()

    # -- what the executor calls -----------------------------------------------------------

    def check(
        self,
        t_s: float,
        reading: RigReading | None,
        target_deg: Triple,
        destination_deg: Triple,
        approach: tuple[int, int],
        link_lost: bool = False,
    ) -> Verdict:
        """Judge the newest reading; trips latch and are recorded.

        `target_deg` is this tick's setpoint; `destination_deg` the pose the current move
        goes to (or holds) and `approach` per channel its direction (+1 flexing, −1
        extending, 0 none yet): overshoot means past the destination in that direction.
        """
        if link_lost:
            self._trip(t_s, "link_lost", SafetyAction.DISABLE, "The connection to the device was lost.")
            return Verdict(self.action, use_readings=False)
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
            return Verdict(self.action, use_readings=False, reading_missing=True)
        self._missing_ticks = 0
        if not self._sensors_plausible(t_s, reading):
            return Verdict(self.action, use_readings=False)
        self._check_motion(t_s, reading, destination_deg, approach)
        self._check_actuators(t_s, reading)
        self._history.append(reading.joint_deg)
        self._history_t.append(reading.t_s)
        self._pistons.append(reading.piston_m)
        del self._history[: -self.config.frozen_ticks - 1]
        del self._history_t[: -self.config.frozen_ticks - 1]
        del self._pistons[: -max(self.config.frozen_ticks, self.config.blocked_ticks) - 1]
        return Verdict(self.action, use_readings=True)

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
        self._efforts.append(command.duty)  # the blocked check judges what the motors got, a held command too
        del self._efforts[: -self.config.blocked_ticks - 1]
        return command

    def clamp_target(self, t_s: float, target_deg: Triple) -> Triple:
        """Targets never leave the protocol's range; one outside is clamped and recorded."""
        lo, hi = self.limits.min_deg, self.limits.max_deg
        mcp, pip, dip = (min(max(v, lo[j]), hi[j]) for j, v in enumerate(target_deg))
        clamped = (mcp, pip, dip)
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

    def _sensors_plausible(self, t_s: float, reading: RigReading) -> bool:
        c = self.config
        last = self._history[-1] if self._history else None
        # A jump is judged per 10 ms of rig time: after missed readings a finger moved further.
        ticks = max(1.0, (reading.t_s - self._history_t[-1]) / 0.01) if last is not None else 1.0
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
        if ok and self._pistons:
            for j, value in enumerate(reading.joint_deg):
                self._identical_ticks[j] = self._identical_ticks[j] + 1 if last is not None and value == last[j] else 0
                if self._identical_ticks[j] >= c.frozen_ticks:
                    channel = 0 if j == 0 else 1
                    moved = abs(reading.piston_m[channel] - self._pistons[-c.frozen_ticks][channel])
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

    def _check_motion(
        self, t_s: float, reading: RigReading, destination_deg: Triple, approach: tuple[int, int]
    ) -> None:
        c, limits = self.config, self.limits
        angles = reading.joint_deg
        for j, value in enumerate(angles):
            name = JOINTS[j]
            if value > self._trip_max[j]:
                self._trip(
                    t_s,
                    "hard_limit",
                    SafetyAction.RELEASE,
                    f"The {name.upper()} joint reached its flexion limit.",
                    {"reading_deg": value, "limit_deg": limits.max_deg[j]},
                    joint=name,
                )
            elif value < self._trip_min[j]:
                self._trip(
                    t_s,
                    "hard_limit",
                    SafetyAction.HOLD,
                    f"The {name.upper()} joint went past its extension limit.",
                    {"reading_deg": value, "limit_deg": limits.min_deg[j]},
                    joint=name,
                )
        geometry = self.device.geometry
        measured_eq = geometry.equivalent_deg(angles)
        target_eq = geometry.equivalent_deg(destination_deg)
        for ch in range(2):
            past = approach[ch] * (measured_eq[ch] - target_eq[ch])
            if approach[ch] and past > limits.overshoot_tolerance_deg:
                joint = JOINTS[CHANNEL_JOINTS[ch][0]]
                self._trip(
                    t_s,
                    "overshoot",
                    SafetyAction.HOLD,
                    f"The finger moved past its target by more than {limits.overshoot_tolerance_deg:g}°.",
                    {"past_target_deg": past, "tolerance_deg": limits.overshoot_tolerance_deg},
                    channel=CHANNELS[ch],
                    joint=joint,
                )
        n = c.speed_window_ticks
        if len(self._history) >= n:
            oldest = self._history[-n]
            window_s = max(reading.t_s - self._history_t[-n], n * 0.01)  # rig time, not the count of readings
            for j, value in enumerate(angles):
                speed = abs(value - oldest[j]) / window_s
                if speed > c.joint_speed_limit_deg_s:
                    self._trip(
                        t_s,
                        "joint_speed",
                        SafetyAction.HOLD,
                        f"The {JOINTS[j].upper()} joint moved faster than allowed.",
                        {"speed_deg_s": speed, "limit_deg_s": c.joint_speed_limit_deg_s},
                        joint=JOINTS[j],
                    )
            oldest_eq = geometry.equivalent_deg(oldest)
            for ch in range(2):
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
        for ch in range(2):
            pressure = reading.pressure_pa[ch]
            if pressure > c.reverse_on_load_pa:
                self._trip(
                    t_s,
                    "reverse_on_load",
                    SafetyAction.RELEASE,
                    "The finger pushed back hard, so the device let go.",
                    {"pressure_kpa": pressure / 1e3, "limit_kpa": c.reverse_on_load_pa / 1e3},
                    channel=CHANNELS[ch],
                )
        excursion = self.device.geometry.excursion_m(reading.joint_deg)
        slack = self._slack_excursion_m or (0.0, 0.0)
        for ch in range(2):
            expected = max(self.device.excursion_from_piston_m(reading.piston_m[ch]), slack[ch])
            recent = self._residuals[ch]
            recent.append(excursion[ch] - expected)
            del recent[: -c.residual_window_ticks]
            residual = sum(recent) / len(recent)
            if abs(residual) > c.residual_limit_m:
                self._trip(
                    t_s,
                    "model_residual",
                    SafetyAction.RELEASE,
                    "The finger's position and the pump's disagree: a sensor or a leak.",
                    {"residual_mm": residual * 1e3, "limit_mm": c.residual_limit_m * 1e3},
                    channel=CHANNELS[ch],
                )
        if len(self._efforts) >= c.blocked_ticks and len(self._pistons) >= c.blocked_ticks:
            for ch in range(2):
                if all(abs(e[ch]) >= c.blocked_effort for e in self._efforts[-c.blocked_ticks :]):
                    moved = abs(reading.piston_m[ch] - self._pistons[-c.blocked_ticks][ch])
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
