"""A signer for the record's tests: prescription writes need a logged-in clinician's key.

The first admin's set-up (two scrypt runs) is made once per session on a throwaway record; a
test's `signer` copies its clinician and key rows into the test's own record, the way
`set_up_first_admin` left them. A root key's trust statement names no row ID, so the copy is
trusted there as it was where it was made.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.accounts import set_up_first_admin
from db.database import open_database
from db.models import Clinician, ClinicianKey
from db.prescriptions import Signer

ADMIN = "ot-test"
ADMIN_NAME = "Test Clinician, OT"
ADMIN_PASSPHRASE = "test admin passphrase"


@dataclass(frozen=True)
class AdminRows:
    clinician: dict
    key: dict
    private_key: Ed25519PrivateKey


_CLINICIAN_COLUMNS = ("identifier", "name", "created_at", "passphrase_hash")
_KEY_COLUMNS = ("public_key", "sealed_private_key", "is_admin", "trust_signature", "created_at")


@pytest.fixture(scope="session")
def admin_rows(migrated_template, tmp_path_factory) -> AdminRows:
    path = tmp_path_factory.mktemp("admin") / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}", sweep=False)
    try:
        signer, _ = set_up_first_admin(engine, ADMIN, ADMIN_NAME, ADMIN_PASSPHRASE)
        with Session(engine) as orm:
            clinician = orm.scalar(select(Clinician).where(Clinician.identifier == ADMIN))
            key = orm.get(ClinicianKey, signer.key_id)
            return AdminRows(
                {c: getattr(clinician, c) for c in _CLINICIAN_COLUMNS},
                {c: getattr(key, c) for c in _KEY_COLUMNS},
                signer.private_key,
            )
    finally:
        engine.dispose()


def add_admin(engine, rows: AdminRows, name: str | None = None) -> Signer:
    """The record's first admin, copied in (unaudited: a record's set-up is not what these tests check);
    `name` renames them (a name is not part of what the key's trust covers)."""
    with Session(engine) as orm:
        clinician = Clinician(**(rows.clinician | ({"name": name} if name else {})))
        orm.add(clinician)
        orm.flush()
        key = ClinicianKey(clinician_id=clinician.id, trusted_by_key_id=None, **rows.key)
        orm.add(key)
        orm.commit()
        return Signer(ADMIN, key.id, rows.private_key, True)


@pytest.fixture
def signer(engine, admin_rows) -> Signer:
    """The first admin of the test's record, logged in."""
    return add_admin(engine, admin_rows)
