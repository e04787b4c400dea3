"""A real terminal for whole-program tests: a program on a new pty, read as its screen is drawn."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import select
import struct
import subprocess
import termios
import time
from collections.abc import Callable
from pathlib import Path

#: Only a program that has hung takes this long to draw what is waited for, or to exit.
HANG_S = 60.0


class Window:
    """`command` in a terminal window of `columns` x `rows`, in a session of its own with no
    controlling terminal, so that closing the window sends it no signal, as under `make run`."""

    def __init__(
        self, command: list[str], env: dict[str, str], cwd: Path | None = None, columns: int = 110, rows: int = 36
    ) -> None:
        self.window, terminal = os.openpty()
        fcntl.ioctl(terminal, termios.TIOCSWINSZ, struct.pack("HHHH", rows, columns, 0, 0))
        self.process = subprocess.Popen(
            command,
            stdin=terminal,
            stdout=terminal,
            stderr=terminal,
            cwd=cwd,
            env={**os.environ, "TERM": "xterm-256color", **env},
            start_new_session=True,
        )
        os.close(terminal)
        self.drawn = b""
        self.closed = False

    def read_until(self, text: str) -> None:
        """Read what the program draws until `text` appears (never letting it block on a full pty)."""
        deadline = time.monotonic() + HANG_S
        while text.encode() not in self.drawn:
            assert time.monotonic() < deadline, f"never shown: {text!r}; last drawn: {self.drawn[-400:]!r}"
            assert self.process.poll() is None or select.select([self.window], [], [], 0)[0], (
                f"the program exited ({self.process.returncode}) before showing {text!r}: {self.drawn[-400:]!r}"
            )
            if select.select([self.window], [], [], 0.2)[0]:
                try:
                    self.drawn += os.read(self.window, 65536)
                except OSError:  # the program has gone and its side of the pty with it: all it drew is read
                    assert self.process.poll() is None, (
                        f"the program exited ({self.process.returncode}) before showing {text!r}: {self.drawn[-400:]!r}"
                    )
        self.drawn = self.drawn[self.drawn.index(text.encode()) + len(text) :]  # wait anew for what follows

    def answer_until_exit(self, prompt: re.Pattern[bytes], answer: Callable[[re.Match[bytes]], str]) -> bytes:
        """Read what the program draws until it exits, typing `answer(match)` and Enter at each
        prompt as it appears, as a person does; returns all it drew."""
        deadline = time.monotonic() + HANG_S
        drawn, answered_to = b"", 0
        while True:
            assert time.monotonic() < deadline, f"still running; last drawn: {drawn[-400:]!r}"
            if not select.select([self.window], [], [], 0.1)[0]:
                if self.process.poll() is not None:
                    return drawn
                continue
            try:
                drawn += os.read(self.window, 65536)
            except OSError:  # the program has gone and its side of the pty with it
                return drawn
            for match in prompt.finditer(drawn, answered_to):
                self.type(answer(match).encode() + b"\r")
                answered_to = match.end()

    def type(self, keys: bytes) -> None:
        os.write(self.window, keys)

    def close(self) -> None:
        """Close the window, as when the person closes it."""
        os.close(self.window)
        self.closed = True

    def exit_code(self) -> int:
        """Wait for the program to end, reading what it still draws so it never blocks."""
        deadline = time.monotonic() + HANG_S
        try:
            while not self.closed and self.process.poll() is None and time.monotonic() < deadline:
                if select.select([self.window], [], [], 0.1)[0]:
                    with contextlib.suppress(OSError):
                        os.read(self.window, 65536)
            return self.process.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            if self.process.poll() is None:
                self.process.kill()


def quit_from_the_home_screen(window: Window) -> None:
    """The patient app's home shown, Q quits it with exit code 0; the window closed either way."""
    try:
        window.read_until("Start the next session")
        window.type(b"q")
        assert window.exit_code() == 0
    finally:
        window.close()
