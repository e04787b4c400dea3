"""A two-degree-of-freedom position controller: reference model, model-inverse feed-forward, PI.

The report's PI lags ramps and sines by ≈0.8 s because its integrator has to carry the whole
trajectory; its MRAC tracks better but oscillates (section 4.7). Here the three jobs are split:

1. A reference model turns the setpoint into a trajectory r(t) the pump can follow: critically
   damped, second order, fed the setpoint's own rate (so ramps and sines pass without lag) and
   limited to the strain rate that a planned share of the duty gives on the nominal model.
2. Feed-forward inverts the nominal pump + FAM model (`ChannelModel`): the duty that moves
   the plunger at the speed r'(t) needs, plus the duty that holds the nominal load at r.
3. A PI loop on e = r − x corrects what the model gets wrong (load, gain, friction). Its
   output is a strain rate, turned into duty by the same inverse model, so the loop gain is
   the same over the whole stroke. Its integral is the estimate of the unmodelled load; it
   learns while the plan is slow (in a fast move the error is the feed-forward's gain error,
   which an integral would carry past the target) and outside the sensor's noise band.
4. On a rig that adds a friction boost (the report's 0.53), only the duty 1 − boost is the
   controller's, the holding duty is applied in full to move forward, in part to rest and
   not at all to retreat (see `_holding_share`), and a tiny effort is motor off, not a kick
   of the boost's size on the sign of the sensor noise.

Parts 1 and 2 act on the setpoint only; they cannot change the stability of the loop, which
is that of PI on an integrating plant (docs/models.md gives the margins).
"""

from __future__ import annotations

from dataclasses import dataclass

from exo_driver.controllers.base import saturate
from exo_driver.controllers.channel_model import ChannelModel


@dataclass(frozen=True)
class HybridGains:
    #: Feedback: corrective strain rate per unit of error (1/s): the loop's crossover in rad/s.
    kp: float = 10.0
    #: Feedback: corrective strain rate per unit of integrated error (1/s²).
    ki: float = 25.0
    #: Natural frequency of the critically damped reference model (rad/s).
    reference_bandwidth_rad_s: float = 8.0
    #: Share of the full duty the reference may plan to use; the rest is the feedback's.
    planned_duty: float = 0.7
    #: Errors (strain) within this band are not integrated: about 3σ of the sensor's noise.
    error_deadband: float = 0.001
    #: The integral fades out as the planned rate rises to this (1/s): fast moves are the
    #: feed-forward's, and a gain error there would leave the integral to overshoot.
    integral_gate_rate: float = 0.1
    #: With a friction boost: the planned rate (1/s) over which the holding duty goes from
    #: its share at rest to all (moving forward) or none (retreating).
    holding_fade_rate: float = 0.005
    #: With a friction boost: the share of the holding duty that keeps a resting pump stuck.
    holding_share_at_rest: float = 0.3
    #: With a friction boost, any u ≠ 0 drives at least the boost: smaller |u| gives 0.
    boosted_effort_deadband: float = 0.02

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "reference_bandwidth_rad_s", "holding_fade_rate", "integral_gate_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"hybrid gain {name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.planned_duty < 1:
            raise ValueError(f"planned_duty must be in (0, 1), got {self.planned_duty}")
        for name in ("error_deadband", "boosted_effort_deadband"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.holding_share_at_rest <= 1:
            raise ValueError(f"holding_share_at_rest must be in [0, 1], got {self.holding_share_at_rest}")


class HybridController:
    """u = inverse model(r, r' + kP e + kI ∫e), with r from a rate-limited reference model."""

    def __init__(self, model: ChannelModel | None = None, gains: HybridGains = HybridGains()) -> None:
        self.model = model or ChannelModel()
        self.gains = gains
        strain, duty_per_rate, holding = self.model.tables()
        self._table_step = float(strain[1])
        self._duty_per_rate = [float(v) for v in duty_per_rate]
        self._holding_duty = [float(v) for v in holding]
        self._max_strain = float(strain[-1])
        self._duty_limit = 1.0 - self.model.boost_duty
        self._planned_duty = gains.planned_duty * self._duty_limit
        self.reset()

    def reset(self) -> None:
        self.reference = self.reference_rate = 0.0
        self.integral = 0.0
        self._last_integrated = 0.0
        self._last_setpoint: float | None = None

    def _lookup(self, strain: float) -> tuple[float, float]:
        """Duty per unit strain rate and holding duty at `strain`, linearly interpolated."""
        position = min(max(strain, 0.0), self._max_strain) / self._table_step
        k = min(int(position), len(self._duty_per_rate) - 2)
        w = position - k
        rate, hold = self._duty_per_rate, self._holding_duty
        return rate[k] + w * (rate[k + 1] - rate[k]), hold[k] + w * (hold[k + 1] - hold[k])

    def _holding_share(self, planned_rate: float) -> float:
        """With the rig's friction boost: how much of the holding duty to apply.

        The boost turns any u < 0 into a retreat that the load drives, and parks the pump on
        its friction for 0 < u < holding duty. So the full holding duty is for moving forward,
        a share of it holds the pump in the middle of that band, none of it is for retreating.
        """
        g = self.gains
        rest = g.holding_share_at_rest
        if planned_rate >= 0.0:
            return min(rest + (1.0 - rest) * planned_rate / g.holding_fade_rate, 1.0)
        return max(rest * (1.0 + planned_rate / g.holding_fade_rate), 0.0)

    def step(self, setpoint: float, measurement: float, dt: float) -> float:
        if setpoint != setpoint or measurement != measurement:
            return 0.0  # motor off, never a guess
        if self._last_setpoint is None:  # bumpless start from wherever the FAM is
            self.reference = min(max(measurement, 0.0), self._max_strain)
        error = self.reference - measurement  # against the plan for this instant
        self._advance_reference(min(max(setpoint, 0.0), self._max_strain), dt)
        g = self.gains
        duty_per_rate, holding = self._lookup(self.reference)
        share = self._holding_share(self.reference_rate) if self.model.boost_duty else 1.0
        # Errors inside the sensor's noise band are not integrated (no hunting on a stuck
        # pump); nor, fully, those of fast moves, where a gain error of the feed-forward, not
        # the load, makes them; and the integral learns only as much as it is applied.
        gate = max(0.0, 1.0 - abs(self.reference_rate) / g.integral_gate_rate) * share
        integrated = (error - min(max(error, -g.error_deadband), g.error_deadband)) * gate
        integral = self.integral + 0.5 * (integrated + self._last_integrated) * dt
        # The integral estimates the unmodelled load: it is part of the holding duty.
        holding = share * (holding + duty_per_rate * g.ki * integral)
        raw = duty_per_rate * (self.reference_rate + g.kp * error) + holding
        u = saturate(raw, self._duty_limit)
        if not (u != raw and (raw - u) * error > 0):  # conditional integration (anti-windup)
            self.integral, self._last_integrated = integral, integrated
        if self.model.boost_duty and abs(u) < g.boosted_effort_deadband:
            return 0.0  # motor off, friction holds: not ±0.53 kicks on the sign of the noise
        return u

    def _advance_reference(self, setpoint: float, dt: float) -> None:
        """One step of the critically damped reference model, fed the setpoint's rate.

        Afterwards `reference` is the plan for the end of this tick, when the effort now
        computed has acted, and `reference_rate` the strain rate over the tick.

        Both the setpoint's rate (a step's is a single huge sample) and the model's own rate
        are clamped to what the planned duty gives, so r(t) is a trajectory the pump can follow.
        """
        duty_per_rate, holding = self._lookup(self.reference)
        # A load too heavy to hold within the planned duty stops the plan, never reverses it.
        rate_up = max(0.0, (self._planned_duty - holding) / duty_per_rate)
        rate_down = -(self._planned_duty + holding) / duty_per_rate
        last = setpoint if self._last_setpoint is None else self._last_setpoint
        setpoint_rate = min(max((setpoint - last) / dt, rate_down), rate_up)
        self._last_setpoint = setpoint
        w = self.gains.reference_bandwidth_rad_s
        accel = w * w * (setpoint - self.reference) + 2.0 * w * (setpoint_rate - self.reference_rate)
        self.reference_rate = min(max(self.reference_rate + accel * dt, rate_down), rate_up)
        self.reference = min(max(self.reference + self.reference_rate * dt, 0.0), self._max_strain)
