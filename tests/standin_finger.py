"""A small deterministic finger behind the emulator until the simulated finger plugs in.

Not the report's physics: each piston's speed follows its duty with a first-order lag; the
joints bend in proportion to how far each piston is past its touch point (the proximal FAM
flexes MCP, the distal one PIP and DIP), plus whatever a hand bends them passively; the
syringe pressure grows with the same distance. It is a `Rig`: one `write()` advances one
control period, as the executor's tick does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exo_driver.runtime.rig_interface import RigCommand, RigInfo, RigReading
from protocols.records import Pair, Triple


@dataclass(frozen=True)
class StandInParameters:
    control_period_s: float = 0.01
    #: Piston speed at full duty, and the lag of the speed behind the duty.
    max_speed_m_s: float = 0.010
    lag_s: float = 0.02
    #: Mechanical end stops of the pump (PumpParameters' stroke).
    stroke_m: Pair = (-0.005, 0.045)
    #: Degrees per metre past the touch point: MCP on the proximal piston, PIP and DIP on the distal.
    mcp_deg_per_m: float = 10_000.0
    pip_deg_per_m: float = 11_000.0
    dip_deg_per_m: float = 8_000.0
    #: Syringe gauge pressure per metre past the touch point (30 kPa per mm: the firmware's 300 kPa
    #: limit comes at 10 mm, before the 15 mm end stop).
    pressure_pa_per_m: float = 3e7
    #: The duty of RigCommand(release=True), the firmware's release duty.
    release_duty: float = 0.75


class StandInFinger:
    def __init__(self, parameters: StandInParameters | None = None) -> None:
        self.parameters = parameters or StandInParameters()
        self.piston_m = [0.0, 0.0]
        self._speed_m_s = [0.0, 0.0]
        self._duty: Pair = (0.0, 0.0)
        self._passive_deg: Triple = (0.0, 0.0, 0.0)
        self.time_s = 0.0
        self._fresh = True

    def start(self) -> RigInfo:
        self._fresh = True
        return RigInfo(name="stand-in finger", simulated=True)

    def bend(self, joint_deg: Triple) -> None:
        """A hand bends the finger passively by `joint_deg` (MCP, PIP, DIP) on top of the FAMs."""
        self._passive_deg = joint_deg
        self._fresh = True

    @property
    def joint_deg(self) -> Triple:
        p = self.parameters
        proximal, distal = max(0.0, self.piston_m[0]), max(0.0, self.piston_m[1])
        mcp, pip, dip = self._passive_deg
        return (mcp + p.mcp_deg_per_m * proximal, pip + p.pip_deg_per_m * distal, dip + p.dip_deg_per_m * distal)

    @property
    def pressure_pa(self) -> Pair:
        return tuple(self.parameters.pressure_pa_per_m * max(0.0, x) for x in self.piston_m)  # type: ignore[return-value]

    def read(self) -> RigReading | None:
        if not self._fresh:
            return None
        self._fresh = False
        angles = self.joint_deg
        return RigReading(self.time_s, angles, (self.piston_m[0], self.piston_m[1]), self.pressure_pa, angles)

    def write(self, command: RigCommand) -> None:
        p = self.parameters
        if command.release:
            duty = tuple(-p.release_duty if x > 0.0 else 0.0 for x in self.piston_m)
        else:
            duty = tuple(0.0 if d != d else max(-1.0, min(1.0, d)) for d in command.duty)
        decay = math.exp(-p.control_period_s / p.lag_s)
        low, high = p.stroke_m
        for ch in range(2):
            target = duty[ch] * p.max_speed_m_s
            self._speed_m_s[ch] = target + (self._speed_m_s[ch] - target) * decay
            position = self.piston_m[ch] + self._speed_m_s[ch] * p.control_period_s
            if not low <= position <= high:
                position, self._speed_m_s[ch] = min(high, max(low, position)), 0.0
            self.piston_m[ch] = position
        self.time_s += p.control_period_s
        self._fresh = True

    def stop(self) -> None:
        self._speed_m_s = [0.0, 0.0]

    def close(self) -> None:
        self.stop()
