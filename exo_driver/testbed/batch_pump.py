"""N syringe pumps integrated at once as arrays: the batch counterpart of `SyringePump`.

Each pump keeps its own parameters (the trials' spread of friction and damping) and uses the
scalar pump's own exact discretisation, and every update is the scalar `substep`'s
arithmetic in the same order, so each pump's state is the scalar pump's to the last bit. The
branches of dry friction (stuck, breaking away, sliding, a reversal that sticks) and the end
stops become masks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from exo_driver.model.pump import PumpParameters, SyringePump
from exo_driver.testbed.batch_constants import MINUS_ONE, ONE, ZERO


class BatchPump:
    """Current, shaft speed and plunger position of N pumps, advanced one sub-step at a time."""

    def __init__(self, parameters: Sequence[PumpParameters], substep_s: float) -> None:
        if any(p.slip_m_per_s_per_pa for p in parameters):
            raise ValueError("the batch pump has no piston slip: run the scalar SyringePump for it")
        pumps: dict[PumpParameters, SyringePump] = {}
        for p in parameters:
            if p not in pumps:
                pumps[p] = SyringePump(p, substep_s)
        scalar = [pumps[p] for p in parameters]
        ad = np.array([pump._ad for pump in scalar])
        bd = np.array([pump._bd for pump in scalar])
        # Rows current, speed, plunger; one column per pump: all three rows in one operation.
        self._a_current, self._a_speed = ad[:, :, 0].T.copy(), ad[:, :, 1].T.copy()
        self._b_voltage, self._b_load = bd[:, :, 0].T.copy(), bd[:, :, 1].T.copy()
        self._torque_per_pa = np.array([pump._torque_per_pa for pump in scalar])
        self._stuck_decay = np.array([pump._stuck_decay for pump in scalar])

        def column(name: str) -> np.ndarray:
            return np.array([getattr(p, name) for p in parameters], dtype=float)

        self._friction = column("coulomb_friction_nm")
        self._has_friction = self._friction > 0.0
        self._any_friction = bool(self._has_friction.any())
        self._kt = column("torque_constant_nm_per_a")
        self._resistance = column("resistance_ohm")
        self._supply_v = column("supply_v")
        self._stroke_min, self._stroke_max = column("stroke_min_m"), column("stroke_max_m")
        n = len(parameters)
        self.current_a, self.speed_rad_s, self.piston_m = np.zeros(n), np.zeros(n), np.zeros(n)
        self.set_duty(np.zeros(n))

    def set_duty(self, duty: np.ndarray) -> None:
        """Hold PWM `duty` (clamped to [−1, 1], NaN as 0) for the sub-steps that follow.

        The voltage terms are the same in every sub-step of a control period: computed once.
        """
        duty = np.minimum(np.maximum(duty, MINUS_ONE), ONE)  # NaN stays NaN here
        np.copyto(duty, ZERO, where=np.isnan(duty))
        voltage = duty * self._supply_v
        self._voltage_terms = self._b_voltage * voltage
        self._stuck_current = voltage / self._resistance

    def substep(self, pressure_pa: np.ndarray) -> None:
        """Advance every pump one sub-step against its syringe pressure.

        The masks' rare cases (a stuck shaft, an end stop) are counted first and handled only
        when present; `np.copyto` with a mask picks the same elements as `np.where`.
        """
        load = pressure_pa * self._torque_per_pa
        i, w = self.current_a, self.speed_rad_s
        stuck = None
        if self._any_friction:
            load, stuck = self._dry_friction(load, i, w)
        # a_i·i + a_w·w + b_V·V + b_τ·τ, summed in the scalar pump's order.
        rows = self._a_current * i + self._a_speed * w + self._voltage_terms + self._b_load * load
        current, speed = rows[0], rows[1]
        piston = self.piston_m + rows[2]
        if self._any_friction:  # friction cannot reverse the motion: it sticks at zero speed
            np.copyto(speed, ZERO, where=(speed * w < ZERO) & self._has_friction)
        at_top, at_bottom = piston >= self._stroke_max, piston <= self._stroke_min
        if np.count_nonzero(at_top) or np.count_nonzero(at_bottom):  # the end stops
            top, bottom = at_top & (speed > ZERO), at_bottom & (speed < ZERO)
            np.copyto(piston, self._stroke_min, where=bottom)
            np.copyto(piston, self._stroke_max, where=top)
            np.copyto(speed, ZERO, where=top | bottom)
        if stuck is not None:  # a stuck shaft: only the current moves, towards V/R
            np.copyto(current, self._stuck_current + (i - self._stuck_current) * self._stuck_decay, where=stuck)
            np.copyto(speed, ZERO, where=stuck)
            np.copyto(piston, self.piston_m, where=stuck)
        self.current_a, self.speed_rad_s, self.piston_m = current, speed, piston

    def _dry_friction(self, load: np.ndarray, i: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The load with each sliding shaft's friction, and which shafts stay stuck (None: none)."""
        moving = w != ZERO
        drive = self._kt * i - load
        stuck = self._has_friction & ~moving & (np.abs(drive) <= self._friction)
        # Friction opposes the motion, or, at rest, the torque that breaks the shaft away.
        np.copyto(drive, w, where=moving)
        sliding = self._has_friction ^ stuck  # stuck is only ever a shaft with friction
        np.copyto(load, load + np.copysign(self._friction, drive), where=sliding)
        return load, stuck if np.count_nonzero(stuck) else None
