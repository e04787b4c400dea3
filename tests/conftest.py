"""Shared fixtures: a private data folder for every test, the record's databases, emulated rigs.

Every test gets its own data folder, so nothing reads or writes the real user data folder.
The record's tests run on SQLite and on a real PostgreSQL server that this suite starts
itself: `postgres_server` (session scope) finds the PostgreSQL binaries, installs Debian's
`postgresql` when they are missing and we are root, starts a throwaway cluster listening only
on a unix socket in a temporary folder (as an unprivileged user: initdb refuses root), and
stops it at the end. If no server can be had, the PostgreSQL tests fail with the reason; they
never skip. A test's record at the current schema (`engine`) is a copy of a template migrated
once per session, not a migration of its own; `database_url` stays empty. Emulated rigs: one in
this process (its finger reachable), one as a real subprocess; a test that uses either is marked
`wall_clock` (see `make test`).
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import queue
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import pytest

from db.database import open_database
from exo_driver.emulator.pty_device import serve_emulator
from exo_driver.real_rig import serial_link
from exo_driver.runtime.realtime import is_realtime
from tests.emulated_rigs import EMULATOR_SEED, EXO, InProcessEmulator
from tests.robustness_grid import robustness_grid  # noqa: F401 (a session fixture shared by tests/exo_driver and tests/app)
from tests.standin_finger import StandInFinger

PORT = 5432  # only names the socket file: the server listens on no TCP address
_database_numbers = itertools.count(1)


def _postgres_bindir() -> Path | None:
    for candidate in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(candidate, "initdb").exists() and Path(candidate, "pg_ctl").exists():
            return Path(candidate)
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb and shutil.which("pg_ctl") else None


def _install_postgres() -> str:
    """apt-get install postgresql (Debian), updating the lists first if the install alone fails."""
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", "-q", "--no-install-recommends", "postgresql"]
    result = subprocess.run(install, capture_output=True, text=True, env=env)
    if result.returncode != 0:
        subprocess.run(["apt-get", "update", "-q"], capture_output=True, text=True, env=env)
        result = subprocess.run(install, capture_output=True, text=True, env=env)
    return (result.stdout + result.stderr)[-2000:]


def _server_user() -> str | None:
    """Who runs the server: ourselves unless we are root; then `postgres` (or `nobody`)."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            continue
    pytest.fail("PostgreSQL tests: running as root and there is no 'postgres' or 'nobody' user to run the server")


def _as(user: str | None, command: list[str]) -> list[str]:
    return command if user is None else ["runuser", "-u", user, "--", *command]


#: Fixtures that put a real-time device on a pty: a test using one is paced by the wall clock.
WALL_CLOCK_FIXTURES = frozenset({"emulator", "emulator_process"})


def pytest_collection_modifyitems(items):
    for item in items:
        if WALL_CLOCK_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.wall_clock)


@pytest.fixture(scope="session")
def postgres_server():
    bindir = _postgres_bindir()
    install_log = ""
    if bindir is None and os.geteuid() == 0 and shutil.which("apt-get"):
        install_log = _install_postgres()
        bindir = _postgres_bindir()
    if bindir is None:
        pytest.fail(
            "PostgreSQL tests need the server binaries (initdb, pg_ctl) and none were found; "
            "`apt-get install postgresql` as root provides them. " + install_log
        )
    user = _server_user()
    folder = Path(tempfile.mkdtemp(prefix="exo-pg-"))
    if user is not None:
        shutil.chown(folder, user=user)
    data = folder / "data"
    log = folder / "server.log"
    # --no-sync: a throwaway cluster (its server runs with fsync=off too); on a busy machine the flush is half of initdb.
    initdb_args = ["-D", str(data), "-U", "exo", "-A", "trust", "-E", "UTF8", "--no-locale", "--no-sync"]
    initdb = subprocess.run(
        _as(user, [str(bindir / "initdb"), *initdb_args]),
        capture_output=True,
        text=True,
    )
    if initdb.returncode != 0:
        pytest.fail(f"PostgreSQL tests: initdb failed: {initdb.stderr.strip()[-1000:]}")
    options = f"-k {folder} -c listen_addresses='' -p {PORT} -c fsync=off"
    start = subprocess.run(
        _as(user, [str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", options, "-w", "-t", "60", "start"]),
        capture_output=True,
        text=True,
    )
    if start.returncode != 0:
        detail = log.read_text()[-1000:] if log.exists() else start.stderr
        pytest.fail(f"PostgreSQL tests: the server did not start: {detail}")
    try:
        yield {"socket_dir": str(folder), "port": PORT, "user": "exo"}
    finally:
        subprocess.run(
            _as(user, [str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"]),
            capture_output=True,
            text=True,
        )
        shutil.rmtree(folder, ignore_errors=True)


def new_postgres_database(server, template: str = "template1") -> str:
    """A new database on the test server, a copy of `template` (by default empty); returns its SQLAlchemy URL."""
    import psycopg

    name = f"exo_test_{os.getpid()}_{next(_database_numbers)}"
    with psycopg.connect(
        host=server["socket_dir"], port=server["port"], user=server["user"], dbname="postgres", autocommit=True
    ) as connection:
        connection.execute(f'CREATE DATABASE "{name}" TEMPLATE "{template}"')
    return f"postgresql+psycopg://{server['user']}@/{name}?host={server['socket_dir']}&port={server['port']}"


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
