"""The PI, MRAC and hybrid controllers for N trials at once, each trial with its own gains.

Each is the scalar controller's `step` written on arrays: the same arithmetic in the same
order, branches as masks, so a trial's efforts are the scalar controller's to the last bit.
The test bed only feeds them finite setpoints and readings; the hybrid refuses anything else
rather than guess at the scalar controller's motor-off.
"""

from __future__ import annotations

import numpy as np

from exo_driver.controllers import ChannelModel, HybridGains, MRACGains


def saturate(u: np.ndarray, limit: float | np.ndarray = 1.0) -> np.ndarray:
    """Clamp to ±limit; a NaN effort becomes 0 (motor off), as `controllers.base.saturate`."""
    return np.where(np.isnan(u), 0.0, np.minimum(np.maximum(u, -limit), limit))


class BatchPI:
    """`PIController` for N trials: gains and anti-windup per trial."""

    def __init__(self, kp: np.ndarray, ki: np.ndarray, anti_windup: np.ndarray) -> None:
        self.kp, self.ki, self.anti_windup = kp, ki, anti_windup
        self.integral, self._last_error = np.zeros(len(kp)), np.zeros(len(kp))

    def step(self, setpoint: np.ndarray, measurement: np.ndarray, dt: float) -> np.ndarray:
        error = setpoint - measurement
        integral = self.integral + 0.5 * (error + self._last_error) * dt
        self._last_error = error
        raw = self.kp * error + self.ki * integral
        u = saturate(raw)
        frozen = self.anti_windup & (u != raw) & (raw * error > 0)
        self.integral = np.where(frozen, self.integral, integral)
        return u


class BatchMRAC:
    """`MRACController` for N trials, one set of Table 2 gains each."""

    def __init__(self, gains: list[MRACGains]) -> None:
        def column(name: str) -> np.ndarray:
            return np.array([getattr(g, name) for g in gains], dtype=float)

        if np.any(column("a_r") >= 0):
            raise ValueError("the reference model must be stable (a_r < 0)")
        self._gamma_r, self._gamma_x = column("gamma_r"), column("gamma_x")
        self._a_r, self._b_r = column("a_r"), column("b_r")
        self.theta_r, self.theta_x = column("theta_r0"), column("theta_x0")
        n = len(gains)
        self.reference = np.zeros(n)
        self._last_reference_rate, self._last_theta_r_rate, self._last_theta_x_rate = (
            np.zeros(n),
            np.zeros(n),
            np.zeros(n),
        )

    def step(self, setpoint: np.ndarray, measurement: np.ndarray, dt: float) -> np.ndarray:
        reference_rate = self._a_r * self.reference + self._b_r * setpoint
        self.reference = self.reference + 0.5 * (reference_rate + self._last_reference_rate) * dt
        self._last_reference_rate = reference_rate
        error = measurement - self.reference
        theta_x_rate = -self._gamma_x * error * measurement
        theta_r_rate = -self._gamma_r * error * setpoint
        self.theta_x = self.theta_x + 0.5 * (theta_x_rate + self._last_theta_x_rate) * dt
        self.theta_r = self.theta_r + 0.5 * (theta_r_rate + self._last_theta_r_rate) * dt
        self._last_theta_x_rate, self._last_theta_r_rate = theta_x_rate, theta_r_rate
        return saturate(self.theta_x * measurement + self.theta_r * setpoint)


class BatchHybrid:
    """`HybridController` for N trials on one nominal channel, each with its rig's friction boost."""

    def __init__(
        self, boost_duty: np.ndarray, model: ChannelModel | None = None, gains: HybridGains | None = None
    ) -> None:
        model = model or ChannelModel()
        gains = gains or HybridGains()
        if np.any((boost_duty < 0) | (boost_duty >= 1)):
            raise ValueError("boost duty must be in [0, 1)")
        self.gains = gains
        strain, duty_per_rate, holding = model.tables()
        self._table_step = float(strain[1])
        self._max_strain = float(strain[-1])
        self._last_index = len(strain) - 2
        self._tables = [(table, table[1:] - table[:-1]) for table in (duty_per_rate, holding)]
        self._boosted = boost_duty != 0.0
        self._any_boosted = bool(self._boosted.any())
        self._duty_limit = 1.0 - boost_duty
        self._planned_duty = gains.planned_duty * self._duty_limit
        n = len(boost_duty)
        self.reference, self.reference_rate = np.zeros(n), np.zeros(n)
        self.integral, self._last_integrated = np.zeros(n), np.zeros(n)
        self._last_setpoint: np.ndarray | None = None

    def _lookup(self, strain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Duty per unit strain rate and holding duty at `strain`, linearly interpolated."""
        position = np.minimum(np.maximum(strain, 0.0), self._max_strain) / self._table_step
        k = np.minimum(position.astype(np.intp), self._last_index)
        w = position - k
        (rate, rate_step), (hold, hold_step) = self._tables
        return rate[k] + w * rate_step[k], hold[k] + w * hold_step[k]

    def _holding_share(self, planned_rate: np.ndarray) -> np.ndarray:
        g = self.gains
        rest = g.holding_share_at_rest
        forward = np.minimum(rest + (1.0 - rest) * planned_rate / g.holding_fade_rate, 1.0)
        back = np.maximum(rest * (1.0 + planned_rate / g.holding_fade_rate), 0.0)
        return np.where(planned_rate >= 0.0, forward, back)

    def step(self, setpoint: np.ndarray, measurement: np.ndarray, dt: float) -> np.ndarray:
        if not (np.isfinite(setpoint).all() and np.isfinite(measurement).all()):
            raise ValueError("the batch hybrid controller needs finite setpoints and measurements")
        if self._last_setpoint is None:  # bumpless start from wherever the FAM is
            self.reference = np.minimum(np.maximum(measurement, 0.0), self._max_strain)
        error = self.reference - measurement
        self._advance_reference(np.minimum(np.maximum(setpoint, 0.0), self._max_strain), dt)
        g = self.gains
        duty_per_rate, holding = self._lookup(self.reference)
        share = np.where(self._boosted, self._holding_share(self.reference_rate), 1.0) if self._any_boosted else 1.0
        gate = np.maximum(0.0, 1.0 - np.abs(self.reference_rate) / g.integral_gate_rate) * share
        integrated = (error - np.minimum(np.maximum(error, -g.error_deadband), g.error_deadband)) * gate
        integral = self.integral + 0.5 * (integrated + self._last_integrated) * dt
        holding = share * (holding + duty_per_rate * g.ki * integral)
        raw = duty_per_rate * (self.reference_rate + g.kp * error) + holding
        u = saturate(raw, self._duty_limit)
        frozen = (u != raw) & ((raw - u) * error > 0)  # conditional integration (anti-windup)
        self.integral = np.where(frozen, self.integral, integral)
        self._last_integrated = np.where(frozen, self._last_integrated, integrated)
        if self._any_boosted:
            u = np.where(self._boosted & (np.abs(u) < g.boosted_effort_deadband), 0.0, u)
        return u

    def _advance_reference(self, setpoint: np.ndarray, dt: float) -> None:
        duty_per_rate, holding = self._lookup(self.reference)
        rate_up = np.maximum(0.0, (self._planned_duty - holding) / duty_per_rate)
        rate_down = -(self._planned_duty + holding) / duty_per_rate
        last = setpoint if self._last_setpoint is None else self._last_setpoint
        setpoint_rate = np.minimum(np.maximum((setpoint - last) / dt, rate_down), rate_up)
        self._last_setpoint = setpoint
        w = self.gains.reference_bandwidth_rad_s
        accel = w * w * (setpoint - self.reference) + 2.0 * w * (setpoint_rate - self.reference_rate)
        self.reference_rate = np.minimum(np.maximum(self.reference_rate + accel * dt, rate_down), rate_up)
        self.reference = np.minimum(np.maximum(self.reference + self.reference_rate * dt, 0.0), self._max_strain)
