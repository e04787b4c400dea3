"""The report's syringe pump: a DC gear motor turning a lead screw that drives a plunger.

Parameters come from appendices A.3/A.5. The motor's electrical and mechanical parts are
linear and stiff (a 0.15 ms mechanical time constant), so each sub-step is integrated
exactly (zero-order hold on voltage and load torque, matrix exponential) instead of by an
explicit scheme that would need microsecond steps. Coulomb friction with stiction, the
reason the rig adds a 0.53 PWM boost, is an option; so is piston slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

#: Section 4.4: the PWM duty (of a 12 V supply, i.e. 6.36 V) that just starts the unloaded pump.
REPORT_BREAKAWAY_DUTY = 0.53


@dataclass(frozen=True)
class PumpParameters:
    """Motor, screw and syringe; SI units. Defaults reproduce the report's simulation."""

    resistance_ohm: float = 4.5
    inductance_h: float = 0.2835
    torque_constant_nm_per_a: float = 0.24
    back_emf_v_s_per_rad: float = 0.24
    damping_nm_s_per_rad: float = 1e-4
    inertia_kg_m2: float = 1.96e-6
    supply_v: float = 12.0
    syringe_radius_m: float = 0.013
    #: A.3 gives `Lt = .254`; read as 0.254 cm (2.54 mm per turn), see docs/models.md.
    lead_m_per_rev: float = 0.00254
    efficiency: float = 0.25
    #: Dry friction at the motor shaft; 0 is the report's friction-free simulation.
    coulomb_friction_nm: float = 0.0
    #: Plunger creeping back under pressure (m/s per Pa), as the report's pump "slipped".
    slip_m_per_s_per_pa: float = 0.0
    #: Plunger travel relative to the position where the FAM first deflects (m).
    stroke_min_m: float = -0.005
    stroke_max_m: float = 0.045

    @property
    def syringe_area_m2(self) -> float:
        return math.pi * self.syringe_radius_m**2

    @property
    def load_torque_per_pa(self) -> float:
        """Shaft torque per Pa of syringe pressure: p·A·lead/(2π·efficiency), as A.3."""
        return self.syringe_area_m2 * self.lead_m_per_rev / (2.0 * math.pi * self.efficiency)

    def breakaway_friction_nm(self, duty: float = REPORT_BREAKAWAY_DUTY) -> float:
        """The dry friction that a stalled motor just overcomes at `duty` of the supply."""
        return self.torque_constant_nm_per_a * duty * self.supply_v / self.resistance_ohm

    def with_report_friction(self) -> PumpParameters:
        """The realistic rig: friction that needs the report's 0.53 duty to break away."""
        return replace(self, coulomb_friction_nm=self.breakaway_friction_nm())


class SyringePump:
    """Integrates motor current, shaft speed and plunger position in fixed sub-steps."""

    def __init__(self, parameters: PumpParameters | None = None, substep_s: float = 1e-3) -> None:
        self.parameters = p = parameters or PumpParameters()
        if not 0 < substep_s <= 2e-3:
            raise ValueError(f"pump sub-step must be in (0, 2 ms], got {substep_s}")
        self.substep_s = substep_s
        self._screw_m_per_rad = p.lead_m_per_rev / (2.0 * math.pi)
        self._ad, self._bd = _exact_discretisation(p, substep_s, self._screw_m_per_rad)
        (a00, a01), (a10, a11), (a20, a21) = self._ad
        (b00, b01), (b10, b11), (b20, b21) = self._bd
        self._coefficients = (a00, a01, a10, a11, a20, a21, b00, b01, b10, b11, b20, b21)
        self._torque_per_pa = p.load_torque_per_pa
        self._stuck_decay = math.exp(-p.resistance_ohm * substep_s / p.inductance_h)
        self.reset()

    def reset(self, piston_m: float = 0.0) -> None:
        self.current_a = 0.0
        self.speed_rad_s = 0.0
        self.piston_m = piston_m
        #: A jammed screw (a blocked pump): the shaft cannot turn whatever the duty.
        self.jammed = False
        self.slip_m_per_s_per_pa = self.parameters.slip_m_per_s_per_pa

    @property
    def piston_speed_m_s(self) -> float:
        return self.speed_rad_s * self._screw_m_per_rad

    def substep(self, duty: float, pressure_pa: float) -> None:
        """Advance one sub-step with PWM `duty` in [−1, 1] against syringe `pressure_pa`."""
        self._substeps(duty, pressure_pa, 1)

    def run(self, duty: float, pressure_pa: float, substeps: int) -> None:
        """`substeps` sub-steps at constant duty and pressure.

        While dry friction holds the shaft, the current relaxes monotonically towards V/R,
        so if it stays inside the stiction band at both ends it does so throughout and the
        whole stretch is one exact step. Otherwise, sub-step by sub-step.
        """
        p = self.parameters
        friction = p.coulomb_friction_nm
        if self.speed_rad_s == 0.0 and friction > 0.0 and not self.jammed and not self.slip_m_per_s_per_pa:
            if duty != duty:
                duty = 0.0
            voltage = (-1.0 if duty < -1.0 else 1.0 if duty > 1.0 else duty) * p.supply_v
            settled = voltage / p.resistance_ohm
            current = self.current_a
            final = settled + (current - settled) * self._stuck_decay**substeps
            load = pressure_pa * self._torque_per_pa
            kt = p.torque_constant_nm_per_a
            if abs(kt * current - load) <= friction and abs(kt * final - load) <= friction:
                self.current_a = final
                return
        self._substeps(duty, pressure_pa, substeps)

    def _substeps(self, duty: float, pressure_pa: float, count: int) -> None:
        """`count` sub-steps at constant duty and pressure, the state and constants in local
        variables (this is the simulation's innermost loop).

        Per sub-step: a jammed screw only lets the current relax; with dry friction, a shaft
        at rest stays stuck (the current relaxing, the plunger creeping) until the drive
        torque beats the friction; otherwise the exact step, friction never reversing the
        motion, then the creep and the end stops.
        """
        p = self.parameters
        if not -1.0 <= duty <= 1.0:
            duty = 0.0 if duty != duty else max(-1.0, min(1.0, duty))
        voltage = duty * p.supply_v
        settled = voltage / p.resistance_ohm  # the current a stuck shaft relaxes to
        decay = self._stuck_decay
        pressure_load = pressure_pa * self._torque_per_pa
        friction, kt = p.coulomb_friction_nm, p.torque_constant_nm_per_a
        creep = self.slip_m_per_s_per_pa
        creeping = bool(creep) and pressure_pa > 0.0
        creep_m = creep * pressure_pa * self.substep_s if creeping else 0.0
        stroke_min, stroke_max = p.stroke_min_m, p.stroke_max_m
        a00, a01, a10, a11, a20, a21, b00, b01, b10, b11, b20, b21 = self._coefficients
        copysign = math.copysign
        i, w, x = self.current_a, self.speed_rad_s, self.piston_m
        for _ in range(count):
            if self.jammed:
                i, w = settled + (i - settled) * decay, 0.0
                continue
            load = pressure_load
            if friction > 0.0 and w == 0.0:
                drive = kt * i - load
                if abs(drive) <= friction:
                    i, w = settled + (i - settled) * decay, 0.0
                    if creeping:
                        x -= creep_m
                    continue
                load += copysign(friction, drive)
            elif friction > 0.0:
                load += copysign(friction, w)
            new_i = a00 * i + a01 * w + b00 * voltage + b01 * load
            new_w = a10 * i + a11 * w + b10 * voltage + b11 * load
            x += a20 * i + a21 * w + b20 * voltage + b21 * load
            if friction > 0.0 and new_w * w < 0.0:
                new_w = 0.0  # friction cannot reverse the motion: it sticks at zero speed
            i, w = new_i, new_w
            if creeping:
                x -= creep_m
            if x >= stroke_max and w > 0.0:
                x, w = stroke_max, 0.0
            elif x <= stroke_min and w < 0.0:
                x, w = stroke_min, 0.0
        self.current_a, self.speed_rad_s, self.piston_m = i, w, x


#: A 3×2 matrix as three rows of plain floats.
_Rows = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


def _exact_discretisation(p: PumpParameters, h: float, screw: float) -> tuple[_Rows, _Rows]:
    """Zero-order-hold discretisation of [current, speed, plunger] with inputs [V, τ_load]."""
    a = np.array(
        [
            [-p.resistance_ohm / p.inductance_h, -p.back_emf_v_s_per_rad / p.inductance_h, 0.0],
            [p.torque_constant_nm_per_a / p.inertia_kg_m2, -p.damping_nm_s_per_rad / p.inertia_kg_m2, 0.0],
            [0.0, screw, 0.0],
        ]
    )
    b = np.array([[1.0 / p.inductance_h, 0.0], [0.0, -1.0 / p.inertia_kg_m2], [0.0, 0.0]])
    block = np.zeros((5, 5))
    block[:3, :3], block[:3, 3:] = a, b
    e = expm(block * h)
    ad, bd = e[:3, :3], e[:3, 3:]
    # The plunger row is a pure increment: its own coefficient is exactly 1 and is dropped.
    return (_pair(ad[0]), _pair(ad[1]), _pair(ad[2])), (_pair(bd[0]), _pair(bd[1]), _pair(bd[2]))


def _pair(row: npt.NDArray[np.float64]) -> tuple[float, float]:
    """A row's first two coefficients as plain floats: the sub-step's scalar arithmetic is faster."""
    return float(row[0]), float(row[1])


def load_aware_duty(
    u: float,
    pressure_pa: float,
    parameters: PumpParameters,
    boost: float = REPORT_BREAKAWAY_DUTY,
    deadband: float = 0.005,
) -> float:
    """The finger rig's friction boost: A.1's boost, less what the pressure already gives.

    Pushing in, the boost overcomes dry friction and the controller handles the load. Pulling
    back, the syringe pressure already turns the screw backwards, so the full 0.53 would make
    the plunger jump; the boost is reduced by the duty the pressure is worth (never below 0).
    A tiny effort (below `deadband`) is no effort: no boost, no chatter around a target.
    """
    return LoadAwareDrive(parameters, boost, deadband)(u, pressure_pa)


class LoadAwareDrive:
    """`load_aware_duty` for one pump, its constants worked out once (a simulated rig calls it
    for both channels every tick)."""

    def __init__(
        self, parameters: PumpParameters, boost: float = REPORT_BREAKAWAY_DUTY, deadband: float = 0.005
    ) -> None:
        self.boost, self.deadband = boost, deadband
        self._load_torque_per_pa = parameters.load_torque_per_pa
        self._stall_torque_per_duty = (
            parameters.torque_constant_nm_per_a * parameters.supply_v / parameters.resistance_ohm
        )

    def __call__(self, u: float, pressure_pa: float) -> float:
        if u != u or abs(u) < self.deadband:
            return 0.0
        boost = self.boost
        if u > 0.0:
            return min(1.0, u + boost)
        assist = max(0.0, pressure_pa) * self._load_torque_per_pa / self._stall_torque_per_duty
        return max(-1.0, u - max(0.0, boost - assist))


def boosted_duty(u: float, boost: float = REPORT_BREAKAWAY_DUTY) -> float:
    """The rig-side friction boost of A.1: add `boost` in the direction of `u`, cap at 1.

    A zero effort stays zero (the firmware would push 0.53 in reverse; we keep the motor
    off instead, see docs/models.md).
    """
    if u == 0.0 or u != u:
        return 0.0
    return math.copysign(min(1.0, abs(u) + boost), u)
