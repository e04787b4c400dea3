"""Writing an output file whole or not at all, and never over a file the caller protects.

A regular file, or a new one, is written under a temporary name in its own folder, flushed,
fsynced, renamed over the target, and the folder fsynced: a reader, a crash or a kill sees the
old file or the new one, never half of one. A device, a FIFO or another special file is written
in place, as asked (`-o /dev/null` discards, `-o /dev/full` reports the full disk), never replaced
by a regular file. A symbolic link is written through to its target and stays a link.

It imports nothing of the project, so the apps, the record and the driver share it; which files
are protected (the record) is for the caller to say.
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import secrets
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import BinaryIO

#: Files that no output may replace, each with why (shown to the user after the path).
Protected = Mapping[Path, str]

SQLITE_HEADER = b"SQLite format 3\x00"
#: What SQLite keeps beside a database while it is open or mid-transaction: never an output's name.
SQLITE_SIDE_FILES = ("-wal", "-shm", "-journal")
PARTIAL = ".partial"
#: A private output's mode (a copy of the record, an identifying export, a spool): its owner's
#: alone from the first byte, whatever the umask, and also where it replaces a file others could read.
PRIVATE_MODE = 0o600
#: Errors that make the path itself unusable: the path is refused (bad input). Any other error
#: is a failure while writing (a full disk, an I/O error).
REFUSING_ERRNOS = frozenset(
    {
        errno.EACCES,
        errno.EPERM,
        errno.EROFS,
        errno.ENOENT,
        errno.ENOTDIR,
        errno.EISDIR,
        errno.ELOOP,
        errno.ENAMETOOLONG,
        errno.ENXIO,
        errno.ETXTBSY,
    }
)


class OutputError(OSError):
    """An output file that was not written, as one line naming the path and why.

    `bad_input`: the path was refused before anything was written (exit 2); otherwise writing
    failed (exit 1). `option`: the command-line option the path came from, once a caller knows it.
    An OSError, so code that handles a failed write already handles this one."""

    def __init__(self, path: Path | str, reason: str, *, bad_input: bool, code: int | None = None) -> None:
        super().__init__(code, reason, str(path))
        self.bad_input = bad_input
        self.option: str | None = None

    def __str__(self) -> str:
        named = f"argument {self.option}: " if self.option else ""
        return f"{named}cannot write {self.filename}: {self.strerror}"

    def __reduce__(self) -> tuple[object, ...]:
        """Pickled whole, so an output that failed in a worker process is told as it would be here."""
        return _rebuilt, (self.filename, self.strerror, self.bad_input, self.errno, self.option)


def _rebuilt(path: str, reason: str, bad_input: bool, code: int | None, option: str | None) -> OutputError:
    error = OutputError(path, reason, bad_input=bad_input, code=code)
    error.option = option
    return error


def check_output(path: Path | str, *, protected: Protected | None = None, may_replace_database: bool = False) -> None:
    """Refuse, before any work, a path that write_atomically would refuse (OutputError, bad_input)."""
    _inspect(Path(path), protected or {}, may_replace_database)


def write_atomically(
    path: Path | str,
    write: Callable[[BinaryIO], object],
    *,
    protected: Protected | None = None,
    may_replace_database: bool = False,
    private: bool = False,
) -> Path:
    """Write `path` whole with `write(binary_file)`, or leave it as it was and raise OutputError.

    Refused: a folder, a path in a missing folder, a protected file (also through a link), a
    side file of an SQLite database, and an existing SQLite database unless `may_replace_database`.
    A new file's mode is the umask's, a replaced one's is kept; `private`: PRIVATE_MODE either way
    (the group's and others' access taken from a replaced file's)."""
    path = Path(path)
    target, status = _inspect(path, protected or {}, may_replace_database)
    if status is not None and not stat.S_ISREG(status.st_mode):
        _write_in_place(path, write)
    else:
        with _replacing(path, target, status, private) as (_, out):
            write(out)
    return path


@contextmanager
def atomic_path(
    path: Path | str,
    *,
    protected: Protected | None = None,
    may_replace_database: bool = False,
    private: bool = False,
) -> Iterator[Path]:
    """As write_atomically, for a writer that needs a path (sqlite3's backup): yields the
    temporary path to write; when the block ends without an error it becomes `path`."""
    path = Path(path)
    target, status = _inspect(path, protected or {}, may_replace_database)
    if status is not None and not stat.S_ISREG(status.st_mode):
        with tempfile.TemporaryDirectory(prefix="exo-session-") as folder:  # staged aside, then copied in
            staged = Path(folder) / path.name
            try:
                yield staged
            except OutputError:
                raise
            except OSError as error:
                raise _output_error(path, error) from error
            _write_in_place(path, lambda out: _copy(staged, out))
        return
    with _replacing(path, target, status, private) as (temporary, _):
        yield temporary


def _inspect(path: Path, protected: Protected, may_replace_database: bool) -> tuple[Path, os.stat_result | None]:
    """The file a write reaches (symbolic links followed) and its status (None: it is new)."""
    try:
        status: os.stat_result | None = os.stat(path)  # through /proc's links too: /dev/stdout is a pipe
    except FileNotFoundError:
        status = None
    except OSError as error:
        raise _output_error(path, error) from None
    target = Path(os.path.realpath(path))
    if status is not None and stat.S_ISDIR(status.st_mode):
        raise OutputError(path, "it is a folder, expected a file name", bad_input=True, code=errno.EISDIR)
    if status is None and not target.parent.is_dir():
        raise OutputError(path, f"folder {target.parent} does not exist", bad_input=True, code=errno.ENOENT)
    for file, why in protected.items():
        if _same_file(target, status, file):
            raise OutputError(path, why, bad_input=True)
    database = _database_of_side_file(target)
    if database is not None:
        raise OutputError(path, f"it would be a file of the SQLite database {database.name}", bad_input=True)
    if not may_replace_database and status is not None and stat.S_ISREG(status.st_mode) and _is_sqlite(target):
        raise OutputError(path, "it is an SQLite database (a record?)", bad_input=True)
    return target, status


def _database_of_side_file(target: Path) -> Path | None:
    """The SQLite database that `target` would be the write-ahead log, shared memory or journal of."""
    for side in SQLITE_SIDE_FILES:
        if target.name.endswith(side):
            database = target.with_name(target.name.removesuffix(side))
            return database if database.is_file() and _is_sqlite(database) else None
    return None


def _same_file(target: Path, status: os.stat_result | None, file: Path) -> bool:
    if Path(os.path.realpath(file)) == target:
        return True
    try:
        return status is not None and os.path.samestat(status, os.stat(file))
    except OSError:
        return False


def _is_sqlite(path: Path) -> bool:
    try:
        with open(path, "rb") as file:
            return file.read(len(SQLITE_HEADER)) == SQLITE_HEADER
    except OSError:
        return False  # unreadable: writing it will say why


@contextmanager
def _replacing(
    path: Path, target: Path, status: os.stat_result | None, private: bool = False
) -> Iterator[tuple[Path, BinaryIO]]:
    """A temporary file beside `target`, locked while it lives; renamed over `target` at the end."""
    _remove_abandoned(target)
    temporary = target.with_name(f".{target.name}.{secrets.token_hex(4)}{PARTIAL}")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
    try:
        descriptor = os.open(
            temporary, flags, PRIVATE_MODE if private else 0o666
        )  # the umask applies: it can only narrow
    except OSError as error:
        raise _output_error(path, error) from None
    try:
        with os.fdopen(descriptor, "wb") as out:
            fcntl.flock(out, fcntl.LOCK_EX)  # held until the rename: see _remove_abandoned
            if status is not None:
                kept = stat.S_IMODE(status.st_mode)
                os.fchmod(out.fileno(), kept & PRIVATE_MODE if private else kept)
            yield temporary, out
            out.flush()
            os.fsync(out.fileno())
            os.replace(temporary, target)
        _sync_folder(target.parent)
    except BaseException as error:
        with suppress(OSError):
            temporary.unlink(missing_ok=True)
        if isinstance(error, OSError) and not isinstance(error, OutputError):
            raise _output_error(path, error) from error
        raise


def _remove_abandoned(target: Path) -> None:
    """Remove the temporary files of `target` that a killed writer left: a living writer holds
    a lock on its own, so only those whose lock can be taken are removed."""
    pattern = re.compile(re.escape(f".{target.name}.") + r"[0-9a-f]{8}" + re.escape(PARTIAL))
    try:
        names = [entry.name for entry in os.scandir(target.parent) if pattern.fullmatch(entry.name)]
    except OSError:
        return  # creating the temporary file will say what is wrong with the folder
    for name in names:
        temporary = target.parent / name
        if _abandoned(temporary):
            for leftover in (name, *(name + side for side in ("-journal", "-wal", "-shm"))):
                with suppress(OSError):
                    (target.parent / leftover).unlink(missing_ok=True)


def _abandoned(temporary: Path) -> bool:
    try:
        descriptor = os.open(temporary, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False
    finally:
        os.close(descriptor)


def _write_in_place(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """A device or FIFO: written as it is, its errors reported (a device ignores the truncation)."""
    try:
        with open(path, "wb") as out:
            write(out)
            out.flush()
            _sync(out.fileno())
    except OSError as error:
        raise _output_error(path, error) from error


def _copy(source: Path, out: BinaryIO) -> None:
    with open(source, "rb") as file:
        shutil.copyfileobj(file, out)


def _sync_folder(folder: Path) -> None:
    """The rename itself survives a power cut only once the folder is on disk."""
    descriptor = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        _sync(descriptor)
    finally:
        os.close(descriptor)


def _sync(descriptor: int) -> None:
    try:
        os.fsync(descriptor)
    except OSError as error:
        if error.errno not in (errno.EINVAL, errno.ENOTSUP):  # /dev/null, a FIFO: nothing to sync
            raise


def _output_error(path: Path, error: OSError) -> OutputError:
    reason = error.strerror or str(error)
    return OutputError(path, reason, bad_input=error.errno in REFUSING_ERRNOS, code=error.errno)
