"""What a person sees of a command's standard error at a terminal: the few VT100 controls a
progress line uses, played onto a screen of lines. A control it does not know fails the test
rather than being guessed at."""

from __future__ import annotations

import io
import re
import sys

_PIECE = re.compile(r"\x1b\[(\?)?(\d*)(?:;\d+)*([A-Za-z])|\r|\n|[^\x1b\r\n]+")


class Terminal(io.StringIO):
    """Standard error at a terminal: says it is one and keeps what is written."""

    def isatty(self) -> bool:
        return True


class ClosedTerminal(Terminal):
    """A terminal whose window was closed after `lasts` writes: every write after fails (EIO)."""

    def __init__(self, lasts: int) -> None:
        super().__init__()
        self.writes_left = lasts

    def write(self, text: str) -> int:
        if self.writes_left <= 0:
            raise OSError(5, "Input/output error")
        self.writes_left -= 1
        return super().write(text)


def at_a_terminal(monkeypatch, stream: Terminal | None = None) -> Terminal:
    """Standard error a terminal for the rest of the test. Call it in the test itself: pytest's
    capture puts its own stream back between a fixture and the test."""
    stream = stream if stream is not None else Terminal()
    monkeypatch.setattr(sys, "stderr", stream)
    monkeypatch.setenv("TERM", "xterm-256color")
    return stream


def screen(drawn: str) -> list[str]:
    """The screen's lines after `drawn`, up to the cursor's line, each without trailing blanks."""
    return _play(drawn)[0]


def lines_seen(drawn: str) -> list[str]:
    """Each text the cursor's line held before the cursor left it or went back to redraw it:
    what a person saw of a progress line, one redraw after another."""
    return _play(drawn)[1]


def _play(drawn: str) -> tuple[list[str], list[str]]:
    lines, row, column, seen = [""], 0, 0, []
    for piece in _PIECE.finditer(drawn):
        text = piece.group()
        if text in ("\r", "\n") and lines[row].strip():
            seen.append(lines[row].rstrip())
        if text == "\r":
            column = 0
        elif text == "\n":
            row, column = row + 1, 0
            lines += [""] * (row + 1 - len(lines))
        elif text.startswith("\x1b"):
            row, column = _control(lines, row, column, *piece.groups())
        else:
            line = lines[row].ljust(column)
            lines[row] = line[:column] + text + line[column + len(text) :]
            column += len(text)
    return [line.rstrip() for line in lines[: row + 1]], seen


def _control(
    lines: list[str], row: int, column: int, private: str | None, number: str, command: str
) -> tuple[int, int]:
    if private or command == "m":  # the cursor hidden or shown; colours
        return row, column
    if command == "A":
        return max(0, row - int(number or 1)), column
    if command == "K" and number in ("", "0", "2"):  # erase to the line's end, or all of it
        lines[row] = "" if number == "2" else lines[row][:column]
        return row, column
    raise AssertionError(f"a control the test's screen does not know: ESC[{number}{command}")
