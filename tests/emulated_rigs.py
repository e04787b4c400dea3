"""Helpers for tests against the emulated rig."""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

from exo_driver.emulator.pty_device import EmulatedDevice, PtyEmulator, SensorCharacteristics, device_id_for
from exo_driver.real_rig.calibration import Calibration
from exo_driver.runtime.supervisor import SupervisorConfig
from tests.standin_finger import StandInFinger

EXO = str(Path(sys.executable).with_name("exo-session"))
EMULATOR_SEED = 7
#: Real-time sessions on a shared, loaded build machine: a 50 ms stall of the whole machine is a
#: real hold on a patient's computer, not a finding about the link, the firmware or the finger.
#: The same for readings: they may pause as long as a tick may be late (2 s) before the session
#: calls them stale (the product's 3 ticks are 30 ms).
RELAXED_DEADLINES = replace(SupervisorConfig(), deadline_warn_s=1.0, deadline_hold_s=2.0, stale_ticks=200)


@dataclass
class InProcessEmulator:
    path: str
    finger: StandInFinger
    seed: int


def true_calibration(seed: int = EMULATOR_SEED) -> Calibration:
    """The mapping an ideal calibration of the emulated device `seed` would find."""
    return SensorCharacteristics.seeded(seed).calibration(f"{device_id_for(seed):016x}")


@contextmanager
def served(device: EmulatedDevice) -> Iterator[str]:
    """`device` (a board made to order: blank, or with a damaged record) on a pty, ticking in a
    thread of this process; yields the pty's path."""
    device.start()
    emulator, stop = PtyEmulator(device), threading.Event()
    thread = threading.Thread(target=emulator.serve, args=(stop,), daemon=True)
    thread.start()
    try:
        yield emulator.path
    finally:
        stop.set()
        thread.join(timeout=10)
        emulator.close()
        device.rig.close()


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
    from exo_driver.runtime.realtime import LOOP_PRIORITY, request_realtime

    return in_a_thread(lambda: request_realtime(LOOP_PRIORITY)) is None
