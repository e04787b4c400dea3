"""A clinic and two patients' homes for the server and sync tests, on real parts.

The clinic's record (SQLite here; PostgreSQL in tests/e2e) has ot-jane, patients pat-a and
pat-b, and a short protocol prescribed to both. The server runs under uvicorn in a thread on
127.0.0.1 with TLS from a throwaway CA (trustme); the homes pin that CA. Made once per session:
each home enrolled with a code, its prescription pulled, one session run on the simulated finger
(`exo-session run --fast --patient`); pat-b's pushed to the clinic, pat-a's not. A test copies the
three records and starts its own server on the clinic's copy (`world`).
"""

from __future__ import annotations

import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import uvicorn
from sqlalchemy import text
from sqlalchemy.engine import Engine

from app.cli import main
from app.server.api import make_server_app
from app.server.serve import server_config
from app.sync_client import enrol, sync
from db.accounts import authenticate
from db.database import open_database
from db.device_token import token_file
from db.devices import new_enrolment_code
from db.store import add_patient, prescribe_protocol
from protocols import validate_protocol
from protocols.builtins import resolve_protocol
from protocols.files import protocol_to_toml
from tests.app.clinician_records import JANE, JANE_PASSPHRASE
from tests.throwaway_tls import Tls, make_tls

PATIENT_A, PATIENT_B = "pat-a", "pat-b"
#: A deadline that only a hung server misses (not a timing check).
HANG_S = 60.0


@pytest.fixture(scope="session")
def tls(tmp_path_factory) -> Tls:
    """A throwaway CA and its certificate for 127.0.0.1 and localhost."""
    return make_tls(tmp_path_factory.mktemp("tls"))


@dataclass
class RunningServer:
    url: str
    log: list[str]
    server: uvicorn.Server


@contextmanager
def running_server(engine: Engine, tls: Tls | None, **limits) -> Iterator[RunningServer]:
    """The clinic server on 127.0.0.1 (HTTPS with `tls`, else plain HTTP), in a thread, until the block ends."""
    lines: list[str] = []
    app = make_server_app(engine, log=lines.append, **limits)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = server_config(app, "127.0.0.1", port, tls.cert_file if tls else None, tls.key_file if tls else None)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="clinic-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + HANG_S
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the clinic server did not start"
        time.sleep(0.01)
    try:
        yield RunningServer(f"{'https' if tls else 'http'}://127.0.0.1:{port}", lines, server)
    finally:
        server.should_exit = True
        thread.join(HANG_S)
        sock.close()


@pytest.fixture(scope="session")
def short_protocol_file(tmp_path_factory) -> Path:
    """One repetition without warm-up: a session that takes little time on the synthetic clock."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(name="tendon-glide-short", repetitions=1, warmup_cycles=0, rest_s=2)
    path = tmp_path_factory.mktemp("protocols") / "short.toml"
    path.write_text(protocol_to_toml(validate_protocol(data, "test")))
    return path


def jane(engine: Engine):
    return authenticate(engine, JANE, JANE_PASSPHRASE)


def make_clinic(engine: Engine, protocol_file: Path) -> None:
    """pat-a and pat-b, each prescribed the short protocol from yesterday, by ot-jane."""
    signer = jane(engine)
    short = resolve_protocol(str(protocol_file))
    content = short.model_dump(mode="json")
    starts = datetime.now(UTC) - timedelta(days=1)
    for identifier, name in ((PATIENT_A, "Ann Able"), (PATIENT_B, "Ben Baker")):
        add_patient(engine, identifier, name, affected_hand="right", actor=JANE)
        prescribe_protocol(engine, identifier, short.name, short.version, content, "FREQ=DAILY", starts, signer=signer)


def run_session(home_url: str, patient: str, protocol_file: Path) -> None:
    """One recorded session at home, as `exo-session run --fast --patient` runs it."""
    code = main(["run", "--protocol", str(protocol_file), "--fast", "--patient", patient, "--db", home_url])
    assert code == 0, f"the session at home failed (exit {code})"


def code_for(engine: Engine, patient: str, now: datetime | None = None) -> str:
    return new_enrolment_code(engine, jane(engine), patient, now=now).code


@dataclass(frozen=True)
class WorldFiles:
    clinic: Path
    home_a: Path
    home_b: Path


@pytest.fixture(scope="session")
def world_template(jane_template, migrated_template, tls, short_protocol_file, tmp_path_factory) -> WorldFiles:
    folder = tmp_path_factory.mktemp("world")
    files = WorldFiles(folder / "clinic.db", folder / "home-a.db", folder / "home-b.db")
    shutil.copyfile(jane_template, files.clinic)
    shutil.copyfile(migrated_template, files.home_a)
    shutil.copyfile(migrated_template, files.home_b)
    clinic = open_database(f"sqlite:///{files.clinic}")
    make_clinic(clinic, short_protocol_file)
    with running_server(clinic, tls) as server:
        for home_file, patient in ((files.home_a, PATIENT_A), (files.home_b, PATIENT_B)):
            home = open_database(f"sqlite:///{home_file}")
            assert enrol(home, server.url, code_for(clinic, patient), tls.ca_file, f"{patient}'s laptop") == patient
            assert sync(home).error is None
            run_session(f"sqlite:///{home_file}", patient, short_protocol_file)
            if patient == PATIENT_B:
                assert sync(home).pushed == 1
            home.dispose()
    clinic.dispose()
    for path in (files.clinic, files.home_a, files.home_b):
        checkpoint(path)
    return files


def checkpoint(path: Path) -> None:
    """Move what the WAL holds into the file itself, so a copy of the file alone is the whole record
    (the `run` command's engine may still hold a connection open in this process)."""
    connection = sqlite3.connect(path)
    try:
        busy, _, _ = connection.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    finally:
        connection.close()
    assert busy == 0, f"{path}: the WAL could not be checkpointed"


@dataclass
class World:
    """A test's own copies of the clinic and the two homes, the server running on the clinic's."""

    clinic: Engine
    home_a: Engine
    home_b: Engine
    server: RunningServer
    tls: Tls
    folder: Path


def point_home_at(home: Engine, url: str) -> None:
    """The copied home's link names the template's server: this test's runs on another port."""
    with home.begin() as connection:
        connection.execute(text("UPDATE clinic_link SET server_url = :url"), {"url": url})


@contextmanager
def world_from(files: WorldFiles, folder: Path, tls: Tls, **limits) -> Iterator[World]:
    paths = []
    for source in (files.clinic, files.home_a, files.home_b):
        paths.append(folder / source.name)
        shutil.copyfile(source, paths[-1])
        token = token_file(f"sqlite:///{source}")
        if token.exists():  # a home's device token beside it (db/device_token.py): the same computer's copy
            shutil.copyfile(token, token_file(f"sqlite:///{paths[-1]}"))
    clinic, home_a, home_b = (open_database(f"sqlite:///{p}") for p in paths)
    try:
        with running_server(clinic, tls, **limits) as server:
            point_home_at(home_a, server.url)
            point_home_at(home_b, server.url)
            yield World(clinic, home_a, home_b, server, tls, folder)
    finally:
        for engine in (clinic, home_a, home_b):
            engine.dispose()


@pytest.fixture
def world(world_template, tls, tmp_path) -> Iterator[World]:
    with world_from(world_template, tmp_path, tls) as made:
        yield made


ROOT = Path(__file__).resolve().parents[2]


def start_server_process(db_url: str, port: int, tls: Tls, log: Path) -> subprocess.Popen:
    """`exo-session server` as its own process on 127.0.0.1:PORT over TLS, once its log says it serves."""
    tls_options = ["--tls-cert", str(tls.cert_file), "--tls-key", str(tls.key_file), "--log", str(log)]
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "server", "--db", db_url, "--listen", f"127.0.0.1:{port}", *tls_options],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    wait_for_log(log, f"serving https://127.0.0.1:{port}", server)
    return server


def wait_for_log(log: Path, words: str, server: subprocess.Popen) -> str:
    """The server's log once it holds `words` (a deadline only a hung server misses)."""
    deadline = time.monotonic() + HANG_S
    while time.monotonic() < deadline:
        found = log.read_text() if log.exists() else ""
        if words in found:
            return found
        if server.poll() is not None:
            raise AssertionError(f"the server exited ({server.returncode}): {server.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError(f"the server's log never said {words!r}")
