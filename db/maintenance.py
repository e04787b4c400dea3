"""Looking after the database file: backup and check (`exo-session db backup | check`)."""

from __future__ import annotations

import os
import sqlite3
import stat
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import func, insert, inspect, select, text, update
from sqlalchemy.engine import Engine
from sqlalchemy.exc import OperationalError

from db.database import current_revisions, head_revision, open_database
from db.engine import describe
from db.models import TABLES_IN_ORDER, RecordIdentity, TherapySession
from db.record_files import in_use, protected_files
from protocols.atomic_write import SQLITE_HEADER, OutputError, atomic_path, check_output

Progress = Callable[[int, int], None]
_COPY_BATCH = 2000


def backup(engine: Engine, path: Path, progress: Progress | None = None, *, force: bool = False) -> Path:
    """A consistent copy of the record as a SQLite file at `path`, whole or not at all
    (protocols.atomic_write): a new file, or (`force`) an older backup of the same record;
    check_backup_target says what else is refused, before the copy and again just before it
    replaces the file.

    SQLite is copied page by page with SQLite's online backup, from one snapshot (the recorder
    may keep writing); any other backend is copied row by row into a new SQLite file at the
    same schema revision. The copy keeps the record's identity (RecordIdentity), and is its owner's
    alone (0600) from the first byte, as the record is.
    """
    path = Path(path)
    check_backup_target(engine, path, force=force)
    with atomic_path(path, protected=protected_files(engine.url), may_replace_database=True, private=True) as partial:
        try:
            if engine.dialect.name == "sqlite":
                _sqlite_backup(engine, partial, progress)
            else:
                _copy_rows(engine, partial, progress)
        except (sqlite3.Error, OperationalError) as error:
            if not _disk_failure(error):
                raise
            raise OutputError(path, str(getattr(error, "orig", None) or error), bad_input=False) from error
        check_backup_target(engine, path, force=force)  # what changed there while the copy was made
    return path


def check_backup_target(engine: Engine, path: Path, *, force: bool = False) -> None:
    """Refuse (OutputError, bad input) a file that a backup of the record at `engine` may not replace.

    A backup is written as a new file, or over an older backup of the same record (the same
    record identity) when `force` says so. Never over the record itself (protected_files), a
    database in use (record_files.in_use), another record or any other file, nor in place of
    a device, a FIFO or a socket (it would not be a backup file, and a FIFO would wait for a
    reader). An empty file holds nothing to lose: it is replaced as a new one would be.
    """
    check_output(path, protected=protected_files(engine.url), may_replace_database=True)
    try:
        status = os.stat(path)
    except FileNotFoundError:
        return  # a new file (check_output has seen its folder)
    if not stat.S_ISREG(status.st_mode):
        raise OutputError(
            path, f"it is not a regular file (a device, a FIFO or a socket): {_WHERE_A_BACKUP_GOES}", bad_input=True
        )
    target = Path(os.path.realpath(path))
    busy = in_use(target)
    if busy:
        raise OutputError(path, f"{busy}; a backup never replaces it: choose a new file name", bad_input=True)
    if status.st_size == 0:
        return
    theirs = _record_id_of_file(target)
    if isinstance(theirs, _NotABackup):
        raise OutputError(
            path, f"it is not a backup of this record ({theirs.what}): {_WHERE_A_BACKUP_GOES}", bad_input=True
        )
    if theirs != record_id(engine):
        raise OutputError(
            path,
            f"it is another record or a backup of another record (record {theirs}): choose a new file name",
            bad_input=True,
        )
    if not force:
        raise OutputError(
            path,
            "it is an older backup of this record: add --force to replace it, or choose a new file name",
            bad_input=True,
        )


_WHERE_A_BACKUP_GOES = "a backup is written as a new file, or over an older backup of this record with --force"


@dataclass(frozen=True)
class _NotABackup:
    what: str  # "a file that is not an SQLite database"


def record_id(engine: Engine) -> str | None:
    """The record's identity (RecordIdentity.record_id); None for a database without one."""
    with engine.connect() as connection:
        return connection.execute(select(RecordIdentity.record_id)).scalar()


def _record_id_of_file(path: Path) -> str | _NotABackup:
    """The record identity an existing SQLite file holds, read without changing anything beside it
    (immutable: no lock, no -wal or -shm made, no journal replayed; in_use has seen none)."""
    try:
        with open(path, "rb") as file:
            header = file.read(len(SQLITE_HEADER))
    except OSError as error:
        return _NotABackup(f"a file that cannot be read ({error.strerror})")
    if header != SQLITE_HEADER:
        return _NotABackup("a file that is not an SQLite database")
    try:
        with closing(sqlite3.connect(f"{path.as_uri()}?immutable=1", uri=True)) as connection:
            row = connection.execute("SELECT record_id FROM record_identity").fetchone()
    except sqlite3.Error:  # no such table, or not readable as a database
        return _NotABackup("an SQLite database without a record identity: another program's, or an older exo-session's")
    if row is None or not isinstance(row[0], str):
        return _NotABackup("an SQLite database without a record identity")
    return row[0]


def _disk_failure(error: Exception) -> bool:
    """A full disk or an I/O error writing the copy: SQLite's own answer, or SQLAlchemy's wrapping of it."""
    cause = getattr(error, "orig", None) or error
    return getattr(cause, "sqlite_errorcode", 0) & 0xFF in (sqlite3.SQLITE_FULL, sqlite3.SQLITE_IOERR)


#: Pages per step of SQLite's online backup: the progress bar moves between steps.
_BACKUP_STEP_PAGES = 256


def _sqlite_backup(engine: Engine, target: Path, progress: Progress | None) -> None:
    """One read transaction on the source around the whole copy: the copy is that snapshot, and a
    write by another program between steps (the recorder's, each second) cannot restart it, as it
    does otherwise: a large record being recorded into was copied again and again."""
    source = engine.raw_connection()
    try:
        driver = source.driver_connection
        driver.execute("BEGIN")
        driver.execute("SELECT count(*) FROM sqlite_master").fetchall()  # the snapshot starts here
        with closing(sqlite3.connect(target)) as copy:

            def report(status: int, remaining: int, total: int) -> None:
                if progress:
                    progress(total - remaining, total)

            driver.backup(copy, pages=_BACKUP_STEP_PAGES, progress=report)
        driver.rollback()
    finally:
        source.close()


def _copy_rows(engine: Engine, target: Path, progress: Progress | None) -> None:
    """Every table read in one REPEATABLE READ transaction: one snapshot, so that a row written
    while the copy runs (a session's, after its patient was copied) is in neither or both."""
    copy = open_database(f"sqlite:///{target}", sweep=False)
    try:
        with engine.connect().execution_options(isolation_level="REPEATABLE READ") as source:
            totals = [source.execute(select(func.count()).select_from(t)).scalar() for t in TABLES_IN_ORDER]
            done, total = 0, sum(totals)
            with copy.begin() as destination:
                for table in TABLES_IN_ORDER:
                    result = source.execution_options(stream_results=True).execute(select(table))
                    while rows := result.fetchmany(_COPY_BATCH):
                        destination.execute(insert(table), [dict(row._mapping) for row in rows])
                        done += len(rows)
                        if progress:
                            progress(done, total)
                # the copy's migration made an identity of its own: it takes the record's
                identity = source.execute(select(RecordIdentity.record_id)).scalar()
                destination.execute(update(RecordIdentity).values(record_id=identity))
    finally:
        copy.dispose()


@dataclass
class CheckReport:
    database: str
    backend: str
    integrity: list[str]
    revision: str | None
    head: str
    counts: dict[str, int] = field(default_factory=dict)
    unfinished_sessions: int = 0
    #: The record's identity (RecordIdentity): a backup and its record show the same one.
    record_id: str | None = None

    @property
    def ok(self) -> bool:
        return self.integrity == ["ok"] and self.revision == self.head

    def as_dict(self) -> dict:
        return {
            "database": self.database,
            "backend": self.backend,
            "integrity": self.integrity,
            "revision": self.revision,
            "head": self.head,
            "ok": self.ok,
            "counts": self.counts,
            "unfinished_sessions": self.unfinished_sessions,
            "record_id": self.record_id,
        }


def check(engine: Engine) -> CheckReport:
    """Integrity (SQLite's integrity_check and foreign_key_check), schema revision, row counts."""
    revisions = current_revisions(engine)
    with engine.connect() as connection:
        if engine.dialect.name == "sqlite":
            integrity = [row[0] for row in connection.execute(text("PRAGMA integrity_check"))]
            broken = connection.execute(text("PRAGMA foreign_key_check")).all()
            if broken:
                integrity = [i for i in integrity if i != "ok"] + [
                    f"foreign key broken: {r[0]} row {r[1]} → {r[2]}" for r in broken
                ]
        else:
            connection.execute(text("SELECT 1"))
            integrity = ["ok"]  # the server checks its own pages; we check what we can reach
        counts = {}
        if revisions:
            counts = {t.name: connection.execute(select(func.count()).select_from(t)).scalar() for t in TABLES_IN_ORDER}
            unfinished = connection.execute(select(func.count()).where(TherapySession.status.is_(None))).scalar()
        else:
            unfinished = 0
        identity = None
        if inspect(connection).has_table(RecordIdentity.__tablename__):  # from revision 0006
            identity = connection.execute(select(RecordIdentity.record_id)).scalar()
    return CheckReport(
        describe(engine),
        engine.dialect.name,
        integrity,
        revisions[0] if revisions else None,
        head_revision(),
        counts,
        unfinished,
        identity,
    )
