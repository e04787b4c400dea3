"""Helpers for tests against the emulated rig."""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

from exo_driver.calibration import Calibration, LinearMap
from exo_driver.emulator import SensorCharacteristics, device_id_for
from exo_driver.serial_link import LINK_TIMEOUT_S as PRODUCT_LINK_TIMEOUT_S
from exo_driver.standin_finger import StandInFinger
from exo_driver.supervisor import SupervisorConfig

EXO = str(Path(sys.executable).with_name("exo-session"))
EMULATOR_SEED = 7
#: Real-time sessions on a shared, loaded build machine: a 50 ms stall of the whole machine is a
#: real hold on a patient's computer, not a finding about the link, the firmware or the finger.
RELAXED_DEADLINES = replace(SupervisorConfig(), deadline_warn_s=1.0, deadline_hold_s=2.0)


@dataclass
class InProcessEmulator:
    path: str
    finger: StandInFinger
    seed: int


def true_calibration(seed: int = EMULATOR_SEED) -> Calibration:
    """The mapping an ideal calibration of the emulated device `seed` would find."""
    s = SensorCharacteristics.seeded(seed)
    return Calibration(
        f"{device_id_for(seed):016x}",
        tuple(LinearMap(s.flex_counts_straight[j], 1 / s.flex_counts_per_deg[j]) for j in range(3)),
        tuple(LinearMap(s.plunger_counts_at_touch[ch], 1 / s.plunger_counts_per_m[ch]) for ch in range(2)),
        tuple(LinearMap(s.pressure_counts_at_zero[ch], 1 / s.pressure_counts_per_pa[ch]) for ch in range(2)),
    )


def in_a_thread(function):
    """`function()` run on a new thread, so what it does to its thread's scheduling ends with it."""
    import threading

    result = []
    thread = threading.Thread(target=lambda: result.append(function()))
    thread.start()
    thread.join()
    return result[0]


def realtime_allowed() -> bool:
    """Whether this process may run a thread at the loop's real-time priority (asked in a throwaway thread)."""
    from exo_driver.realtime import LOOP_PRIORITY, request_realtime

    return in_a_thread(lambda: request_realtime(LOOP_PRIORITY)) is None
