"""Clinician accounts attacked at the record: guessing, a NULL hash, a forged key, a non-admin, a race.

Each attack is made as the patient at the home computer makes it: with the program (a fresh
start each try, as a restart is) or with SQL on the record file. The record (an admin, a
clinician Bob who has prescribed, a patient) is made once per module and backend and copied
for each test: every set-up, login and key costs a deliberately slow scrypt.
"""

from __future__ import annotations

import shutil
import threading
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import select, text

import db.accounts
from db.accounts import (
    FREE_TRIES,
    LOCK_AFTER,
    LoginRefused,
    accounts,
    add_account,
    authenticate,
    log_out,
    reset_passphrase,
    set_disabled,
    set_up_first_admin,
    unlock,
    wait_after,
)
from db.audit import record_session
from db.database import open_database
from db.errors import InvalidRecordError
from db.models import AuditEntry, Clinician
from db.passphrase import hash_passphrase
from db.prescriptions import PrescriptionRefused, verified_prescription
from db.store import add_patient, prescribe_protocol
from protocols import signing
from tests.conftest import new_postgres_database

ADMIN, ADMIN_PASSPHRASE = "ot-admin", "admin passphrase"
BOB, BOB_PASSPHRASE = "ot-bob", "bob passphrase"
PROTOCOL = {"name": "glide", "version": 1, "steps": [{"pose": "hook", "hold_s": 5.0}]}
PRESCRIBED_AT = datetime(2026, 3, 1, tzinfo=UTC)
T0 = datetime(2026, 5, 4, 9, tzinfo=UTC)


def _populate(engine) -> dict:
    admin, _ = set_up_first_admin(engine, ADMIN, "Ada Admin", ADMIN_PASSPHRASE)
    add_account(engine, admin, BOB, "Bob Example, OT", BOB_PASSPHRASE)
    bob = authenticate(engine, BOB, BOB_PASSPHRASE)
    add_patient(engine, "p-1", "Ann Example")
    prescribe_protocol(engine, "p-1", "glide", 1, PROTOCOL, "FREQ=DAILY;BYHOUR=9", PRESCRIBED_AT, signer=bob)
    return {"admin": admin, "bob": bob}


@pytest.fixture(scope="module")
def sqlite_accounts(migrated_template, tmp_path_factory):
    path = tmp_path_factory.mktemp("accounts") / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}", sweep=False)
    signers = _populate(engine)
    engine.dispose()
    return path, signers


@pytest.fixture(scope="module")
def postgres_accounts(postgres_server, migrated_postgres_template):
    engine = open_database(new_postgres_database(postgres_server, migrated_postgres_template), sweep=False)
    signers = _populate(engine)
    engine.dispose()  # a template must have no connection open
    return engine.url.database, signers


@pytest.fixture(params=["sqlite", "postgresql"])
def record(request, tmp_path):
    """(URL of a copy of the module's record on this backend, its signers by name)."""
    if request.param == "sqlite":
        path, signers = request.getfixturevalue("sqlite_accounts")
        shutil.copyfile(path, tmp_path / "record.db")
        return f"sqlite:///{tmp_path / 'record.db'}", signers
    template, signers = request.getfixturevalue("postgres_accounts")
    return new_postgres_database(request.getfixturevalue("postgres_server"), template), signers


@pytest.fixture
def engine_and_signers(record):
    url, signers = record
    engine = open_database(url)
    yield engine, signers
    engine.dispose()


def _fresh_try(url: str, identifier: str, passphrase: str, at: datetime):
    """One login by a program started for it: nothing carries over but the record."""
    engine = open_database(url)
    try:
        return authenticate(engine, identifier, passphrase, now=at)
    finally:
        engine.dispose()


def _sql(engine, statement: str, **values) -> None:
    with engine.begin() as connection:
        connection.execute(text(statement), values)


def _clinician(engine, identifier: str) -> Clinician:
    with record_session(engine) as orm:
        return orm.scalar(select(Clinician).where(Clinician.identifier == identifier))


#: The audit log's account events (its other rows about a clinician are column changes: "insert", "update").
EVENTS = ("login", "failed", "locked", "unlock", "logout", "reset")


def _audit(engine, identifier: str) -> list[tuple[str, str]]:
    """(actor, action) of the account events about clinician `identifier`, in order."""
    row_id = str(_clinician(engine, identifier).id)
    with record_session(engine) as orm:
        entries = orm.scalars(
            select(AuditEntry)
            .where(AuditEntry.table_name == "clinicians", AuditEntry.row_id == row_id, AuditEntry.action.in_(EVENTS))
            .order_by(AuditEntry.id)
        )
        return [(e.actor, e.action) for e in entries]


def _state(engine, identifier: str) -> str:
    return {a.identifier: a.state for a in accounts(engine)}[identifier]


def test_wrong_passphrases_slow_down_then_lock_across_restarts_until_an_admin_unlocks(record):
    url, signers = record
    at = T0
    for failures in range(1, LOCK_AFTER):
        with pytest.raises(LoginRefused, match="wrong clinician ID or passphrase"):
            _fresh_try(url, BOB, "a guess at it", at)
        wait = wait_after(failures)
        assert (wait == 0) == (failures <= FREE_TRIES)
        if wait:  # even the right passphrase waits, and a try refused for waiting is not counted
            with pytest.raises(LoginRefused, match=f"try again in {wait} s"):
                _fresh_try(url, BOB, BOB_PASSPHRASE, at)
        at += timedelta(seconds=wait)
    with pytest.raises(LoginRefused, match=f"wrong passphrase {LOCK_AFTER} times in a row: clinician {BOB} is locked"):
        _fresh_try(url, BOB, "a last guess", at)
    with pytest.raises(LoginRefused, match="is locked: an admin unlocks it"):
        _fresh_try(url, BOB, BOB_PASSPHRASE, at + timedelta(days=30))
    engine = open_database(url)
    assert _state(engine, BOB) == "locked" and _clinician(engine, BOB).failed_logins == LOCK_AFTER
    unlock(engine, signers["admin"], BOB)
    engine.dispose()
    assert _fresh_try(url, BOB, BOB_PASSPHRASE, at + timedelta(days=30)).clinician == BOB
    engine = open_database(url)
    actions = _audit(engine, BOB)
    assert actions.count((BOB, "failed")) == LOCK_AFTER
    assert actions[-3:] == [(BOB, "locked"), (ADMIN, "unlock"), (BOB, "login")]
    assert _clinician(engine, BOB).failed_logins == 0
    engine.dispose()


def test_a_null_passphrase_hash_locks_the_account_and_only_an_admins_reset_opens_it(engine_and_signers):
    engine, signers = engine_and_signers
    _sql(engine, "UPDATE clinicians SET passphrase_hash = NULL WHERE identifier = :id", id=BOB)
    assert _state(engine, BOB) == "not set up"
    for passphrase in (BOB_PASSPHRASE, "a new passphrase", ""):
        with pytest.raises(LoginRefused, match=f"clinician {BOB} has no passphrase or key yet: an admin sets one"):
            authenticate(engine, BOB, passphrase)
    with pytest.raises(LoginRefused, match="has its first admin already"):
        set_up_first_admin(engine, BOB, "Bob Example, OT", "a new passphrase")
    with pytest.raises(InvalidRecordError, match=f"clinician {BOB} exists already"):
        add_account(engine, signers["admin"], BOB, "Bob Example, OT", "a new passphrase")
    assert _clinician(engine, BOB).passphrase_hash is None
    reset_passphrase(engine, signers["admin"], BOB, "a new passphrase")
    assert authenticate(engine, BOB, "a new passphrase").clinician == BOB
    assert _audit(engine, BOB)[-2:] == [(ADMIN, "reset"), (BOB, "login")]


def test_every_login_failure_log_out_and_reset_is_in_the_audit_log(engine_and_signers):
    engine, signers = engine_and_signers
    with pytest.raises(LoginRefused):
        authenticate(engine, BOB, "not bob's")
    bob = authenticate(engine, BOB, BOB_PASSPHRASE)
    log_out(engine, bob, "idle for 10 minutes")
    reset_passphrase(engine, signers["admin"], BOB, "bob's new passphrase")
    assert _audit(engine, BOB)[-4:] == [(BOB, "failed"), (BOB, "login"), (BOB, "logout"), (ADMIN, "reset")]
    with record_session(engine) as orm:
        logout = orm.scalar(select(AuditEntry).where(AuditEntry.action == "logout"))
        assert logout.changes == {"why": "idle for 10 minutes"}
        logged = " ".join(str(e.changes) for e in orm.scalars(select(AuditEntry)))
    for secret in (BOB_PASSPHRASE, "not bob's", "bob's new passphrase", "scrypt$", "scrypt-aes256gcm$"):
        assert secret not in logged


def test_the_first_admins_set_up_is_refused_on_a_record_that_has_one(engine_and_signers):
    engine, _ = engine_and_signers
    before = accounts(engine)
    for identifier in ("patient-me", ADMIN, BOB):
        with pytest.raises(LoginRefused, match="has its first admin already"):
            set_up_first_admin(engine, identifier, "Me", "my own passphrase")
    assert accounts(engine) == before


def test_a_record_whose_keys_were_deleted_but_whose_signatures_remain_is_not_set_up_again(engine_and_signers):
    """Deleting the keys to make a signed record look like one from before signing."""
    engine, _ = engine_and_signers
    for statement in (
        "UPDATE protocol_versions SET signed_by_key_id = NULL",
        "UPDATE assignments SET signed_by_key_id = NULL",
        "UPDATE prescription_sequences SET signed_by_key_id = NULL",
        "UPDATE clinician_keys SET trusted_by_key_id = NULL",
        "DELETE FROM clinician_keys",
    ):
        _sql(engine, statement)
    with pytest.raises(LoginRefused, match="changed outside exo-session; restore it from a backup"):
        set_up_first_admin(engine, "patient-me", "Me", "my own passphrase")
    assert "patient-me" not in {a.identifier for a in accounts(engine)}


def test_a_clinician_who_is_not_an_admin_cannot_change_accounts(engine_and_signers):
    engine, signers = engine_and_signers
    bob = signers["bob"]
    claims_admin = type(bob)(bob.clinician, bob.key_id, bob.private_key, True)  # a Signer made up in a program
    for signer in (bob, claims_admin):
        with pytest.raises(LoginRefused, match=f"clinician {BOB} may not change accounts"):
            add_account(engine, signer, "ot-carl", "Carl Example", "carl passphrase", is_admin=True)
        with pytest.raises(LoginRefused, match="may not change accounts"):
            reset_passphrase(engine, signer, ADMIN, "taken over!")
        with pytest.raises(LoginRefused, match="may not change accounts"):
            unlock(engine, signer, BOB)
        with pytest.raises(LoginRefused, match="may not change accounts"):
            set_disabled(engine, signer, ADMIN, True)
    _sql(engine, f"UPDATE clinician_keys SET is_admin = {_true(engine)} WHERE id = :id", id=bob.key_id)
    with pytest.raises(LoginRefused, match="its trust does not verify"):
        add_account(engine, bob, "ot-carl", "Carl Example", "carl passphrase", is_admin=True)
    assert {a.identifier for a in accounts(engine)} == {ADMIN, BOB}
    assert authenticate(engine, ADMIN, ADMIN_PASSPHRASE).clinician == ADMIN


def _true(engine) -> str:
    return "1" if engine.dialect.name == "sqlite" else "true"


def test_a_reset_clinicians_earlier_prescriptions_still_verify(engine_and_signers):
    engine, signers = engine_and_signers
    reset_passphrase(engine, signers["admin"], BOB, "bob's new passphrase")
    with pytest.raises(LoginRefused):
        authenticate(engine, BOB, BOB_PASSPHRASE)
    assignment = verified_prescription(engine, "p-1", "glide", 1, PROTOCOL, T0)
    assert assignment.starts_at == PRESCRIBED_AT
    new_bob = authenticate(engine, BOB, "bob's new passphrase")
    assert new_bob.key_id != signers["bob"].key_id


def test_a_reset_leaves_no_key_in_the_record_that_the_old_passphrase_opens(engine_and_signers):
    """A reset is also what a clinician asks for when their passphrase leaked: whoever knows the old
    one must not find, in the record, a trusted key it still opens (it would sign prescriptions)."""
    engine, signers = engine_and_signers
    reset_passphrase(engine, signers["admin"], BOB, "bob's new passphrase")
    with engine.connect() as connection:
        sealed = connection.execute(
            text("SELECT sealed_private_key FROM clinician_keys WHERE id = :id"), {"id": signers["bob"].key_id}
        ).scalar_one()
    with pytest.raises(signing.SigningError):
        signing.unseal(sealed, BOB_PASSPHRASE, BOB)


def test_a_passphrase_and_key_forged_in_the_file_do_not_log_in_as_the_clinician(engine_and_signers):
    """The attacker writes a hash of their own passphrase and a key sealed under it onto Bob's row."""
    engine, signers = engine_and_signers
    logins = _audit(engine, BOB).count((BOB, "login"))
    forged = signing.new_private_key()
    key = {"id": signers["bob"].key_id}
    _sql(
        engine,
        "UPDATE clinicians SET passphrase_hash = :hash WHERE identifier = :id",
        hash=hash_passphrase("attacker's passphrase"),
        id=BOB,
    )
    sealed = signing.seal(forged, "attacker's passphrase", BOB)
    _sql(engine, "UPDATE clinician_keys SET sealed_private_key = :sealed WHERE id = :id", sealed=sealed, **key)
    with pytest.raises(LoginRefused, match=f"clinician {BOB}: the signing key"):  # Bob's public key kept
        authenticate(engine, BOB, "attacker's passphrase")
    _sql(
        engine,
        "UPDATE clinician_keys SET public_key = :public WHERE id = :id",
        public=signing.public_key_text(forged),
        **key,
    )
    with pytest.raises(LoginRefused, match=f"clinician {BOB}: the signing key"):  # and replaced too
        authenticate(engine, BOB, "attacker's passphrase")
    assert _audit(engine, BOB).count((BOB, "login")) == logins


def test_two_wrong_passphrases_at_once_both_count(record, monkeypatch):
    """Both tries read the row before either counts its failure: a count kept in the program would lose one."""
    url, _ = record
    both_checked = threading.Barrier(2, timeout=30)
    real_verify = db.accounts.verify_passphrase

    def verify_then_wait(passphrase, stored):
        result = real_verify(passphrase, stored)
        both_checked.wait()
        return result

    monkeypatch.setattr(db.accounts, "verify_passphrase", verify_then_wait)
    outcomes = []

    def guess(n: int) -> None:
        try:
            _fresh_try(url, BOB, f"guess {n}", T0)
        except LoginRefused as refused:
            outcomes.append(str(refused))

    threads = [threading.Thread(target=guess, args=(n,)) for n in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert outcomes == ["wrong clinician ID or passphrase"] * 2
    engine = open_database(url)
    assert _clinician(engine, BOB).failed_logins == 2
    assert _audit(engine, BOB).count((BOB, "failed")) == 2
    engine.dispose()


def test_a_prescription_signed_with_a_disabled_clinicians_key_stays_valid_but_they_cannot_log_in(engine_and_signers):
    engine, signers = engine_and_signers
    set_disabled(engine, signers["admin"], BOB, True)
    with pytest.raises(LoginRefused, match=f"clinician {BOB} is disabled"):
        authenticate(engine, BOB, BOB_PASSPHRASE)
    assert verified_prescription(engine, "p-1", "glide", 1, PROTOCOL, T0).starts_at == PRESCRIBED_AT
    _sql(engine, "UPDATE assignments SET rrule = 'FREQ=HOURLY'")
    with pytest.raises(PrescriptionRefused):
        verified_prescription(engine, "p-1", "glide", 1, PROTOCOL, T0)
