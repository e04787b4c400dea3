"""Argument types for the command line: each rejects bad input with a message naming the range."""

from __future__ import annotations

import argparse
import difflib
import math
import os
import stat
import sys
from datetime import date, datetime, time
from pathlib import Path

from app.printable import printable


class UsageError(Exception):
    """Bad input or usage: shown as one line, exit code 2, nothing done."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one actionable line instead of usage + error, and which
    never takes an abbreviation (`--pat` for `--patient` once ran a session unrecorded)."""

    def __init__(self, *args, allow_abbrev: bool = False, **kwargs) -> None:
        super().__init__(*args, allow_abbrev=allow_abbrev, **kwargs)
        self._given: list[str] = []

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)  # for the messages of _unknown_command
        return super().parse_known_args(args, namespace)

    def _check_value(self, action: argparse.Action, value) -> None:
        if isinstance(action, argparse._SubParsersAction) and value not in action.choices:
            raise argparse.ArgumentError(None, self._unknown_command(value, list(action.choices)))
        super()._check_value(action, value)

    def _unknown_command(self, value: str, commands: list[str]) -> str:
        """Why `value` stands where a command should: most often the value of a mistyped option."""
        before = self._given[self._given.index(value) - 1] if value in self._given[1:] else ""
        if before.startswith("-") and before.split("=")[0] not in self._option_string_actions:
            meant = [option for option in self._option_string_actions if option.startswith(before)]
            return f"unrecognized option {before}" + (f" (did you mean {' or '.join(meant)}?)" if meant else "")
        meant = difflib.get_close_matches(value, commands, n=1)
        return (
            f"unknown command {value!r}"
            + (f" (did you mean {meant[0]}?)" if meant else "")
            + f"; the commands: {', '.join(commands)}"
        )

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def whole_number(low: int, high: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number from {low} to {high}, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be from {low} to {high}, got {value}")
        return value

    return parse


def finite_number(low: float, high: float, unit: str = ""):
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a number from {low:g} to {high:g}{suffix}, got {text!r}"
            ) from None
        if not math.isfinite(value) or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be a finite number from {low:g} to {high:g}{suffix}, got {text}")
        return value

    return parse


#: The days a command takes: any a patient's record can hold (a birth date, a schedule, a period
#: of sessions), far enough from the calendar's ends that a time zone or de-identification's
#: shift of up to ten years never moves one off it.
EARLIEST_DAY, LATEST_DAY = date(1900, 1, 1), date(2199, 12, 31)
_DAYS = f"from {EARLIEST_DAY.isoformat()} to {LATEST_DAY.isoformat()}"


def calendar_date(text: str) -> date:
    """A YYYY-MM-DD date from EARLIEST_DAY to LATEST_DAY (argparse type)."""
    try:
        day = date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a date as YYYY-MM-DD {_DAYS}, got {text!r}") from None
    return _on_the_calendar(day, day)


def local_time(text: str) -> datetime:
    """YYYY-MM-DD or YYYY-MM-DDTHH:MM from EARLIEST_DAY to LATEST_DAY, naive: the caller puts it in its time zone."""
    try:
        value = datetime.fromisoformat(text) if "T" in text else datetime.combine(date.fromisoformat(text), time())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YYYY-MM-DD or YYYY-MM-DDTHH:MM {_DAYS}, got {text!r}") from None
    if value.tzinfo is not None:
        raise argparse.ArgumentTypeError(
            f"{text!r} has a UTC offset; give the local time as YYYY-MM-DDTHH:MM (--timezone names its zone)"
        )
    return _on_the_calendar(value.date(), value)


def _on_the_calendar(day: date, value):
    if not EARLIEST_DAY <= day <= LATEST_DAY:
        raise argparse.ArgumentTypeError(f"{day.isoformat()} is out of range; allowed: a day {_DAYS}")
    return value


def port_url(text: str) -> str:
    """A serial device or pyserial URL: a line break or control character can be in neither, and
    neither is empty (`--rig ""` reached the serial port's "could not open port ''")."""
    if not text.strip() or printable(text) != text:
        raise argparse.ArgumentTypeError(f"expected a device such as /dev/ttyACM0 or a pyserial URL, got {text!r}")
    return text


def rig_url(text: str) -> str:
    """`run --rig`: sim (the simulated finger), or a serial device or pyserial URL (port_url)."""
    try:
        return port_url(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected sim (the simulated finger), a device such as /dev/ttyACM0 or a pyserial URL, got {text!r}"
        ) from None


def input_file(text: str) -> Path:
    """A regular file to read: never a FIFO (it would wait for a writer), a device or a folder."""
    if not text:
        raise argparse.ArgumentTypeError("the file name is empty: give the file to read")
    path = Path(text)
    try:
        mode = path.stat().st_mode
    except OSError as error:
        raise argparse.ArgumentTypeError(f"{text}: {error.strerror or error}") from None
    if not stat.S_ISREG(mode):
        raise argparse.ArgumentTypeError(f"{text}: not a regular file (a folder, device, FIFO or socket)")
    return path


def output_file(text: str) -> Path:
    """A file we can create: its folder exists and is writable, and it is not a folder. What else
    an output may not be (the record, a database) the command checks (app/output.py). An empty
    name is not the current folder (Path("") is "."): it is refused as empty."""
    if not text:
        raise argparse.ArgumentTypeError("the file name is empty: give the file to write")
    path = Path(text)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder, expected a file name")
        if not folder.is_dir():
            raise argparse.ArgumentTypeError(f"folder {folder} does not exist")
        if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
            why = "read-only file system" if os.statvfs(folder).f_flag & os.ST_RDONLY else "permission denied"
            raise argparse.ArgumentTypeError(f"cannot write {text}: {why}")
    except OSError as error:  # a name longer than the file system takes (is_dir() lets that through)
        raise argparse.ArgumentTypeError(f"cannot write {text}: {error.strerror or error}") from None
    return path


def output_folder(text: str) -> Path:
    """A folder we may create or write into (an empty name is refused, not taken as ".")."""
    if not text:
        raise argparse.ArgumentTypeError("the folder name is empty: give the folder to write into")
    path = Path(text)
    existing = path
    try:
        while not existing.exists():
            existing = existing.parent if existing != existing.parent else Path(".")
        if not existing.is_dir():
            raise argparse.ArgumentTypeError(f"{existing} is a file, expected a folder")
    except OSError as error:  # a name longer than the file system takes
        raise argparse.ArgumentTypeError(f"cannot write into {text}: {error.strerror or error}") from None
    if not os.access(existing, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write into {existing}: permission denied")
    return path
