"""Patient and clinician IDs are case-blind: P-1 and p-1 are one patient, OT-Jane logs in as ot-jane.

What a therapist sees: a second ID differing only in case is refused (one line, exit 2), any
spelling finds the patient or the clinician, and the record shows, exports and signs the ID as
it was first written. A record from before, holding both P-1 and p-1, still opens, each found
by its own spelling.
"""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy import insert, select

from app.session_lock import take_session_lock
from db.database import open_database
from db.models import AuditEntry, Patient
from tests.app import clinician_records
from tests.app.clinician_records import JANE, JANE_PASSPHRASE
from tests.cli import run_cli, run_signed

jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record


def one_line(result, code: int, *words: str) -> str:
    assert result.returncode == code, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unexpected" not in result.stderr, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def db(jane_record, capsys) -> str:
    """ot-jane's record with patient P-1 (Ann)."""
    added = run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "P-1", "--name", "Ann", "--db", jane_record)
    assert added.returncode == 0, added
    return jane_record


def test_a_patient_id_differing_only_in_case_is_refused(db, capsys):
    refused = run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "p-1", "--name", "Bob", "--db", db)
    one_line(refused, 2, "p-1", "P-1 exists already", "case-blind")
    assert "Bob" not in run_cli(capsys, "patient", "list", "--db", db).stdout


def test_any_spelling_finds_the_patient_shown_as_first_written(db, capsys):
    shown = run_cli(capsys, "patient", "show", "p-1", "--db", db)
    assert shown.returncode == 0 and shown.stdout.startswith("P-1: Ann"), shown
    assigned = run_signed(
        capsys, JANE_PASSPHRASE, "assign", "--patient", "p-1", "--protocol", "tendon-glide-gentle", "--db", db
    )
    assert assigned.returncode == 0, assigned
    assert "tendon-glide-gentle" in run_cli(capsys, "patient", "show", "P-1", "--db", db).stdout


def test_a_de_identified_export_is_the_same_whichever_spelling_asked_for_it(db, tmp_path, capsys):
    """Its pseudonym and its date shift derive from the ID: from the record's spelling, not the typed one."""
    written = {}
    for spelling in ("P-1", "p-1"):
        out = tmp_path / f"{spelling}.json"
        done = run_cli(
            capsys, "export", "--patient", spelling, "--format", "json", "--deidentify", "-o", out, "--db", db
        )
        assert done.returncode == 0, done
        written[spelling] = out.read_bytes()
    assert written["P-1"] == written["p-1"]


def test_a_clinician_id_differing_only_in_case_is_refused(jane_record, capsys):
    refused = run_cli(
        capsys,
        "clinician",
        "add",
        "OT-JANE",
        "--name",
        "Another Jane",
        "--clinician",
        JANE,
        "--passphrase-stdin",
        "--db",
        jane_record,
        stdin=f"{JANE_PASSPHRASE}\nanother long passphrase\nanother long passphrase\n",
    )
    one_line(refused, 2, "OT-JANE", f"{JANE} exists already", "case-blind")
    assert "Another Jane" not in run_cli(capsys, "clinician", "list", "--db", jane_record).stdout


def test_a_clinician_logs_in_with_any_spelling_and_is_recorded_as_first_written(jane_record, capsys):
    added = run_signed(
        capsys, JANE_PASSPHRASE, "patient", "add", "P-2", "--name", "Bea", "--clinician", "OT-Jane", "--db", jane_record
    )
    assert added.returncode == 0, added
    engine = open_database(jane_record)
    try:
        with engine.connect() as connection:
            actors = set(connection.scalars(select(AuditEntry.actor).where(AuditEntry.table_name == "patients")))
    finally:
        engine.dispose()
    assert actors == {JANE}


def test_a_session_of_the_patient_in_another_spelling_is_one_already_running(db, capsys):
    """Two spellings, one patient: one session at a time, whichever spelling each program was given."""
    with take_session_lock(db, "P-1", "sim", "the patient app"):
        refused = run_cli(capsys, "run", "--protocol", "tendon-glide-gentle", "--patient", "p-1", "--fast", "--db", db)
    one_line(refused, 2, "already running", "the patient app")


@pytest.fixture
def record_from_before(jane_record) -> str:
    """A record written before IDs were case-blind: patients AB and ab, two people."""
    engine = open_database(jane_record)
    with engine.begin() as connection:
        connection.execute(
            insert(Patient),
            [
                {"identifier": "AB", "name": "Upper Case", "created_at": datetime.now(UTC)},
                {"identifier": "ab", "name": "Lower Case", "created_at": datetime.now(UTC)},
            ],
        )
    engine.dispose()
    return jane_record


def test_a_record_holding_ids_that_differ_only_in_case_opens_and_finds_each_by_its_spelling(record_from_before, capsys):
    listed = run_cli(capsys, "patient", "list", "--db", record_from_before)
    assert listed.returncode == 0 and "Upper Case" in listed.stdout and "Lower Case" in listed.stdout
    assert run_cli(capsys, "patient", "show", "AB", "--db", record_from_before).stdout.startswith("AB: Upper Case")
    assert run_cli(capsys, "patient", "show", "ab", "--db", record_from_before).stdout.startswith("ab: Lower Case")
    ambiguous = run_cli(capsys, "patient", "show", "Ab", "--db", record_from_before)
    one_line(ambiguous, 2, "Ab", "AB and ab", "differ only in case")
    refused = run_signed(capsys, JANE_PASSPHRASE, "patient", "add", "aB", "--name", "Third", "--db", record_from_before)
    one_line(refused, 2, "aB", "exists already")
