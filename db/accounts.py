"""Clinician accounts: the first admin's set-up, logins that slow down and lock, admins' changes.

A login gives a `Signer`: the clinician's key, opened with their passphrase, which signs what
they prescribe (db/prescriptions.py). Wrong passphrases are counted on the clinician's row, so
restarting the app does not reset them: after FREE_TRIES the next try must wait, doubling up
to a minute, and the LOCK_AFTER-th locks the account until an admin unlocks it. A row with no
passphrase hash or no key is locked, never open. Every login, failure, lock, unlock and
log-out is in the audit log (docs/security.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from sqlalchemy import or_, select, update
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import log_event, record_session
from db.engine import IDENTIFIER_LOCK_KEY, begin_writing
from db.errors import InvalidRecordError, NotFoundError, RecordError
from db.identifiers import find_identified, identifiers_match, refuse_taken_identifier
from db.models import Assignment, Clinician, ClinicianKey, ClinicLink, ProtocolVersion
from db.passphrase import MIN_LENGTH, hash_passphrase, verify_passphrase
from db.prescriptions import (
    Signer,
    key_problem,
    sign_assignment,
    sign_key_trust,
    sign_prescription_sequence,
    sign_protocol_version,
)
from db.store import check_identifier, check_name
from protocols import signing

#: Wrong passphrases allowed without a wait; the one that locks the account.
FREE_TRIES = 2
LOCK_AFTER = 10
MAX_WAIT_S = 60
RESIGNED_WHY = "made before prescriptions were signed: re-signed at the first admin's set-up"


class LoginRefused(RecordError):
    """A login or a clinician's action refused: one line saying why and what to do."""

    bad_input = True


def wait_after(failures: int) -> int:
    """Seconds the next try must wait after `failures` wrong passphrases in a row."""
    return 0 if failures <= FREE_TRIES else min(2 ** (failures - FREE_TRIES - 1), MAX_WAIT_S)


@dataclass(frozen=True)
class Account:
    """A clinician as the apps list them."""

    identifier: str
    name: str
    state: str  # "active", "disabled", "locked", "not set up"
    is_admin: bool


def _current_key(orm: Session, clinician: Clinician) -> ClinicianKey | None:
    return orm.scalar(
        select(ClinicianKey)
        .where(ClinicianKey.clinician_id == clinician.id, ClinicianKey.retired_at.is_(None))
        .order_by(ClinicianKey.id.desc())
    )


def _state(clinician: Clinician, key: ClinicianKey | None) -> str:
    if clinician.disabled_at is not None:
        return "disabled"
    if clinician.locked_at is not None:
        return "locked"
    if not clinician.passphrase_hash or key is None:
        return "not set up"
    return "active"


def accounts(engine: Engine) -> list[Account]:
    with record_session(engine) as orm:
        rows = list(orm.scalars(select(Clinician).order_by(Clinician.identifier)))
        listed = []
        for clinician in rows:
            key = _current_key(orm, clinician)
            listed.append(
                Account(clinician.identifier, clinician.name, _state(clinician, key), bool(key and key.is_admin))
            )
        return listed


def is_set_up(engine: Engine) -> bool:
    """Whether the record has a clinician key: its first admin has been set up."""
    with record_session(engine) as orm:
        return orm.scalar(select(ClinicianKey.id).limit(1)) is not None


def _clinician(orm: Session, identifier: str) -> Clinician:
    clinician = find_identified(orm, Clinician, identifier)
    if clinician is None:
        raise NotFoundError(f"clinician {identifier}: no such clinician")
    return clinician


def check_new_passphrase(passphrase: str) -> str:
    if len(passphrase) < MIN_LENGTH:
        raise InvalidRecordError(f"passphrase: use at least {MIN_LENGTH} characters")
    return passphrase


def _new_key(orm: Session, clinician: Clinician, passphrase: str, is_admin: bool, truster: Signer | None) -> Signer:
    private_key = signing.new_private_key()
    key = ClinicianKey(
        clinician_id=clinician.id,
        public_key=signing.public_key_text(private_key),
        sealed_private_key=signing.seal(private_key, passphrase, clinician.identifier),
        is_admin=is_admin,
        trust_signature="",
        created_at=datetime.now(UTC),
    )
    sign_key_trust(orm, key, truster, private_key)
    orm.add(key)
    orm.flush()
    return Signer(clinician.identifier, key.id, private_key, is_admin)


def set_up_first_admin(engine: Engine, identifier: str, name: str | None, passphrase: str) -> tuple[Signer, int]:
    """Make the record's first admin (or adopt a clinician made before accounts), the root of its trust.

    Only on a record with no clinician key; prescriptions made before signing are signed by this
    admin, each with an audit row saying so. Returns the admin and how many rows were re-signed.
    """
    check_identifier(identifier, "clinician ID")
    with record_session(engine, identifier) as orm:
        if orm.get(ClinicLink, 1) is not None:  # a root of its own would make the clinic's prescriptions unverifiable
            raise LoginRefused(
                "this record is linked to a clinic: its clinicians and prescriptions come from the clinic only "
                "(exo-session sync); set clinicians up at the clinic"
            )
        if orm.scalar(select(ClinicianKey.id).limit(1)) is not None:
            raise LoginRefused(
                "this record has its first admin already: an admin adds clinicians (exo-session clinician add "
                "ID --name NAME --clinician ADMIN-ID)"
            )
        signed = or_(ProtocolVersion.signature.is_not(None), ProtocolVersion.signed_by_key_id.is_not(None))
        assigned = or_(Assignment.signature.is_not(None), Assignment.signed_by_key_id.is_not(None))
        if orm.scalar(select(ProtocolVersion.id).where(signed).limit(1)) or orm.scalar(
            select(Assignment.id).where(assigned).limit(1)
        ):
            raise LoginRefused(
                "this record holds signed prescriptions but no clinician keys: it has been changed outside "
                "exo-session; restore it from a backup"
            )
        clinician = find_identified(orm, Clinician, identifier)  # one made before accounts is adopted
        if clinician is None:
            clinician = Clinician(identifier=identifier, name=check_name(name or ""), created_at=datetime.now(UTC))
            orm.add(clinician)
        elif clinician.passphrase_hash and not verify_passphrase(passphrase, clinician.passphrase_hash):
            raise LoginRefused(
                f"clinician {identifier} has a passphrase from before accounts: give that one to take the account "
                "over, or set up a new clinician ID"
            )
        elif name:
            clinician.name = check_name(name)
        clinician.passphrase_hash = hash_passphrase(check_new_passphrase(passphrase))
        orm.flush()
        admin = _new_key(orm, clinician, passphrase, True, None)
        count = _resign_unsigned(orm, admin)
        orm.commit()
        return admin, count


def _resign_unsigned(orm: Session, admin: Signer) -> int:
    count = 0
    for version in orm.scalars(select(ProtocolVersion).where(ProtocolVersion.signature.is_(None))):
        sign_protocol_version(version, admin)
        log_event(orm, version, "re-sign", {"signed_by": admin.clinician, "why": RESIGNED_WHY})
        count += 1
    patients = set()
    for row in orm.scalars(select(Assignment).where(Assignment.signature.is_(None))):
        sign_assignment(orm, row, admin)
        log_event(orm, row, "re-sign", {"signed_by": admin.clinician, "why": RESIGNED_WHY})
        patients.add(row.patient_id)
        count += 1
    for patient_id in sorted(patients):
        sign_prescription_sequence(orm, patient_id, admin)
    return count


def authenticate(engine: Engine, identifier: str, passphrase: str, now: datetime | None = None) -> Signer:
    """The clinician's opened key, if `passphrase` is theirs and the account may log in; else LoginRefused."""
    now = now or datetime.now(UTC)
    with record_session(engine, identifier) as orm:
        try:
            clinician = find_identified(orm, Clinician, identifier)  # OT-Jane logs in as ot-jane
        except InvalidRecordError as ambiguous:
            raise LoginRefused(str(ambiguous)) from None
        if clinician is None:
            verify_passphrase(passphrase, None)  # as slow as a known clinician's
            raise LoginRefused("wrong clinician ID or passphrase")
        identifier = orm.info["actor"] = clinician.identifier  # as the record writes it, in the audit log too
        key = _current_key(orm, clinician)
        state = _state(clinician, key)
        if state == "disabled":
            raise LoginRefused(f"clinician {identifier} is disabled: ask an admin")
        if state == "locked":
            raise LoginRefused(f"clinician {identifier} is locked: an admin unlocks it (exo-session clinician unlock)")
        if state == "not set up":
            raise LoginRefused(
                f"clinician {identifier} has no passphrase or key yet: an admin sets one (exo-session clinician reset)"
            )
        wait = _still_to_wait(clinician, now)
        if wait > 0:
            raise LoginRefused(f"too many wrong passphrases for {identifier}: try again in {wait} s")
        if not verify_passphrase(passphrase, clinician.passphrase_hash):
            if _count_failure(orm, clinician, now):
                raise LoginRefused(
                    f"wrong passphrase {LOCK_AFTER} times in a row: clinician {identifier} is locked until an admin "
                    "unlocks it"
                )
            raise LoginRefused("wrong clinician ID or passphrase")
        private_key = _opened_key(orm, clinician, key, passphrase)
        clinician.failed_logins = 0
        clinician.last_failed_at = None
        log_event(orm, clinician, "login")
        orm.commit()
        return Signer(clinician.identifier, key.id, private_key, bool(key.is_admin))


def _opened_key(orm: Session, clinician: Clinician, key: ClinicianKey, passphrase: str) -> Ed25519PrivateKey:
    """The clinician's private key, if it opens and is the half of their trusted public key: a hash
    and a sealed key of one's own choosing, written into the file, must not log in as them."""
    try:
        private_key = signing.unseal(key.sealed_private_key, passphrase, clinician.identifier)
        why = None if signing.public_key_text(private_key) == key.public_key else "the signing key is not theirs"
    except signing.SigningError:
        why = "the signing key does not open"
    why = why or key_problem(orm, key.id)
    if why is not None:
        log_event(orm, clinician, "failed", {"why": why})
        orm.commit()
        raise LoginRefused(f"clinician {clinician.identifier}: the signing key is damaged; an admin resets it")
    return private_key


def _still_to_wait(clinician: Clinician, now: datetime) -> int:
    if clinician.last_failed_at is None:
        return 0
    until = clinician.last_failed_at + timedelta(seconds=wait_after(clinician.failed_logins))
    return max(0, int((until - now).total_seconds() + 0.999))


def _count_failure(orm: Session, clinician: Clinician, now: datetime) -> bool:
    """One more wrong passphrase, counted in the database itself (two tries at once both count);
    True if it locked the account."""
    orm.execute(
        update(Clinician)
        .where(Clinician.id == clinician.id)
        .values(failed_logins=Clinician.failed_logins + 1, last_failed_at=now)
    )
    orm.refresh(clinician)
    log_event(orm, clinician, "failed", {"failed_logins": clinician.failed_logins})
    if clinician.failed_logins >= LOCK_AFTER:
        clinician.locked_at = now
        log_event(orm, clinician, "locked", {"failed_logins": clinician.failed_logins})
    orm.commit()
    return clinician.locked_at is not None


def log_out(engine: Engine, signer: Signer, why: str = "logged out") -> None:
    with record_session(engine, signer.clinician) as orm:
        log_event(orm, _clinician(orm, signer.clinician), "logout", {"why": why})
        orm.commit()


def _admin_session(engine: Engine, admin: Signer) -> Session:
    orm = record_session(engine, admin.clinician)
    key = orm.get(ClinicianKey, admin.key_id)
    problem = key_problem(orm, admin.key_id)
    if key is None or not key.is_admin or key.retired_at is not None or problem:
        orm.close()
        raise LoginRefused(f"clinician {admin.clinician} may not change accounts: {problem or 'not an admin'}")
    return orm


def add_account(
    engine: Engine, admin: Signer, identifier: str, name: str, passphrase: str, is_admin: bool = False
) -> Account:
    """A new clinician with a key that `admin` trusts (or one made before accounts, adopted)."""
    check_identifier(identifier, "clinician ID")
    with _admin_session(engine, admin) as orm:
        begin_writing(orm.connection(), IDENTIFIER_LOCK_KEY)  # one writer between the look and the insert
        clinician = find_identified(orm, Clinician, identifier)  # one made before accounts is adopted
        if clinician is not None and _current_key(orm, clinician) is not None:
            refuse_taken_identifier(orm, Clinician, identifier)
        if clinician is None:
            clinician = Clinician(identifier=identifier, name=check_name(name), created_at=datetime.now(UTC))
            orm.add(clinician)
        else:
            clinician.name = check_name(name)
        clinician.passphrase_hash = hash_passphrase(check_new_passphrase(passphrase))
        orm.flush()
        _new_key(orm, clinician, passphrase, is_admin, admin)
        orm.commit()
        return Account(clinician.identifier, clinician.name, "active", is_admin)


def reset_passphrase(engine: Engine, admin: Signer, identifier: str, passphrase: str) -> None:
    """A new passphrase and key for a clinician who forgot theirs (their old key is retired: what it
    signed stays valid); unlocks the account too."""
    with _admin_session(engine, admin) as orm:
        clinician = _clinician(orm, identifier)
        old = _current_key(orm, clinician)
        if old is not None:  # its private half erased: the old passphrase (leaked, perhaps) opens nothing
            old.retired_at = datetime.now(UTC)
            old.sealed_private_key = ""
        clinician.passphrase_hash = hash_passphrase(check_new_passphrase(passphrase))
        clinician.failed_logins = 0
        clinician.last_failed_at = None
        clinician.locked_at = None
        orm.flush()
        _new_key(orm, clinician, passphrase, bool(old and old.is_admin), admin)
        log_event(orm, clinician, "reset")
        orm.commit()


def unlock(engine: Engine, admin: Signer, identifier: str) -> None:
    with _admin_session(engine, admin) as orm:
        clinician = _clinician(orm, identifier)
        clinician.failed_logins = 0
        clinician.last_failed_at = None
        clinician.locked_at = None
        log_event(orm, clinician, "unlock")
        orm.commit()


def set_disabled(engine: Engine, admin: Signer, identifier: str, disabled: bool) -> None:
    """Disable a clinician (no more logins; what they signed stays valid) or enable them again."""
    if disabled and identifiers_match(identifier, admin.clinician):
        raise InvalidRecordError(f"clinician {identifier}: an admin cannot disable themselves")
    with _admin_session(engine, admin) as orm:
        clinician = _clinician(orm, identifier)
        clinician.disabled_at = datetime.now(UTC) if disabled else None
        orm.commit()
