"""Health data at rest is its owner's alone: what the README's commands make, whatever the umask.

The data folder 0700; the record, its -wal and -shm, backups, identifying exports, a run's
samples and the server's request log 0600 from the first byte; a de-identified export follows
the umask. An old record or data folder that others could read is tightened when opened, with
one line saying so; one that cannot be (another account's) is opened with a warning.
Each test sets its umask (tests/conftest.py's is 077) and gives the previous one back.
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from db.database import open_database
from tests.app.clinic_world import start_server_process
from tests.cli import run_cli, run_signed
from tests.throwaway_tls import Tls, free_port, make_tls

PASSPHRASE = "jane's long passphrase"
PATIENT = "P-0001"


@contextmanager
def umask(mask: int) -> Iterator[None]:
    previous = os.umask(mask)
    try:
        yield
    finally:
        os.umask(previous)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def make_record(capsys) -> None:
    """The README's first commands on the default record (the test's data folder)."""
    two = f"{PASSPHRASE}\n{PASSPHRASE}\n"
    added = run_cli(capsys, "clinician", "add", "ot-jane", "--name", "Jane", "--admin", "--passphrase-stdin", stdin=two)
    assert added.returncode == 0, added.stderr
    patient = ("patient", "add", PATIENT, "--name", "Ann Example", "--birth-date", "1961-05-06", "--hand", "left")
    added = run_signed(capsys, PASSPHRASE, *patient)
    assert added.returncode == 0 and added.stderr == "", added.stderr


@pytest.mark.parametrize("mask", [0o000, 0o022], ids=["umask-000", "umask-022"])
def test_the_readme_commands_make_owner_only_files_and_a_deidentified_export_follows_the_umask(
    capsys, tmp_path, private_data_dir, mask
):
    out = tmp_path / "out"
    out.mkdir()
    with umask(mask):
        make_record(capsys)
        for fmt, name in [("json", "ann.json"), ("report", "ann.pdf"), ("csv", "ann.zip"), ("ics", "ann.ics")]:
            wrote = run_signed(capsys, PASSPHRASE, "export", "--patient", PATIENT, "--format", fmt, "-o", out / name)
            assert wrote.returncode == 0 and wrote.stderr == "", wrote.stderr
        for name in ("study.json", "study.ics"):
            fmt = name.rpartition(".")[2]
            wrote = run_cli(capsys, "export", "--patient", PATIENT, "--format", fmt, "--deidentify", "-o", out / name)
            assert wrote.returncode == 0 and wrote.stderr == "", wrote.stderr
        backed = run_signed(capsys, PASSPHRASE, "db", "backup", "-o", out / "backup.db")
        assert backed.returncode == 0 and backed.stderr == "", backed.stderr
    made = {path.relative_to(tmp_path).as_posix(): mode(path) for path in tmp_path.rglob("*")}
    side_files = {name: 0o600 for name in made if name.startswith("user-data/exo-session.db-")}  # still open here
    assert set(side_files) <= {"user-data/exo-session.db-wal", "user-data/exo-session.db-shm"}
    assert made == side_files | {
        "user-data": 0o700,
        "user-data/exo-session.db": 0o600,
        "out": made["out"],  # the test's own folder
        "out/ann.json": 0o600,
        "out/ann.pdf": 0o600,
        "out/ann.zip": 0o600,
        "out/ann.ics": 0o600,
        "out/backup.db": 0o600,
        "out/study.json": 0o666 & ~mask,
        "out/study.ics": 0o666 & ~mask,
    }


def test_the_record_s_wal_and_shm_are_owner_only_while_it_is_open(tmp_path):
    with umask(0o000):
        engine = open_database(f"sqlite:///{tmp_path / 'r.db'}")
        try:
            with engine.connect() as connection:
                connection.exec_driver_sql("SELECT count(*) FROM patients").all()
                modes = {p.name: mode(p) for p in tmp_path.iterdir()}
        finally:
            engine.dispose()
    assert modes == {"r.db": 0o600, "r.db-wal": 0o600, "r.db-shm": 0o600}


def test_a_backup_or_export_replacing_a_world_readable_file_is_owner_only(capsys, tmp_path):
    with umask(0o022):
        make_record(capsys)
        backup, export = tmp_path / "backup.db", tmp_path / "ann.json"
        assert run_signed(capsys, PASSPHRASE, "db", "backup", "-o", backup).returncode == 0
        export.write_text("an older export")
        backup.chmod(0o644)
        export.chmod(0o644)
        assert run_signed(capsys, PASSPHRASE, "db", "backup", "-o", backup, "--force").returncode == 0
        wrote = run_signed(capsys, PASSPHRASE, "export", "--patient", PATIENT, "--format", "json", "-o", export)
        assert wrote.returncode == 0, wrote.stderr
    assert (mode(backup), mode(export)) == (0o600, 0o600)


def test_an_old_world_readable_record_and_data_folder_are_tightened_when_opened_with_one_line_each(
    capsys, private_data_dir
):
    with umask(0o022):
        make_record(capsys)
        record = private_data_dir / "exo-session.db"
        private_data_dir.chmod(0o755)  # as exo-session before this made them
        record.chmod(0o644)
        listed = run_cli(capsys, "patient", "list")
        again = run_cli(capsys, "patient", "list")
    assert listed.returncode == 0 and PATIENT in listed.stdout
    assert listed.stderr.splitlines() == [
        f"exo-session: note: the data folder {private_data_dir} could be read by other accounts on this computer "
        "(mode 755): made private to you (mode 700)",
        f"exo-session: note: the record {record} could be read by other accounts on this computer "
        "(mode 644): made private to you (mode 600)",
    ]
    assert (mode(private_data_dir), mode(record)) == (0o700, 0o600)
    assert again.returncode == 0 and again.stderr == "" and again.stdout == listed.stdout


def test_a_record_that_cannot_be_tightened_is_opened_with_a_warning_naming_the_risk(capsys, tmp_path, monkeypatch):
    """Another account's record (chmod refused: EPERM), given with --db: read, and the risk said once."""
    with umask(0o022):
        shutil.copyfile(_new_record(tmp_path / "theirs.db"), tmp_path / "shared.db")
    url = f"sqlite:///{tmp_path / 'shared.db'}"

    def refused(path, mode, *args, **kwargs):
        raise PermissionError(1, "Operation not permitted", str(path))

    monkeypatch.setattr(os, "chmod", refused)
    listed = run_cli(capsys, "patient", "list", "--db", url)
    assert listed.returncode == 0, listed.stderr
    assert listed.stderr.splitlines() == [
        f"exo-session: warning: the record {tmp_path / 'shared.db'} can be read by other accounts on this "
        "computer (mode 644) and cannot be made private (Operation not permitted): they can read the patients' "
        f"health data in it; its owner can run: chmod go= {tmp_path / 'shared.db'}"
    ]
    assert mode(tmp_path / "shared.db") == 0o644


def _new_record(path: Path) -> Path:
    open_database(f"sqlite:///{path}").dispose()
    return path


# --- the clinic server's key and log -----------------------------------------------------------


@pytest.fixture
def open_key_tls(tmp_path) -> Tls:
    return make_tls(tmp_path)


@pytest.mark.parametrize("key_mode", [0o644, 0o640, 0o604], ids=["644", "640", "604"])
def test_the_server_refuses_a_tls_key_that_other_accounts_may_read(capsys, tmp_path, open_key_tls, key_mode):
    open_key_tls.key_file.chmod(key_mode)
    tls = ["--tls-cert", open_key_tls.cert_file, "--tls-key", open_key_tls.key_file]
    ran = run_cli(capsys, "server", "--listen", "0.0.0.0:8443", *tls, "--db", f"sqlite:///{tmp_path / 'c.db'}")
    assert ran.returncode == 2 and ran.stdout == ""
    assert ran.stderr.splitlines() == [
        f"exo-session server: --tls-key {open_key_tls.key_file}: other accounts on this computer may read this "
        f"private key (mode {key_mode:o}): make it its owner's alone (chmod 600 {open_key_tls.key_file}) "
        "and start the server again"
    ]


def test_the_server_s_request_log_is_owner_only_whatever_the_umask(tmp_path, open_key_tls):
    old_log = tmp_path / "old.log"
    old_log.write_text("a line from before\n")
    old_log.chmod(0o644)
    for log in (tmp_path / "new.log", old_log):
        with umask(0o000):
            server = start_server_process(f"sqlite:///{tmp_path / 'c.db'}", free_port(), open_key_tls, log)
        try:
            assert mode(log) == 0o600
        finally:
            server.terminate()
            server.communicate(timeout=60)
    assert "a line from before" in old_log.read_text()
