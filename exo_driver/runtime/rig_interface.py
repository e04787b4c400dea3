"""The interface every rig offers the executor: the simulated finger and the serial rig alike.

The executor calls `read()` then `write()` once per 10 ms tick. A rig never decides about
safety (the supervisor does) but must honour `RigCommand.release` and `stop()` at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from protocols.records import Pair, Triple


@dataclass(frozen=True, slots=True)
class RigReading:
    """The sensors at one instant, calibrated to SI units and degrees."""

    t_s: float  # the rig's own timestamp (device clock or simulation time), seconds
    joint_deg: Triple  # flex-sensor angles MCP, PIP, DIP; NaN where a sensor gave nothing
    piston_m: Pair  # plunger position per channel, from the first-deflection point
    pressure_pa: Pair  # syringe gauge pressure per channel
    true_joint_deg: Triple | None = None  # simulation only, for judging safety by the truth


@dataclass(frozen=True, slots=True)
class RigCommand:
    """What the motors should do until the next command."""

    duty: Pair = (0.0, 0.0)  # PWM duty per channel in [−1, 1]; the sign is the direction
    release: bool = False  # retract both pistons to the unpressured position at limited speed


#: A plunger within this distance of its first-deflection point leaves the FAM unpressured.
RELEASED_PISTON_M = 1e-4

MOTORS_OFF = RigCommand()
RELEASE = RigCommand(release=True)


@dataclass(frozen=True, slots=True)
class RigInfo:
    name: str  # "sim" or the serial port
    firmware_version: str | None = None
    simulated: bool = False


class Rig(Protocol):
    def start(self) -> RigInfo:
        """Connect (handshake on a serial rig) and return what was found."""

    def read(self) -> RigReading | None:
        """The newest reading, or None when nothing new arrived since the last call."""

    def write(self, command: RigCommand) -> None:
        """Send the command for the coming tick."""

    def stop(self) -> None:
        """Motors off now; safe to call at any time, twice, or after a lost link."""

    def close(self) -> None:
        """Stop and let go of the device."""
