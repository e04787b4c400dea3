"""protocols.atomic_write: a file is written whole or not at all, and a protected one never."""

from __future__ import annotations

import errno
import fcntl
import os
import pickle
import sqlite3
import stat

import pytest

from protocols.atomic_write import OutputError, atomic_path, write_atomically


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if "partial" in p.name)


def test_a_write_that_fails_midway_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old")

    def fails(out):
        out.write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError) as raised:
        write_atomically(target, fails)
    assert str(raised.value) == f"cannot write {target}: No space left on device"
    assert not raised.value.bad_input and raised.value.errno == errno.ENOSPC
    assert target.read_text() == "old" and leftovers(tmp_path) == []


def test_anything_else_a_writer_raises_reaches_the_caller_as_it_is(tmp_path):
    target = tmp_path / "out.csv"

    def cancelled(out):
        out.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomically(target, cancelled)
    assert not target.exists() and leftovers(tmp_path) == []


def test_a_protected_file_is_refused_by_any_of_its_names(tmp_path):
    record = tmp_path / "record.db"
    record.write_bytes(b"precious")
    (tmp_path / "same-folder").symlink_to(tmp_path)
    os.link(record, tmp_path / "hard-link")
    protected = {record: "it is the record", tmp_path / "record.db-wal": "it is the record's -wal file"}
    for name in (
        record,
        tmp_path / "same-folder" / "record.db",
        tmp_path / "hard-link",
        tmp_path / "record.db-wal",
        tmp_path / "same-folder" / ".." / tmp_path.name / "record.db-wal",
    ):
        with pytest.raises(OutputError, match="it is the record") as raised:
            write_atomically(name, lambda out: out.write(b"export"), protected=protected)
        assert raised.value.bad_input
    assert record.read_bytes() == b"precious" and not (tmp_path / "record.db-wal").exists()


def test_an_sqlite_database_is_replaced_only_where_the_caller_allows_it(tmp_path):
    old = tmp_path / "old.db"
    sqlite3.connect(old).execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(OutputError, match="SQLite database"):
        write_atomically(old, lambda out: out.write(b"an export"))
    assert write_atomically(old, lambda out: out.write(b"a newer backup"), may_replace_database=True) == old
    assert old.read_bytes() == b"a newer backup"


def test_a_temporary_file_a_killed_writer_left_is_removed_but_not_a_living_writers(tmp_path):
    target = tmp_path / "out.json"
    abandoned = tmp_path / ".out.json.0badcafe.partial"
    abandoned.write_bytes(b"half of an old export")
    (tmp_path / ".out.json.0badcafe.partial-journal").write_bytes(b"its journal")
    living = tmp_path / ".out.json.1234abcd.partial"
    with open(living, "wb") as other_writer:
        fcntl.flock(other_writer, fcntl.LOCK_EX)
        write_atomically(target, lambda out: out.write(b"{}"))
        assert leftovers(tmp_path) == [living.name]
    assert target.read_bytes() == b"{}"


def test_a_writer_by_path_gets_a_temporary_path_that_becomes_the_file(tmp_path):
    target = tmp_path / "copy.db"
    with atomic_path(target) as temporary:
        assert temporary.parent == tmp_path and temporary != target
        with sqlite3.connect(temporary) as copy:
            copy.execute("CREATE TABLE t (x)")
        copy.close()
        assert not target.exists()
    assert sqlite3.connect(target).execute("SELECT count(*) FROM t").fetchone() == (0,)
    assert leftovers(tmp_path) == []


def test_a_writer_by_path_that_fails_leaves_nothing(tmp_path):
    target = tmp_path / "copy.db"
    target.write_bytes(b"old")
    with pytest.raises(sqlite3.OperationalError), atomic_path(target) as temporary:
        sqlite3.connect(temporary).execute("no such statement")
    assert target.read_bytes() == b"old" and leftovers(tmp_path) == []


@pytest.fixture
def null_device(tmp_path):
    """A character device like /dev/null (mknod needs root; the system's own otherwise)."""
    try:
        os.mknod(tmp_path / "null", stat.S_IFCHR | 0o666, os.makedev(1, 3))
        return tmp_path / "null"
    except PermissionError:
        return "/dev/null"


def test_a_writer_by_path_onto_a_device_writes_into_the_device(null_device):
    with atomic_path(null_device) as staged:
        staged.write_bytes(b"discarded")
        assert staged.parent != os.path.dirname(null_device)
    assert stat.S_ISCHR(os.stat(null_device).st_mode) and not staged.exists()


def test_an_output_error_from_a_worker_process_arrives_whole():
    """A plot that fails in a command's pool of processes is said as it would be here."""
    refused = OutputError("/plots/pi-step.png", "No space left on device", bad_input=False, code=28)
    refused.option = "--out-dir"
    arrived = pickle.loads(pickle.dumps(refused))
    assert isinstance(arrived, OutputError) and (arrived.bad_input, arrived.errno) == (False, 28)
    assert str(arrived) == "argument --out-dir: cannot write /plots/pi-step.png: No space left on device"
