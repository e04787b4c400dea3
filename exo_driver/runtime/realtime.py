"""Real-time scheduling for the threads a session on a real rig depends on.

At normal priority the control loop and the rig's reader share the CPUs with everything else
on the computer: a busy neighbour can keep a woken loop waiting past its 5 ms deadline warning.
Under SCHED_FIFO they run the moment they wake. Linux grants it to root, to CAP_SYS_NICE, or up
to the RLIMIT_RTPRIO a user is given (limits.conf `rtprio 20`, docs/safety.md). Where it is refused the
threads stay at normal priority and the supervisor's deadline checks still stop the motors on
an overrun; the refusal is reported so a person can grant it.

Only threads that sleep most of each period ask for it (the loop, the reader, the emulator's
device thread): a real-time thread that computes flat out would starve the rest. The policy is
not inherited by processes or threads started from such a thread (SCHED_RESET_ON_FORK).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

#: The control loop and the rig's reader: within what rtkit and common rtprio limits grant.
LOOP_PRIORITY = 20
#: The emulator's device thread stands in for the microcontroller: below the host's loop.
EMULATOR_PRIORITY = 10


def request_realtime(priority: int) -> str | None:
    """Move the calling thread to SCHED_FIFO at `priority`; None if granted, else one line saying why not."""
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        return (
            f"real-time priority {priority} was refused (this user's rtprio limit is {soft}): "
            f"the control loop runs at normal priority; see docs/safety.md to grant it"
        )
    except OSError as error:
        return f"real-time priority {priority} is not available ({error.strerror}): the control loop runs at normal priority"
    return None


@contextmanager
def realtime(priority: int) -> Iterator[str | None]:
    """Run the block with the calling thread at SCHED_FIFO `priority`, then put it back as it was.

    Yields None when granted, else the one line `request_realtime` gives.
    """
    before = (os.sched_getscheduler(0), os.sched_getparam(0)) if hasattr(os, "sched_getscheduler") else None
    refused = request_realtime(priority)
    try:
        yield refused
    finally:
        if refused is None and before is not None:
            os.sched_setscheduler(0, *before)


def is_realtime() -> bool:
    """True when the calling thread runs under SCHED_FIFO."""
    return hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
