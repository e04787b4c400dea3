"""Backups are complete SQLite copies, never written over the record; check reports integrity, revision and counts."""

import shutil
import sqlite3

import pytest
from sqlalchemy import text

from db import maintenance
from db.database import head_revision, open_database
from db.demo import generate_demo
from db.maintenance import backup, check
from db.store import session_samples
from protocols.atomic_write import OutputError


def test_a_backup_is_a_complete_sqlite_copy(engine, tmp_path):
    record = generate_demo(engine, 3, seed=2, session_minutes=0.2)
    report = check(engine)
    path = backup(engine, tmp_path / "backup.db")
    copy = open_database(f"sqlite:///{path}")
    copied = check(copy)
    assert copied.ok and copied.counts == report.counts and copied.revision == head_revision()
    assert copied.record_id == report.record_id and report.record_id is not None  # of the same record
    first = record.session_ids[0]
    assert (session_samples(copy, first)["t_s"] == session_samples(engine, first)["t_s"]).all()
    assert leftovers(tmp_path) == []


def test_check_reports_a_sound_current_database(engine):
    report = check(engine)
    assert report.ok and report.integrity == ["ok"] and report.revision == report.head
    assert report.counts["sessions"] == 0


def test_check_finds_broken_foreign_keys(tmp_path, migrated_template):
    shutil.copyfile(migrated_template, tmp_path / "r.db")
    engine = open_database(f"sqlite:///{tmp_path / 'r.db'}")
    with engine.begin() as connection:
        connection.execute(text("PRAGMA foreign_keys = OFF"))
        connection.execute(
            text("INSERT INTO comfort_reports (session_id, pain, reported_at) VALUES (77, 3, '2026-01-01 00:00:00')")
        )
    report = check(engine)
    assert not report.ok and any("foreign key" in line for line in report.integrity)


def test_a_backup_never_replaces_the_record_it_copies_nor_its_side_files(tmp_path, migrated_template):
    path = tmp_path / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}")
    generate_demo(engine, 1, seed=2, session_minutes=0.1)
    for target in (path, tmp_path / "record.db-wal", tmp_path / "record.db-journal"):
        with pytest.raises(OutputError, match="record") as refused:
            backup(engine, target)
        assert refused.value.bad_input
    assert check(engine).ok and check(engine).counts["sessions"] == 1
    assert not (tmp_path / "record.db-journal").exists() and leftovers(tmp_path) == []


def test_a_backup_never_replaces_the_default_record(engine, private_data_dir):
    default = private_data_dir / "exo-session.db"
    open_database(None).dispose()
    kept = default.read_bytes()
    with pytest.raises(OutputError, match="record"):
        backup(engine, default)
    assert default.read_bytes() == kept


def test_a_backup_replaces_an_older_backup(engine, tmp_path):
    generate_demo(engine, 1, seed=2, session_minutes=0.1)
    older = backup(engine, tmp_path / "backup.db")
    generate_demo(engine, 1, seed=3, session_minutes=0.1, patient_identifier="demo-002")
    assert backup(engine, older, force=True) == older
    assert check(open_database(f"sqlite:///{older}")).counts["patients"] == 2
    assert leftovers(tmp_path) == []


def test_a_backup_replaces_no_older_backup_unless_forced_and_never_another_records(engine, tmp_path):
    older = backup(engine, tmp_path / "backup.db")
    with pytest.raises(OutputError, match="--force") as refused:
        backup(engine, older)
    assert refused.value.bad_input
    another = open_database(f"sqlite:///{tmp_path / 'another.db'}")
    try:
        with pytest.raises(OutputError, match="another record") as refused:
            backup(another, older, force=True)
    finally:
        another.dispose()
    assert refused.value.bad_input and check(open_database(f"sqlite:///{older}")).ok


def test_a_backup_of_a_record_being_written_is_one_snapshot_copied_once(tmp_path, migrated_template, monkeypatch):
    """Another program commits between the copy's steps (a recorder, every second): the copy is
    the record as it was when the backup began, copied once, however often the record changes."""
    shutil.copyfile(migrated_template, tmp_path / "record.db")
    engine = open_database(f"sqlite:///{tmp_path / 'record.db'}")
    generate_demo(engine, 2, seed=2, session_minutes=0.2)
    monkeypatch.setattr(maintenance, "_BACKUP_STEP_PAGES", 1)
    before = check(engine).counts
    recorder = sqlite3.connect(tmp_path / "record.db")
    steps, writes = [], []

    def a_write_between_steps(done, total):
        steps.append(done)
        if len(writes) < 40:  # a bounded writer: the old backup began again after each of its commits
            recorder.execute(
                "INSERT INTO audit_log (at, actor, table_name, row_id, action, changes) "
                "VALUES ('2026-01-01 00:00:00', 'recorder', 'sessions', '1', 'update', '{}')"
            )
            recorder.commit()
            writes.append(done)

    try:
        path = backup(engine, tmp_path / "backup.db", a_write_between_steps)
    finally:
        recorder.close()
    copied = check(open_database(f"sqlite:///{path}"))
    assert copied.ok and copied.counts == before
    assert len(writes) > 5 and check(engine).counts["audit_log"] == before["audit_log"] + len(writes)
    assert steps == sorted(steps)  # never began again


def test_a_full_disk_during_a_backup_names_the_file_and_leaves_nothing(tmp_path, monkeypatch, migrated_template):
    """SQLite's own "database or disk is full", from a copy that may not grow past a few pages."""
    shutil.copyfile(migrated_template, tmp_path / "record.db")
    engine = open_database(f"sqlite:///{tmp_path / 'record.db'}")
    generate_demo(engine, 1, seed=2, session_minutes=0.1)
    connect = sqlite3.connect

    def small_disk(path, *args, **kwargs):
        connection = connect(path, *args, **kwargs)
        connection.execute("PRAGMA max_page_count = 2")
        return connection

    monkeypatch.setattr(maintenance.sqlite3, "connect", small_disk)
    target = tmp_path / "backup.db"
    with pytest.raises(OutputError) as failed:
        backup(engine, target)
    assert str(failed.value) == f"cannot write {target}: database or disk is full" and not failed.value.bad_input
    assert not target.exists() and leftovers(tmp_path) == []


def leftovers(folder):
    return [p.name for p in folder.iterdir() if "partial" in p.name]
