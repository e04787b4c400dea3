"""The home's device token is kept out of the record: a 0600 file beside it, which no backup or
export carries; the home still syncs with it, an old record's token is moved there when opened,
and a record moved without it says to enrol again (db/device_token.py)."""

from __future__ import annotations

import shutil
import sqlite3
import stat
from pathlib import Path

from sqlalchemy import text

from db.database import open_database
from db.maintenance import backup as backup_of
from tests.app import clinician_records
from tests.app.clinic_world import checkpoint
from tests.cli import run_cli

jane_template = clinician_records.jane_template
TOKEN = "an-old-device-token-0123456789abcdef"


def home_file(engine) -> Path:
    return Path(engine.url.database)


def column(path: Path) -> str:
    with sqlite3.connect(path) as connection:
        return connection.execute("SELECT device_token FROM clinic_link").fetchone()[0]


def test_an_enrolled_home_keeps_its_token_in_an_owner_only_file_and_still_syncs(world, capsys, tmp_path):
    home = home_file(world.home_a)
    token_file = home.with_name(home.name + ".device-token")
    token = token_file.read_text()
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600 and len(token) >= 32
    assert column(home) == ""

    synced = run_cli(capsys, "sync", "--db", f"sqlite:///{home}")
    assert (synced.returncode, synced.stderr) == (0, ""), synced.stderr
    assert synced.stdout == "synced 1 session, prescriptions up to date\n"  # its session pushed with the token

    backup, export = tmp_path / "home-backup.db", tmp_path / "home.json"
    backup_of(world.home_a, backup)  # `db backup` at home asks a clinician's passphrase the home does not hold
    listed = run_cli(capsys, "export", "--patient", "pat-a", "--format", "json", "--deidentify", "-o", export,
                     "--db", f"sqlite:///{home}")  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    world.home_a.dispose()
    checkpoint(home)
    for copy in (backup, export, home):
        assert token.encode() not in copy.read_bytes(), copy


def test_an_old_record_s_token_moves_out_of_the_table_when_it_is_opened(migrated_template, tmp_path, capsys):
    """A home enrolled before (the token in clinic_link, revision 0008): the next command moves it."""
    home = tmp_path / "home.db"
    shutil.copyfile(migrated_template, home)
    with sqlite3.connect(home) as connection:
        connection.execute(
            "INSERT INTO clinic_link (id, server_url, device_token, patient_identifier, root_public_key, enrolled_at)"
            " VALUES (1, 'https://clinic.test', ?, 'pat-a', ?, '2026-01-01 00:00:00.000000')",
            (TOKEN, "a" * 64),
        )
        connection.execute("UPDATE alembic_version SET version_num = '0008'")
    checked = run_cli(capsys, "patient", "list", "--db", f"sqlite:///{home}")
    assert checked.returncode == 0, checked.stderr
    token_file = tmp_path / "home.db.device-token"
    assert token_file.read_text() == TOKEN and stat.S_IMODE(token_file.stat().st_mode) == 0o600
    assert column(home) == ""
    backup = tmp_path / "backup.db"
    engine = open_database(f"sqlite:///{home}")
    try:
        backup_of(engine, backup)  # `db backup` asks a clinician's passphrase: a home has none of its own
    finally:
        engine.dispose()
    for copy in (backup, home):
        assert TOKEN.encode() not in copy.read_bytes(), copy


def test_a_record_moved_without_its_token_file_is_told_to_enrol_again(world, capsys, tmp_path):
    world.home_a.dispose()
    checkpoint(home_file(world.home_a))
    moved = tmp_path / "elsewhere" / "home.db"
    moved.parent.mkdir()
    shutil.copyfile(home_file(world.home_a), moved)
    synced = run_cli(capsys, "sync", "--db", f"sqlite:///{moved}")
    assert synced.returncode == 2 and synced.stdout == ""
    assert synced.stderr.splitlines() == [
        f"exo-session sync: this record's device token ({moved}.device-token) is not there: a record moved or "
        "copied to another computer is enrolled again there (a new code from the clinic): "
        "exo-session enrol --server URL --code CODE"
    ]
    engine = open_database(f"sqlite:///{moved}")
    try:
        with engine.connect() as connection:  # nothing noted on the link: the clinic was not asked
            assert connection.execute(text("SELECT last_error, revoked_at FROM clinic_link")).one() == (None, None)
    finally:
        engine.dispose()
