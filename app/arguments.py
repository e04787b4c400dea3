"""Argument types for the command line: each rejects bad input with a message naming the range."""

from __future__ import annotations

import argparse
import difflib
import math
import os
import sys
from datetime import date, datetime, time
from pathlib import Path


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
        return (f"unknown command {value!r}" + (f" (did you mean {meant[0]}?)" if meant else "")
                + f"; the commands: {', '.join(commands)}")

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
            raise argparse.ArgumentTypeError(f"expected a number from {low:g} to {high:g}{suffix}, got {text!r}") from None
        if not math.isfinite(value) or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be a finite number from {low:g} to {high:g}{suffix}, got {text}")
        return value

    return parse


def local_time(text: str) -> datetime:
    """YYYY-MM-DD or YYYY-MM-DDTHH:MM, naive: the caller puts it in its time zone."""
    try:
        return datetime.fromisoformat(text) if "T" in text else datetime.combine(date.fromisoformat(text), time())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YYYY-MM-DD or YYYY-MM-DDTHH:MM, got {text!r}") from None


def output_file(text: str) -> Path:
    """A file we can create: its folder exists and is writable, and it is not a folder."""
    path = Path(text)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, expected a file name")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"folder {folder} does not exist")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise argparse.ArgumentTypeError(f"cannot write {text}: permission denied")
    return path


def output_folder(text: str) -> Path:
    """A folder we may create or write into."""
    path = Path(text)
    existing = path
    while not existing.exists():
        existing = existing.parent if existing != existing.parent else Path(".")
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"{existing} is a file, expected a folder")
    if not os.access(existing, os.W_OK):
        raise argparse.ArgumentTypeError(f"cannot write into {existing}: permission denied")
    return path
