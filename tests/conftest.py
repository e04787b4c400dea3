"""Shared fixtures: a private data folder for every test, the record's databases, emulated rigs.

Every test gets its own data folder, so nothing reads or writes the real user data folder.
The record's tests run on SQLite and on a real PostgreSQL server that this suite starts
itself: `postgres_server` (session scope; tests/postgres_cluster.py, shared with the benchmarks)
finds the PostgreSQL binaries, installs Debian's `postgresql` when they are missing and we are
root, starts a throwaway cluster listening only on a unix socket in a temporary folder (as an
unprivileged user: initdb refuses root), and stops it at the end. If no server can be had, the
PostgreSQL tests fail with the reason; they never skip. A test's record at the current schema
(`engine`) is a copy of a template migrated once per session, not a migration of its own;
`database_url` stays empty. Emulated rigs: one in this process (its finger reachable), one as a
real subprocess; a test that uses either is marked `wall_clock` (see `make test`).
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from db import passphrase
from db.database import open_database
from exo_driver.emulator.pty_device import serve_emulator
from exo_driver.real_rig import serial_link
from exo_driver.runtime.realtime import is_realtime
from protocols import signing
from tests.emulated_rigs import EMULATOR_SEED, EXO, InProcessEmulator
from tests.postgres_cluster import PostgresUnavailable, new_postgres_database, postgres_cluster
from tests.robustness_grid import robustness_grid  # noqa: F401 (a session fixture shared by tests/exo_driver and tests/app)
from tests.standin_finger import StandInFinger

PRODUCT_SCRYPT_N, PRODUCT_SEAL_N = passphrase.SCRYPT_N, signing.SEAL_N

#: Fixtures that put a real-time device on a pty: a test using one is paced by the wall clock.
WALL_CLOCK_FIXTURES = frozenset({"emulator", "emulator_process"})


def pytest_configure(config):
    """The tests' files are their owner's alone, as a careful user's are (umask 077): a record a
    test copies (shutil.copyfile takes the umask) is then no old world-readable one, which every
    command would tighten with a note on stderr. The tests of the modes set their own umask
    (tests/app/test_owner_only_files.py)."""
    os.umask(0o077)


def pytest_collection_modifyitems(items):
    for item in items:
        if WALL_CLOCK_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.wall_clock)


#: scrypt's cost for the passphrase hashes and sealed signing keys this process makes: the
#: product's n = 2**15 (32 MiB, a tenth of a second a try, db/passphrase.py) would cost the suite
#: about a minute of CPU and tells a login test nothing more; `product_scrypt` keeps it.
TEST_SCRYPT_N = 2**10


@pytest.fixture(scope="session", autouse=True)
def cheap_scrypt():
    """Before any template is made: every hash and sealed key made in-process is cheap to check."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(passphrase, "SCRYPT_N", TEST_SCRYPT_N)
        patch.setattr(signing, "SEAL_N", TEST_SCRYPT_N)
        yield


@pytest.fixture(autouse=True)
def product_scrypt_when_marked(request, monkeypatch):
    if request.node.get_closest_marker("product_scrypt"):
        monkeypatch.setattr(passphrase, "SCRYPT_N", PRODUCT_SCRYPT_N)
        monkeypatch.setattr(signing, "SEAL_N", PRODUCT_SEAL_N)


@pytest.fixture(scope="session")
def postgres_server():
    try:
        with postgres_cluster() as server:
            yield server
    except PostgresUnavailable as error:
        pytest.fail(str(error))


@pytest.fixture(scope="session")
def migrated_template(tmp_path_factory) -> Path:
    """A SQLite record at the current schema, migrated once per session (per xdist worker): a
    test's record is a copy of this file, not a migration of its own. Not swept: the sweep reads
    the data folder, and a test's own open of its copy sweeps in its private one."""
    path = tmp_path_factory.mktemp("migrated") / "record.db"
    open_database(f"sqlite:///{path}", sweep=False).dispose()
    return path


@pytest.fixture(scope="session")
def migrated_postgres_template(postgres_server) -> str:
    """The name of a PostgreSQL database at the current schema, migrated once per session, that
    CREATE DATABASE ... TEMPLATE copies (it must have no connection left open: disposed here)."""
    engine = open_database(new_postgres_database(postgres_server), sweep=False)
    engine.dispose()
    return engine.url.database


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path) -> str:
    """An empty database on each backend."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'record.db'}"
    return new_postgres_database(request.getfixturevalue("postgres_server"))


def copied_database(request, sqlite_template: str, postgres_template: str) -> str:
    """The URL of a new database on the backend `request.param` names, a copy of the template that
    fixture `sqlite_template` (a file) or `postgres_template` (a database's name) gives."""
    if request.param == "sqlite":
        target = request.getfixturevalue("tmp_path") / "record.db"
        shutil.copyfile(request.getfixturevalue(sqlite_template), target)
        return f"sqlite:///{target}"
    template = request.getfixturevalue(postgres_template)
    return new_postgres_database(request.getfixturevalue("postgres_server"), template)


@pytest.fixture(params=["sqlite", "postgresql"])
def migrated_database_url(request) -> str:
    """A database at the current schema on each backend, copied from the session's template."""
    return copied_database(request, "migrated_template", "migrated_postgres_template")


@pytest.fixture
def engine(migrated_database_url):
    engine = open_database(migrated_database_url)
    yield engine
    engine.dispose()


@pytest.fixture(autouse=True)
def private_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_DATA_DIR", str(tmp_path / "user-data"))
    monkeypatch.delenv("EXO_SESSION_DB", raising=False)
    monkeypatch.setenv("EXO_SESSION_ACTOR", "test-clinician")
    return tmp_path / "user-data"


@pytest.fixture(autouse=True)
def test_thread_stays_normal_priority():
    """Code under test that asks real-time priority for a thread it does not own would leave the
    test runner's thread real-time: every test after it would compute flat out above the machine."""
    yield
    assert not is_realtime(), "the test left its thread at real-time priority"


@pytest.fixture(autouse=True)
def patient_link_timeout(monkeypatch):
    """The product declares a link lost after 100 ms without telemetry. On a shared, loaded
    test machine a thread can stall that long, so tests that are not about link loss allow
    more; the link-loss tests pass PRODUCT_LINK_TIMEOUT_S explicitly."""
    monkeypatch.setattr(serial_link, "LINK_TIMEOUT_S", 2.0)


@pytest.fixture
def emulator():
    """An emulator on a pty in a thread of this process, backed by a stand-in finger."""
    finger, stop, ready = StandInFinger(), threading.Event(), queue.Queue()
    thread = threading.Thread(
        target=serve_emulator,
        args=(finger,),
        kwargs={"seed": EMULATOR_SEED, "stop": stop, "on_ready": ready.put},
        daemon=True,
    )
    thread.start()
    yield InProcessEmulator(ready.get(timeout=10), finger, EMULATOR_SEED)
    stop.set()
    thread.join(timeout=10)


@pytest.fixture
def emulator_process():
    """`exo-session rig emulate` as a user starts it; yields (process, device path)."""
    process = subprocess.Popen(
        [EXO, "rig", "emulate", "--seed", str(EMULATOR_SEED)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    path = process.stdout.readline().strip()
    assert path.startswith("/dev/"), process.stderr.read() if process.poll() is not None else path
    yield process, path
    if process.poll() is None:
        process.kill()
    process.wait(timeout=10)
