"""Settings that keep other threads and programs from delaying the control loop's thread.

The loop shares the GIL with the UI, the recorder and a serial rig's reader thread. Two
things decide how long it can be kept waiting when it wakes: how often the interpreter hands
the GIL over, and how long a full garbage collection holds it. Both are process-wide, so the
program that runs a session (the apps, `exo-session run`) sets them, not the driver. The
program also knows which clock the loop runs on, so it asks real-time priority for the loop's
thread when the loop runs on wall time (a real rig, or `run --rig sim` in real time).
"""

from __future__ import annotations

import gc
import sys
from contextlib import AbstractContextManager, nullcontext

from exo_driver.runtime.clock import Clock, MonotonicClock
from exo_driver.runtime.realtime import LOOP_PRIORITY, realtime

SWITCH_INTERVAL_S = 0.0005  # the default 5 ms equals the deadline warning itself


def tune_for_the_control_loop() -> None:
    """Hand the GIL over every 0.5 ms and freeze what is alive now (see `freeze_garbage`)."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    freeze_garbage()


def freeze_garbage() -> None:
    """Move every object alive now out of the garbage collector's reach (`gc.freeze`).

    A full collection walks every tracked object while holding the GIL: with the app, the
    record and a session's plan in memory that took 60–90 ms, long enough to stop the motors
    for a deadline overrun. What exists at start-up and when a session is built lives as long
    as the app or the session, so it need not be walked again. Call it after start-up and
    again when a session has been built, before its loop starts.
    """
    gc.collect()
    gc.freeze()


def loop_priority(clock: Clock) -> AbstractContextManager[str | None]:
    """Real-time priority for the loop's thread while it runs on wall time; on a synthetic or scaled
    clock nothing changes (such a loop may compute flat out). Yields why not, or None when granted."""
    return realtime(LOOP_PRIORITY) if isinstance(clock, MonotonicClock) else nullcontext(None)
