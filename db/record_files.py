"""Which files are the record, so that no output (an export, a plot, a CSV, a backup) replaces one.

The record is the open database and the default one (EXO_SESSION_DB, and the user data folder's
file), each with SQLite's side files (its write-ahead log, its shared memory and its journal), its
device token (db/device_token.py), its
spool files (db/spool.py: a session's writes the record has not stored yet) and its sessions'
lock files (app/session_lock.py), and the user data folder's spool and lock files.
Writers pass these to protocols.atomic_write, which refuses them (and, without being told, any
other SQLite database's side files, and an SQLite database where the writer does not write one).
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError

from db.engine import DB_FILE_NAME, DB_URL_ENV, data_dir
from protocols.atomic_write import SQLITE_SIDE_FILES

#: The name's end of a SQLite record's device token file beside it (db/device_token.py).
TOKEN_SUFFIX = ".device-token"


def sqlite_file(url: str | URL) -> Path | None:
    """The database file of a SQLite URL; None for another backend, an in-memory database or a non-URL."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        return None
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database).expanduser()


def protected_files(url: str | URL | None = None) -> dict[Path, str]:
    """The files of the record at `url` and of the default record, each with why it is refused."""
    urls = (url, os.environ.get(DB_URL_ENV), f"sqlite:///{data_dir() / DB_FILE_NAME}")
    files: dict[Path, str] = {}
    for database in filter(None, (sqlite_file(u) for u in urls if u)):
        files[database] = "it is the record"
        for side in SQLITE_SIDE_FILES:
            files[Path(f"{database}{side}")] = f"it is the record's {side} file"
        files[Path(f"{database}{TOKEN_SUFFIX}")] = "it is the record's device token"
        for spool in database.parent.glob(f"{glob.escape(database.name)}.spool-*"):
            files[spool] = "it keeps writes of a session that the record has not stored yet"
        for lock in database.parent.glob(f"{glob.escape(database.name)}.session-*.lock"):
            files[lock] = _LOCK_WHY
    for spool in (data_dir() / "spool").glob("*.spool-*"):  # a server record's (db/spool.py)
        files[spool] = "it keeps writes of a session that the record has not stored yet"
    for lock in (data_dir() / "locks").glob("*.lock"):  # a PostgreSQL record's patients', and the rigs'
        files[lock] = _LOCK_WHY
    return files


#: A session lock (app/session_lock.py) replaced by another file is no lock: a second session would start.
_LOCK_WHY = "it is a session's lock (one session at a time for a patient or a rig)"


def in_use(database: Path) -> str | None:
    """Why the SQLite file `database` counts as in use (so that nothing may replace it), or None.

    Its write-ahead log, shared memory or journal beside it: a program has it open, or one that
    ended abruptly left it (the next open replays it: replaced, the file would be damaged by
    the log of another). Its spool files: a session's writes that it has not stored yet.
    """
    for side in SQLITE_SIDE_FILES:
        if Path(f"{database}{side}").exists():
            return f"it is a database in use (its {side} file is there: a program has it open, or one that stopped abruptly left it)"
    if next(database.parent.glob(f"{glob.escape(database.name)}.spool-*"), None) is not None:
        return "it is a record with a session's writes that it has not stored yet (its spool files)"
    return None
