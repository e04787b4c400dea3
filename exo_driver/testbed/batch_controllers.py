"""The PI, MRAC and hybrid controllers for N trials at once, each trial with its own gains.

Each is the scalar controller's `step` written on arrays: the same arithmetic in the same
order, branches as masks, so a trial's efforts are the scalar controller's to the last bit.
The test bed only feeds them finite setpoints and readings; the hybrid refuses anything else
rather than guess at the scalar controller's motor-off.
"""

from __future__ import annotations

import numpy as np

from exo_driver.controllers import ChannelModel, HybridGains, MRACGains
from exo_driver.testbed.batch_constants import HALF, MINUS_ONE, ONE, ZERO


def saturate(u: np.ndarray, low: np.ndarray = MINUS_ONE, high: np.ndarray = ONE) -> np.ndarray:
    """Clamp to [low, high] (±limit); a NaN effort becomes 0 (motor off), as `controllers.base.saturate`."""
    clamped = np.minimum(np.maximum(u, low), high)  # NaN stays NaN here
    np.copyto(clamped, ZERO, where=np.isnan(u))
    return clamped


class BatchPI:
    """`PIController` for N trials: gains and anti-windup per trial."""

    def __init__(self, kp: np.ndarray, ki: np.ndarray, anti_windup: np.ndarray) -> None:
        self.kp, self.ki, self.anti_windup = kp, ki, anti_windup
        self._any_anti_windup = bool(anti_windup.any())
        self.integral, self._last_error = np.zeros(len(kp)), np.zeros(len(kp))

    def step(self, setpoint: np.ndarray, measurement: np.ndarray, dt: float) -> np.ndarray:
        error = setpoint - measurement
        integral = self.integral + HALF * (error + self._last_error) * np.array(dt)
        self._last_error = error
        raw = self.kp * error + self.ki * integral
        u = saturate(raw)
        if self._any_anti_windup:
            np.copyto(integral, self.integral, where=self.anti_windup & (u != raw) & (raw * error > ZERO))
        self.integral = integral
        return u


class BatchMRAC:
    """`MRACController` for N trials, one set of Table 2 gains each."""

    def __init__(self, gains: list[MRACGains]) -> None:
        def column(name: str) -> np.ndarray:
            return np.array([getattr(g, name) for g in gains], dtype=float)

        if np.any(column("a_r") >= 0):
            raise ValueError("the reference model must be stable (a_r < 0)")
        # −γ·e·x as (−γ)·e·x: negation is exact.
        self._minus_gamma_r, self._minus_gamma_x = -column("gamma_r"), -column("gamma_x")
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
        period = np.array(dt)
        reference_rate = self._a_r * self.reference + self._b_r * setpoint
        self.reference = self.reference + HALF * (reference_rate + self._last_reference_rate) * period
        self._last_reference_rate = reference_rate
        error = measurement - self.reference
        theta_x_rate = self._minus_gamma_x * error * measurement
        theta_r_rate = self._minus_gamma_r * error * setpoint
        self.theta_x = self.theta_x + HALF * (theta_x_rate + self._last_theta_x_rate) * period
        self.theta_r = self.theta_r + HALF * (theta_r_rate + self._last_theta_r_rate) * period
        self._last_theta_x_rate, self._last_theta_r_rate = theta_x_rate, theta_r_rate
        return saturate(self.theta_x * measurement + self.theta_r * setpoint)


def _all_finite(values: np.ndarray) -> bool:
    return bool(np.count_nonzero(np.isfinite(values)) == len(values))


class _HybridConstants:
    """The hybrid gains as 0-d arrays (see batch_constants), with the products the scalar step
    forms of them first (w·w, 2·w, 1 − share at rest, −deadband)."""

    def __init__(self, g: HybridGains) -> None:
        w = g.reference_bandwidth_rad_s
        self.bandwidth_squared, self.twice_bandwidth = np.array(w * w), np.array(2.0 * w)
        self.kp, self.ki = np.array(g.kp), np.array(g.ki)
        self.gate_rate = np.array(g.integral_gate_rate)
        self.deadband, self.minus_deadband = np.array(g.error_deadband), np.array(-g.error_deadband)
        self.effort_deadband = np.array(g.boosted_effort_deadband)
        self.rest, self.unheld_at_rest = np.array(g.holding_share_at_rest), np.array(1.0 - g.holding_share_at_rest)
        self.fade_rate = np.array(g.holding_fade_rate)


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
        self._table_step = np.array(float(strain[1]))
        self._max_strain = np.array(float(strain[-1]))
        self._last_index = np.array(len(strain) - 2, dtype=np.intp)
        self._tables = [(table, table[1:] - table[:-1]) for table in (duty_per_rate, holding)]
        self._boosted = boost_duty != 0.0
        self._any_boosted = bool(self._boosted.any())
        self._duty_limit = 1.0 - boost_duty
        self._minus_duty_limit = -self._duty_limit
        self._planned_duty = gains.planned_duty * self._duty_limit
        self._constants = _HybridConstants(gains)
        n = len(boost_duty)
        self.reference, self.reference_rate = np.zeros(n), np.zeros(n)
        self.integral, self._last_integrated = np.zeros(n), np.zeros(n)
        self._last_setpoint: np.ndarray | None = None

    def _lookup(self, strain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Duty per unit strain rate and holding duty at `strain`, linearly interpolated."""
        position = np.minimum(np.maximum(strain, ZERO), self._max_strain) / self._table_step
        k = np.minimum(position.astype(np.intp), self._last_index)
        w = position - k.astype(np.float64)  # as numpy would convert k for the subtraction, only sooner
        (rate, rate_step), (hold, hold_step) = self._tables
        return rate[k] + w * rate_step[k], hold[k] + w * hold_step[k]

    def _holding_share(self, planned_rate: np.ndarray) -> np.ndarray:
        c = self._constants
        forward = np.minimum(c.rest + c.unheld_at_rest * planned_rate / c.fade_rate, ONE)
        share = np.maximum(c.rest * (ONE + planned_rate / c.fade_rate), ZERO)  # going back
        np.copyto(share, forward, where=planned_rate >= ZERO)
        return share

    def step(self, setpoint: np.ndarray, measurement: np.ndarray, dt: float) -> np.ndarray:
        if not (_all_finite(setpoint) and _all_finite(measurement)):
            raise ValueError("the batch hybrid controller needs finite setpoints and measurements")
        period = np.array(dt)
        if self._last_setpoint is None:  # bumpless start from wherever the FAM is
            self.reference = np.minimum(np.maximum(measurement, ZERO), self._max_strain)
        error = self.reference - measurement
        self._advance_reference(np.minimum(np.maximum(setpoint, ZERO), self._max_strain), period)
        c = self._constants
        duty_per_rate, holding = self._lookup(self.reference)
        # An unboosted trial's holding share is 1: with none boosted, the products by it are left out
        # (× 1 changes no number).
        share = self._holding_shares() if self._any_boosted else None
        gate = np.maximum(ZERO, ONE - np.abs(self.reference_rate) / c.gate_rate)
        if share is not None:
            gate = gate * share
        integrated = (error - np.minimum(np.maximum(error, c.minus_deadband), c.deadband)) * gate
        integral = self.integral + HALF * (integrated + self._last_integrated) * period
        holding = holding + duty_per_rate * c.ki * integral
        if share is not None:
            holding = share * holding
        raw = duty_per_rate * (self.reference_rate + c.kp * error) + holding
        u = saturate(raw, self._minus_duty_limit, self._duty_limit)
        saturated = u != raw
        if np.count_nonzero(saturated):  # conditional integration (anti-windup)
            frozen = saturated & ((raw - u) * error > ZERO)
            np.copyto(integral, self.integral, where=frozen)
            np.copyto(integrated, self._last_integrated, where=frozen)
        self.integral, self._last_integrated = integral, integrated
        if share is not None:
            np.copyto(u, ZERO, where=self._boosted & (np.abs(u) < c.effort_deadband))
        return u

    def _holding_shares(self) -> np.ndarray:
        share = self._holding_share(self.reference_rate)
        np.copyto(share, ONE, where=~self._boosted)
        return share

    def _advance_reference(self, setpoint: np.ndarray, dt: np.ndarray) -> None:
        duty_per_rate, holding = self._lookup(self.reference)
        rate_up = np.maximum(ZERO, (self._planned_duty - holding) / duty_per_rate)
        rate_down = -(self._planned_duty + holding) / duty_per_rate
        last = setpoint if self._last_setpoint is None else self._last_setpoint
        setpoint_rate = np.minimum(np.maximum((setpoint - last) / dt, rate_down), rate_up)
        self._last_setpoint = setpoint
        c = self._constants
        accel = c.bandwidth_squared * (setpoint - self.reference) + c.twice_bandwidth * (
            setpoint_rate - self.reference_rate
        )
        self.reference_rate = np.minimum(np.maximum(self.reference_rate + accel * dt, rate_down), rate_up)
        self.reference = np.minimum(np.maximum(self.reference + self.reference_rate * dt, ZERO), self._max_strain)
