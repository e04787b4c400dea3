"""The record's engine: where the record lives, SQLite's settings, a writer's transaction, and a
driver's failure in one line.

It imports nothing of db but the errors, so that opening the record (db/database.py), storing a
session's writes (db/pending.py) and the spool files (db/spool.py) can all build on it.
"""

from __future__ import annotations

import glob
import os
import random
import sqlite3
import stat
import sys
import time
from pathlib import Path

import platformdirs
from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.exc import ArgumentError, DataError, DBAPIError, IntegrityError, OperationalError

from db.errors import DatabaseBusyError, DatabaseUnavailableError, InvalidRecordError, RecordError, RecordRefusedError
from protocols.atomic_write import PRIVATE_MODE, SQLITE_SIDE_FILES

DATA_DIR_ENV = "EXO_SESSION_DATA_DIR"
DB_URL_ENV = "EXO_SESSION_DB"
DB_FILE_NAME = "exo-session.db"
#: How long a write waits for another writer before the database counts as locked.
SQLITE_BUSY_TIMEOUT_MS = 2000
#: How long a program that must migrate a SQLite record waits for its write lock, in tries of the
#: writer's busy wait (so Ctrl-C is heard between them). The holder is then almost always another
#: program migrating the same record (several opening a new one at once), which keeps the lock
#: until the migration is done, however long that takes on a busy computer; a lock held longer is
#: a program holding the record, said as "locked". PostgreSQL's migration lock waits without a limit.
SQLITE_MIGRATION_WAIT_S = 60.0
#: The WAL switch's race with the other programs opening a new file at once ends as soon as one
#: of them has switched it; only a hang keeps refusing it this long.
WAL_SWITCH_PATIENCE_S = 60.0
#: PostgreSQL advisory lock keys ("exo" and a number): one program at a time migrates the schema,
#: replays a spool or adds a patient or a clinician. SQLite has one write lock for the whole file and needs no key.
MIGRATION_LOCK_KEY = 0x65786F01
SPOOL_LOCK_KEY = 0x65786F02
#: One program at a time looks whether an ID is taken and adds it (IDs are case-blind: no unique
#: index says P-1 and p-1 are one; a record from before may hold both and must still open).
IDENTIFIER_LOCK_KEY = 0x65786F03


#: The record's folders: their owner's alone (docs/security.md); its files are PRIVATE_MODE (0600).
PRIVATE_FOLDER_MODE = 0o700
#: Access of the group and of others: none on the record's files, whatever the umask.
_SHARED_BITS = 0o077


def data_dir() -> Path:
    """The platform's user data folder for exo-session, or EXO_SESSION_DATA_DIR."""
    return Path(os.environ.get(DATA_DIR_ENV) or platformdirs.user_data_dir("exo-session", appauthor=False))


def private_data_dir() -> Path:
    """The data folder, made if missing, and its owner's alone (0700): it holds the record, its
    spools and its locks, whose names and contents are no other account's business. One that
    other accounts may open is tightened, once, with a line saying so (tighten)."""
    folder = data_dir()
    make_private_folder(folder)
    tighten([folder], "the data folder")
    return folder


def make_private_folder(folder: Path) -> None:
    """`folder` made 0700 if missing (its missing parents as the umask says: they are not ours alone)."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    folder.mkdir(mode=PRIVATE_FOLDER_MODE, exist_ok=True)  # the umask can only narrow 0700


#: Files already warned about in this process: a warning is said once, not at every open.
_warned: set[Path] = set()


def tighten(paths: list[Path], what: str) -> None:
    """Take the group's and others' access away from those of `paths` that have it, with one line
    on stderr naming the first; one that cannot be changed (another account owns it) keeps its
    mode, with a warning naming the risk. A path that is not there is left alone."""
    opened: list[tuple[Path, int]] = []
    for path in paths:
        try:
            mode = stat.S_IMODE(path.stat().st_mode)
        except OSError:
            continue
        if mode & _SHARED_BITS:
            opened.append((path, mode))
    if not opened:
        return
    first, first_mode = opened[0]
    others = f" and {len(opened) - 1} file(s) beside it" if len(opened) > 1 else ""
    for path, mode in opened:
        try:
            os.chmod(path, mode & ~_SHARED_BITS)
        except OSError as error:
            if path not in _warned:
                _warned.add(path)
                _tell(
                    f"exo-session: warning: {what} {path} can be read by other accounts on this computer "
                    f"(mode {mode:o}) and cannot be made private ({error.strerror}): they can read the "
                    f"patients' health data in it; its owner can run: chmod go= {path}"
                )
            return
    _tell(
        f"exo-session: note: {what} {first}{others} could be read by other accounts on this computer "
        f"(mode {first_mode:o}): made private to you (mode {first_mode & ~_SHARED_BITS:o})"
    )


def _tell(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def database_url(url: str | None = None) -> str:
    """The URL to open: the one given, else EXO_SESSION_DB, else SQLite in the user data folder."""
    if url:
        return url
    if os.environ.get(DB_URL_ENV):
        return os.environ[DB_URL_ENV]
    return f"sqlite:///{private_data_dir() / DB_FILE_NAME}"


def describe(engine: Engine) -> str:
    """How to name the database in a message: the file for SQLite, the URL without password otherwise."""
    if engine.dialect.name == "sqlite":
        return engine.url.database or ":memory:"
    return engine.url.render_as_string(hide_password=True)


def _sqlite_pragmas(dbapi_connection, connection_record) -> None:
    """WAL (readers never block the recorder), enforced foreign keys, commits that survive power loss."""
    cursor = dbapi_connection.cursor()
    cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
    cursor.execute(
        "PRAGMA page_size = 16384"
    )  # takes effect only when the file is created: less slack around ~1 KB chunks
    _switch_to_wal(cursor)
    cursor.execute("PRAGMA foreign_keys = ON")
    cursor.execute("PRAGMA synchronous = FULL")
    cursor.close()


def _switch_to_wal(cursor) -> None:
    """PRAGMA journal_mode = WAL, tried again while the switch races other programs opening the file.

    A new file turns to WAL under its exclusive lock, and SQLite refuses the switch at once,
    without the busy wait, while another program opening it holds a shared lock: of several
    programs opening one new record at the same moment, all but one said "locked". A refusal
    that came at once is that race, which ends when one of them has switched the file: tried
    again after a pause of a random length, so that one of them gets the lock. A refusal that
    came only after the whole busy timeout is a program holding the lock: said at once, after
    that one wait, as for any other statement.
    """
    deadline = time.monotonic() + WAL_SWITCH_PATIENCE_S
    busy_wait_s = SQLITE_BUSY_TIMEOUT_MS / 1000
    while True:
        tried = time.monotonic()
        try:
            cursor.execute("PRAGMA journal_mode = WAL")
            return
        except sqlite3.OperationalError as error:
            now = time.monotonic()
            if "locked" not in str(error) or now - tried >= busy_wait_s or now > deadline:
                raise
            time.sleep(random.uniform(0.001, 0.02))


_URL_EXAMPLES = "sqlite:///path/to/file.db or postgresql+psycopg://USER@HOST/NAME"


def parse_record_url(url: str) -> URL:
    """`url` parsed, or InvalidRecordError saying why no record can live there: not a URL (a
    control character, a NUL among them, is in none), a backend other than SQLite and
    PostgreSQL, a port out of range, an in-memory SQLite database (it keeps nothing once the
    command ends: `clinician add` said added, the next command found none) or SQLite options
    (`?mode=ro` was ignored with a warning: the record is opened as exo-session opens it or not
    at all). A SQLite path's `~` is the home folder, here as everywhere the path is used."""
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in url):
        raise InvalidRecordError(f"--db {url!r}: a database URL holds no control characters ({_URL_EXAMPLES})")
    try:
        parsed = make_url(url)
        port = parsed.port  # a port that is not a number is found here
    except (ArgumentError, ValueError):
        raise InvalidRecordError(f"--db {url!r}: not a database URL (e.g. {_URL_EXAMPLES})") from None
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        if parsed.query:
            option = next(iter(parsed.query))
            raise InvalidRecordError(
                f"--db {url}: a SQLite URL takes no options (?{option}=...): give sqlite:///path/to/file.db"
            )
        if parsed.database in (None, "", ":memory:"):
            raise InvalidRecordError(
                f"--db {url}: an in-memory database keeps nothing once the command ends: "
                "give the record's file, sqlite:///path/to/file.db"
            )
        return parsed.set(database=str(Path(parsed.database).expanduser()))
    if backend == "postgresql":
        if port is not None and not 1 <= port <= 65535:
            raise InvalidRecordError(f"--db {url}: port {port} is out of range: give one from 1 to 65535")
        return parsed
    raise InvalidRecordError(f"--db {url}: exo-session keeps its record in SQLite or PostgreSQL: {_URL_EXAMPLES}")


def _check_sqlite_file(url: str, database: Path, make_folder: bool) -> None:
    """A SQLite record's path: a regular file or a new one, in a folder that exists (a mistyped
    path is refused; `make_folder` makes it) and that SQLite may write (its -wal and -shm live
    beside the file). A folder, a device (/dev/null: "disk I/O error", and a /dev/null-journal
    made), a FIFO (SQLite would wait on it) or another database's -wal, -shm or -journal (an empty
    one became a database, under the feet of the programs using its own) is refused before SQLite
    opens it."""
    folder = database.resolve().parent
    if make_folder and not folder.exists():
        make_private_folder(folder)
    if not folder.is_dir():
        raise InvalidRecordError(f"--db {url}: folder {folder} does not exist")
    try:
        mode = database.stat().st_mode
    except FileNotFoundError:
        mode = None
    except OSError as error:
        raise InvalidRecordError(f"--db {url}: {database}: {error.strerror}") from None
    if mode is not None and stat.S_ISDIR(mode):
        raise InvalidRecordError(f"--db {url}: {database} is a folder: give the record's file in it")
    if mode is not None and not stat.S_ISREG(mode):
        raise InvalidRecordError(f"--db {url}: {database} is not a regular file (a device, a FIFO or a socket)")
    owner = _database_of_side_file(database)
    if owner is not None:
        raise InvalidRecordError(f"--db {url}: {database} is a file of the SQLite database {owner}, not a record")
    for path in (folder, database) if mode is not None else (folder,):
        if not os.access(path, os.W_OK):
            why = "read-only file system" if os.statvfs(folder).f_flag & os.ST_RDONLY else "permission denied"
            raise InvalidRecordError(
                f"--db {url}: cannot write {path} ({why}): SQLite writes the record, and its -wal and -shm "
                "files beside it, even to read it; copy the record to a folder you can write"
            )
    _make_private(database, exists=mode is not None)


def _make_private(database: Path, *, exists: bool) -> None:
    """A new record made empty and 0600 before SQLite opens it: SQLite gives its -wal, -shm and
    -journal the main file's mode, so none of them is ever readable by another account, whatever
    the umask. An old one, and its side files and spools, readable by others is tightened."""
    if not exists:
        try:
            os.close(os.open(database, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, PRIVATE_MODE))
            return
        except FileExistsError:
            pass  # another program opening the new record made it a moment ago: looked at as an old one
    beside = [Path(f"{database}{side}") for side in SQLITE_SIDE_FILES]
    spools = database.parent.glob(f"{glob.escape(database.name)}.spool-*")
    tighten([database, *beside, *spools], "the record")


def _database_of_side_file(path: Path) -> Path | None:
    """The SQLite database whose -wal, -shm or -journal `path` is named as; None if it is none's."""
    from protocols.atomic_write import SQLITE_HEADER, SQLITE_SIDE_FILES  # pure data, loaded with the record anyway

    for side in SQLITE_SIDE_FILES:
        owner = path.with_name(path.name.removesuffix(side))
        if path.name.endswith(side) and owner.is_file():
            try:
                with open(owner, "rb") as file:
                    if file.read(len(SQLITE_HEADER)) == SQLITE_HEADER:
                        return owner
            except OSError:
                return None
    return None


def create_record_engine(url: str, *, make_folder: bool = False) -> Engine:
    """An engine for `url` (parse_record_url), with the SQLite settings attached when it is SQLite.
    No schema work. A SQLite file's path is checked first (_check_sqlite_file)."""
    parsed = parse_record_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database:
        _check_sqlite_file(url, Path(parsed.database), make_folder)
    try:
        engine = create_engine(parsed)
    except Exception as error:  # unknown dialect or driver
        raise InvalidRecordError(f"--db {url}: {error}") from None
    if engine.dialect.name == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def begin_writing(connection: Connection, lock_key: int | None = None, *, migrating: bool = False) -> None:
    """Start this transaction as a writer; its first statement.

    SQLite: BEGIN IMMEDIATE takes the file's one write lock now (waiting the busy timeout for
    it), so a busy record is found before anything is done, and pysqlite's savepoints work
    (they need a transaction begun by SQL). `migrating`: tried again, busy wait after busy wait,
    up to SQLITE_MIGRATION_WAIT_S, for another program migrating the record to finish.
    PostgreSQL: with `lock_key`, the transaction's advisory lock of that key, so that one
    program at a time does that job.
    """
    if connection.dialect.name == "sqlite":
        deadline = time.monotonic() + SQLITE_MIGRATION_WAIT_S
        while True:
            try:
                connection.exec_driver_sql("BEGIN IMMEDIATE")
                return
            except OperationalError as error:
                if not migrating or "locked" not in str(error.orig) or time.monotonic() > deadline:
                    raise
    elif lock_key is not None:
        connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": lock_key})


def database_error_text(error: DBAPIError) -> str:
    """The driver's own words, first line only."""
    return (str(error.orig) if error.orig else str(error)).strip().splitlines()[0]


def translate_database_error(engine: Engine, error: DBAPIError) -> RecordError:
    """One line for a driver failure: locked (exit 1; waiting may do), unwritable or unreachable
    (exit 1), refused by a constraint (exit 1: a fault of ours, not the database's nor the
    user's), or not a database at all (exit 2)."""
    text = database_error_text(error)
    translated = _translated(describe(engine), error, text)
    translated.detail = text
    return translated


def _translated(where: str, error: DBAPIError, text: str) -> RecordError:
    if isinstance(error, (IntegrityError, DataError)):
        return RecordRefusedError(
            f"{where}: the record refused a write ({text}): a fault in exo-session, please report it"
        )
    if "locked" in text or "busy" in text:
        return DatabaseBusyError(f"{where}: the database is locked by another program; try again when it has finished")
    if "not a database" in text or "malformed" in text:
        return InvalidRecordError(f"{where}: not an exo-session database ({text})")
    return DatabaseUnavailableError(f"{where}: cannot use the database: {text}")
