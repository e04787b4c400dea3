"""Opening the record: migrations from the package, SQLite settings, UTC, refusing newer schemas."""

from datetime import datetime, timedelta, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import text

from db.database import current_revisions, database_url, head_revision, open_database
from db.errors import InvalidRecordError, NewerSchemaError
from db.models import Base
from db.store import add_patient, get_patient


def test_the_migrations_build_exactly_the_models(engine):
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection, opts={"compare_type": True}), Base.metadata)
    assert diff == []
    assert current_revisions(engine) == (head_revision(),)


def test_opening_twice_is_harmless_and_keeps_the_data(database_url):
    first = open_database(database_url)
    add_patient(first, "p-1", "Ann Example")
    first.dispose()
    again = open_database(database_url)
    assert get_patient(again, "p-1").name == "Ann Example"
    again.dispose()


def test_sqlite_is_opened_in_wal_with_foreign_keys_and_full_sync(tmp_path):
    engine = open_database(f"sqlite:///{tmp_path / 'r.db'}")
    with engine.connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL


def test_the_default_database_lives_in_the_data_dir(private_data_dir):
    url = database_url(None)
    assert url == f"sqlite:///{private_data_dir / 'exo-session.db'}"
    open_database().dispose()
    assert (private_data_dir / "exo-session.db").exists()


def test_exo_session_db_selects_another_database(tmp_path, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_DB", f"sqlite:///{tmp_path / 'other.db'}")
    open_database().dispose()
    assert (tmp_path / "other.db").exists()


def test_datetimes_come_back_aware_utc_and_naive_ones_are_refused(engine):
    paris = timezone(timedelta(hours=1))
    with engine.begin() as connection:
        connection.execute(text("CREATE TABLE probe (at TIMESTAMP WITH TIME ZONE)") if engine.dialect.name == "postgresql"
                           else text("CREATE TABLE probe (at DATETIME)"))
    from sqlalchemy import Column, MetaData, Table, insert, select

    from db.types import UTCDateTime

    probe = Table("probe", MetaData(), Column("at", UTCDateTime()))
    with engine.begin() as connection:
        connection.execute(insert(probe), {"at": datetime(2026, 3, 1, 10, 0, tzinfo=paris)})
        back = connection.execute(select(probe.c.at)).scalar()
        assert back == datetime(2026, 3, 1, 9, 0, tzinfo=timezone.utc) and back.tzinfo == timezone.utc
        with pytest.raises(Exception, match="naive datetime"):
            connection.execute(insert(probe), {"at": datetime(2026, 3, 1, 10, 0)})


def test_a_newer_schema_is_refused_and_left_untouched(database_url):
    engine = open_database(database_url)
    with engine.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = '9999_from_the_future'"))
    engine.dispose()
    with pytest.raises(NewerSchemaError, match="9999_from_the_future.*newer exo-session"):
        open_database(database_url)
    from db.database import create_record_engine

    raw = create_record_engine(database_url)
    with raw.connect() as connection:
        assert connection.execute(text("SELECT version_num FROM alembic_version")).scalar() == "9999_from_the_future"
    raw.dispose()


def test_a_missing_folder_or_a_bad_url_is_bad_input(tmp_path):
    with pytest.raises(InvalidRecordError, match="does not exist"):
        open_database(f"sqlite:///{tmp_path / 'nowhere' / 'r.db'}")
    with pytest.raises(InvalidRecordError, match="not a database URL"):
        open_database("not a url")


def test_the_fast_path_head_revision_is_alembic_s_head():
    from db.database import HEAD_REVISION

    assert HEAD_REVISION == head_revision()


def test_a_database_at_0001_upgrades_to_the_passphrase_column_keeping_its_clinicians(tmp_path):
    from alembic import command

    from db.database import alembic_config, create_record_engine
    from db.store import get_clinician

    url = f"sqlite:///{tmp_path / 'old.db'}"
    old = create_record_engine(url)
    with old.begin() as connection:
        command.upgrade(alembic_config(connection), "0001")
        connection.execute(text("INSERT INTO clinicians (identifier, name, created_at) "
                                "VALUES ('ot-jane', 'Jane', '2026-01-01 00:00:00.000000')"))
    old.dispose()
    engine = open_database(url)
    clinician = get_clinician(engine, "ot-jane")
    assert clinician.name == "Jane" and clinician.passphrase_hash is None
    assert current_revisions(engine) == (head_revision(),)
    engine.dispose()


def test_a_locked_record_is_reported_after_one_wait_for_the_lock(tmp_path, monkeypatch):
    """Each connection waits out the busy timeout (2 s) on a locked file: the user hears after one."""
    import sqlite3

    from db import database
    from db.errors import DatabaseUnavailableError

    path = tmp_path / "record.db"
    open_database(f"sqlite:///{path}").dispose()
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("PRAGMA locking_mode = EXCLUSIVE")
    holder.execute("BEGIN EXCLUSIVE")
    holder.execute("UPDATE alembic_version SET version_num = version_num")
    connections = []
    pragmas = database._sqlite_pragmas
    monkeypatch.setattr(database, "_sqlite_pragmas", lambda *a: (connections.append(1), pragmas(*a)))
    try:
        with pytest.raises(DatabaseUnavailableError, match="locked by another program"):
            open_database(f"sqlite:///{path}")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert len(connections) == 1
