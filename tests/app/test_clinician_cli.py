"""Who may change the record from the command line: `exo-session clinician`, the gated commands and
--passphrase-stdin, through `app.cli.main` in this process (tests/cli.py)."""

from __future__ import annotations

import shutil
import sqlite3
from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy import func, select, update

from db.database import open_database
from db.models import Assignment, AuditEntry, Clinician, Patient, ProtocolVersion, SafetyEventRow, TherapySession
from db.store import add_patient
from tests.app import clinician_records
from tests.app.clinician_records import JANE, JANE_PASSPHRASE
from tests.cli import run_cli, run_signed

FIXTURES = Path(__file__).resolve().parents[1] / "db" / "fixtures"
jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record
SAM, SAM_PASSPHRASE = "ot-sam", "sam's own passphrase"
ASSIGN = ["assign", "--patient", "P", "--protocol", "tendon-glide-gentle", "--rrule", "FREQ=HOURLY"]


def one_line(result, code: int, *words: str) -> str:
    assert result.returncode == code, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and "unexpected" not in result.stderr, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def counts(url: str) -> dict[str, int]:
    """Rows of what a gated command writes: patients, prescriptions, clinicians."""
    engine = open_database(url)
    try:
        with engine.connect() as connection:
            return {
                table.__tablename__: connection.scalar(select(func.count()).select_from(table))
                for table in (Patient, ProtocolVersion, Assignment, Clinician)
            }
    finally:
        engine.dispose()


def audit(url: str) -> list[tuple[str, str, str]]:
    """(actor, table, action) of each audit row, oldest first."""
    engine = open_database(url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(
                select(AuditEntry.actor, AuditEntry.table_name, AuditEntry.action).order_by(AuditEntry.id)
            )
            return [tuple(row) for row in rows]
    finally:
        engine.dispose()


def lock(url: str, identifier: str) -> None:
    """As after too many wrong passphrases (db/accounts.py counts them; tests/db checks the count)."""
    engine = open_database(url)
    with engine.begin() as connection:
        connection.execute(
            update(Clinician).where(Clinician.identifier == identifier).values(locked_at=datetime.now(UTC))
        )
    engine.dispose()


@pytest.fixture
def db(jane_record) -> str:
    """ot-jane's record with patient P."""
    engine = open_database(jane_record)
    add_patient(engine, "P", "Ann Example", actor=JANE)
    engine.dispose()
    return jane_record


# --- the gated commands ------------------------------------------------------------------------


def test_assign_without_a_passphrase_is_refused_and_writes_nothing(db, capsys):
    before = counts(db), audit(db)
    refused = run_cli(capsys, *ASSIGN, "--clinician", JANE, "--db", db)
    one_line(refused, 2, "exo-session assign: needs the passphrase of clinician ot-jane", "--passphrase-stdin")
    assert refused.stdout == ""
    assert (counts(db), audit(db)) == before


def test_assign_with_a_wrong_passphrase_is_refused_and_the_failure_audited(db, capsys):
    before = counts(db)
    refused = run_cli(capsys, *ASSIGN, "--clinician", JANE, "--passphrase-stdin", "--db", db, stdin="guessed wrong\n")
    one_line(refused, 2, "exo-session assign", "wrong clinician ID or passphrase")
    assert counts(db) == before
    assert audit(db)[-1] == (JANE, "clinicians", "failed")


def test_assign_with_the_passphrase_on_stdin_is_signed_and_audited_under_the_clinician(db, capsys, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_ACTOR", "login-name")  # who is at the keyboard, not who logged in
    done = run_cli(capsys, *ASSIGN, "--clinician", JANE, "--passphrase-stdin", "--db", db, stdin=JANE_PASSPHRASE + "\n")
    assert done.returncode == 0 and "assigned tendon-glide-gentle" in done.stdout, done.stderr
    engine = open_database(db)
    with engine.connect() as connection:
        prescriber = connection.scalar(
            select(Clinician.identifier).join(Assignment, Assignment.clinician_id == Clinician.id)
        )
        signature = connection.scalar(select(Assignment.signature))
    engine.dispose()
    assert prescriber == JANE and signature
    written = [row for row in audit(db) if row[1] in ("assignments", "protocol_versions")]
    assert written and {actor for actor, _, _ in written} == {JANE}
    assert [action for _, table, action in audit(db) if table == "clinicians"][-2:] == ["login", "logout"]
    assert "login-name" not in {actor for actor, _, _ in audit(db)}


def test_without_clinician_the_only_active_one_is_asked(db, capsys):
    done = run_signed(capsys, JANE_PASSPHRASE, *ASSIGN, "--db", db)
    assert done.returncode == 0, done.stderr


def test_patient_add_is_gated_and_audited_under_the_clinician(jane_record, capsys, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_ACTOR", "login-name")
    one_line(run_cli(capsys, "patient", "add", "p-2", "--name", "Bea", "--db", jane_record), 2, "needs the passphrase")
    assert counts(jane_record)["patients"] == 0
    one_line(
        run_signed(capsys, "not jane's", "patient", "add", "p-2", "--name", "Bea", "--db", jane_record),
        2,
        "wrong clinician ID or passphrase",
    )
    assert counts(jane_record)["patients"] == 0
    added = run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "p-2", "--name", "Bea", "--db", jane_record)
    assert added.returncode == 0 and "added patient p-2" in added.stdout
    assert [actor for actor, table, _ in audit(jane_record) if table == "patients"] == [JANE]


def test_an_identifying_export_and_a_backup_are_gated_a_deidentified_export_is_not(db, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    for command in (
        ["export", "--patient", "P", "--format", "json", "-o", str(out / "p.json")],
        ["db", "backup", "-o", str(out / "copy.db")],
    ):
        one_line(run_cli(capsys, *command, "--db", db), 2, "needs the passphrase of clinician ot-jane")
        assert not Path(command[-1]).exists()
        assert run_signed(capsys, JANE_PASSPHRASE, *command, "--db", db).returncode == 0
        assert Path(command[-1]).stat().st_size > 0
    study = out / "study.json"
    anonymous = run_cli(capsys, "export", "--patient", "P", "--format", "json", "--deidentify", "-o", study, "--db", db)
    assert anonymous.returncode == 0 and study.exists(), anonymous.stderr
    logouts = [action for _, table, action in audit(db) if table == "clinicians" and action == "logout"]
    assert len(logouts) == 2  # the export and the backup; the de-identified export logged no one in


def test_two_active_clinicians_need_clinician_named(db, capsys):
    add = run_cli(
        capsys,
        "clinician",
        "add",
        SAM,
        "--name",
        "Sam Example, PT",
        "--passphrase-stdin",
        "--db",
        db,
        stdin=f"{JANE_PASSPHRASE}\n{SAM_PASSPHRASE}\n{SAM_PASSPHRASE}\n",
    )
    assert add.returncode == 0 and "clinician ot-sam added" in add.stdout, add.stderr
    one_line(
        run_signed(capsys, SAM_PASSPHRASE, *ASSIGN, "--db", db), 2, "give --clinician ID (the record has 2 clinicians)"
    )
    assert run_signed(capsys, SAM_PASSPHRASE, *ASSIGN, "--clinician", SAM, "--db", db).returncode == 0
    assert {actor for actor, table, _ in audit(db) if table == "assignments"} == {SAM}


@pytest.mark.parametrize(
    "stdin, words",
    [
        (b"", ("standard input ended",)),
        (b"\n", ("an empty line", "no passphrase given for clinician ot-jane")),  # uses no try either
        (b"\0" * 100_000, ("longer than 1024 bytes",)),
        (b"\xff\xfe not utf-8\n", ("not UTF-8",)),
    ],
    ids=["empty", "empty-line", "dev-zero", "not-utf-8"],
)
def test_hostile_stdin_is_one_line_and_writes_nothing(db, capsys, stdin, words):
    before = counts(db), audit(db)
    one_line(run_cli(capsys, *ASSIGN, "--passphrase-stdin", "--db", db, stdin=stdin), 2, "--passphrase-stdin", *words)
    assert (counts(db), audit(db)) == before


def test_a_record_with_no_clinician_says_how_to_add_the_first(empty_record, capsys):
    refused = run_cli(capsys, "patient", "add", "p-1", "--name", "Ann", "--db", empty_record)
    one_line(refused, 2, "no clinician yet", "exo-session clinician add ID --name NAME --admin")


# --- exo-session clinician -----------------------------------------------------------------------


def test_the_first_clinician_must_be_an_admin(empty_record, capsys):
    refused = run_cli(
        capsys, "clinician", "add", JANE, "--name", "Jane", "--passphrase-stdin", "--db", empty_record,
        stdin=f"{JANE_PASSPHRASE}\n{JANE_PASSPHRASE}\n",
    )  # fmt: skip
    one_line(refused, 2, "the first clinician must be an admin: add --admin")
    assert counts(empty_record)["clinicians"] == 0


@pytest.mark.parametrize(
    "stdin, words",
    [("short\nshort\n", ("at least 8 characters",)), ("a long passphrase\nanother one\n", ("differ",))],
    ids=["short", "mistyped"],
)
def test_a_bad_new_passphrase_is_refused_and_writes_nothing(empty_record, capsys, stdin, words):
    refused = run_cli(
        capsys, "clinician", "add", JANE, "--name", "Jane", "--admin", "--passphrase-stdin", "--db", empty_record,
        stdin=stdin,
    )  # fmt: skip
    one_line(refused, 2, "new passphrase for ot-jane", *words)
    assert counts(empty_record)["clinicians"] == 0


def test_the_first_admin_signs_what_an_old_record_holds(tmp_path, capsys):
    """The old therapist app made ot-jane with "jane passphrase" (tests/db/fixtures/README.md):
    taking her account over at set-up takes that passphrase, not a new one."""
    record = tmp_path / "old.db"
    shutil.copyfile(FIXTURES / "demo-record-0002.db", record)
    db = f"sqlite:///{record}"
    taken = run_cli(
        capsys, "clinician", "add", JANE, "--name", "Jane Example, OT", "--admin", "--passphrase-stdin", "--db", db,
        stdin=f"{JANE_PASSPHRASE}\n{JANE_PASSPHRASE}\n",
    )  # fmt: skip
    one_line(taken, 2, "has a passphrase from before accounts")
    added = run_cli(
        capsys, "clinician", "add", JANE, "--name", "Jane Example, OT", "--admin", "--passphrase-stdin", "--db", db,
        stdin="jane passphrase\njane passphrase\n",
    )  # fmt: skip
    assert added.returncode == 0, added.stderr
    assert (
        added.stdout.strip()
        == "clinician ot-jane added (admin); 2 prescriptions made before signing are now signed by ot-jane"
    )
    listed = run_cli(capsys, "clinician", "list", "--db", db)
    assert listed.returncode == 0 and "ot-jane  active      yes    Jane Example, OT" in listed.stdout, listed.stdout


def test_on_a_set_up_record_adding_a_clinician_needs_an_admins_passphrase(db, capsys):
    for stdin in ("", f"{SAM_PASSPHRASE}\n{SAM_PASSPHRASE}\n"):  # none; the new one where the admin's goes
        refused = run_cli(
            capsys, "clinician", "add", SAM, "--name", "Sam", "--admin", "--passphrase-stdin", "--db", db, stdin=stdin
        )
        one_line(refused, 2)
    one_line(
        run_cli(capsys, "clinician", "add", SAM, "--name", "Sam", "--db", db),
        2,
        "needs the passphrase of clinician ot-jane",
    )
    assert counts(db)["clinicians"] == 1


def test_an_admin_looks_after_the_others_and_a_non_admin_cannot(db, capsys):
    jane = f"{JANE_PASSPHRASE}\n"
    run = lambda stdin, *argv: run_cli(capsys, "clinician", *argv, "--passphrase-stdin", "--db", db, stdin=stdin)  # noqa: E731
    assert run(jane + f"{SAM_PASSPHRASE}\n" * 2, "add", SAM, "--name", "Sam").returncode == 0
    one_line(run(f"{SAM_PASSPHRASE}\n", "disable", JANE, "--clinician", SAM), 2, "may not change accounts")
    assert run(jane, "disable", SAM, "--clinician", JANE).stdout.strip() == "clinician ot-sam: disabled"
    one_line(run_signed(capsys, SAM_PASSPHRASE, *ASSIGN, "--clinician", SAM, "--db", db), 2, "ot-sam is disabled")
    assert run(jane, "enable", SAM, "--clinician", JANE).returncode == 0
    lock(db, SAM)
    assert "ot-sam   locked" in run_cli(capsys, "clinician", "list", "--db", db).stdout
    assert run(jane, "unlock", SAM, "--clinician", JANE).stdout.strip() == "clinician ot-sam: unlocked"
    assert run(jane + "sam's new passphrase\n" * 2, "reset", SAM, "--clinician", JANE).returncode == 0
    assert run_signed(capsys, "sam's new passphrase", *ASSIGN, "--clinician", SAM, "--db", db).returncode == 0


# --- run --patient: a signed prescription in force, checked before anything moves --------------


class RecordingRig:
    """The simulated finger, with every command the executor sends kept."""

    def __init__(self, rig) -> None:
        self.rig, self.commands = rig, []

    def write(self, command) -> None:
        self.commands.append(command)
        self.rig.write(command)

    def __getattr__(self, name):
        return getattr(self.rig, name)


@pytest.fixture
def recording_rig(monkeypatch) -> list[RecordingRig]:
    from app.commands import run as run_command

    made: list[RecordingRig] = []
    real = run_command._rig

    def recorded(args, protocol):
        clock, rig = real(args, protocol)
        made.append(RecordingRig(rig))
        return clock, made[-1]

    monkeypatch.setattr(run_command, "_rig", recorded)
    return made


RUN = ["run", "--protocol", "tendon-glide-gentle", "--fast", "--patient", "P"]


def test_a_prescription_changed_in_the_file_is_refused_before_the_rig_moves(db, capsys, recording_rig):
    assert run_signed(capsys, JANE_PASSPHRASE, *ASSIGN, "--db", db).returncode == 0
    with sqlite3.connect(db.removeprefix("sqlite:///")) as raw:
        raw.execute("UPDATE assignments SET rrule = 'FREQ=MINUTELY'")  # the patient edits the schedule
    raw.close()
    refused = run_cli(capsys, *RUN, "--db", db)
    line = one_line(refused, 2)
    assert line == "exo-session run: This exercise has been changed outside the therapist's app: ask your therapist"
    assert refused.stdout == ""
    assert all(not rig.commands for rig in recording_rig)
    engine = open_database(db)
    with engine.connect() as connection:
        assert connection.scalar(select(func.count()).select_from(TherapySession)) == 0
        assert connection.scalar(select(func.count()).select_from(SafetyEventRow)) == 0
    engine.dispose()
    assert ("assignments", "refused") in {(table, action) for _, table, action in audit(db)}


def test_a_run_of_a_protocol_not_prescribed_is_one_line(db, capsys, recording_rig):
    refused = run_cli(capsys, *RUN, "--db", db)
    one_line(refused, 2, "exo-session run: patient P has no prescription of tendon-glide-gentle")
    assert all(not rig.commands for rig in recording_rig)


def test_a_signed_prescription_runs_and_is_recorded(db, capsys, recording_rig):
    assert run_signed(capsys, JANE_PASSPHRASE, *ASSIGN, "--db", db).returncode == 0
    done = run_cli(capsys, *RUN, "--db", db)
    assert done.returncode == 0, done.stderr
    assert recording_rig[-1].commands
