"""Backups are complete SQLite copies; check reports integrity, revision and counts."""

from sqlalchemy import text

from db.database import head_revision, open_database
from db.demo import generate_demo
from db.maintenance import backup, check
from db.store import session_samples


def test_a_backup_is_a_complete_sqlite_copy(engine, tmp_path):
    record = generate_demo(engine, 3, seed=2, session_minutes=0.2)
    report = check(engine)
    path = backup(engine, tmp_path / "backup.db")
    copy = open_database(f"sqlite:///{path}")
    copied = check(copy)
    assert copied.ok and copied.counts == report.counts and copied.revision == head_revision()
    first = record.session_ids[0]
    assert (session_samples(copy, first)["t_s"] == session_samples(engine, first)["t_s"]).all()
    assert not list(tmp_path.glob("*.partial"))


def test_check_reports_a_sound_current_database(engine):
    report = check(engine)
    assert report.ok and report.integrity == ["ok"] and report.revision == report.head
    assert report.counts["sessions"] == 0


def test_check_finds_broken_foreign_keys(tmp_path):
    engine = open_database(f"sqlite:///{tmp_path / 'r.db'}")
    with engine.begin() as connection:
        connection.execute(text("PRAGMA foreign_keys = OFF"))
        connection.execute(text("INSERT INTO comfort_reports (session_id, pain, reported_at) VALUES (77, 3, '2026-01-01 00:00:00')"))
    report = check(engine)
    assert not report.ok and any("foreign key" in line for line in report.integrity)
