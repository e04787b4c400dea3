"""A command that runs worker processes ends them when a signal ends it.

SIGTERM and SIGHUP go to the command's process alone (Ctrl-C's SIGINT reaches the whole
foreground group, workers included). Their default action ends the command at once, and its
pool workers, left with no one to read from, wait on their pipe under PID 1 forever. While
`workers_end_with_the_command()` is entered, either signal first kills every child process, then
ends the command as the signal would have (exit 143 or 129 to the shell).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager

#: The signals that end a command without reaching its workers (where the platform has them).
END_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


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
