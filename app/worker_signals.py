"""A command that runs worker processes ends them when a signal ends it.

SIGTERM and SIGHUP go to the command's process alone (Ctrl-C's SIGINT reaches the whole
foreground group, workers included). Their default action ends the command at once, and its
pool workers, left with no one to read from, wait on their pipe under PID 1 forever. While
`workers_end_with_the_command()` is entered, either signal first kills every child process, then
ends the command as the signal would have (exit 143 or 129 to the shell). A worker forked in the
instant the signal came is not yet among the children the handler sees, and no handler runs at
all for SIGKILL: the pool of `command_pool()` has each worker end itself once its command is gone.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import AbstractContextManager, contextmanager, nullcontext

#: The signals that end a command without reaching its workers (where the platform has them).
END_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))

#: How often a worker looks whether its command still runs (an orphan ends within this).
ORPHAN_CHECK_S = 0.2


def command_pool(workers: int) -> AbstractContextManager[ProcessPoolExecutor | None]:
    """A pool of `workers` processes that end when the command does, however it ends; with 1
    worker, no pool (None): the work runs in the command's own process."""
    if workers <= 1:
        return nullcontext()
    return ProcessPoolExecutor(workers, initializer=_end_when_orphaned, initargs=(os.getpid(),))


def _end_when_orphaned(command_pid: int) -> None:
    """In a worker: a thread that ends the process once its parent is no longer the command."""

    def watch() -> None:
        while os.getppid() == command_pid:
            threading.Event().wait(ORPHAN_CHECK_S)
        os._exit(1)  # nothing to save: the command that wanted the result has gone

    threading.Thread(target=watch, name="end-when-orphaned", daemon=True).start()


@contextmanager
def workers_end_with_the_command() -> Iterator[None]:
    def end(number: int, frame: object) -> None:
        for child in multiprocessing.active_children():
            child.kill()  # a worker holds nothing to save, and may be deep in a C call
            child.join()
        signal.signal(number, signal.SIG_DFL)
        os.kill(os.getpid(), number)  # ends the command as the signal would have

    previous = {number: signal.signal(number, end) for number in END_SIGNALS}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
