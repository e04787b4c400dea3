"""Every file a command writes: whole or not at all, never onto the record, never past a device.

Hostile targets are made for real where this machine allows it (as root): private device nodes
with /dev/null's and /dev/full's numbers (a bug that replaces a device replaces ours, never the
system's), a read-only bind mount and a full tmpfs. Where it does not, the nearest stand-in is
used instead and named in the fixture's docstring.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pytest

from db.database import open_database
from db.demo import DEMO_PASSPHRASE, demo_signer, generate_demo
from db.store import add_patient, prescribe_protocol
from protocols import protocol_to_toml, resolve_protocol, validate_protocol
from tests.cli import run_cli

PATIENT = "demo-001"


@dataclass(frozen=True)
class Record:
    path: Path

    @property
    def url(self) -> str:
        return f"sqlite:///{self.path}"


@pytest.fixture(scope="session")
def record_template(tmp_path_factory, short_protocol) -> Path:
    """The demo patient's record, with the short protocol prescribed too (for `run --patient`)."""
    path = tmp_path_factory.mktemp("outputs") / "template.db"
    engine = open_database(f"sqlite:///{path}")
    generate_demo(engine, 2, seed=1, session_minutes=0.1, patient_identifier=PATIENT)
    short = resolve_protocol(str(short_protocol))
    content = short.model_dump(mode="json")
    starts = datetime(2026, 1, 1, tzinfo=UTC)
    prescribe_protocol(
        engine, PATIENT, short.name, short.version, content, "FREQ=DAILY", starts, signer=demo_signer(engine)
    )
    engine.dispose()
    return path


@pytest.fixture
def record(record_template, tmp_path) -> Record:
    path = tmp_path / "record.db"
    shutil.copyfile(record_template, path)
    return Record(path)


@pytest.fixture(scope="session")
def short_protocol(tmp_path_factory) -> Path:
    """One full-range repetition without warm-up: a run that takes little time on the synthetic clock."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(name="tendon-glide-short", repetitions=1, warmup_cycles=0, rest_s=2)
    path = tmp_path_factory.mktemp("protocols") / "short.toml"
    path.write_text(protocol_to_toml(validate_protocol(data, "test")))
    return path


def writer_args(command: str, out: Path | str, record: Record, protocol: Path) -> list[str]:
    """The arguments of `command` writing `out` (the record's commands on `record`); an identifying
    export and a backup read the demo clinician's passphrase from stdin (run_writer gives it)."""
    args = _writer_args(command, str(out), record, protocol)
    return [*args, "--passphrase-stdin"] if command.startswith(("export", "db backup")) else args


def run_writer(capsys, *argv: str):
    return run_cli(capsys, *argv, stdin=DEMO_PASSPHRASE + "\n")


def _writer_args(command: str, out: str, record: Record, protocol: Path) -> list[str]:
    return {
        "export json": ["export", "--patient", PATIENT, "--format", "json", "-o", out, "--db", record.url],
        "export report": ["export", "--patient", PATIENT, "--format", "report", "-o", out, "--db", record.url],
        "export json --samples": [
            "export",
            "--patient",
            PATIENT,
            "--format",
            "json",
            "--samples",
            "-o",
            out,
            "--db",
            record.url,
        ],
        "protocol export": ["protocol", "export", "tendon-glide-gentle", "-o", out],
        "protocol schema": ["protocol", "schema", "-o", out],
        "sim --csv": ["sim", "--csv", out],
        "run --samples": [
            "run",
            "--protocol",
            str(protocol),
            "--fast",
            "--patient",
            PATIENT,
            "--db",
            record.url,
            "--samples",
            out,
        ],
        "tripped run --samples": [
            "run",
            "--protocol",
            str(protocol),
            "--fast",
            "--fault",
            "dropout@5:distal",
            "--samples",
            out,
        ],
        "db backup": ["db", "backup", "-o", out, "--db", record.url],
        "safety --markdown": ["safety", "campaign", "--sessions", "9", "--protocol", str(protocol), "--markdown", out],
    }[command]


def one_line(err: str, *words: str) -> str:
    """The one line a user reads on stderr, holding each of `words`."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def leftovers(folder: Path) -> list[Path]:
    """Temporary files an output left behind anywhere under `folder`."""
    return [p for p in folder.rglob("*") if "partial" in p.name]


def record_is_intact(record: Record, before: bytes, capsys) -> None:
    assert record.path.read_bytes() == before
    code, out, err = run_cli(capsys, "db", "check", "--db", record.url)
    assert code == 0 and "integrity  ok" in out, out + err


@pytest.fixture
def devices(tmp_path) -> dict[str, Path]:
    """Character devices "null" and "full" made with mknod (root); else the system's own, which
    a non-root user cannot replace."""
    folder = tmp_path / "dev"
    folder.mkdir()
    nodes = {}
    for name, minor in (("null", 3), ("full", 7)):
        try:
            os.mknod(folder / name, stat.S_IFCHR | 0o666, os.makedev(1, minor))
            nodes[name] = folder / name
        except PermissionError:
            nodes[name] = Path("/dev") / name
    return nodes


def _mount(*args: str | Path) -> bool:
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    return subprocess.run(["mount", *map(str, args)], capture_output=True, check=False).returncode == 0


@pytest.fixture
def read_only_folder(tmp_path, monkeypatch):
    """A folder on a read-only bind mount; where mounting is not allowed, a folder where os.open
    answers EACCES (root ignores permission bits, so chmod would not do)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    if _mount("--bind", "-o", "ro", folder, folder):
        yield folder
        subprocess.run(["umount", str(folder)], check=True)
        return
    real_open = os.open

    def refusing_open(path, flags, *args, **kwargs):
        if str(path).startswith(str(folder)) and flags & (os.O_WRONLY | os.O_RDWR):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", refusing_open)
    yield folder


@pytest.fixture
def full_folder(tmp_path, monkeypatch):
    """A folder on a small tmpfs filled to the last byte; where mounting is not allowed, a folder
    where every fsync answers ENOSPC (as NFS and delayed allocation report a full disk)."""
    folder = tmp_path / "full"
    folder.mkdir()
    if _mount("-t", "tmpfs", "-o", "size=256k", "tmpfs", folder):
        try:
            with open(folder / "filler", "wb") as filler:
                while True:
                    filler.write(b"\0" * 4096)
                    filler.flush()
        except OSError as error:
            assert error.errno == errno.ENOSPC
        yield folder
        subprocess.run(["umount", str(folder)], check=True)
        return

    def full_fsync(descriptor):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_fsync)
    yield folder


# ---- never onto the record -------------------------------------------------------------------

OPEN_THE_RECORD = {"export json", "export report", "run --samples", "db backup"}
ALL_WRITERS = [
    "export json",
    "export report",
    "protocol export",
    "protocol schema",
    "sim --csv",
    "run --samples",
    "db backup",
    "safety --markdown",
]


@pytest.mark.parametrize("command", ALL_WRITERS)
def test_an_output_onto_the_record_is_refused_and_the_record_is_untouched(command, record, short_protocol, capsys):
    before = record.path.read_bytes()
    code, out, err = run_writer(capsys, *writer_args(command, record.path, record, short_protocol))
    assert code == 2, err
    one_line(err, "argument ", str(record.path), "it is the record" if command in OPEN_THE_RECORD else "SQLite")
    assert out == ""  # refused before anything ran: no session, no summary
    record_is_intact(record, before, capsys)


@pytest.mark.parametrize("side", ["-wal", "-shm", "-journal"])
@pytest.mark.parametrize("command", ["export json", "run --samples", "db backup"])
def test_an_output_onto_a_side_file_of_the_open_record_is_refused(command, side, record, short_protocol, capsys):
    before = record.path.read_bytes()
    target = Path(f"{record.path}{side}")
    code, _, err = run_writer(capsys, *writer_args(command, target, record, short_protocol))
    assert code == 2, err
    one_line(err, str(target), "it is the record's")
    record_is_intact(record, before, capsys)


def test_an_output_onto_a_spool_file_of_the_record_is_refused(record, short_protocol, capsys):
    """A spool file holds a session's writes that the record could not take yet (db/spool.py)."""
    spool = Path(f"{record.path}.spool-session-1-end-20260101T000000000000.json")
    spool.write_text('{"kept": "until the next open"}')
    code, _, err = run_writer(capsys, *writer_args("export json", spool, record, short_protocol))
    assert code == 2, err
    one_line(err, str(spool), "has not stored yet")
    assert spool.read_text() == '{"kept": "until the next open"}'


@pytest.mark.parametrize("command", ["export json", "run --samples", "db backup"])
def test_an_output_onto_a_sessions_lock_is_refused_and_the_lock_still_holds(command, record, short_protocol, capsys):
    """Replaced by the output, the lock file was no lock: a second session for the patient would start."""
    from app.session_lock import SessionRunning, take_session_lock

    with take_session_lock(record.url, PATIENT, "sim", "the patient app"):
        lock = next(record.path.parent.glob(f"{record.path.name}.session-*.lock"))
        code, _, err = run_writer(capsys, *writer_args(command, lock, record, short_protocol))
        assert code == 2, err
        one_line(err, str(lock), "a session's lock")
        with pytest.raises(SessionRunning, match="the patient app"):
            take_session_lock(record.url, PATIENT, "sim", "exo-session run")


@pytest.fixture
def default_record(private_data_dir) -> Record:
    """The record a command opens with no --db: the user data folder's (made by opening it)."""
    open_database(None).dispose()
    return Record(private_data_dir / "exo-session.db")


@pytest.mark.parametrize("side", ["", "-wal", "-journal"])
@pytest.mark.parametrize("command", ["protocol export", "sim --csv", "safety --markdown"])
def test_commands_that_never_open_the_record_still_never_write_onto_the_default_one(
    command, side, default_record, record, short_protocol, capsys
):
    before = default_record.path.read_bytes()
    target = Path(f"{default_record.path}{side}")
    code, _, err = run_writer(capsys, *writer_args(command, target, record, short_protocol))
    assert code == 2, err
    one_line(err, str(target), "the record")
    assert side == "" or not target.exists()
    record_is_intact(default_record, before, capsys)


def test_the_record_named_by_exo_session_db_is_protected_too(record, monkeypatch, capsys):
    monkeypatch.setenv("EXO_SESSION_DB", record.url)
    target = Path(f"{record.path}-shm")
    code, _, err = run_cli(capsys, "protocol", "export", "tendon-glide-gentle", "-o", str(target))
    assert code == 2
    one_line(err, str(target), "it is the record's")
    assert not target.exists()


@pytest.mark.parametrize("command", ["export json", "db backup", "protocol export"])
def test_a_symbolic_link_to_the_record_is_refused(command, record, tmp_path, short_protocol, capsys):
    before = record.path.read_bytes()
    link = tmp_path / "looks-harmless.json"
    link.symlink_to(record.path)
    code, _, err = run_writer(capsys, *writer_args(command, link, record, short_protocol))
    assert code == 2
    one_line(err, str(link), "the record" if command != "protocol export" else "SQLite database")
    assert link.is_symlink()
    record_is_intact(record, before, capsys)


def test_another_database_is_never_replaced_by_an_export_but_an_older_backup_is(
    record, tmp_path, short_protocol, capsys
):
    old_backup = tmp_path / "old-backup.db"
    shutil.copyfile(record.path, old_backup)
    kept = old_backup.read_bytes()
    code, _, err = run_writer(capsys, *writer_args("export json", old_backup, record, short_protocol))
    assert code == 2
    one_line(err, str(old_backup), "SQLite database")
    assert old_backup.read_bytes() == kept
    code, _, err = run_writer(capsys, *writer_args("db backup", old_backup, record, short_protocol), "--force")
    assert code == 0, err
    assert run_cli(capsys, "db", "check", "--db", f"sqlite:///{old_backup}")[0] == 0


# ---- devices, FIFOs, links, folders ------------------------------------------------------------

DEVICE_WRITERS = ["protocol export", "export json", "sim --csv", "run --samples"]  # a backup is a file: below


@pytest.mark.parametrize("command", DEVICE_WRITERS)
def test_dev_null_discards_the_output_and_stays_a_device(command, devices, record, short_protocol, capsys):
    code, _, err = run_writer(capsys, *writer_args(command, devices["null"], record, short_protocol))
    assert code == 0, err
    assert stat.S_ISCHR(devices["null"].stat().st_mode)
    assert leftovers(devices["null"].parent) == []


@pytest.mark.parametrize("command", DEVICE_WRITERS)
def test_dev_full_is_one_line_exit_1_and_leaves_nothing(command, devices, record, short_protocol, tmp_path, capsys):
    code, _, err = run_writer(capsys, *writer_args(command, devices["full"], record, short_protocol))
    assert code == 1, err
    one_line(err, str(devices["full"]), "No space left on device")
    assert stat.S_ISCHR(devices["full"].stat().st_mode)
    assert leftovers(tmp_path) == []


def test_a_tripped_run_onto_a_full_device_still_gives_its_summary_and_exit_3(devices, record, short_protocol, capsys):
    code, out, err = run_writer(capsys, *writer_args("tripped run --samples", devices["full"], record, short_protocol))
    assert code == 3, err
    assert "tripped" in out.splitlines()[0]
    one_line(err, "samples", "not written", "No space left on device")


@pytest.mark.parametrize(
    "command, expected", [("protocol export", b'name = "tendon-glide-gentle"'), ("export json", b'"format"')]
)
def test_a_fifo_is_written_in_place_for_its_reader(command, expected, tmp_path, record, short_protocol, capsys):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received: list[bytes] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()), daemon=True)
    reader.start()
    code, _, err = run_writer(capsys, *writer_args(command, fifo, record, short_protocol))
    assert code == 0, err
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    reader.join(timeout=60)
    assert received and expected in received[0]


def test_a_symbolic_link_is_written_through_and_stays_a_link(tmp_path, capsys):
    real = tmp_path / "protocols" / "mine.toml"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    code, _, err = run_cli(capsys, "protocol", "export", "tendon-glide-gentle", "-o", str(link))
    assert code == 0, err
    assert link.is_symlink() and 'name = "tendon-glide-gentle"' in real.read_text()
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["protocol export", "export json", "db backup", "sim --csv"])
def test_a_folder_or_a_missing_folder_is_one_line_exit_2(command, tmp_path, record, short_protocol, capsys):
    for target, why in ((tmp_path, "folder"), (tmp_path / "no-such-folder" / "out.txt", "does not exist")):
        code, out, err = run_writer(capsys, *writer_args(command, target, record, short_protocol))
        assert code == 2, err
        one_line(err, why)
        assert out == ""


@pytest.mark.parametrize("command", ["protocol export", "export json", "db backup", "sim --csv", "run --samples"])
def test_an_empty_output_name_is_said_to_be_empty(command, record, short_protocol, tmp_path, monkeypatch, capsys):
    """It said "argument -o/--output:  is a folder" (an empty name was the current folder)."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run_writer(capsys, *writer_args(command, "", record, short_protocol))
    assert code == 2, err
    assert "folder" not in one_line(err, "the file name is empty")
    assert out == ""


@pytest.mark.parametrize("command", ["protocol export", "export json", "db backup"])
def test_a_read_only_folder_is_one_line_exit_2_and_leaves_nothing(
    command, read_only_folder, record, short_protocol, capsys
):
    code, _, err = run_writer(capsys, *writer_args(command, read_only_folder / "out", record, short_protocol))
    assert code == 2, err
    line = one_line(err, str(read_only_folder / "out")).lower()
    assert "read-only" in line or "permission denied" in line
    assert list(read_only_folder.iterdir()) == []


# ---- a full disk, a kill ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "command", ["protocol export", "export json --samples", "db backup", "sim --csv", "run --samples"]
)
def test_a_full_disk_is_one_line_exit_1_and_leaves_nothing(command, full_folder, record, short_protocol, capsys):
    target = full_folder / "out"
    code, _, err = run_writer(capsys, *writer_args(command, target, record, short_protocol))
    assert code == 1, err
    line = one_line(err, str(target))
    assert "No space left on device" in line or "disk is full" in line
    assert "unexpected" not in line
    assert not target.exists() and leftovers(full_folder) == []


def test_a_tripped_run_onto_a_full_disk_gives_its_summary_exit_3_and_says_the_samples_were_not_written(
    full_folder, record, short_protocol, capsys
):
    target = full_folder / "samples.csv"
    code, out, err = run_writer(capsys, *writer_args("tripped run --samples", target, record, short_protocol))
    assert code == 3, err
    assert "tripped" in out.splitlines()[0]
    one_line(err, str(target), "not written")
    assert not target.exists() and leftovers(full_folder) == []


HELD_EXPORT = """
import sys, time
import db.export.tabular as tabular
from app.cli import main

def held(data, out):
    out.write(b'{"half of an export": ')
    out.flush()
    print("writing", flush=True)
    time.sleep(600)

tabular.write_json = held
sys.exit(main(sys.argv[1:]))
"""


def test_an_export_killed_while_writing_leaves_the_old_file_and_the_next_export_cleans_up(
    tmp_path, record, short_protocol, capsys
):
    target = tmp_path / "patient.json"
    target.write_text("the export of last week")
    args = writer_args("export json", target, record, short_protocol)
    # a process of its own: what is under test is a writer killed (SIGKILL) halfway through its file
    writer = subprocess.Popen(
        [sys.executable, "-c", HELD_EXPORT, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        writer.stdin.write(DEMO_PASSPHRASE + "\n")
        writer.stdin.close()
        assert writer.stdout.readline() == "writing\n"
        assert len(leftovers(tmp_path)) == 1  # its temporary file, beside the target
        writer.send_signal(signal.SIGKILL)
    finally:
        writer.kill()
        writer.wait()
    assert target.read_text() == "the export of last week"
    code, _, err = run_writer(capsys, *args)
    assert code == 0, err
    assert json.loads(target.read_text())["format"]
    assert leftovers(tmp_path) == []


# ---- what the written file is ----------------------------------------------------------------


def test_an_existing_file_keeps_its_permission_bits_and_a_new_one_gets_the_umask_ones(
    tmp_path, record, short_protocol, capsys
):
    """A file of no patient's (identifying ones are 0600 whatever: tests/app/test_owner_only_files.py)."""
    kept = tmp_path / "private.toml"
    kept.write_text("old")
    kept.chmod(0o600)
    fresh = tmp_path / "new.toml"
    previous = os.umask(0o027)
    try:
        for target in (kept, fresh):
            assert run_writer(capsys, *writer_args("protocol export", target, record, short_protocol))[0] == 0
    finally:
        os.umask(previous)
    assert stat.S_IMODE(kept.stat().st_mode) == 0o600
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o640


def test_a_plot_without_a_file_type_extension_is_one_line_exit_2_naming_the_allowed_ones(tmp_path, capsys):
    code, out, err = run_cli(capsys, "sim", "--plot", str(tmp_path / "plotnoext"))
    assert code == 2, err
    one_line(err, "--plot", "plotnoext", ".png", ".pdf", ".svg")
    assert out == "" and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("side", ["-wal", "-journal"])
@pytest.mark.parametrize("command", ["protocol export", "sim --csv", "db backup"])
def test_no_output_is_ever_named_as_a_side_file_of_any_database(
    command, side, record, tmp_path, short_protocol, capsys
):
    """Even of a database the command has not been told of: a stray -journal is a hot journal to SQLite."""
    other = tmp_path / "clinic-copy.db"
    shutil.copyfile(record.path, other)
    target = Path(f"{other}{side}")
    code, _, err = run_writer(capsys, *writer_args(command, target, record, short_protocol))
    assert code == 2, err
    one_line(err, str(target), "a file of the SQLite database")
    assert not target.exists()


# ---- a backup's file: new, or an older backup of the same record --------------------------------


def backup_onto(capsys, target: Path | str, record: Record, *more: str):
    return run_writer(capsys, "db", "backup", "-o", str(target), "--db", record.url, "--passphrase-stdin", *more)


@pytest.fixture
def other_record(tmp_path) -> Record:
    """Another clinic's record, made on its own (not a copy of `record`): a patient of its own."""
    path = tmp_path / "other" / "clinic.db"
    path.parent.mkdir()
    engine = open_database(f"sqlite:///{path}")
    generate_demo(engine, 1, seed=5, session_minutes=0.1, patient_identifier="other-007")
    engine.dispose()
    return Record(path)


@pytest.mark.parametrize("force", [[], ["--force"]], ids=["plain", "forced"])
def test_a_backup_never_replaces_another_record(force, record, other_record, capsys):
    before = other_record.path.read_bytes()
    code, out, err = backup_onto(capsys, other_record.path, record, *force)
    assert code == 2, err
    one_line(err, "--output", str(other_record.path), "another record", "new file name")
    assert out == ""
    record_is_intact(other_record, before, capsys)
    assert "other-007" in run_cli(capsys, "patient", "list", "--db", other_record.url).stdout


def test_a_backup_replaces_an_older_backup_of_the_same_record_only_when_forced(record, tmp_path, capsys):
    older = tmp_path / "monday.db"
    assert backup_onto(capsys, older, record)[0] == 0
    kept = older.read_bytes()
    code, _, err = backup_onto(capsys, older, record)
    assert code == 2
    one_line(err, str(older), "older backup of this record", "--force")
    assert older.read_bytes() == kept
    engine = open_database(record.url)
    add_patient(engine, "p-new", "Added after Monday")
    engine.dispose()
    code, out, err = backup_onto(capsys, older, record, "--force")
    assert code == 0, err
    assert out == f"wrote {older}\n"
    assert "p-new" in run_cli(capsys, "patient", "list", "--db", f"sqlite:///{older}").stdout
    assert leftovers(tmp_path) == []


def test_a_backup_never_replaces_its_own_record_even_when_forced(record, capsys):
    before = record.path.read_bytes()
    code, _, err = backup_onto(capsys, record.path, record, "--force")
    assert code == 2
    one_line(err, str(record.path), "it is the record")
    record_is_intact(record, before, capsys)


def test_a_backup_never_replaces_a_record_a_session_is_recording_into(record, tmp_path, capsys):
    """What a session holds while it records: the patient's lock beside the record, and the record open (WAL)."""
    from app.session_lock import take_session_lock

    live = tmp_path / "live.db"
    shutil.copyfile(record.path, live)  # the same record's copy: only its being in use refuses it
    engine = open_database(f"sqlite:///{live}")
    try:
        with engine.connect(), take_session_lock(f"sqlite:///{live}", PATIENT, "sim", "exo-session run"):
            code, _, err = backup_onto(capsys, live, record, "--force")
            assert code == 2
            one_line(err, str(live), "a session is recording into it", f"for patient {PATIENT}", "exo-session run")
        with engine.connect():  # the session has ended; another program still has the record open
            code, _, err = backup_onto(capsys, live, record, "--force")
            assert code == 2
            one_line(err, str(live), "in use", "-wal")
    finally:
        engine.dispose()
    assert run_cli(capsys, "db", "check", "--db", f"sqlite:///{live}").returncode == 0


def test_a_backup_never_replaces_a_record_that_a_stopped_program_left_its_write_ahead_log_beside(
    record, tmp_path, capsys
):
    """Replaced, the record's file would meet the log of another database the next time it opens."""
    kept = tmp_path / "kept.db"
    shutil.copyfile(record.path, kept)
    Path(f"{kept}-wal").write_bytes(b"frames not yet in the file")
    code, _, err = backup_onto(capsys, kept, record, "--force")
    assert code == 2
    one_line(err, str(kept), "-wal")
    assert Path(f"{kept}-wal").read_bytes() == b"frames not yet in the file"


@pytest.mark.parametrize(
    "what, content",
    [("text", b"notes of the week"), ("sqlite", None)],
    ids=["a text file", "another program's database"],
)
def test_a_backup_never_replaces_a_file_that_is_no_backup_of_the_record(what, content, record, tmp_path, capsys):
    target = tmp_path / "precious.db"
    if content is None:
        import sqlite3

        with sqlite3.connect(target) as other:
            other.execute("CREATE TABLE accounts (owner TEXT)")
    else:
        target.write_bytes(content)
    kept = target.read_bytes()
    code, _, err = backup_onto(capsys, target, record, "--force")
    assert code == 2
    one_line(err, str(target), "not a backup of this record", "new file")
    assert target.read_bytes() == kept


def test_a_backup_fills_an_empty_file(record, tmp_path, capsys):
    """An empty file (made by mktemp, say) holds nothing to lose."""
    target = tmp_path / "tmp.Xa81"
    target.touch()
    code, _, err = backup_onto(capsys, target, record)
    assert code == 0, err
    assert run_cli(capsys, "db", "check", "--db", f"sqlite:///{target}").returncode == 0


@pytest.mark.parametrize("special", ["null", "full", "fifo"])
def test_a_backup_is_never_written_into_a_device_or_a_fifo(special, devices, record, tmp_path, capsys):
    """A FIFO would hold the backup until a reader came; /dev/null would make a backup of nothing."""
    if special == "fifo":
        target = tmp_path / "pipe"
        os.mkfifo(target)
    else:
        target = devices[special]
    code, out, err = backup_onto(capsys, target, record, "--force")
    assert code == 2, err
    one_line(err, str(target), "not a regular file", "new file")
    assert out == "" and not stat.S_ISREG(target.stat().st_mode)


def test_a_link_to_another_record_is_refused_and_stays_a_link(record, other_record, tmp_path, capsys):
    before = other_record.path.read_bytes()
    link = tmp_path / "latest-backup.db"
    link.symlink_to(other_record.path)
    code, _, err = backup_onto(capsys, link, record, "--force")
    assert code == 2
    one_line(err, str(link), "another record")
    assert link.is_symlink()
    record_is_intact(other_record, before, capsys)


# ---- the server's request log: appended to, never onto a database ------------------------------


@pytest.mark.parametrize("target", ["the record", "its -wal", "another database"])
def test_the_servers_log_is_never_appended_to_a_database(target, record, tmp_path, capsys):
    """`server --log RECORD` appended each request's line to the record file itself. (The address is
    taken: a server that got past its --log would stop at once, saying it cannot listen.)"""
    other = tmp_path / "other.db"
    shutil.copyfile(record.path, other)
    path = {"the record": record.path, "its -wal": Path(f"{record.path}-wal"), "another database": other}[target]
    kept = {p: p.read_bytes() for p in (record.path, other)}
    with socket.create_server(("127.0.0.1", 0)) as taken:
        address = f"127.0.0.1:{taken.getsockname()[1]}"
        code, out, err = run_cli(capsys, "server", "--listen", address, "--log", str(path), "--db", record.url)
    assert code == 2, err
    one_line(err, "--log", str(path))
    assert out == "" and {p: p.read_bytes() for p in kept} == kept
    assert not Path(f"{record.path}-wal").exists()
