"""Bad input as a hostile tester types it, through `app.cli.main` in this process.

What a user must see each time: exit 2, nothing on stdout, one line on stderr that names the
argument and what is allowed (never "unexpected ..."), and nothing written to the record or
beside it. What the commands print (errors, tables, summaries) is one line per line meant,
whatever control characters a user or the record put in the text.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from app.tui.patient_app import PatientApp
from db.database import open_database
from db.store import add_patient, patient_assignments, patient_sessions, protocol_versions
from protocols import load_builtin_protocol, protocol_to_toml
from tests.app import clinician_records
from tests.app.clinician_records import JANE_PASSPHRASE
from tests.cli import run_cli

BUILTIN = "tendon-glide-standard"
jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record


def cli(capsys, *argv: str):
    """run_cli, with ot-jane's passphrase on stdin for a command that asks a clinician's."""
    command = argv[2:] if argv[:1] == ("--db",) else argv
    if command[:1] in (("assign",), ("export",)) or command[:2] == ("patient", "add"):
        argv = (*argv, "--passphrase-stdin")
    return run_cli(capsys, *argv, stdin=JANE_PASSPHRASE + "\n")


def refused(capsys, *argv: str, words: tuple[str, ...] = ()) -> str:
    """The one line a refused command prints; exit 2, nothing on stdout."""
    code, out, err = cli(capsys, *argv)
    assert (code, out) == (2, ""), (code, out, err)
    assert err.count("\n") == 1 and err.endswith("\n") and "unexpected" not in err, err
    for word in words:
        assert word in err, err
    return err


@pytest.fixture
def db(jane_record) -> str:
    """A record with clinician ot-jane, patient P and nothing else."""
    engine = open_database(jane_record)
    add_patient(engine, "P", "Ann Example")
    engine.dispose()
    return jane_record


def _stored(url: str) -> tuple[int, int, int]:
    """(protocol versions, P's assignments, P's sessions) in the record."""
    engine = open_database(url)
    try:
        return len(protocol_versions(engine)), len(patient_assignments(engine, "P")), len(patient_sessions(engine, "P"))
    finally:
        engine.dispose()


def _protocol_file(tmp_path: Path, text: str, name: str = "own.toml") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def _own_protocol(tmp_path: Path, **changes) -> str:
    """The built-in as a file of the therapist's own (another name), with `changes` to its fields."""
    text = protocol_to_toml(load_builtin_protocol(BUILTIN)).replace(f'"{BUILTIN}"', '"own-glide"')
    for field, value in changes.items():
        text = "\n".join(f"{field} = {value}" if line.startswith(f"{field} = ") else line for line in text.splitlines())
    return _protocol_file(tmp_path, text + "\n")


# --- dates at the calendar's ends ---------------------------------------------------------------


@pytest.mark.parametrize(
    "args, argument",
    [
        (["--start", "9999-12-31T23:59"], "--start"),
        (["--start", "9999-12-31"], "--start"),
        (["--start", "0001-01-01", "--timezone", "Europe/Berlin"], "--start"),
        (["--start", "2026-01-05", "--end", "9999-12-31T23:59", "--timezone", "America/New_York"], "--end"),
    ],
)
def test_an_assignment_at_the_calendars_end_is_refused_and_stores_nothing(capsys, db, args, argument):
    refused(
        capsys,
        "assign",
        "--patient",
        "P",
        "--protocol",
        BUILTIN,
        *args,
        "--db",
        db,
        words=(argument, "1900-01-01", "2199-12-31"),
    )
    assert _stored(db) == (0, 0, 0)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--rrule", "FREQ=SOMETIMES"], ("rrule",)),
        (["--clinician", "nobody"], ("wrong clinician ID or passphrase",)),
        (["--start", "2026-03-01", "--end", "2026-02-01"], ("end",)),
        (["--start", "2026-03-01", "--end", "2026-03-01T08:00"], ("no session before the assignment's end",)),
        (
            ["--start", "2026-03-01", "--rrule", "FREQ=YEARLY;INTERVAL=20;BYMONTH=2;BYMONTHDAY=29"],
            ("--rrule", "no session", "no day in the 10 years from its start (2026-03-01) fits"),
        ),
        (
            ["--start", "2026-03-01", "--rrule", "FREQ=YEARLY;INTERVAL=11;BYMONTH=2;BYMONTHDAY=29"],
            ("--rrule", "its first session would be on 2048-02-29, more than 10 years after its start"),
        ),
    ],
)
def test_an_assignment_the_record_refuses_stores_no_protocol_version_either(capsys, db, tmp_path, args, words):
    refused(capsys, "assign", "--patient", "P", "--protocol", _own_protocol(tmp_path), *args, "--db", db, words=words)
    assert _stored(db) == (0, 0, 0)


def test_an_assignment_of_an_unknown_patient_stores_nothing(capsys, db, tmp_path):
    refused(
        capsys,
        "assign",
        "--patient",
        "nobody",
        "--protocol",
        _own_protocol(tmp_path),
        "--db",
        db,
        words=("patient nobody",),
    )
    assert _stored(db) == (0, 0, 0)


def test_an_assignment_stores_its_protocol_version_and_itself(capsys, db, tmp_path):
    code, out, err = cli(
        capsys,
        "assign",
        "--patient",
        "P",
        "--protocol",
        _own_protocol(tmp_path),
        "--start",
        "2199-12-31T23:59",
        "--timezone",
        "America/New_York",
        "--db",
        db,
    )
    assert (code, err) == (0, "") and "assigned own-glide v2 to P" in out
    assert _stored(db) == (1, 1, 0)


@pytest.mark.parametrize(
    "args, argument",
    [
        (["export", "--patient", "P", "--format", "json", "-o", "OUT", "--to", "9999-12-31"], "--to"),
        (
            ["export", "--patient", "P", "--format", "json", "-o", "OUT", "--from", "0001-01-01", "--deidentify"],
            "--from",
        ),
        (["export", "--patient", "P", "--format", "report", "-o", "OUT", "--from", "0001-01-01"], "--from"),
        (["history", "--patient", "P", "--to", "9999-12-31"], "--to"),
        (["history", "--patient", "P", "--from", "0001-01-01"], "--from"),
        (["patient", "add", "Q", "--name", "Bea", "--birth-date", "0001-01-01"], "--birth-date"),
    ],
)
def test_days_at_the_calendars_ends_are_bad_input(capsys, db, tmp_path, args, argument):
    out = tmp_path / "out"
    out.mkdir()
    args = [str(out / "x") if a == "OUT" else a for a in args]
    refused(capsys, *args, "--db", db, words=(argument, "1900-01-01", "2199-12-31"))
    assert list(out.iterdir()) == []


@pytest.mark.parametrize(
    "args",
    [
        ["history", "--patient", "P", "--from", "1900-01-01", "--to", "2199-12-31"],
        [
            "export",
            "--patient",
            "P",
            "--format",
            "json",
            "-o",
            "OUT",
            "--from",
            "1900-01-01",
            "--to",
            "2199-12-31",
            "--deidentify",
        ],
        ["export", "--patient", "P", "--format", "ics", "-o", "OUT", "--deidentify"],
    ],
)
def test_the_first_and_last_day_allowed_work(capsys, db, tmp_path, args):
    assert (
        cli(
            capsys,
            "assign",
            "--patient",
            "P",
            "--protocol",
            BUILTIN,
            "--start",
            "2026-12-01",
            "--timezone",
            "Pacific/Kiritimati",
            "--db",
            db,
        )[0]
        == 0
    )
    code, _, err = cli(capsys, *[str(tmp_path / "x") if a == "OUT" else a for a in args], "--db", db)
    assert (code, err) == (0, "")


# --- integers the record cannot hold --------------------------------------------------------------


@pytest.mark.parametrize("version", ["9223372036854775808", "2147483648", "1000001"])
def test_a_protocol_version_beyond_the_records_integers_is_refused_everywhere(capsys, db, tmp_path, version):
    path = _own_protocol(tmp_path, version=version)
    words = ("version", "from 1 to 1000000")
    refused(capsys, "protocol", "validate", path, words=words)
    refused(capsys, "protocol", "show", path, words=words)
    refused(capsys, "run", "--protocol", path, "--fast", "--patient", "P", "--db", db, words=words)
    refused(capsys, "assign", "--patient", "P", "--protocol", path, "--db", db, words=words)
    assert _stored(db) == (0, 0, 0)


def test_the_highest_version_is_accepted(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "protocol", "validate", _own_protocol(tmp_path, version="1000000"))
    assert code == 0 and ": ok" in out


# --- protocol files that are not what they seem -------------------------------------------------


@pytest.mark.parametrize(
    "value",
    [
        pytest.param("[" * 1000 + "]" * 1000, id="arrays"),
        pytest.param("{ a = " * 1000 + "1" + " }" * 1000, id="inline-tables"),
        pytest.param("[" * 100_000, id="unclosed"),
    ],
)
def test_a_protocol_nested_a_thousand_deep_is_one_line(capsys, tmp_path, value):
    path = _protocol_file(tmp_path, protocol_to_toml(load_builtin_protocol(BUILTIN)) + f"deep = {value}\n")
    refused(capsys, "protocol", "validate", path, words=(path,))


def test_a_protocol_file_larger_than_any_protocol_is_refused_unread(capsys, tmp_path):
    text = protocol_to_toml(load_builtin_protocol(BUILTIN)) + "# " + "x" * (1024 * 1024) + "\n"
    path = _protocol_file(tmp_path, text)
    refused(capsys, "protocol", "validate", path, words=(path, "1 MiB"))


def test_a_fifo_is_refused_without_waiting_for_a_writer(capsys, tmp_path):
    fifo = tmp_path / "protocol.toml"
    os.mkfifo(fifo)
    text = protocol_to_toml(load_builtin_protocol(BUILTIN))
    writer = threading.Thread(target=fifo.write_text, args=(text,), daemon=True)  # blocks until a reader opens
    writer.start()
    try:
        refused(capsys, "protocol", "validate", str(fifo), words=(str(fifo), "not a regular file"))
    finally:
        if writer.is_alive():  # the command left the FIFO unread: read it, so the writer finishes
            fifo.read_text()
        writer.join()


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/null"])
def test_a_device_is_refused_unread(capsys, device):
    refused(capsys, "protocol", "validate", device, words=(device, "not a regular file"))


def test_a_protocol_file_with_nul_bytes_is_one_line(capsys, tmp_path):
    path = tmp_path / "nul.toml"
    path.write_bytes(protocol_to_toml(load_builtin_protocol(BUILTIN)).encode().replace(b"hook-fist", b"hook\0fist"))
    err = refused(capsys, "protocol", "validate", str(path), words=(str(path), "line"))
    assert "\0" not in err


# --- one line, whatever the text holds ----------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["patient", "show", "P\nX"],
        ["patient", "show", "P\x1b[2J\rX"],
        ["history", "--patient", "P\u2028X"],
        ["patient", "list", "--db", "sqlite:////no/such\nfolder/x.db"],
        ["--db", "not a url\nsecond line", "patient", "list"],
        ["run", "--rig", "/dev/no-such-rig\nX", "--protocol", BUILTIN],
        ["rig", "check", "--port", "/dev/no-such-rig\nX"],
        ["rig", "calibrate", "--port", "/dev/no-such-rig\nX"],
        ["assign", "--patient", "P", "--protocol", "no\nsuch"],
        ["patient", "add", "P\nQ", "--name", "Bea"],
        ["protocol", "validate", "/no/such\nfile.toml"],
        ["export", "--patient", "P", "--format", "json\nx", "-o", "x.json"],
        ["sim", "--trials", "3\n4"],
        ["not\na command"],
    ],
)
def test_an_error_is_one_line_whatever_the_argument_holds(capsys, db, args):
    if "--db" not in args and args[0] in ("patient", "history", "assign"):
        args = [*args, "--db", db]
    err = refused(capsys, *args)
    assert not any(ch in err[:-1] for ch in "\n\r\x1b\u2028"), err


@pytest.mark.parametrize(
    "identifier, shown", [("P\nX", "P\\nX"), ("P\x1b[2J\rX", "P\\x1b[2J\\rX"), ("P\u2028X", "P\\u2028X")]
)
def test_what_a_user_typed_is_shown_escaped_in_the_error(capsys, db, identifier, shown):
    err = refused(capsys, "patient", "show", identifier, "--db", db)
    assert err == f"exo-session: patient {shown}: no such patient (see `exo-session patient list`)\n"


def test_a_patients_details_print_one_line_each_however_they_were_typed(capsys, jane_record):
    db = jane_record
    code, out, _ = cli(
        capsys, "patient", "add", "P", "--name", "Ann\nExample", "--notes", "see\x1b[2Jhere\r\nnow", "--db", db
    )
    assert code == 0 and out == "added patient P (Ann\\nExample)\n"
    code, out, _ = run_cli(capsys, "patient", "list", "--db", db)
    assert code == 0 and out.splitlines()[1].endswith("Ann\\nExample") and len(out.splitlines()) == 2
    code, out, _ = run_cli(capsys, "patient", "show", "P", "--db", db)
    lines = out.splitlines()
    assert code == 0 and lines[0] == "P: Ann\\nExample" and "  notes: see\\x1b[2Jhere\\r\\nnow" in lines
    assert "\x1b" not in out and "\r" not in out


@pytest.mark.parametrize(
    "args, words",
    [
        (["patient", "add", "Q", "--name", "x" * 10_000], ("name 'xxxxxxxx", "(10,000 characters)", "1 to 200")),
        (["patient", "add", "Q" * 10_000, "--name", "Bea"], ("patient ID 'QQQQ", "(10,000 characters)", "1 to 64")),
        (["patient", "add", "Q", "--name", "\u200b\u202e \u2066"], ("name '\\u200b\\u202e \\u2066'", "invisible")),
        (["patient", "add", "Q", "--name", " \t "], ("name ''", "1 to 200")),
        (["assign", "--patient", "P", "--protocol", BUILTIN, "--timezone", "x" * 10_000], ("--timezone", "IANA")),
        (["assign", "--patient", "P", "--protocol", BUILTIN, "--rrule", "x" * 10_000], ("--rrule", "NAME=VALUE")),
        (["export", "--patient", "P", "--format", "json", "-o", "/tmp/" + "x" * 10_000], ("-o", "name too long")),
        (["sim", "--csv", "/tmp/" + "x" * 10_000], ("--csv", "name too long")),
        (["history", "--patient", "x" * 10_000], ("patient xxxx", "characters left out", "no such patient")),
    ],
    ids=[
        "10k-name",
        "10k-id",
        "invisible-name",
        "blank-name",
        "10k-zone",
        "10k-rule",
        "10k-output",
        "10k-csv",
        "10k-ID",
    ],
)
def test_a_value_too_long_or_with_nothing_to_see_is_one_short_line(capsys, db, args, words):
    """A 10,000-character value is not repeated back whole (nor, a file name too long, an unexpected error)."""
    err = refused(capsys, *args, *(["--db", db] if args[0] != "sim" else []), words=words)
    assert len(err) < 1100, err
    assert _stored(db) == (0, 0, 0) and run_cli(capsys, "patient", "show", "Q", "--db", db).returncode == 2


def test_bidi_and_zero_width_characters_in_names_are_shown_escaped(capsys, jane_record):
    """A U+202E would show the rest of the line backwards, a zero-width space makes two names that
    look alike differ: each is shown as it is escaped, so a clinician sees it is there."""
    from db.accounts import add_account, authenticate

    db = jane_record
    code, out, _ = cli(
        capsys, "patient", "add", "P", "--name", "Ann\u202eevil\u200b", "--notes", "a\u2066b\ufeff", "--db", db
    )
    assert code == 0 and out == "added patient P (Ann\\u202eevil\\u200b)\n"
    code, out, _ = run_cli(capsys, "patient", "list", "--db", db)
    assert code == 0 and out.splitlines()[1].endswith("  Ann\\u202eevil\\u200b")
    code, out, _ = run_cli(capsys, "patient", "show", "P", "--db", db)
    assert code == 0 and out.splitlines()[0] == "P: Ann\\u202eevil\\u200b" and "  notes: a\\u2066b\\ufeff" in out
    engine = open_database(db)
    add_account(
        engine, authenticate(engine, "ot-jane", JANE_PASSPHRASE), "ot-sam", "Sam\u200d\u202dX", "sam's passphrase"
    )
    engine.dispose()
    code, out, _ = run_cli(capsys, "clinician", "list", "--db", db)
    assert code == 0 and any(
        line.startswith("ot-sam ") and line.endswith("  Sam\\u200d\\u202dX") for line in out.splitlines()
    )


@pytest.mark.parametrize(
    "name, shown",
    [("r\x1b[2Jx", "r\\x1b[2Jx"), ("r\u202ex", "r\\u202ex"), ("r\udcffx", "r\\xffx")],
    ids=["escape", "bidi", "not-utf-8"],
)
def test_the_file_a_command_wrote_is_named_escaped(capsys, db, tmp_path, name, shown):
    """`wrote PATH` with the path as typed would put its escape on the terminal (or, a name that is
    not UTF-8, fail to print at all once the file is written)."""
    code, out, err = cli(
        capsys, "export", "--patient", "P", "--format", "json", "-o", f"{tmp_path}/{name}.json", "--db", db
    )
    assert (code, out, err) == (0, f"wrote {tmp_path}/{shown}.json\n", "")
    code, out, err = run_cli(
        capsys,
        "db",
        "backup",
        "-o",
        f"{tmp_path}/{name}.db",
        "--passphrase-stdin",
        "--db",
        db,
        stdin=JANE_PASSPHRASE + "\n",
    )
    assert (code, out) == (0, f"wrote {tmp_path}/{shown}.db\n"), err
    code, out, err = run_cli(capsys, "protocol", "export", BUILTIN, "-o", f"{tmp_path}/{name}.toml")
    assert (code, out, err) == (0, f"{tmp_path}/{shown}.toml: wrote {BUILTIN} version 2\n", "")
    assert len(list(tmp_path.glob("r*x.*"))) == 3


def test_a_protocol_description_prints_as_one_line(capsys, tmp_path):
    path = _own_protocol(tmp_path, description='"first line\\nsecond line\\u001b[31m"')
    code, out, _ = run_cli(capsys, "protocol", "show", path)
    assert code == 0 and "first line\\nsecond line\\x1b[31m" in out.splitlines()


# --- numbers and settings ---------------------------------------------------------------------

HUGE = [
    "1e309",
    "-1e309",
    "nan",
    pytest.param("9" * 5000, id="5000-nines"),
    "9223372036854775808",
    "-9223372036854775809",
    "0x10",
]


@pytest.mark.parametrize(
    "command, option",
    [
        (["sim"], "--trials"),
        (["sim"], "--seed"),
        (["sim"], "--kp"),
        (["sim"], "--ki"),
        (["sim"], "--load"),
        (["sim"], "--plant-gain"),
        (["sim"], "--amplitude"),
        (["compare"], "--trials"),
        (["compare"], "--seed"),
        (["compare"], "--workers"),
        (["run", "--protocol", BUILTIN, "--fast"], "--seed"),
        (["safety", "campaign"], "--sessions"),
        (["safety", "campaign"], "--seed"),
        (["rig", "check"], "--readings"),
        (["rig", "emulate"], "--seed"),
        ([], "--speed"),
    ],
)
@pytest.mark.parametrize("value", HUGE)
def test_a_number_out_of_any_range_is_one_line(capsys, command, option, value):
    refused(capsys, *command, option, value, words=(option,))


@pytest.fixture
def app_runs(monkeypatch):
    """The patient app opens as far as its first screen would; its settings are kept."""
    started: list[PatientApp] = []
    monkeypatch.setattr(PatientApp, "run", lambda self, *a, **k: started.append(self))
    return started


@pytest.mark.parametrize(
    "variable, value",
    [
        ("EXO_SESSION_SPEED", "nan"),
        ("EXO_SESSION_SPEED", "1e309"),
        ("EXO_SESSION_SPEED", "fast"),
        ("EXO_SESSION_SPEED", "0"),
        ("EXO_SESSION_SEED", "-1"),
        ("EXO_SESSION_SEED", "9223372036854775808"),
        pytest.param("EXO_SESSION_SEED", "9" * 5000, id="EXO_SESSION_SEED-5000-nines"),
        ("EXO_SESSION_DEMO", "maybe"),
        ("EXO_SESSION_RIG", "usb"),
        ("EXO_SESSION_FINGER", "webbed"),
        ("EXO_SESSION_FAULTS", "dropout@5"),
        ("EXO_SESSION_FAULTS", '["melt@3"]'),
        pytest.param("EXO_SESSION_FAULTS", "[" * 10_000, id="EXO_SESSION_FAULTS-deep"),
        ("EXO_SESSION_PATIENT", "P\nX"),
    ],
)
def test_a_bad_setting_in_the_environment_is_one_line_naming_the_variable(
    capsys, monkeypatch, db, app_runs, variable, value
):
    monkeypatch.setenv(variable, value)
    refused(capsys, "--db", db, words=(variable,) if variable != "EXO_SESSION_PATIENT" else ("patient P\\nX",))
    assert app_runs == []


# --- schedules that would never end, or poison the record ---------------------------------------


@pytest.mark.parametrize(
    "rule, words",
    [
        ("DTSTART:20200101T000000\nRRULE:FREQ=DAILY", ("rrule", "one RRULE", "without DTSTART")),
        ("FREQ=DAILY;INTERVAL=0", ("INTERVAL", "from 1 to 1000")),
        ("FREQ=DAILY;INTERVAL=99999999999999999999", ("INTERVAL", "from 1 to 1000")),
        ("FREQ=DAILY;COUNT=99999999999999999999", ("COUNT", "from 1 to 10000")),
        ("FREQ=DAILY;COUNT=0", ("COUNT", "from 1 to 10000")),
        ("FREQ=SECONDLY", ("FREQ", "HOURLY")),
        ("FREQ=MINUTELY;COUNT=3", ("FREQ", "HOURLY")),
        ("hello world;", ("--rrule", "'hello world' is not NAME=VALUE", "FREQ=DAILY;BYHOUR=9")),
        ("FREQ=DAILY;;", ("--rrule", "'' is not NAME=VALUE")),
        ("BYHOUR=9", ("--rrule", "FREQ is missing", "DAILY")),
        ("FREQ=DAILY;HOUR=9", ("--rrule", "HOUR is not a part of a RRULE", "BYHOUR")),
        ("FREQ=DAILY;BYHOUR=25", ("--rrule", "BYHOUR=25", "from 0 to 23")),
        ("FREQ=WEEKLY;BYDAY=MONDAY", ("--rrule", "BYDAY=MONDAY", "MO, TU")),
        (
            "FREQ=HOURLY;BYMINUTE=" + ",".join(map(str, range(60))) + ";BYSECOND=" + ",".join(map(str, range(60))),
            ("--rrule", "up to 86400 sessions a day", "at most 24 a day"),
        ),
        ("FREQ=HOURLY;BYMINUTE=0,30", ("--rrule", "up to 48 sessions a day", "at most 24 a day")),
        ("FREQ=DAILY;BYHOUR=" + ",".join(map(str, range(24))) + ";BYMINUTE=0,30", ("48 sessions a day",)),
        ("FREQ=DAILY;UNTIL=20200101T000000Z", ("--rrule", "no session", "UNTIL, 2020-01-01 00:00 UTC, is before")),
        ("FREQ=YEARLY;BYMONTH=2;BYMONTHDAY=30", ("--rrule", "no session", "no day of any year fits BYMONTH=2")),
        ("FREQ=MONTHLY;BYMONTHDAY=31;BYMONTH=4,6,9,11", ("no session", "no day of any year fits")),
        ("FREQ=DAILY;BYSETPOS=2", ("no session", "BYSETPOS=2 counts past the 1 session a day can have")),
        ("FREQ=HOURLY;BYSETPOS=2", ("no session", "BYSETPOS=2 counts past the 1 session an hour can have")),
        ("FREQ=HOURLY;INTERVAL=2;BYHOUR=1", ("no session", "never reach an hour of BYHOUR=1")),
    ],
)
def test_a_schedule_that_cannot_be_kept_is_refused_and_stores_nothing(capsys, db, rule, words):
    refused(capsys, "assign", "--patient", "P", "--protocol", BUILTIN, "--rrule", rule, "--db", db, words=words)
    assert _stored(db) == (0, 0, 0)
    code, out, _ = cli(
        capsys,
        "assign",
        "--patient",
        "P",
        "--protocol",
        BUILTIN,
        "--rrule",
        "FREQ=DAILY;COUNT=10000;INTERVAL=1000",
        "--db",
        db,
    )
    assert code == 0 and "assigned" in out  # the record is still usable


@pytest.mark.parametrize(
    "argv",
    [
        ("enrol", "--server", "https://127.0.0.1:9", "--code", "AAAA-BBBB-CCCC-DDDD", "--ca-file"),
        ("server", "--listen", "127.0.0.1:9", "--tls-key", "KEY", "--tls-cert"),
    ],
    ids=["enrol --ca-file", "server --tls-cert"],
)
@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_a_certificate_that_is_not_a_regular_file_is_refused_unread(capsys, tmp_path, argv, kind):
    """A FIFO would hang the command waiting for a writer; /dev/zero never ends."""
    if kind == "fifo":
        path = tmp_path / "ca.pem"
        os.mkfifo(path)
    else:
        path = Path("/dev/zero") if kind == "device" else tmp_path
    key = tmp_path / "server.key"
    key.write_text("a key file, never read\n")
    db = f"sqlite:///{tmp_path / 'record.db'}"
    argv = tuple(str(key) if a == "KEY" else a for a in argv)
    refused(capsys, *argv, str(path), "--db", db, words=(str(path), "not a regular file"))
    assert not (tmp_path / "record.db").exists()
