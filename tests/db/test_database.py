"""Opening the record: migrations from the package, SQLite settings, UTC, refusing newer schemas."""

import itertools
import sqlite3
import subprocess
import time
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import text

from db.database import current_revisions, head_revision, open_database
from db.engine import database_url
from db.errors import InvalidRecordError, NewerSchemaError
from db.models import Base
from db.store import add_patient, get_patient
from tests.db.at_once import CONTEXT, at_once, connect_once_go_exists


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
        connection.execute(
            text("CREATE TABLE probe (at TIMESTAMP WITH TIME ZONE)")
            if engine.dialect.name == "postgresql"
            else text("CREATE TABLE probe (at DATETIME)")
        )
    from sqlalchemy import Column, MetaData, Table, insert, select

    from db.types import UTCDateTime

    probe = Table("probe", MetaData(), Column("at", UTCDateTime()))
    with engine.begin() as connection:
        connection.execute(insert(probe), {"at": datetime(2026, 3, 1, 10, 0, tzinfo=paris)})
        back = connection.execute(select(probe.c.at)).scalar()
        assert back == datetime(2026, 3, 1, 9, 0, tzinfo=UTC) and back.tzinfo == UTC
        with pytest.raises(Exception, match="naive datetime"):
            connection.execute(insert(probe), {"at": datetime(2026, 3, 1, 10, 0)})


def test_a_newer_schema_is_refused_and_left_untouched(database_url):
    engine = open_database(database_url)
    with engine.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = '9999_from_the_future'"))
    engine.dispose()
    with pytest.raises(NewerSchemaError, match=r"9999_from_the_future.*newer exo-session"):
        open_database(database_url)
    from db.engine import create_record_engine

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

    assert head_revision() == HEAD_REVISION


def test_a_database_at_0001_upgrades_to_the_passphrase_column_keeping_its_clinicians(tmp_path):
    from alembic import command

    from db.database import alembic_config
    from db.engine import create_record_engine
    from db.store import get_clinician

    url = f"sqlite:///{tmp_path / 'old.db'}"
    old = create_record_engine(url)
    with old.begin() as connection:
        command.upgrade(alembic_config(connection), "0001")
        connection.execute(
            text(
                "INSERT INTO clinicians (identifier, name, created_at) "
                "VALUES ('ot-jane', 'Jane', '2026-01-01 00:00:00.000000')"
            )
        )
    old.dispose()
    engine = open_database(url)
    clinician = get_clinician(engine, "ot-jane")
    assert clinician.name == "Jane" and clinician.passphrase_hash is None
    assert current_revisions(engine) == (head_revision(),)
    engine.dispose()


def test_a_locked_record_is_reported_after_one_wait_for_the_lock(tmp_path, monkeypatch):
    """Each connection waits out the busy timeout (2 s) on a locked file: the user hears after one."""
    import sqlite3

    from db import engine as record_engine
    from db.errors import DatabaseUnavailableError

    path = tmp_path / "record.db"
    open_database(f"sqlite:///{path}").dispose()
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("PRAGMA locking_mode = EXCLUSIVE")
    holder.execute("BEGIN EXCLUSIVE")
    holder.execute("UPDATE alembic_version SET version_num = version_num")
    connections = []
    pragmas = record_engine._sqlite_pragmas
    monkeypatch.setattr(record_engine, "_sqlite_pragmas", lambda *a: (connections.append(1), pragmas(*a)))
    try:
        with pytest.raises(DatabaseUnavailableError, match="locked by another program"):
            open_database(f"sqlite:///{path}")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert len(connections) == 1


# --- a new record opened by several programs at once -------------------------------------------

TOGETHER = 8


def _at_once(folder: Path, *argv: str) -> list[subprocess.CompletedProcess]:
    """`exo-session ARGV` in TOGETHER real processes let go at the same instant."""
    return at_once(folder, TOGETHER, list(argv))


def _all_succeeded(results) -> None:
    failures = [(r.returncode, r.stderr.strip()) for r in results if r.returncode != 0 or r.stderr.strip()]
    assert failures == [], failures


def test_programs_connecting_to_one_new_file_at_the_same_moment_all_turn_it_to_wal(tmp_path):
    """A new file turns to WAL under its exclusive lock, which SQLite refuses at once (no busy
    wait) while another connection holds a shared one: before the switch was tried again, 7 of
    60 rounds of eight such programs had some say "database is locked". They are let go 50 ms
    after they start, not once all are ready as `at_once` does: the race shows when some are
    still opening while another switches (with the all-ready start, 5 runs of 24 rounds missed it)."""
    for round_ in range(12):
        folder = tmp_path / str(round_)
        folder.mkdir()
        url, go = f"sqlite:///{folder / 'record.db'}", folder / "go"
        children = [CONTEXT.Process(target=connect_once_go_exists, args=(url, go)) for _ in range(TOGETHER)]
        for child in children:
            child.start()
        time.sleep(0.05)
        go.touch()
        for child in children:
            child.join(timeout=60)
        assert [child.exitcode for child in children] == [0] * TOGETHER, f"round {round_}"
        with sqlite3.connect(folder / "record.db") as raw:
            assert raw.execute("PRAGMA journal_mode").fetchone() == ("wal",)
        raw.close()


def test_a_new_record_opened_by_eight_programs_at_once_is_migrated_once(database_url, tmp_path):
    _all_succeeded(_at_once(tmp_path, "patient", "list", "--db", database_url))
    engine = open_database(database_url)
    assert current_revisions(engine) == (head_revision(),)
    engine.dispose()


def test_a_program_opening_a_record_that_another_is_migrating_waits_for_the_migration_to_end(tmp_path, monkeypatch):
    """However long the other program's migration takes on a busy computer: the busy timeout (50 ms
    here) is a writer's wait, not the migration's. While the opener waits, a writer's wait for the
    same lock runs out (`refused`); the opener goes on waiting, and migrates once the lock is free."""
    import threading

    from sqlalchemy.exc import OperationalError

    import db.database as database_module
    from db import engine as record_engine

    monkeypatch.setattr(record_engine, "SQLITE_BUSY_TIMEOUT_MS", 50)
    path = tmp_path / "record.db"
    url = f"sqlite:///{path}"
    migrating = sqlite3.connect(path, isolation_level=None)  # the other program, mid-migration of a new record
    migrating.execute("PRAGMA journal_mode = WAL")
    migrating.execute("BEGIN IMMEDIATE")
    waiting, opened, failed = threading.Event(), [], []
    begin_writing = database_module.begin_writing

    def begin_writing_once_waiting(connection, *args, **kwargs):
        waiting.set()
        begin_writing(connection, *args, **kwargs)

    monkeypatch.setattr(database_module, "begin_writing", begin_writing_once_waiting)

    def open_it():
        try:
            opened.append(open_database(url))
        except Exception as error:
            failed.append(error)

    opener = threading.Thread(target=open_it)
    try:
        opener.start()
        assert waiting.wait(60), "the opener never asked for the write lock"
        writer = record_engine.create_record_engine(url)
        with pytest.raises(OperationalError, match="locked") as refused, writer.connect() as connection:
            record_engine.begin_writing(connection)
        writer.dispose()
    finally:
        migrating.execute("ROLLBACK")
        migrating.close()
        opener.join(timeout=60)
    assert refused.value is not None and not opener.is_alive()
    assert failed == [] and len(opened) == 1
    assert current_revisions(opened[0]) == (head_revision(),)
    opened[0].dispose()


def test_eight_recorded_runs_of_one_patient_started_at_once_store_one_protocol_version_and_never_overlap(
    database_url, tmp_path, admin_rows
):
    """Eight programs migrating and recording at once: one protocol version; for the one patient,
    each run either records a whole session or is refused, naming the one running (exit 2), and
    no two sessions overlap in time (one session at a time)."""
    from db.models import ProtocolVersion, TherapySession
    from tests.db.conftest import add_admin
    from tests.db.test_record_faults import DRILL, prescribe_drill

    drill = tmp_path / "drill.toml"
    drill.write_text(DRILL)
    engine = open_database(database_url)
    add_patient(engine, "p-1", "Ann Example")
    prescribe_drill(engine, add_admin(engine, admin_rows))
    engine.dispose()
    results = _at_once(
        tmp_path, "run", "--protocol", str(drill), "--fast", "--patient", "p-1", "--json", "--db", database_url
    )
    refused = [r for r in results if r.returncode == 2]
    assert all("a session is already running for patient p-1" in r.stderr for r in refused), refused
    _all_succeeded([r for r in results if r.returncode != 2])
    engine = open_database(database_url)
    with engine.connect() as connection:
        versions = connection.execute(text(f"SELECT count(*) FROM {ProtocolVersion.__tablename__}")).scalar()
        sessions = connection.execute(
            text(f"SELECT status, started_at, ended_at FROM {TherapySession.__tablename__} ORDER BY started_at")
        ).all()
    engine.dispose()
    assert versions == 1 and [s.status for s in sessions] == ["completed"] * (TOGETHER - len(refused))
    assert all(earlier.ended_at <= later.started_at for earlier, later in itertools.pairwise(sessions))


def test_a_protocol_version_stored_by_another_program_between_our_look_and_our_insert_is_returned(engine, signer):
    """What two runs starting at once do: both look, neither finds it, both insert the same content."""
    from sqlalchemy import event

    from db.audit import RecordSession
    from db.store import protocol_versions, store_protocol_version
    from tests.db.helpers import PROTOCOL

    other, stored_by_the_other = create_engine_like(engine), []

    def the_other_program_stores_it_first(session, flush_context, instances):
        if session.bind is engine and not stored_by_the_other:
            stored_by_the_other.append(
                store_protocol_version(other, PROTOCOL["name"], PROTOCOL["version"], PROTOCOL, signer=signer)
            )

    event.listen(RecordSession, "before_flush", the_other_program_stores_it_first)
    try:
        row = store_protocol_version(engine, PROTOCOL["name"], PROTOCOL["version"], PROTOCOL, signer=signer)
    finally:
        event.remove(RecordSession, "before_flush", the_other_program_stores_it_first)
        other.dispose()
    assert stored_by_the_other
    (stored,) = protocol_versions(engine)
    assert row.id == stored.id and row.content == PROTOCOL


def create_engine_like(engine):
    from db.engine import create_record_engine

    return create_record_engine(engine.url.render_as_string(hide_password=False))
