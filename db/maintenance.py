"""Looking after the database file: backup and check (`exo-session db backup | check`)."""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import func, insert, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import OperationalError

from db.database import current_revisions, head_revision, open_database
from db.engine import describe
from db.models import TABLES_IN_ORDER, TherapySession
from db.record_files import protected_files
from protocols.atomic_write import OutputError, atomic_path

Progress = Callable[[int, int], None]
_COPY_BATCH = 2000


def backup(engine: Engine, path: Path, progress: Progress | None = None) -> Path:
    """A consistent copy of the record as a SQLite file at `path`, whole or not at all
    (protocols.atomic_write); it may replace an older backup, never the record itself.

    SQLite is copied page by page with SQLite's online backup (the recorder may keep writing);
    any other backend is copied row by row into a new SQLite file at the same schema revision.
    """
    with atomic_path(path, protected=protected_files(engine.url), may_replace_database=True) as partial:
        try:
            if engine.dialect.name == "sqlite":
                _sqlite_backup(engine, partial, progress)
            else:
                _copy_rows(engine, partial, progress)
        except (sqlite3.Error, OperationalError) as error:
            if not _disk_failure(error):
                raise
            raise OutputError(path, str(getattr(error, "orig", None) or error), bad_input=False) from error
    return path


def _disk_failure(error: Exception) -> bool:
    """A full disk or an I/O error writing the copy: SQLite's own answer, or SQLAlchemy's wrapping of it."""
    cause = getattr(error, "orig", None) or error
    return getattr(cause, "sqlite_errorcode", 0) & 0xFF in (sqlite3.SQLITE_FULL, sqlite3.SQLITE_IOERR)


def _sqlite_backup(engine: Engine, target: Path, progress: Progress | None) -> None:
    source = engine.raw_connection()
    try:
        with closing(sqlite3.connect(target)) as copy:

            def report(status: int, remaining: int, total: int) -> None:
                if progress:
                    progress(total - remaining, total)

            source.driver_connection.backup(copy, pages=256, progress=report)
    finally:
        source.close()


def _copy_rows(engine: Engine, target: Path, progress: Progress | None) -> None:
    copy = open_database(f"sqlite:///{target}", sweep=False)
    try:
        with engine.connect() as source:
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
    return CheckReport(
        describe(engine),
        engine.dialect.name,
        integrity,
        revisions[0] if revisions else None,
        head_revision(),
        counts,
        unfinished,
    )
