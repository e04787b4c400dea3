"""Fixtures of the app tests: records made once and copied per test (the demo's, the clinic's, an empty
one) and the apps on them. Accounts cost scrypt (a tenth of a second per hash, seal or login): they
are made once, in the clinic's template."""

from __future__ import annotations

import shutil

import pytest

from app.tui.patient_data import DEMO_PATIENT, seed_demo
from db.database import open_database
from tests.app.apps_support import CLINICIAN, COLLEAGUE, COLLEAGUE_PASSPHRASE, NOW, PASSPHRASE, copy_database
from tests.app.clinic_world import short_protocol_file, tls, world, world_template  # noqa: F401 (the sync tests' clinic and homes)


@pytest.fixture(scope="session")
def demo_template(tmp_path_factory):
    path = tmp_path_factory.mktemp("demo") / "template.db"
    engine = open_database(f"sqlite:///{path}")
    seed_demo(engine, DEMO_PATIENT, NOW)
    engine.dispose()
    return path


@pytest.fixture(scope="session")
def clinic_template(demo_template, tmp_path_factory):
    """The demo record with two clinicians besides the demo's: CLINICIAN, an admin, and COLLEAGUE, not one."""
    from db.accounts import add_account
    from db.demo import demo_signer

    path = tmp_path_factory.mktemp("clinic") / "template.db"
    shutil.copyfile(demo_template, path)
    engine = open_database(f"sqlite:///{path}")
    demo = demo_signer(engine)
    add_account(engine, demo, CLINICIAN, "Jane Example", PASSPHRASE, is_admin=True)
    add_account(engine, demo, COLLEAGUE, "Sam Example", COLLEAGUE_PASSPHRASE)
    engine.dispose()
    return path


@pytest.fixture
def clinic_engine(clinic_template, tmp_path):
    engine = open_database(copy_database(clinic_template, tmp_path))
    yield engine
    engine.dispose()


@pytest.fixture
def demo_engine(demo_template, tmp_path):
    engine = open_database(copy_database(demo_template, tmp_path))
    yield engine
    engine.dispose()


@pytest.fixture
def empty_record(migrated_template, tmp_path) -> str:
    """The URL of a record at the current schema with nothing in it (a copy of the session's template)."""
    return copy_database(migrated_template, tmp_path)
