"""The report's model reference adaptive controller (section 4.6, eqns 19–25).

The plant is taken as ẋ = a x + b u with a, b unknown and b > 0; the reference model is
ẋr = ar xr + br r with r the desired strain. The gains adapt by θ̇x = −γx e x,
θ̇r = −γr e r with e = x − xr, and u = θx x + θr r. Integrals are trapezoidal, as in the
firmware; the output saturates at ±1 like the PWM it drives.
"""

from __future__ import annotations

from dataclasses import dataclass

from exo_driver.controllers.base import saturate


@dataclass(frozen=True)
class MRACGains:
    """Table 2, in the paper's sign convention (u = θx x + θr r)."""

    gamma_r: float = 1000.0
    gamma_x: float = 900.0
    theta_r0: float = 2.0
    theta_x0: float = -2.0
    a_r: float = -0.5
    b_r: float = 0.5


#: Table 2's simulation column.
MRAC_SIMULATION_GAINS = MRACGains()
#: Table 2's experimental column: θr(0) = −7, θx(0) = 7 in the firmware, which negates u.
MRAC_EXPERIMENT_GAINS = MRACGains(theta_r0=7.0, theta_x0=-7.0)


class MRACController:
    def __init__(self, gains: MRACGains = MRAC_SIMULATION_GAINS) -> None:
        if not gains.a_r < 0:
            raise ValueError(f"the reference model must be stable (a_r < 0), got {gains.a_r}")
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        g = self.gains
        self.reference = 0.0
        self.theta_r, self.theta_x = g.theta_r0, g.theta_x0
        self._last_reference_rate = 0.0
        self._last_theta_r_rate = self._last_theta_x_rate = 0.0

    def step(self, setpoint: float, measurement: float, dt: float) -> float:
        g = self.gains
        reference_rate = g.a_r * self.reference + g.b_r * setpoint
        self.reference += 0.5 * (reference_rate + self._last_reference_rate) * dt
        self._last_reference_rate = reference_rate
        error = measurement - self.reference
        theta_x_rate = -g.gamma_x * error * measurement
        theta_r_rate = -g.gamma_r * error * setpoint
        self.theta_x += 0.5 * (theta_x_rate + self._last_theta_x_rate) * dt
        self.theta_r += 0.5 * (theta_r_rate + self._last_theta_r_rate) * dt
        self._last_theta_x_rate, self._last_theta_r_rate = theta_x_rate, theta_r_rate
        return saturate(self.theta_x * measurement + self.theta_r * setpoint)
