"""Notices when an app's terminal goes away, so that a session never runs on unseen.

Closing the terminal window or losing an SSH connection normally sends SIGHUP, whose default
kills the program mid-session: the firmware's watchdog stops the motors, but the plungers stay
pressed and the record is left open. Started through `make run` or another wrapper that does
not pass the hang-up on, the program gets no signal at all: its terminal answers every call
with EIO, Textual's screen blocks writing to it, and the session would run on to its end with
nobody to see it or press STOP (and the program would spin on its dead input forever). Either
way the watch calls `on_lost` once, from a thread of its own, since the main thread may be stuck.
No textual here.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
import threading
from collections.abc import Callable

try:
    import termios
except ImportError:  # Windows: no terminal to watch this way
    termios = None

#: How often the terminal is looked at: a session is stopped within this of its screen's loss.
POLL_S = 0.1


def terminal_gone(fd: int) -> bool:
    """True once the terminal on `fd` has been hung up: every call on it then fails with EIO."""
    try:
        termios.tcgetattr(fd)
    except termios.error as error:
        return error.args[0] == errno.EIO
    return False


class TerminalWatch:
    """Calls `on_lost(why)` when the terminal on `fd` hangs up or SIGHUP arrives. By default `fd` is
    the one Textual draws the screen on (standard error)."""

    def __init__(self, on_lost: Callable[[str], None], fd: int | None = None, poll_s: float = POLL_S) -> None:
        self.on_lost = on_lost
        self.fd = fd if fd is not None else (sys.__stderr__.fileno() if sys.__stderr__ is not None else -1)
        self.poll_s = poll_s
        self._hung_up = threading.Event()

    def start(self) -> bool:
        """Start watching; False (and nothing started) when `fd` is not a terminal (a headless test)."""
        if termios is None or self.fd < 0 or not os.isatty(self.fd):
            return False
        if threading.current_thread() is threading.main_thread():  # Python takes signals there only
            signal.signal(signal.SIGHUP, lambda *_: self._hung_up.set())
        threading.Thread(target=self._watch, name="terminal watch", daemon=True).start()
        return True

    def _watch(self) -> None:
        while not self._hung_up.wait(self.poll_s):
            if terminal_gone(self.fd):
                self.on_lost("the terminal was closed")
                return
        self.on_lost("the terminal hung up (SIGHUP)")
