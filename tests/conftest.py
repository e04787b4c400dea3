"""Every test gets its own data folder: nothing reads or writes the real user data folder."""

import pytest


@pytest.fixture(autouse=True)
def private_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_DATA_DIR", str(tmp_path / "user-data"))
    monkeypatch.delenv("EXO_SESSION_DB", raising=False)
    monkeypatch.setenv("EXO_SESSION_ACTOR", "test-clinician")
    return tmp_path / "user-data"
