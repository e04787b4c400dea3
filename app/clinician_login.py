"""A clinician's login on the command line, for every command that writes a prescription, a patient
or a clinician, or exports identifying data (docs/record.md, "Who may change the record").

The passphrase is asked at the terminal (getpass: never echoed, never in argv) or, with
--passphrase-stdin, read from standard input one line at a time, at most MAX_LINE_BYTES each
(so stdin from /dev/zero cannot hang or fill memory). The login and the log-out are audited
(db/accounts.py); what the command writes in between is audited under the clinician.
"""

from __future__ import annotations

import argparse
import getpass
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.engine import Engine

from app.arguments import UsageError
from db.accounts import LoginRefused, accounts, authenticate, is_set_up, log_out
from db.passphrase import check_new_passphrase
from db.prescriptions import Signer

MAX_LINE_BYTES = 1024
FIRST_CLINICIAN = "exo-session clinician add ID --name NAME --admin"


class PassphraseReader:
    """Passphrases from the terminal, or from standard input with --passphrase-stdin."""

    def __init__(self, args: argparse.Namespace, prog: str) -> None:
        self.from_stdin = args.passphrase_stdin
        self.prog = prog

    def passphrase_of(self, identifier: str) -> str:
        """Refused when empty (an Enter too soon): that is no wrong passphrase, so it uses no try."""
        passphrase = self._read(f"Passphrase of {identifier}: ", f"the passphrase of clinician {identifier}")
        if not passphrase:
            source = "--passphrase-stdin: an empty line: " if self.from_stdin else ""
            raise UsageError(f"{self.prog}: {source}no passphrase given for clinician {identifier}")
        return passphrase

    def new_passphrase(self, identifier: str) -> str:
        """A new passphrase for `identifier`, asked twice; refused (nothing written) if short or mistyped."""
        needs = f"a new passphrase for clinician {identifier}"
        first = self._read(f"New passphrase for {identifier}: ", needs)
        again = self._read(f"New passphrase for {identifier}, again: ", needs)
        problem = check_new_passphrase(first, again)
        if problem:
            raise UsageError(f"{self.prog}: new passphrase for {identifier}: {problem}")
        return first

    def _read(self, prompt: str, needs: str) -> str:
        if self.from_stdin:
            return self._stdin_line()
        if sys.stdin is None or not sys.stdin.isatty():
            raise UsageError(f"{self.prog}: needs {needs}: run it at a terminal or pipe it with --passphrase-stdin")
        try:
            return getpass.getpass(prompt)
        except EOFError:
            raise UsageError(f"{self.prog}: no passphrase given") from None

    def _stdin_line(self) -> str:
        raw = sys.stdin.buffer.readline(MAX_LINE_BYTES + 1) if sys.stdin is not None else b""
        if not raw:
            raise UsageError(f"{self.prog}: --passphrase-stdin: standard input ended before a passphrase")
        line = raw.removesuffix(b"\n").removesuffix(b"\r")
        if len(line) > MAX_LINE_BYTES:
            raise UsageError(
                f"{self.prog}: --passphrase-stdin: a passphrase line is longer than {MAX_LINE_BYTES} bytes"
            )
        try:
            return line.decode("utf-8")
        except UnicodeDecodeError:
            raise UsageError(f"{self.prog}: --passphrase-stdin: the passphrase is not UTF-8 text") from None


def acting_clinician(engine: Engine, args: argparse.Namespace, prog: str) -> str:
    """--clinician, or the record's only active clinician."""
    if not is_set_up(engine):
        raise UsageError(f"{prog}: this record has no clinician yet: add the first at a terminal ({FIRST_CLINICIAN})")
    if args.clinician:
        return args.clinician
    listed = accounts(engine)
    active = [a.identifier for a in listed if a.state == "active"]
    if len(active) == 1:
        return active[0]
    raise UsageError(f"{prog}: give --clinician ID (the record has {len(listed)} clinicians)")


class CommandLogin:
    """Who acts and their passphrase, asked first; the login itself once the command is ready to write."""

    def __init__(self, engine: Engine, args: argparse.Namespace, prog: str) -> None:
        self.engine, self.prog = engine, prog
        self.reader = PassphraseReader(args, prog)
        self.identifier = acting_clinician(engine, args, prog)
        self._passphrase = self.reader.passphrase_of(self.identifier)

    @contextmanager
    def signed_in(self, doing: str = "") -> Iterator[Signer]:
        """The clinician logged in for the command, logged out after it (the log-out row says what it did)."""
        try:
            signer = authenticate(self.engine, self.identifier, self._passphrase)
        except LoginRefused as error:
            raise UsageError(f"{self.prog}: {error}") from None
        try:
            yield signer
        finally:
            log_out(self.engine, signer, f"end of {self.prog}" + (f" ({doing})" if doing else ""))


def signed_in(engine: Engine, args: argparse.Namespace, prog: str, doing: str = ""):
    """Ask for the acting clinician's passphrase and log them in for the command."""
    return CommandLogin(engine, args, prog).signed_in(doing)
