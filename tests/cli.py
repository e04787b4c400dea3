"""`exo-session ARGS` run in this process through `app.cli.main`, as the installed script runs it.

A new process pays Python's start and the imports again (about a second here); the command
tests run the command in the test's own process instead and keep a real `exo-session` process
only where the process is the point (the entry point itself, a pty, signals, two programs at
once). In this process a command sees what the test set: the environment (set it with
monkeypatch; tests/conftest.py clears EXO_SESSION_DB and gives every test its own data folder),
the working folder (monkeypatch.chdir) and standard input (`stdin`).
"""

from __future__ import annotations

import io
import os
import sys
from typing import NamedTuple

from app.cli import main


class Ran(NamedTuple):
    """What a user sees of a command: its exit status and what it wrote on each stream."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(capsys, *argv: str | os.PathLike[str], stdin: str | bytes = "") -> Ran:
    """Run `exo-session ARGV`, reading `stdin` (text as UTF-8, or bytes as given, as a pipe
    delivers them); what the test printed before is not the command's."""
    capsys.readouterr()
    raw = stdin.encode("utf-8") if isinstance(stdin, str) else stdin
    given, sys.stdin = sys.stdin, io.TextIOWrapper(io.BytesIO(raw), encoding="utf-8")
    try:
        code = main([os.fspath(a) for a in argv])
    finally:
        sys.stdin = given
    out, err = capsys.readouterr()
    return Ran(code, out, err)


def run_signed(capsys, passphrase: str, *argv: str | os.PathLike[str]) -> Ran:
    """`exo-session ARGV --passphrase-stdin`, a command that asks a clinician's passphrase, with the
    passphrase piped in (the clinician: --clinician in ARGV, or the record's only one)."""
    return run_cli(capsys, *argv, "--passphrase-stdin", stdin=passphrase + "\n")
