"""Where the record is (`--db URL`, EXO_SESSION_DB), as a hostile tester gives it.

Each URL that no record can live at is one line naming --db and why, exit 2, and nothing is
made where it points: no database, no journal beside a device, no tables added to another
program's database. A record that can be used is used as before.
"""

from __future__ import annotations

import os
import sqlite3
import stat
import subprocess
from pathlib import Path

import pytest

from tests.cli import run_cli

IN_MEMORY = ["sqlite:///", "sqlite://", "sqlite:///:memory:"]


def refused(capsys, *argv: str, words: tuple[str, ...]) -> str:
    code, out, err = run_cli(capsys, *argv, stdin="a passphrase long enough\n" * 2)
    assert (code, out) == (2, ""), (code, out, err)
    assert err.count("\n") == 1 and "unexpected" not in err and "Warning" not in err, err
    for word in words:
        assert word in err, err
    return err


@pytest.mark.parametrize("url", IN_MEMORY)
def test_an_in_memory_record_is_refused_before_anyone_is_added_to_it(url, capsys):
    """It said "added", and the next command found nobody."""
    refused(
        capsys,
        "clinician",
        "add",
        "ot-jane",
        "--name",
        "Jane",
        "--admin",
        "--passphrase-stdin",
        "--db",
        url,
        words=("--db", "in-memory", "sqlite:///path/to/file.db"),
    )


@pytest.mark.parametrize("url", IN_MEMORY)
def test_an_in_memory_record_from_the_environment_is_refused_too(url, monkeypatch, capsys):
    monkeypatch.setenv("EXO_SESSION_DB", url)
    refused(capsys, "patient", "list", words=("in-memory",))


def test_a_device_as_the_record_is_refused_and_nothing_is_made_beside_it(tmp_path, capsys):
    """sqlite:////dev/null was exit 1 ("disk I/O error") and left /dev/null-journal."""
    device = tmp_path / "null"
    try:
        os.mknod(device, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except PermissionError:
        device = Path("/dev/null")  # not root: the system's own, which we cannot harm
    beside = sorted(device.parent.iterdir())
    refused(capsys, "patient", "list", "--db", f"sqlite:///{device}", words=(str(device), "not a regular file"))
    assert sorted(device.parent.iterdir()) == beside


def test_a_fifo_as_the_record_is_refused_without_waiting(tmp_path, capsys):
    fifo = tmp_path / "record.db"
    os.mkfifo(fifo)
    refused(capsys, "patient", "list", "--db", f"sqlite:///{fifo}", words=(str(fifo), "not a regular file"))


def test_a_folder_as_the_record_is_refused(tmp_path, capsys):
    refused(capsys, "patient", "list", "--db", f"sqlite:///{tmp_path}", words=(str(tmp_path), "is a folder"))


@pytest.mark.parametrize("url", ["sqlite:///{tmp}/a\0.db", "postgresql://host\0/record", "sqlite:///{tmp}/a\n.db"])
def test_a_control_character_in_the_url_is_one_line(url, tmp_path, capsys):
    """A NUL was "unexpected ValueError: embedded null byte"; a line break made a file of that name."""
    err = refused(capsys, "patient", "list", "--db", url.format(tmp=tmp_path), words=("--db", "control characters"))
    assert "\\x00" in err or "\\n" in err  # shown escaped, on its line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option", ["mode=ro", "uri=true", "timeout=5"])
def test_a_sqlite_url_with_options_is_refused_rather_than_half_obeyed(option, tmp_path, capsys):
    """?mode=ro printed two lines of SAWarning and opened the record for writing all the same."""
    refused(
        capsys,
        "patient",
        "list",
        "--db",
        f"sqlite:///{tmp_path / 'r.db'}?{option}",
        words=("--db", f"?{option.split('=')[0]}=", "takes no options"),
    )
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "url, words",
    [
        ("postgresql://junk:@@:x/y", ("not a database URL",)),
        ("postgresql+psycopg://localhost:99999/record", ("port 99999", "1 to 65535")),
        ("mysql://host/record", ("SQLite or PostgreSQL",)),
        ("oracle+nodriver://host/record", ("SQLite or PostgreSQL",)),
    ],
)
def test_a_url_no_record_can_be_at_is_one_line_exit_2(url, words, capsys):
    refused(capsys, "patient", "list", "--db", url, words=("--db", *words))


def test_a_missing_folder_is_refused_and_not_made(tmp_path, capsys):
    refused(capsys, "patient", "list", "--db", f"sqlite:///{tmp_path / 'no' / 'r.db'}", words=("does not exist", "no"))
    assert not (tmp_path / "no").exists()


def test_another_programs_database_is_refused_and_gains_no_tables(tmp_path, capsys):
    """It was migrated: its file gained exo-session's sixteen tables beside its own."""
    other = tmp_path / "places.sqlite"
    with sqlite3.connect(other) as connection:
        connection.execute("CREATE TABLE bookmarks (url TEXT)")
    connection.close()
    for command in (["patient", "list"], ["db", "upgrade"], ["db", "check"]):
        refused(capsys, *command, "--db", f"sqlite:///{other}", words=(str(other), "not an exo-session database"))
    with sqlite3.connect(other) as connection:
        assert connection.execute("SELECT name FROM sqlite_master").fetchall() == [("bookmarks",)]
    connection.close()


def test_a_file_of_random_bytes_is_refused(tmp_path, capsys):
    junk = tmp_path / "r.db"
    junk.write_bytes(os.urandom(4096))
    refused(capsys, "patient", "list", "--db", f"sqlite:///{junk}", words=(str(junk), "not an exo-session database"))


def test_an_empty_file_becomes_a_new_record(tmp_path, capsys):
    """What mktemp makes: SQLite takes an empty file as an empty database."""
    empty = tmp_path / "r.db"
    empty.touch()
    code, out, err = run_cli(capsys, "patient", "list", "--db", f"sqlite:///{empty}")
    assert code == 0 and "no patients yet" in out, err


def test_a_tilde_is_the_home_folder_as_everywhere_else(tmp_path, monkeypatch, capsys):
    """The path's checks expanded it; SQLite did not ("unable to open database file", exit 1)."""
    monkeypatch.setenv("HOME", str(tmp_path))
    code, _, err = run_cli(capsys, "patient", "list", "--db", "sqlite:///~/r.db")
    assert code == 0, err
    assert (tmp_path / "r.db").is_file()


@pytest.fixture
def read_only_folder(tmp_path, demo_template, monkeypatch):
    """A folder on a read-only bind mount holding a copy of the demo record; where mounting is not
    allowed (not root), a folder that os.access says may not be written."""
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "record.db").write_bytes(Path(demo_template).read_bytes())
    mount = ["mount", "--bind", "-o", "ro", folder, folder]
    if os.geteuid() == 0 and subprocess.run(mount, capture_output=True, check=False).returncode == 0:
        yield folder
        subprocess.run(["umount", str(folder)], check=True)
        return
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda path, mode: False if str(path).startswith(str(folder)) else real_access(path, mode)
    )
    yield folder


@pytest.mark.parametrize("name", ["record.db", "new.db"])
def test_a_record_in_a_folder_that_cannot_be_written_is_one_line_exit_2(name, read_only_folder, capsys):
    """It was "cannot use the database: unable to open database file", exit 1."""
    url = f"sqlite:///{read_only_folder / name}"
    refused(capsys, "patient", "list", "--db", url, words=(str(read_only_folder), "cannot write", "-wal"))


@pytest.mark.parametrize("rig", ["", " "])
def test_an_empty_rig_is_one_line_exit_2(rig, capsys):
    """`run --rig ""` reached the serial port: "cannot open : could not open port", exit 1."""
    refused(capsys, "run", "--rig", rig, "--protocol", "tendon-glide-standard", words=("--rig", "sim", "/dev/ttyACM0"))


def test_a_usable_record_still_opens(demo_template, tmp_path, capsys):
    record = tmp_path / "record.db"
    record.write_bytes(Path(demo_template).read_bytes())
    code, out, err = run_cli(capsys, "patient", "list", "--db", f"sqlite+pysqlite:///{record}")
    assert code == 0 and "demo-001" in out, err


@pytest.mark.parametrize("side", ["-wal", "-shm", "-journal"])
def test_a_side_file_of_a_database_is_no_record(side, demo_template, tmp_path, capsys):
    """An empty -shm (a program has the record open and has not written yet) became a database."""
    record = tmp_path / "record.db"
    record.write_bytes(Path(demo_template).read_bytes())
    beside = Path(f"{record}{side}")
    beside.touch()
    refused(
        capsys, "patient", "list", "--db", f"sqlite:///{beside}", words=(str(beside), "SQLite database", "not a record")
    )
    assert beside.read_bytes() == b""
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([record.name, beside.name])
