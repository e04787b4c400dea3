"""The record's commands as a user runs them, through `app.cli.main` in this process (tests/cli.py)."""

import hashlib
import io
import json
import re
import sqlite3
import subprocess
import sys
from datetime import UTC, datetime, time, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest

from db.database import HEAD_REVISION, open_database
from db.demo import DEMO_PASSPHRASE, generate_demo
from tests.app import clinician_records
from tests.app.apps_support import copy_database
from tests.app.clinician_records import JANE, JANE_PASSPHRASE
from tests.app.terminal_screen import ClosedTerminal, at_a_terminal, lines_seen, screen
from tests.cli import run_cli, run_signed
from tests.conftest import new_postgres_database
from tests.emulated_rigs import EXO

jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record


@pytest.fixture(scope="module")
def six_day_demo(tmp_path_factory) -> Path:
    """Six days of the demo patient's sessions, generated once for the module and copied per test."""
    path = tmp_path_factory.mktemp("demo") / "template.db"
    engine = open_database(f"sqlite:///{path}", sweep=False)
    generate_demo(engine, 6, seed=1, session_minutes=0.3)
    engine.dispose()
    return path


@pytest.fixture
def demo_db(six_day_demo, tmp_path) -> str:
    return copy_database(six_day_demo, tmp_path)


def one_line(result, code, *words):
    assert result.returncode == code, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def test_patient_add_list_show(jane_record, capsys):
    db = jane_record
    added = run_signed(
        capsys,
        JANE_PASSPHRASE,
        "patient",
        "add",
        "p-7",
        "--name",
        "Ann Example",
        "--birth-date",
        "1961-05-06",
        "--hand",
        "left",
        "--notes",
        "after repair",
        "--db",
        db,
    )
    assert added.returncode == 0 and "added patient p-7" in added.stdout
    listing = json.loads(run_cli(capsys, "patient", "list", "--json", "--db", db).stdout)
    assert listing["patients"][0] | {"created_at": None} == {
        "id": "p-7",
        "name": "Ann Example",
        "birth_date": "1961-05-06",
        "hand": "left",
        "notes": "after repair",
        "created_at": None,
    }
    shown = run_cli(capsys, "patient", "show", "p-7", "--db", db)
    assert "Ann Example" in shown.stdout and "0 sessions" in shown.stdout and "no assignment yet" in shown.stdout


def test_db_given_before_or_after_the_command_is_the_one_used(private_data_dir, jane_record, capsys):
    db = jane_record
    assert run_signed(capsys, JANE_PASSPHRASE, "--db", db, "patient", "add", "p-8", "--name", "Bea").returncode == 0
    assert "p-8" in run_cli(capsys, "patient", "list", "--db", db).stdout
    assert "p-8" in run_cli(capsys, "--db", db, "patient", "list").stdout
    assert not (private_data_dir / "exo-session.db").exists()


def test_a_patient_app_option_before_a_command_is_refused_not_ignored(jane_record, capsys):
    db = jane_record
    assert run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "p-9", "--name", "Cy", "--db", db).returncode == 0
    refused = run_cli(capsys, "--db", db, "--patient", "p-9", "run", "--protocol", "tendon-glide-standard", "--fast")
    one_line(refused, 2, "--patient before 'run' would be ignored", "exo-session run --help")
    assert "0 sessions" in run_cli(capsys, "patient", "show", "p-9", "--db", db).stdout


def test_the_default_database_is_in_the_data_dir(private_data_dir, capsys):
    new_passphrase = f"{JANE_PASSPHRASE}\n{JANE_PASSPHRASE}\n"
    first = run_cli(
        capsys, "clinician", "add", JANE, "--name", "Jane", "--admin", "--passphrase-stdin", stdin=new_passphrase
    )
    assert first.returncode == 0, first.stderr
    assert run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "p-1", "--name", "Ann").returncode == 0
    assert (private_data_dir / "exo-session.db").exists()
    assert "p-1" in run_cli(capsys, "patient", "list").stdout


def test_history_json_lists_the_sessions(demo_db, capsys):
    out = json.loads(run_cli(capsys, "history", "--patient", "demo-001", "--json", "--db", demo_db).stdout)
    sessions = out["sessions"]
    assert len(sessions) >= 4
    for s in sessions:
        assert {"id", "status", "started_at", "ended_at", "sample_count"} <= set(s)
        assert s["status"] in ("completed", "stopped", "tripped") and s["sample_count"] > 0
        assert "total_passive_motion_deg" in s and "tam_deg" not in s
    assert [s["started_at"] for s in sessions] == sorted(s["started_at"] for s in sessions)
    table = run_cli(capsys, "history", "--patient", "demo-001", "--db", demo_db).stdout
    assert "completed" in table and str(sessions[0]["sample_count"]) in table
    assert "total passive" in table.splitlines()[0] and "TAM" not in table


def _record_on_a_schedule(url, *, session_at=None, schedule_from=None):
    """The record at `url` with p-1 on a daily schedule from `schedule_from` in its zone, and one
    completed session at `session_at`."""
    from db.accounts import authenticate
    from db.recorder import SessionRecorder
    from db.store import assign_protocol
    from protocols.records import SessionStatus
    from tests.db.helpers import patient_and_protocol

    engine = open_database(url)
    signer = authenticate(engine, JANE, JANE_PASSPHRASE)
    protocol_id = patient_and_protocol(engine, signer)
    starts_at = schedule_from or session_at
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=9;BYMINUTE=0;BYSECOND=0",
        starts_at.astimezone(UTC),
        timezone_name=starts_at.tzinfo.key,
        signer=signer,
    )
    if session_at:
        SessionRecorder.open(engine, "p-1", protocol_id, started_at=session_at.astimezone(UTC)).finish(
            SessionStatus.COMPLETED
        )
    engine.dispose()
    return url


def test_history_days_and_times_are_the_patients(jane_record, capsys):
    """00:30 in Berlin on 5 January is 23:30 UTC on the 4th: the patient did it on the 5th."""
    db = _record_on_a_schedule(jane_record, session_at=datetime(2026, 1, 5, 0, 30, tzinfo=ZoneInfo("Europe/Berlin")))
    fifth = run_cli(capsys, "history", "--patient", "p-1", "--from", "2026-01-05", "--to", "2026-01-05", "--db", db)
    assert fifth.returncode == 0, fifth.stderr
    header, row = fifth.stdout.splitlines()
    assert "started (Europe/Berlin)" in header and "2026-01-05 00:30" in row
    assert header.index("status") == row.index("completed")  # the columns line up under a long zone name
    fourth = run_cli(capsys, "history", "--patient", "p-1", "--from", "2026-01-04", "--to", "2026-01-04", "--db", db)
    assert "no sessions in this period" in fourth.stdout
    machine = json.loads(run_cli(capsys, "history", "--patient", "p-1", "--json", "--db", db).stdout)
    assert machine["sessions"][0]["started_at"] == "2026-01-04T23:30:00+00:00"  # ISO 8601 with its offset
    for command in ("history", "export"):
        assert "in the patient's time zone" in run_cli(capsys, command, "--help").stdout


def test_a_new_patient_whose_schedule_starts_tomorrow_exports_as_pdf(jane_record, tmp_path, capsys):
    utc = ZoneInfo("UTC")
    tomorrow = datetime.now(utc).date() + timedelta(days=1)
    db = _record_on_a_schedule(jane_record, schedule_from=datetime.combine(tomorrow, time(0), utc))
    for fmt in ("report", "ics"):
        out = tmp_path / f"new.{fmt}"
        result = run_signed(
            capsys, JANE_PASSPHRASE, "export", "--patient", "p-1", "--format", fmt, "-o", str(out), "--db", db
        )
        assert (result.returncode, result.stderr) == (0, "") and out.stat().st_size > 300


@pytest.mark.parametrize(
    "fmt, suffix, magic",
    [
        ("csv", "zip", b"PK"),
        ("json", "json", b"{"),
        ("fhir", "json", b"{"),
        ("report", "pdf", b"%PDF"),
        ("ics", "ics", b"BEGIN:VCALENDAR"),
    ],
)
def test_export_writes_each_format_the_same_twice(demo_db, tmp_path, fmt, suffix, magic, capsys):
    a, b = tmp_path / f"a.{suffix}", tmp_path / f"b.{suffix}"
    for path in (a, b):
        result = run_signed(
            capsys,
            DEMO_PASSPHRASE,
            "export",
            "--patient",
            "demo-001",
            "--format",
            fmt,
            "-o",
            str(path),
            "--to",
            "2026-01-10",
            "--db",
            demo_db,
        )
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == f"wrote {path}" and result.stderr == ""  # no progress bar off a terminal
    assert a.read_bytes().startswith(magic) and a.read_bytes() == b.read_bytes()


def _digest(url: str) -> str:
    return hashlib.sha256(Path(url.removeprefix("sqlite:///")).read_bytes()).hexdigest()


def _contents(url: str) -> dict[str, list]:
    """Every table's rows, less the audit rows of clinicians' logins and log-outs: what a command
    refused after its clinician logged in must leave as it was."""
    with sqlite3.connect(url.removeprefix("sqlite:///")) as raw:
        tables = [name for (name,) in raw.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        contents = {table: sorted(map(repr, raw.execute(f'SELECT * FROM "{table}"'))) for table in tables}
        contents["audit_log"] = sorted(
            map(repr, raw.execute("SELECT * FROM audit_log WHERE action NOT IN ('login', 'logout')"))
        )
    raw.close()
    return contents


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["history", "--patient", "nobody"], 2, ["patient nobody", "no such patient"]),
        (["patient", "show", "nobody"], 2, ["patient nobody"]),
        (["export", "--patient", "nobody", "--format", "json", "-o", "OUT/x.json"], 2, ["patient nobody"]),
        (
            ["export", "--patient", "demo-001", "--format", "json", "-o", "OUT/x.json", "--from", "2026-13-01"],
            2,
            ["--from", "YYYY-MM-DD"],
        ),
        (
            [
                "export",
                "--patient",
                "demo-001",
                "--format",
                "json",
                "-o",
                "OUT/x.json",
                "--from",
                "2026-02-01",
                "--to",
                "2026-01-01",
            ],
            2,
            ["--from", "after"],
        ),
        (["history", "--patient", "demo-001", "--from", "2026-02-01", "--to", "2026-01-01"], 2, ["--from", "after"]),
        (
            ["export", "--patient", "demo-001", "--format", "json", "-o", "OUT/no/such/folder/x.json"],
            2,
            ["--output", "does not exist"],
        ),
        (["export", "--patient", "demo-001", "--format", "json", "-o", "/sys/x.json"], 2, ["--output", "cannot write"]),
        (["export", "--patient", "demo-001", "--format", "pdf", "-o", "OUT/x.pdf"], 2, ["--format"]),
        (["export", "--patient", "demo-001", "--format", "report", "--samples", "-o", "OUT/x.pdf"], 2, ["--samples"]),
        (["db", "backup", "-o", "/sys/backup.db"], 2, ["--output", "cannot write"]),
        (["patient", "add", "demo-001", "--name", "Again"], 2, ["demo-001", "exists already"]),
        (["patient", "add", "new one", "--name", "Spaces"], 2, ["patient ID"]),
        (["patient", "add", "p-9", "--name", "Ann", "--birth-date", "yesterday"], 2, ["--birth-date"]),
        (["patient", "add", "p-9", "--name", "Ann", "--hand", "both"], 2, ["--hand"]),
    ],
)
def test_bad_input_is_one_line_and_changes_nothing(demo_db, tmp_path, args, code, words, capsys):
    out = tmp_path / "out"
    out.mkdir()
    before = _contents(demo_db)
    args = [a.replace("OUT", str(out)) for a in args]
    asks = args[0] == "export" or args[:2] in (["db", "backup"], ["patient", "add"])
    result = (
        run_signed(capsys, DEMO_PASSPHRASE, *args, "--db", demo_db) if asks else run_cli(capsys, *args, "--db", demo_db)
    )
    one_line(result, code, *words)
    assert list(out.iterdir()) == []
    assert _contents(demo_db) == before


def test_a_database_from_a_newer_schema_is_refused_untouched(demo_db, capsys):
    path = demo_db.removeprefix("sqlite:///")
    with sqlite3.connect(path) as raw:
        raw.execute("UPDATE alembic_version SET version_num = '0999_newer'")
    raw.close()
    before = _digest(demo_db)
    for args in (["patient", "list"], ["history", "--patient", "demo-001"], ["db", "upgrade"], ["db", "check"]):
        one_line(run_cli(capsys, *args, "--db", demo_db), 2, path, "0999_newer", "newer exo-session")
    assert _digest(demo_db) == before


def in_their_own_processes(*commands: list[str]) -> list[subprocess.CompletedProcess]:
    """Each `exo-session ARGS` as a program of its own, for a lock that another program holds:
    POSIX locks are per process, so only a second process meets the lock as a user's command
    does. They run side by side: each waits out the lock's busy timeout."""
    running = [
        subprocess.Popen([EXO, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for args in commands
    ]
    outputs = [p.communicate() for p in running]
    return [
        subprocess.CompletedProcess(p.args, p.returncode, *output) for p, output in zip(running, outputs, strict=True)
    ]


def test_a_locked_database_is_one_line_exit_1(demo_db, capsys):
    path = demo_db.removeprefix("sqlite:///")
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("PRAGMA locking_mode = EXCLUSIVE")
    holder.execute("BEGIN EXCLUSIVE")
    holder.execute("UPDATE patients SET notes = notes")  # takes the exclusive lock and keeps it
    try:
        commands = (
            ["patient", "list"],
            ["patient", "add", "p-2", "--name", "Ben"],
            ["history", "--patient", "demo-001"],
        )
        for result in in_their_own_processes(*[[*args, "--db", demo_db] for args in commands]):
            one_line(result, 1, "locked")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert "p-2" not in run_cli(capsys, "patient", "list", "--db", demo_db).stdout


def test_a_bad_database_url_or_file_is_bad_input(tmp_path, capsys):
    one_line(run_cli(capsys, "patient", "list", "--db", "nonsense"), 2, "--db", "not a database URL")
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not a database" * 100)
    one_line(run_cli(capsys, "patient", "list", "--db", f"sqlite:///{junk}"), 2, "not an exo-session database")


def test_db_upgrade_check_and_backup(demo_db, tmp_path, capsys):
    upgraded = run_cli(capsys, "db", "upgrade", "--db", demo_db)
    assert upgraded.returncode == 0 and f"schema at revision {HEAD_REVISION}" in upgraded.stdout
    report = json.loads(run_cli(capsys, "db", "check", "--json", "--db", demo_db).stdout)
    assert report["ok"] and report["integrity"] == ["ok"] and report["counts"]["sessions"] >= 4
    backup = tmp_path / "copy.db"
    result = run_signed(capsys, DEMO_PASSPHRASE, "db", "backup", "-o", str(backup), "--db", demo_db)
    assert result.returncode == 0 and backup.exists()
    copied = json.loads(run_cli(capsys, "db", "check", "--json", "--db", f"sqlite:///{backup}").stdout)
    assert copied["counts"] == report["counts"] | {"audit_log": report["counts"]["audit_log"] + 1}  # + the login


def test_the_commands_work_on_postgresql(postgres_server, tmp_path, capsys):
    url = new_postgres_database(postgres_server)
    engine = open_database(url)
    generate_demo(engine, 3, seed=4, session_minutes=0.2, patient_identifier="demo-pg")
    engine.dispose()
    added = run_signed(capsys, DEMO_PASSPHRASE, "patient", "add", "p-1", "--name", "Ann Example", "--db", url)
    assert added.returncode == 0, added.stderr
    history = json.loads(run_cli(capsys, "history", "--patient", "demo-pg", "--json", "--db", url).stdout)
    assert len(history["sessions"]) >= 2
    check = json.loads(run_cli(capsys, "db", "check", "--json", "--db", url).stdout)
    assert check["backend"] == "postgresql" and check["ok"] and check["counts"]["patients"] == 2
    backup = tmp_path / "pg-copy.db"
    assert run_signed(capsys, DEMO_PASSPHRASE, "db", "backup", "-o", str(backup), "--db", url).returncode == 0
    copied = json.loads(run_cli(capsys, "db", "check", "--json", "--db", f"sqlite:///{backup}").stdout)
    assert copied["counts"] == check["counts"] | {"audit_log": check["counts"]["audit_log"] + 1}  # + the login
    report = tmp_path / "r.pdf"
    assert (
        run_signed(
            capsys,
            DEMO_PASSPHRASE,
            "export",
            "--patient",
            "demo-pg",
            "--format",
            "report",
            "-o",
            str(report),
            "--db",
            url,
        ).returncode
        == 0
    )
    one_line(run_cli(capsys, "history", "--patient", "nobody", "--db", url), 2, "no such patient")


def passphrase_piped(monkeypatch) -> None:
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(f"{DEMO_PASSPHRASE}\n".encode())))


LONG_WORK = [
    (["export", "--patient", "demo-001", "--format", "csv", "--samples", "-o", "OUT"], "export csv"),
    (["db", "backup", "-o", "OUT"], "backup"),
]


@pytest.mark.parametrize("command, label", LONG_WORK, ids=["export", "backup"])
def test_long_work_at_a_terminal_shows_its_progress_then_clears_the_line(
    demo_db, tmp_path, monkeypatch, capsys, command, label
):
    from app.cli import main

    terminal = at_a_terminal(monkeypatch)
    passphrase_piped(monkeypatch)
    out = tmp_path / "out"
    assert main([*(str(out) if a == "OUT" else a for a in command), "--passphrase-stdin", "--db", demo_db]) == 0
    seen = lines_seen(terminal.getvalue())
    assert seen and all(re.fullmatch(rf"{label} .* \d+(\.\d)? ?%", line) for line in seen), seen
    assert re.search(r"100(\.0)? ?%$", seen[-1]), seen
    assert screen(terminal.getvalue()) == [""]  # then emptied for what the command prints next
    assert capsys.readouterr().out == f"wrote {out}\n"


@pytest.mark.parametrize("command", [command for command, _ in LONG_WORK], ids=["export", "backup"])
def test_a_terminal_closed_during_long_work_does_not_stop_it(demo_db, tmp_path, monkeypatch, command):
    from app.cli import main

    at_a_terminal(monkeypatch, ClosedTerminal(lasts=1))
    passphrase_piped(monkeypatch)
    out = tmp_path / "out"
    assert main([*(str(out) if a == "OUT" else a for a in command), "--passphrase-stdin", "--db", demo_db]) == 0
    assert out.stat().st_size > 0
