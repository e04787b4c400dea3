"""Fixtures of the app tests: one demo record (made once, copied per test) and the apps on it."""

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
