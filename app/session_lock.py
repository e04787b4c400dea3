"""One session at a time: for a patient on a record, and on a rig; and one sync at a time per record. Taken before the rig is made
and before the session's row is written, by `exo-session run` and the patient app alike; held
until the session has ended and been recorded.

The lock is the operating system's on a small file (flock on POSIX, msvcrt elsewhere), so it
dies with its process: a session killed mid-way leaves nothing to clean up, and the next start
works. The file says who holds it (program, patient, rig, since when, process id), so a refused
start names the session that runs. Where the files are:

- a patient on an SQLite record: beside the record (`exo-session.db.session-<key>.lock`), so
  every program on that file meets the same lock, whatever its user's folders;
- a patient on another record (PostgreSQL), and a serial rig (by its port's real path): in the
  user data folder's `locks/`. The simulated finger is per patient and record: the patient's
  lock is its lock.

The sync lock (`take_sync_lock`) is the same kind of lock: beside an SQLite record
(`exo-session.db.sync.lock`), else in `locks/`; taken by every sync of that record (the command,
`enrol`'s first sync, the patient app's), so that two never push and report the same sessions.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import sys
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from sqlalchemy.engine import make_url

from db.engine import make_private_folder, private_data_dir
from db.errors import RecordError
from db.record_files import sqlite_file

if sys.platform == "win32":  # a byte far past the holder's words, so that reading them is not blocked
    import msvcrt

    _LOCKED_BYTE = 1 << 20

    def _lock(fd: int) -> bool:
        os.lseek(fd, _LOCKED_BYTE, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True

else:
    import fcntl

    def _lock(fd: int) -> bool:
        try:
            fcntl.flock(
                fd, fcntl.LOCK_EX | fcntl.LOCK_NB
            )  # per open file: a second open in this process is refused too
        except BlockingIOError:
            return False
        return True


SIMULATED_RIG = "sim"


@dataclass(frozen=True)
class Holder:
    """Who runs a session: what the lock file says."""

    program: str  # "exo-session run", "the patient app"
    patient: str | None
    rig: str
    since: str  # local time, "2026-12-25 09:12"
    pid: int

    def said(self, patient: bool) -> str:
        """ "exo-session run on sim, since 2026-12-25 09:12 (process 4242)", with "for patient ID" if asked."""
        whose = f" for patient {self.patient}" if patient and self.patient else ""
        return f"{self.program}{whose} on {self.rig}, since {self.since} (process {self.pid})"


class SessionRunning(Exception):
    """A session runs already for this patient or on this rig; nothing was started or written."""

    def __init__(self, what: str, holder: Holder | None, whose: bool) -> None:
        """`what`: "for patient ID", "on the rig PORT"; `whose`: say the holder's patient (a rig's lock)."""
        self.what, self.holder = what, holder
        running = holder.said(patient=whose) if holder else "one that is just starting"
        super().__init__(f"a session is already running {what}: {running}")

    def plain_words(self) -> str:
        """For the patient app's home screen."""
        if self.holder is None:
            return "Another session is starting on this computer. Let it finish, then press S again."
        h = self.holder
        return (
            f"A session is already running {self.what}: started by {h.program} at {h.since} "
            f"(process {h.pid}). Let it finish, then press S again."
        )


class SessionLock:
    """The locks of one session, released once (a release after the first does nothing)."""

    def __init__(self, fds: list[int]) -> None:
        self._fds = fds

    def release(self) -> None:
        fds, self._fds = self._fds, []
        for fd in fds:
            os.close(fd)  # closing drops the lock

    def __enter__(self) -> SessionLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def take_session_lock(record_url, patient: str | None, rig: str, program: str) -> SessionLock:
    """The patient's lock on the record at `record_url` (none without a patient) and the rig's (a
    serial port's), or SessionRunning naming the session that holds one (nothing is held then);
    RecordError when a lock's file cannot be made."""
    wanted = []
    if patient is not None and record_url is not None:
        wanted.append((_patient_lock_file(record_url, patient), f"for patient {patient}", False))
    if rig != SIMULATED_RIG:
        wanted.append((_lock_folder() / f"rig-{_key(os.path.realpath(rig))}.lock", f"on the rig {rig}", True))
    holder = Holder(program, patient, rig, datetime.now().astimezone().strftime("%Y-%m-%d %H:%M"), os.getpid())
    taken: list[int] = []
    try:
        for path, what, whose in wanted:
            try:
                fd = _take(path, holder)
            except OSError as error:  # a read-only or missing folder: no session without its lock
                raise RecordError(f"the session's lock {path} cannot be taken: {error.strerror}") from None
            if fd is None:
                raise SessionRunning(what, _holder(path), whose)
            taken.append(fd)
    except BaseException:
        SessionLock(taken).release()
        raise
    return SessionLock(taken)


class SyncRunning(Exception):
    """Another sync of this record runs: this one did nothing."""

    def __init__(self, holder: Holder | None) -> None:
        self.holder = holder
        who = f"{holder.program}, since {holder.since}, process {holder.pid}" if holder else "one just starting"
        super().__init__(f"another sync of this record is running ({who}): this one did nothing")


def take_sync_lock(record_url, program: str) -> SessionLock:
    """The record's sync lock, so that one sync at a time pushes its sessions and reports them (two at
    once would both push, and both say they had); SyncRunning naming the holder if another has it.
    Beside an SQLite record (`exo-session.db.sync.lock`), else in the user data folder's `locks/`."""
    database = sqlite_file(record_url)
    if database is not None:
        database = database.resolve()
        path = database.parent / f"{database.name}.sync.lock"
    else:
        path = _lock_folder() / f"sync-{_key(make_url(record_url).render_as_string(hide_password=True))}.lock"
    holder = Holder(program, None, "-", datetime.now().astimezone().strftime("%Y-%m-%d %H:%M"), os.getpid())
    try:
        fd = _take(path, holder)
    except OSError as error:
        raise RecordError(f"the sync's lock {path} cannot be taken: {error.strerror}") from None
    if fd is None:
        raise SyncRunning(_holder(path))
    return SessionLock([fd])


def _take(path: Path, holder: Holder) -> int | None:
    """The lock on `path`, its file then saying `holder`; None if another holds it."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    if not _lock(fd):
        os.close(fd)
        return None
    words = json.dumps(holder.__dict__).encode()
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, words)
    return fd


def _holder(path: Path) -> Holder | None:
    """What the lock's file says; None while its holder has not written it yet (or wrote nonsense)."""
    try:
        return Holder(**json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError):
        return None


def session_recording_into(database: Path) -> str | None:
    """Who records a session into the SQLite file `database` now (a patient's lock beside it is
    held), as Holder.said words; None when no session is recording into it."""
    database = Path(os.path.realpath(database))
    for path in database.parent.glob(f"{glob.escape(database.name)}.session-*.lock"):
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError:
            continue  # not a lock file we could take either: no session of ours holds it
        try:
            if not _lock(fd):
                holder = _holder(path)
                return holder.said(patient=True) if holder else "a session that is just starting"
        finally:
            os.close(fd)  # drops the lock this look took, if it took one
    return None


def _patient_lock_file(record_url, patient: str) -> Path:
    database = sqlite_file(record_url)
    if database is not None:
        database = database.resolve()
        return database.parent / f"{database.name}.session-{_key(patient.lower())}.lock"  # IDs are case-blind
    where = make_url(record_url).render_as_string(hide_password=True)  # an engine's URL and a typed one agree
    return _lock_folder() / f"patient-{_key(where, patient.lower())}.lock"


def _lock_folder() -> Path:
    """The data folder's locks (its owner's alone, as the data folder is: db.engine.private_data_dir)."""
    folder = private_data_dir() / "locks"
    make_private_folder(folder)
    return folder


def _key(*parts: str) -> str:
    """A file name's part for any text (a patient ID may hold what no file name may)."""
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:16]
