"""Opening the record: where it lives, SQLite settings, schema migration, and the start-up sweep.

Every program that opens the database goes through `open_database`, so a database is always
at the current schema, a newer one is refused untouched, and sessions that a crash left
unfinished are marked interrupted before anyone reads them.
"""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs
from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError

from db.errors import DatabaseUnavailableError, InvalidRecordError, NewerSchemaError

DATA_DIR_ENV = "EXO_SESSION_DATA_DIR"
DB_URL_ENV = "EXO_SESSION_DB"
DB_FILE_NAME = "exo-session.db"
#: How long a write waits for another writer before the database counts as locked.
SQLITE_BUSY_TIMEOUT_MS = 2000
#: The newest migration in db/migrations (a test keeps it equal to Alembic's head). A database
#: already there opens without importing Alembic, which keeps the patient app's start fast.
HEAD_REVISION = "0002"


def data_dir() -> Path:
    """The platform's user data folder for exo-session, or EXO_SESSION_DATA_DIR."""
    return Path(os.environ.get(DATA_DIR_ENV) or platformdirs.user_data_dir("exo-session", appauthor=False))


def database_url(url: str | None = None) -> str:
    """The URL to open: the one given, else EXO_SESSION_DB, else SQLite in the user data folder."""
    if url:
        return url
    if os.environ.get(DB_URL_ENV):
        return os.environ[DB_URL_ENV]
    folder = data_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / DB_FILE_NAME}"


def describe(engine: Engine) -> str:
    """How to name the database in a message: the file for SQLite, the URL without password otherwise."""
    if engine.dialect.name == "sqlite":
        return engine.url.database or ":memory:"
    return engine.url.render_as_string(hide_password=True)


def _sqlite_pragmas(dbapi_connection, connection_record) -> None:
    """WAL (readers never block the recorder), enforced foreign keys, commits that survive power loss."""
    cursor = dbapi_connection.cursor()
    cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
    cursor.execute("PRAGMA page_size = 16384")  # takes effect only when the file is created: less slack around ~1 KB chunks
    cursor.execute("PRAGMA journal_mode = WAL")
    cursor.execute("PRAGMA foreign_keys = ON")
    cursor.execute("PRAGMA synchronous = FULL")
    cursor.close()


def create_record_engine(url: str, *, make_folder: bool = False) -> Engine:
    """An engine for `url`, with the SQLite settings attached when it is SQLite. No schema work.

    A SQLite file's folder must exist (a mistyped path is refused), unless `make_folder`."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise InvalidRecordError(f"--db {url!r}: not a database URL (e.g. sqlite:///path/to/file.db or postgresql+psycopg://host/db)") from None
    if parsed.get_backend_name() == "sqlite" and parsed.database and parsed.database != ":memory:":
        folder = Path(parsed.database).expanduser().resolve().parent
        if make_folder and not folder.exists():
            folder.mkdir(parents=True)
        if not folder.is_dir():
            raise InvalidRecordError(f"--db {url}: folder {folder} does not exist")
    try:
        engine = create_engine(parsed)
    except Exception as error:  # unknown dialect or driver
        raise InvalidRecordError(f"--db {url}: {error}") from None
    if engine.dialect.name == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def alembic_config(connection=None):
    """Alembic configured in code: the migrations ship inside this package (db/migrations)."""
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", "db:migrations")
    config.attributes["connection"] = connection
    return config


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revisions(engine: Engine) -> tuple[str, ...]:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as connection:
        return tuple(MigrationContext.configure(connection).get_current_heads())


def _at_head(engine: Engine) -> bool:
    """True when the database's one revision is HEAD_REVISION (a plain query; no Alembic)."""
    from sqlalchemy.exc import OperationalError, ProgrammingError

    try:
        with engine.connect() as connection:
            rows = connection.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
    except ProgrammingError:  # PostgreSQL: no version table yet, a new database
        return False
    except OperationalError as error:
        if "no such table" in str(error.orig):  # SQLite: a new database
            return False
        raise  # locked, unreachable: said at once, not after a second wait for the lock
    return rows == [HEAD_REVISION]


def check_schema_is_known(engine: Engine) -> tuple[str, ...]:
    """The database's revisions; NewerSchemaError if one of them is not a migration we ship."""
    from alembic.script import ScriptDirectory

    current = current_revisions(engine)
    script = ScriptDirectory.from_config(alembic_config())
    known = {revision.revision for revision in script.walk_revisions()}
    unknown = [r for r in current if r not in known]
    if unknown:
        raise NewerSchemaError(
            f"{describe(engine)}: schema revision {unknown[0]} was written by a newer exo-session "
            f"(this one knows up to {script.get_current_head()}); upgrade exo-session to open it"
        )
    return current


def upgrade(engine: Engine) -> str:
    """Bring the schema to the head revision (a no-op when it is there already)."""
    from alembic import command

    check_schema_is_known(engine)
    with engine.begin() as connection:
        command.upgrade(alembic_config(connection), "head")
    return head_revision()


def translate_database_error(engine: Engine, error: DBAPIError) -> DatabaseUnavailableError | InvalidRecordError:
    """One line for a driver failure: locked or unreachable (exit 1), or not a database at all (exit 2)."""
    text = str(error.orig).strip().splitlines()[0] if error.orig else str(error)
    where = describe(engine)
    if "locked" in text or "busy" in text:
        return DatabaseUnavailableError(f"{where}: the database is locked by another program; try again when it has finished")
    if "not a database" in text or "malformed" in text:
        return InvalidRecordError(f"{where}: not an exo-session database ({text})")
    return DatabaseUnavailableError(f"{where}: cannot use the database: {text}")


def open_database(url: str | None = None, *, migrate: bool = True, sweep: bool = True,
                  make_folder: bool = False) -> Engine:
    """Open the record at `url` (see `database_url`), migrate it to the current schema and sweep it.

    The sweep marks sessions whose recorder died as interrupted (db/recorder.py). A database
    from a newer schema raises NewerSchemaError before anything is written; a locked one
    raises DatabaseUnavailableError.
    """
    from db.recorder import sweep_unfinished_sessions

    engine = create_record_engine(database_url(url), make_folder=make_folder)
    try:
        if not _at_head(engine):
            check_schema_is_known(engine)
            if migrate:
                upgrade(engine)
        if sweep:
            sweep_unfinished_sessions(engine)
    except DBAPIError as error:
        engine.dispose()
        raise translate_database_error(engine, error) from None
    except Exception:
        engine.dispose()
        raise
    return engine
