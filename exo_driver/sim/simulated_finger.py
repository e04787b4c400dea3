"""The report's test finger in simulation (section 5): two FAM channels on one finger.

Each channel is the linear test bed's plant (syringe pump + fixed-end FAM with the dynamic
correction) pulling a tendon against the 4.58 N constant-force restoring spring and the
finger's passive joints. The FAM strain follows the fluid volume (the report's
load-independent relation); the joints follow the tendon; the patient's joints, spasticity and
resistance show up as tendon tension, hence as syringe pressure. The simulated finger is a
`Rig`: it advances its physics to the injected clock's time whenever it is read, holding the
last command like a real device, with a firmware-style watchdog.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from exo_driver.model.fam import (
    DYNAMIC_CORRECTION,
    ELASTIC_PRESSURE_PA_PER_STRAIN,
    OVERFILL_PRESSURE_PA_PER_M3,
    DynamicallyCorrected,
    FixedEndFAM,
    VolumeStrainModel,
)
from exo_driver.model.kinematics import CHANNEL_JOINTS, RESTORING_FORCE_N, FingerGeometry
from exo_driver.model.pump import REPORT_BREAKAWAY_DUTY, LoadAwareDrive, PumpParameters, SyringePump
from exo_driver.runtime.clock import Clock
from exo_driver.runtime.rig_interface import RELEASED_PISTON_M, RigCommand, RigInfo, RigReading
from exo_driver.sim.faults import Fault

#: Firmware behaviour mirrored by the simulation: motors stop when commands stop (s).
WATCHDOG_S = 0.1
#: Release: retract at this plunger speed (m/s) until the plunger is back at first deflection.
RELEASE_SPEED_M_S = 0.001
#: The release stops here, inside the interface's released band.
RELEASE_DONE_M = 0.5 * RELEASED_PISTON_M
_RAD = math.pi / 180.0


@dataclass(frozen=True)
class JointModel:
    """A passive finger joint: the torque (N·m) it takes to hold it flexed at an angle.

    τ(θ) = preload + k (θ − min) + k_end (θ − max)²₊ for θ ≥ min: a preload (the spring
    and the extensor apparatus), a soft linear range, and tissue stiffening steeply past the
    passive flexion limit `max_deg`. `min_deg` > 0 is a flexion contracture.
    """

    preload_nm: float
    stiffness_nm_per_rad: float
    min_deg: float = 0.0
    max_deg: float = 95.0
    end_stiffness_nm_per_rad2: float = 5.0

    def angle_for_torque(self, torque_nm: np.ndarray) -> np.ndarray:
        """The inverse of τ(θ), vectorised, in radians."""
        k, k_end = self.stiffness_nm_per_rad, self.end_stiffness_nm_per_rad2
        lo, span = self.min_deg * _RAD, (self.max_deg - self.min_deg) * _RAD
        drive = np.maximum(np.asarray(torque_nm, dtype=float) - self.preload_nm, 0.0)
        linear = drive / k
        past = np.maximum(drive - k * span, 0.0)
        beyond = (-k + np.sqrt(k * k + 4.0 * k_end * past)) / (2.0 * k_end)
        return lo + np.where(linear <= span, linear, span + beyond)


@dataclass(frozen=True)
class PatientProfile:
    """One patient's finger. The defaults: a healthy adult finger flexing PIP before DIP."""

    name: str = "typical"
    joints: tuple[JointModel, JointModel, JointModel] = (
        JointModel(preload_nm=0.02, stiffness_nm_per_rad=0.02, max_deg=95.0),
        JointModel(preload_nm=0.015, stiffness_nm_per_rad=0.01, max_deg=92.0),
        JointModel(preload_nm=0.0167, stiffness_nm_per_rad=0.01, max_deg=80.0),
    )
    #: Spasticity: resistance (N·m per rad/s) to flexion faster than the threshold.
    spasticity_nm_s_per_rad: float = 0.0
    spasticity_threshold_deg_s: float = 15.0
    #: A sudden resist event: the patient pulls against the device for a while.
    resist_at_s: float | None = None
    resist_torque_nm: float = 0.4
    resist_duration_s: float = 1.0

    def varied(self, rng: np.random.Generator, spread: float = 0.1) -> PatientProfile:
        """The same kind of patient with seeded ±`spread` variation of each stiffness."""

        def vary(value: float) -> float:
            return value * (1.0 + rng.uniform(-spread, spread))

        joints = tuple(
            replace(j, preload_nm=vary(j.preload_nm), stiffness_nm_per_rad=vary(j.stiffness_nm_per_rad))
            for j in self.joints
        )
        return replace(self, joints=joints, spasticity_nm_s_per_rad=vary(self.spasticity_nm_s_per_rad))


def _stiffer(profile: PatientProfile, factor: float) -> tuple[JointModel, ...]:
    return tuple(
        replace(j, preload_nm=j.preload_nm * factor, stiffness_nm_per_rad=j.stiffness_nm_per_rad * factor)
        for j in profile.joints
    )


_TYPICAL = PatientProfile()
PATIENTS: dict[str, PatientProfile] = {
    "typical": _TYPICAL,
    "stiff": replace(_TYPICAL, name="stiff", joints=_stiffer(_TYPICAL, 2.0)),
    "contracture": replace(
        _TYPICAL,
        name="contracture",
        joints=(
            replace(_TYPICAL.joints[0], max_deg=60.0),
            replace(_TYPICAL.joints[1], min_deg=10.0, max_deg=70.0),
            replace(_TYPICAL.joints[2], max_deg=50.0),
        ),
    ),
    "spastic": replace(_TYPICAL, name="spastic", spasticity_nm_s_per_rad=0.4),
}


@dataclass(frozen=True)
class SensorModel:
    """Flex sensors after calibration, plunger potentiometers, pressure sensors."""

    flex_noise_deg: float = 0.1
    flex_resolution_deg: float = 0.05
    #: Residual calibration error bounds: offset (deg) and gain (fraction), drawn per sensor.
    flex_offset_deg: float = 0.3
    flex_gain_error: float = 0.003
    piston_noise_m: float = 2e-6
    #: Section 3.2.2: the linear potentiometers resolve 1.27e-5 m.
    piston_resolution_m: float = 1.27e-5
    pressure_noise_pa: float = 90.0


@dataclass
class _ChannelState:
    pump: SyringePump
    joints: tuple[int, ...]
    # The finger's response on an even grid of tendon excursion, 0 to grid_end_m, as plain
    # Python numbers: read at two neighbouring points per update, where numpy's per-element
    # access would cost more than the arithmetic.
    grid_end_m: float
    grid_points: int
    angles_rad: list[list[float]]  # per grid point, per joint of the channel
    tension_n: list[float]
    strain: float = 0.0
    pressure_pa: float = 0.0
    leaked_m3: float = 0.0
    leak_m3_per_s: float = 0.0
    extra_tension_n: float = 0.0
    applied_extra_n: float = 0.0
    volume_m3: float = math.nan  # the fluid volume the finger was last updated for
    angles: list[float] = field(default_factory=list)


class SimulatedFinger:
    """Two-channel finger rig in simulation, implementing `Rig`."""

    def __init__(
        self,
        clock: Clock,
        patient: PatientProfile | None = None,
        pump: PumpParameters | None = None,
        faults: tuple[Fault, ...] = (),
        seed: int = 0,
        geometry: FingerGeometry | None = None,
        sensors: SensorModel | None = None,
        control_period_s: float = 0.01,
        substeps: int = 10,
        drive_compensation: bool = True,
    ) -> None:
        """`drive_compensation`: the rig's drive stage adds the load-aware friction boost and
        retracts on RELEASE itself, as the firmware does; off when a firmware model (the
        emulator) stands in front of this finger and does both."""
        self.clock = clock
        self.patient = patient or PATIENTS["typical"]
        self.pump_parameters = pump if pump is not None else PumpParameters().with_report_friction()
        self.geometry = geometry or FingerGeometry()
        self.sensors = sensors or SensorModel()
        self.faults = tuple(faults)
        self.period_s = control_period_s
        self.substeps = substeps
        self.fam: VolumeStrainModel = DynamicallyCorrected(FixedEndFAM(), DYNAMIC_CORRECTION)
        self._rng = np.random.default_rng(seed)
        self._noise_block: list[float] = []
        s = self.sensors
        self._flex_offset = self._rng.uniform(-s.flex_offset_deg, s.flex_offset_deg, 3).tolist()
        self._flex_gain = (1.0 + self._rng.uniform(-s.flex_gain_error, s.flex_gain_error, 3)).tolist()
        self._fault_magnitude = {f: self._rng.uniform(0.0, 1.0) for f in self.faults}
        self._syringe_area_m2 = self.pump_parameters.syringe_area_m2
        has_friction = self.pump_parameters.coulomb_friction_nm > 0
        self._boost = REPORT_BREAKAWAY_DUTY if has_friction and drive_compensation else 0.0
        self._drive = LoadAwareDrive(self.pump_parameters, self._boost)
        self._channels = [self._make_channel(c) for c in range(2)]
        self._angles_deg = [0.0, 0.0, 0.0]
        for ch in self._channels:  # at rest: each joint at its passive extension limit
            for k, j in enumerate(ch.joints):
                self._angles_deg[j] = ch.angles[k] / _RAD
        self._time_s = 0.0
        self._started_at: float | None = None
        self._command = RigCommand()
        self._last_command_s = 0.0
        self._frozen: dict[Fault, list[float]] = {}

    # -- Rig --------------------------------------------------------------------------

    def start(self) -> RigInfo:
        self._started_at = self.clock.now()
        return RigInfo(name="sim", firmware_version=None, simulated=True)

    def read(self) -> RigReading | None:
        self._advance_to_clock()
        t = self._time_s
        if self.faults and any(f.kind == "stall" and f.active(t) for f in self.faults):
            return None
        # Seven noise draws, in their fixed order: the three flex sensors, then each channel's
        # plunger, then each channel's pressure.
        draws = self._normals(7)
        s = self.sensors
        joint_deg = self._flex_readings(t, draws)
        proximal, distal = self._channels
        noise_m, resolution_m = s.piston_noise_m, s.piston_resolution_m
        piston_m = (
            round((proximal.pump.piston_m + noise_m * draws[3]) / resolution_m) * resolution_m,
            round((distal.pump.piston_m + noise_m * draws[4]) / resolution_m) * resolution_m,
        )
        noise_pa = s.pressure_noise_pa
        proximal_pa = proximal.pressure_pa + noise_pa * draws[5]
        distal_pa = distal.pressure_pa + noise_pa * draws[6]
        pressure_pa = (  # never below zero (NaN too reads as zero, as max(0.0, x) has it)
            proximal_pa if proximal_pa > 0.0 else 0.0,
            distal_pa if distal_pa > 0.0 else 0.0,
        )
        angles = self._angles_deg
        return RigReading(t, joint_deg, piston_m, pressure_pa, (angles[0], angles[1], angles[2]))

    def write(self, command: RigCommand) -> None:
        self._advance_to_clock()
        if self.faults and any(f.kind == "stall" and f.active(self._time_s) for f in self.faults):
            return  # the link is quiet both ways: the command never arrives
        self._command = command
        self._last_command_s = self._time_s

    def stop(self) -> None:
        self._command = RigCommand()

    def close(self) -> None:
        self.stop()

    # -- what the simulation knows and a real rig does not -----------------------------

    @property
    def true_joint_deg(self) -> tuple[float, float, float]:
        return tuple(self._angles_deg)

    @property
    def time_s(self) -> float:
        return self._time_s

    @property
    def motors_off(self) -> bool:
        """No duty and no release under way: what `stop()` leaves behind."""
        return self._command.duty == (0.0, 0.0) and not self._command.release

    def released(self) -> bool:
        return all(ch.pump.piston_m <= RELEASED_PISTON_M for ch in self._channels)

    def advance(self, seconds: float) -> None:
        """Run the physics forward on the held command (the clock need not move)."""
        for _ in range(round(seconds / self.period_s)):
            self._tick()

    # -- physics ------------------------------------------------------------------------

    def _make_channel(self, index: int) -> _ChannelState:
        joints = CHANNEL_JOINTS[index]
        radius = [self.geometry.moment_arm_m[j] for j in joints]
        models = [self.patient.joints[j] for j in joints]
        thresholds = [m.preload_nm / r for m, r in zip(models, radius, strict=True)]
        tension = np.concatenate([[0.0], np.geomspace(min(thresholds) * (1 + 1e-9), 5000.0, 6000)])
        angles = np.stack([m.angle_for_torque(tension * r) for m, r in zip(models, radius, strict=True)], axis=1)
        angles[0] = [m.min_deg * _RAD for m in models]
        delta = angles @ np.array(radius)
        grid = np.linspace(0.0, self.fam.max_strain * self.fam.geometry.length_m, 4001)
        rest = delta[0]
        on_grid = np.stack([np.interp(grid, delta, angles[:, k]) for k in range(len(joints))], axis=1)
        tension_on_grid = np.where(grid <= rest, 0.0, np.interp(grid, delta, tension))
        pump = SyringePump(self.pump_parameters, self.period_s / self.substeps)
        return _ChannelState(
            pump,
            joints,
            float(grid[-1]),
            len(grid),
            on_grid.tolist(),
            tension_on_grid.tolist(),
            angles=[float(a) for a in on_grid[0]],
        )

    def _advance_to_clock(self) -> None:
        if self._started_at is None:
            return
        target = self.clock.now() - self._started_at
        while self._time_s + 0.5 * self.period_s < target:
            self._tick()

    def _tick(self) -> None:
        t = self._time_s
        if self.faults:
            self._apply_actuator_faults(t)
        if self._time_s - self._last_command_s > WATCHDOG_S and not self._command.release:
            self._command = RigCommand()
        area = self._syringe_area_m2
        max_volume_change = self.fam.max_volume_change
        command = self._command
        patient = self.patient
        resists = patient.spasticity_nm_s_per_rad or patient.resist_at_s is not None
        for c, ch in enumerate(self._channels):
            if command.release:
                duty = self._release_duty(ch)
            elif self._boost:
                duty = self._drive(command.duty[c], ch.pressure_pa)
            else:
                duty = command.duty[c]
            pump = ch.pump
            headroom = max_volume_change + ch.leaked_m3 - pump.piston_m * area
            if headroom > 1e-9:
                pump.run(duty, ch.pressure_pa, self.substeps)
            else:  # overfilled: the pressure stiffens within the tick, follow it sub-step by sub-step
                base = ch.pressure_pa + OVERFILL_PRESSURE_PA_PER_M3 * headroom
                for _ in range(self.substeps):
                    overfill = pump.piston_m * area - ch.leaked_m3 - self.fam.max_volume_change
                    pump.substep(duty, base + OVERFILL_PRESSURE_PA_PER_M3 * max(0.0, overfill))
            if ch.pressure_pa > 0.0 and ch.leak_m3_per_s:
                ch.leaked_m3 = min(ch.leaked_m3 + ch.leak_m3_per_s * self.period_s, max(0.0, pump.piston_m * area))
            volume_m3 = pump.piston_m * area - ch.leaked_m3
            if volume_m3 != ch.volume_m3 or ch.extra_tension_n != ch.applied_extra_n or resists:
                self._update_finger(c, ch, volume_m3)
            # else nothing moved and nothing pushes: the finger is where it was
        self._time_s = t + self.period_s

    def _release_duty(self, ch: _ChannelState) -> float:
        if ch.pump.piston_m <= RELEASE_DONE_M:
            return 0.0
        # Retract at RELEASE_SPEED_M_S: a proportional speed loop on top of the load-aware
        # friction compensation, like the firmware's release (docs/firmware.md).
        error = -RELEASE_SPEED_M_S - ch.pump.piston_speed_m_s
        u = min(0.0, max(-0.3, -0.05 + 10.0 * error))
        return self._drive(u, ch.pressure_pa) if self._boost else u

    def _update_finger(self, c: int, ch: _ChannelState, volume_m3: float) -> None:
        ch.volume_m3, ch.applied_extra_n = volume_m3, ch.extra_tension_n
        fam = self.fam
        if volume_m3 <= 0.0:
            strain = 0.0
        elif volume_m3 >= fam.max_volume_change:
            strain = fam.max_strain
        else:
            guess = min(max(ch.strain, 1e-6), fam.max_strain * 0.999)
            strain = fam.refine_strain(volume_m3, guess)
            if not 0.0 <= strain <= fam.max_strain or abs(strain - guess) > 2e-2:
                strain = fam.strain_from_volume(volume_m3)
        delta = strain * fam.geometry.length_m
        position = delta / ch.grid_end_m * (ch.grid_points - 1)
        i = min(int(position), ch.grid_points - 2)
        w = position - i
        below, above = ch.angles_rad[i], ch.angles_rad[i + 1]
        new_angles = [(1 - w) * below[k] + w * above[k] for k in range(len(ch.joints))]
        tension = (1 - w) * ch.tension_n[i] + w * ch.tension_n[i + 1]
        tension += self._resistance_n(c, ch, new_angles) + ch.extra_tension_n
        for k, j in enumerate(ch.joints):
            self._angles_deg[j] = new_angles[k] / _RAD
        ch.angles = new_angles
        ch.strain = strain
        pressure = ELASTIC_PRESSURE_PA_PER_STRAIN * strain
        if strain > 0.0:
            pressure += fam.load_pressure(strain, RESTORING_FORCE_N + tension)
        overfill = volume_m3 - fam.max_volume_change
        if overfill > 0.0:
            pressure += OVERFILL_PRESSURE_PA_PER_M3 * overfill
        ch.pressure_pa = pressure if volume_m3 > 0.0 else 0.0

    def _resistance_n(self, c: int, ch: _ChannelState, new_angles: list[float]) -> float:
        """Extra tendon tension from spasticity and a resist event (the joints' loudest one)."""
        p = self.patient
        extra = 0.0
        if p.spasticity_nm_s_per_rad:
            threshold = p.spasticity_threshold_deg_s * _RAD
            for k, j in enumerate(ch.joints):
                speed = (new_angles[k] - ch.angles[k]) / self.period_s
                if speed > threshold:
                    extra = max(extra, p.spasticity_nm_s_per_rad * (speed - threshold) / self.geometry.moment_arm_m[j])
        if p.resist_at_s is not None and p.resist_at_s <= self._time_s <= p.resist_at_s + p.resist_duration_s:
            extra = max(extra, p.resist_torque_nm / self.geometry.moment_arm_m[ch.joints[0]])
        return extra

    def _apply_actuator_faults(self, t: float) -> None:
        for fault in self.faults:
            magnitude = self._fault_magnitude[fault]
            for c, ch in enumerate(self._channels):
                if not fault.applies_to(c):
                    continue
                on = fault.active(t)
                if fault.kind == "slip":
                    ch.pump.slip_m_per_s_per_pa = (
                        (2e-9 + 8e-9 * magnitude) if on else self.pump_parameters.slip_m_per_s_per_pa
                    )
                elif fault.kind == "leak":
                    ch.leak_m3_per_s = (5e-8 + 2e-7 * magnitude) if on else 0.0
                elif fault.kind == "blocked":
                    ch.pump.jammed = on
                elif fault.kind == "spasm":
                    torque = 0.3 + 0.5 * magnitude
                    ch.extra_tension_n = torque / self.geometry.moment_arm_m[ch.joints[0]] if on else 0.0

    # -- sensors ------------------------------------------------------------------------

    def _normal(self) -> float:
        """One standard normal draw, from a block drawn at once (a numpy call per draw is slow)."""
        if not self._noise_block:
            self._noise_block = self._rng.standard_normal(4096).tolist()
        return self._noise_block.pop()

    def _normals(self, count: int) -> list[float]:
        """`count` draws, the same ones as `count` calls of `_normal`, in one slice when the
        block holds them."""
        block = self._noise_block
        if len(block) < count:
            return [self._normal() for _ in range(count)]
        draws = block[: -count - 1 : -1]  # the block is used from its end
        del block[-count:]
        return draws

    def _flex_readings(self, t: float, draws: list[float]) -> tuple[float, float, float]:
        """The three flex sensors (the first three of `draws` are their noise), then any sensor faults."""
        s = self.sensors
        noise, resolution = s.flex_noise_deg, s.flex_resolution_deg
        angles, gain, offset = self._angles_deg, self._flex_gain, self._flex_offset
        values = [
            float(round((angles[0] * gain[0] + offset[0] + noise * draws[0]) / resolution) * resolution),
            float(round((angles[1] * gain[1] + offset[1] + noise * draws[1]) / resolution) * resolution),
            float(round((angles[2] * gain[2] + offset[2] + noise * draws[2]) / resolution) * resolution),
        ]
        if not self.faults:
            return (values[0], values[1], values[2])
        for fault in self.faults:
            if fault.kind not in ("dropout", "stuck", "spike", "sign-flip") or not fault.active(t):
                continue
            for c in range(2):
                if not fault.applies_to(c):
                    continue
                for j in CHANNEL_JOINTS[c]:
                    if fault.kind == "dropout":
                        values[j] = math.nan
                    elif fault.kind == "stuck":
                        frozen = self._frozen.setdefault(fault, list(values))
                        values[j] = frozen[j]
                    elif fault.kind == "spike":
                        values[j] += 20.0 + 40.0 * self._fault_magnitude[fault]
                    elif fault.kind == "sign-flip":
                        values[j] = -values[j]
        return (values[0], values[1], values[2])
