"""Records with a clinician for the command tests: ot-jane, the first admin, set up once per session
(two scrypt runs) and copied per test. Import the fixtures into a test module to use them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from db.accounts import set_up_first_admin
from db.database import open_database
from tests.app.apps_support import copy_database

JANE = "ot-jane"
JANE_NAME = "Jane Example, OT"
JANE_PASSPHRASE = "jane's long passphrase"


@pytest.fixture(scope="session")
def jane_template(migrated_template, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("jane") / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}", sweep=False)
    set_up_first_admin(engine, JANE, JANE_NAME, JANE_PASSPHRASE)
    engine.dispose()
    return path


@pytest.fixture
def jane_record(jane_template, tmp_path) -> str:
    """The URL of a record whose only clinician is ot-jane, an admin, and nothing else."""
    return copy_database(jane_template, tmp_path)
