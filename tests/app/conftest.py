"""Fixtures of the app tests: records made once and copied per test (the demo's, an empty one) and the apps on them."""

from __future__ import annotations

import pytest

from app.tui.patient_data import DEMO_PATIENT, seed_demo
from db.database import open_database
from tests.app.apps_support import NOW, copy_database


@pytest.fixture(scope="session")
def demo_template(tmp_path_factory):
    path = tmp_path_factory.mktemp("demo") / "template.db"
    engine = open_database(f"sqlite:///{path}")
    seed_demo(engine, DEMO_PATIENT, NOW)
    engine.dispose()
    return path


@pytest.fixture
def demo_engine(demo_template, tmp_path):
    engine = open_database(copy_database(demo_template, tmp_path))
    yield engine
    engine.dispose()


@pytest.fixture
def empty_record(migrated_template, tmp_path) -> str:
    """The URL of a record at the current schema with nothing in it (a copy of the session's template)."""
    return copy_database(migrated_template, tmp_path)
