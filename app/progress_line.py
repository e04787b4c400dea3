"""A command's one-line progress on standard error, redrawn in place and cleared at the end.

Only at a terminal: a pipe, a log file or a test capturing the output gets none of it.
"""

from __future__ import annotations

import sys


class ProgressLine:
    def __init__(self, shown: bool = True) -> None:
        self.shown = shown and sys.stderr.isatty()

    def show(self, text: str) -> None:
        self._write(f"\r{text}")

    def clear(self) -> None:
        """Leave the line empty for what the command prints next."""
        self._write("\r\033[K")

    def _write(self, text: str) -> None:
        if not self.shown:
            return
        try:
            sys.stderr.write(text)
            sys.stderr.flush()
        except OSError:  # the terminal has gone (closed window): the command goes on without its progress
            self.shown = False
