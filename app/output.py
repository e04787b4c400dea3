"""A user's output file from the command line: written whole or not at all, never onto the record.

The writing is protocols.atomic_write's; which files are the record is db.record_files' (imported
when a file is written: SQLAlchemy is not light). A long command checks its outputs first, so a
refused path costs nothing: no session, no campaign. Every failure names the option the path
came from: `argument -o/--output: cannot write PATH: why`.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, TextIO

from protocols.atomic_write import OutputError, check_output, write_atomically


@contextmanager
def naming(option: str) -> Iterator[None]:
    """An OutputError raised inside names `option` (for writers outside app: exports, backups)."""
    try:
        yield
    except OutputError as error:
        error.option = option
        raise


def check_output_path(path: Path, option: str, db: str | None = None) -> None:
    """Refuse now (exit 2) a path that writing would refuse later, the record among them;
    `db` is the --db the command was given, if any."""
    from db.record_files import protected_files

    with naming(option):
        check_output(path, protected=protected_files(db))


def write_output(
    path: Path, write: Callable[[BinaryIO], object], option: str, db: str | None = None, *, private: bool = False
) -> Path:
    """Write `path` with `write(binary_file)`; `private`: its owner's alone (0600), for a person's data."""
    from db.record_files import protected_files

    with naming(option):
        return write_atomically(path, write, protected=protected_files(db), private=private)


def write_text_output(
    path: Path, write: Callable[[TextIO], object], option: str, db: str | None = None, *, private: bool = False
) -> Path:
    """As write_output, for a writer of UTF-8 text (csv.writer wants newline="")."""

    def write_binary(out: BinaryIO) -> None:
        text = io.TextIOWrapper(out, encoding="utf-8", newline="")
        write(text)
        text.flush()
        text.detach()  # the binary file is the helper's to close

    return write_output(path, write_binary, option, db, private=private)
