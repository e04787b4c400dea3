"""Opening the record: schema migration, and the start-up work before anyone reads it.

Every program that opens the database goes through `open_database`, so a database is always
at the current schema (migrated by one program at a time, under the record's write lock), a
newer one is refused untouched, what a recorder had to keep in a spool file is stored
(db/spool.py), and sessions that a crash left unfinished are marked interrupted
(db/session_end.py) before anyone reads them. The engine itself is db/engine.py's.
"""

from __future__ import annotations

from sqlalchemy import inspect, text
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import DBAPIError, OperationalError, ProgrammingError

from db.engine import (
    MIGRATION_LOCK_KEY,
    begin_writing,
    create_record_engine,
    database_url,
    describe,
    translate_database_error,
)
from db.errors import InvalidRecordError, NewerSchemaError
from db.session_end import sweep_unfinished_sessions
from db.spool import replay_spools

#: The newest migration in db/migrations (a test keeps it equal to Alembic's head). A database
#: already there opens without importing Alembic, which keeps the patient app's start fast.
HEAD_REVISION = "0009"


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
    with engine.connect() as connection:
        return _revisions(connection)


def _revisions(connection: Connection) -> tuple[str, ...]:
    from alembic.runtime.migration import MigrationContext

    return tuple(MigrationContext.configure(connection).get_current_heads())


def _at_head(engine: Engine) -> bool:
    """True when the database's one revision is HEAD_REVISION (a plain query; no Alembic)."""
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


def check_schema_is_known(engine: Engine, connection: Connection | None = None) -> tuple[str, ...]:
    """The database's revisions; NewerSchemaError if one of them is not a migration we ship."""
    from alembic.script import ScriptDirectory

    current = _revisions(connection) if connection is not None else current_revisions(engine)
    if not current:
        _refuse_another_programs_database(engine, connection)
    script = ScriptDirectory.from_config(alembic_config())
    known = {revision.revision for revision in script.walk_revisions()}
    unknown = [r for r in current if r not in known]
    if unknown:
        raise NewerSchemaError(
            f"{describe(engine)}: schema revision {unknown[0]} was written by a newer exo-session "
            f"(this one knows up to {script.get_current_head()}); upgrade exo-session to open it"
        )
    return current


def _refuse_another_programs_database(engine: Engine, connection: Connection | None) -> None:
    """A database without a schema revision is a new one: empty, or it is not ours, and ours is
    not made in it (migrated, a database of another program gained exo-session's tables).

    Looked at in one snapshot of the table names: a program migrating the new record at the same
    moment commits its tables and the version table together, so ours are never taken for another's.
    """
    if connection is not None:
        tables = inspect(connection).get_table_names()
    else:
        with engine.connect() as looking:
            tables = inspect(looking).get_table_names()
    if tables and "alembic_version" not in tables:
        shown = ", ".join(sorted(tables)[:3]) + (", ..." if len(tables) > 3 else "")
        raise InvalidRecordError(
            f"{describe(engine)}: not an exo-session database: it holds another program's tables ({shown}) "
            "and no exo-session schema; give an exo-session record, or a new file for a new one"
        )


def upgrade(engine: Engine) -> str:
    """Bring the schema to the head revision (a no-op when it is there already).

    Under the write lock, in one transaction, and looking again once the lock is held: programs
    opening a new record at once wait for the first to finish migrating it (up to
    db.engine.SQLITE_MIGRATION_WAIT_S), then find the schema made (without the lock, each made
    tables the others had made: "table audit_log already exists"). A record at the head
    revision already takes no lock.
    """
    from alembic import command

    head = head_revision()
    if check_schema_is_known(engine) == (head,):
        return head
    with engine.begin() as connection:
        begin_writing(connection, MIGRATION_LOCK_KEY, migrating=True)
        if check_schema_is_known(engine, connection) != (head,):
            command.upgrade(alembic_config(connection), "head")
    return head


def open_database(
    url: str | None = None, *, migrate: bool = True, sweep: bool = True, make_folder: bool = False
) -> Engine:
    """Open the record at `url` (see `database_url`), migrate it to the current schema and sweep it.

    What recorders kept in spool files beside the record is stored first (db/spool.py); then
    the sweep marks sessions whose recorder died as interrupted (db/session_end.py). A database
    from a newer schema raises NewerSchemaError before anything is written; a locked one
    raises DatabaseBusyError.
    """
    engine = create_record_engine(database_url(url), make_folder=make_folder)
    try:
        if not _at_head(engine):
            check_schema_is_known(engine)
            if migrate:
                upgrade(engine)
        if sweep:
            replay_spools(engine)
            sweep_unfinished_sessions(engine)
    except DBAPIError as error:
        engine.dispose()
        raise translate_database_error(engine, error) from None
    except Exception:
        engine.dispose()
        raise
    return engine
