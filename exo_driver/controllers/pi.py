"""The report's PI position controller (section 4.5, appendix A.1)."""

from __future__ import annotations

#: Section 4.5.2: the gains used in both simulation and experiment.
REPORT_KP = 2.35
REPORT_KI = 0.28


class PIController:
    """u = kP e + kI ∫e dt, the integral by the trapezoidal rule, output saturated at ±1.

    With `anti_windup` the integral stops growing while the output is saturated in the
    direction the error pushes (conditional integration); off reproduces the report.
    """

    def __init__(self, kp: float = REPORT_KP, ki: float = REPORT_KI, anti_windup: bool = False) -> None:
        self.kp, self.ki, self.anti_windup = kp, ki, anti_windup
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self._last_error = 0.0

    def step(self, setpoint: float, measurement: float, dt: float) -> float:
        error = setpoint - measurement
        integral = self.integral + 0.5 * (error + self._last_error) * dt
        self._last_error = error
        raw = self.kp * error + self.ki * integral
        u = 0.0 if raw != raw else 1.0 if raw > 1.0 else -1.0 if raw < -1.0 else raw  # saturate(raw), inline
        if not (self.anti_windup and u != raw and raw * error > 0):
            self.integral = integral
        return u
