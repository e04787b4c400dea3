"""The clinic server as its own process on the suite's PostgreSQL, with the faults of the field: killed
mid-upload, a connection cut mid-body, a day offline, two processes racing for one code. After each,
the next sync completes and the clinic's sessions equal the home's, chunk for chunk, nothing twice."""

from __future__ import annotations

import shutil
import signal
import socket
import ssl
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from sqlalchemy import func, select

from app import sync_client
from app.commands.sync import describe
from app.sync_client import enrol, sync, transport_for
from db.accounts import set_up_first_admin
from db.database import open_database
from db.devices import list_devices
from db.models import SampleChunk, StagedChunk, TherapySession
from db.sync import chunk_frames, clinic_link, session_chunks, unsynced_sessions
from tests.app import clinic_world
from tests.app.clinic_world import (
    HANG_S,
    PATIENT_A,
    code_for,
    make_clinic,
    run_session,
    start_server_process,
    wait_for_log,
)
from tests.app.clinician_records import JANE, JANE_NAME, JANE_PASSPHRASE
from tests.conftest import new_postgres_database
from tests.throwaway_tls import free_port

tls, short_protocol_file = clinic_world.tls, clinic_world.short_protocol_file


@pytest.fixture(scope="module")
def clinic_template(postgres_server, migrated_postgres_template, short_protocol_file) -> str:
    """A PostgreSQL clinic record with ot-jane, pat-a and pat-b prescribed: the name of a database to copy."""
    engine = open_database(new_postgres_database(postgres_server, migrated_postgres_template), sweep=False)
    set_up_first_admin(engine, JANE, JANE_NAME, JANE_PASSPHRASE)
    make_clinic(engine, short_protocol_file)
    engine.dispose()
    return engine.url.database


@pytest.fixture
def clinic_url(postgres_server, clinic_template) -> str:
    return new_postgres_database(postgres_server, clinic_template)


@pytest.fixture
def home(migrated_template, tmp_path):
    shutil.copyfile(migrated_template, tmp_path / "home.db")
    engine = open_database(f"sqlite:///{tmp_path / 'home.db'}")
    yield engine
    engine.dispose()


def chunks_by_session(engine) -> dict[str, list[tuple[int, bytes]]]:
    with engine.connect() as c:
        rows = c.execute(
            select(TherapySession.global_id, SampleChunk.seq, SampleChunk.data)
            .join(SampleChunk, SampleChunk.session_id == TherapySession.id)
            .order_by(TherapySession.global_id, SampleChunk.seq)
        )
        found: dict[str, list[tuple[int, bytes]]] = {}
        for global_id, seq, data in rows:
            found.setdefault(global_id, []).append((seq, bytes(data)))
        return found


def staged(engine) -> int:
    with engine.connect() as c:
        return c.scalar(select(func.count()).select_from(StagedChunk))


class KillsMidBody(httpx.BaseTransport):
    """The real transport; the `on_post`-th chunk batch's body goes half out, then `kill()` runs
    (the server dies), then the rest. Notes every chunk seq it delivered whole."""

    def __init__(self, inner: httpx.BaseTransport, on_post: int, kill) -> None:
        self.inner, self.on_post, self.kill, self.posts = inner, on_post, kill, 0
        self.delivered: list[int] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if not request.url.path.endswith("/chunks"):
            return self.inner.handle_request(request)
        body = request.read()
        self.posts += 1
        if self.posts == self.on_post:
            kill = self.kill

            def halves():
                yield body[: len(body) // 2]
                kill()
                yield body[len(body) // 2 :]

            request = httpx.Request(request.method, request.url, headers=request.headers, content=halves())
        response = self.inner.handle_request(request)
        if response.status_code == 200:
            self.delivered += [c.seq for c in chunk_frames.decode_chunks(body)]
        return response

    def close(self) -> None:
        self.inner.close()


def test_the_server_killed_mid_upload_and_a_day_offline_then_one_sync_sends_it_all(
    clinic_url, home, tls, short_protocol_file, tmp_path, monkeypatch
):
    monkeypatch.setattr(sync_client, "CHUNK_BATCH_BYTES", 16_000)  # several batches per session
    port, log = free_port(), tmp_path / "server.log"
    server = start_server_process(clinic_url, port, tls, log)
    clinic = open_database(clinic_url)
    try:
        url = f"https://127.0.0.1:{port}"
        assert enrol(home, url, code_for(clinic, PATIENT_A), tls.ca_file) == PATIENT_A
        assert sync(home).error is None
        run_session(str(home.url), PATIENT_A, short_protocol_file)

        def kill_9():
            server.send_signal(signal.SIGKILL)
            server.wait(HANG_S)

        cut = KillsMidBody(transport_for(tls.ca_pem), on_post=3, kill=kill_9)
        killed = sync(home, sleep=lambda s: None, transport=cut)
        assert server.returncode == -signal.SIGKILL
        assert killed.error.startswith("server unreachable: ") and killed.pushed == 0
        assert describe(killed).startswith("no session synced, 1 session left for the next sync, ")
        assert cut.delivered and staged(clinic) == len(cut.delivered)  # two whole batches; the cut one: nothing

        for _ in range(3):  # a day's sessions while the clinic is down: they run as ever
            run_session(str(home.url), PATIENT_A, short_protocol_file)
        offline = sync(home, sleep=lambda s: None)
        assert offline.error.startswith("server unreachable: ") and len(unsynced_sessions(home)) == 4

        server = start_server_process(clinic_url, port, tls, tmp_path / "restarted.log")  # the same port, a new process
        resumed = sync(home, sleep=lambda s: None)
        assert (resumed.pushed, resumed.already, resumed.error) == (4, 0, None)
        at_home = chunks_by_session(home)
        assert chunks_by_session(clinic) == at_home and len(at_home) == 4
        assert staged(clinic) == 0 and unsynced_sessions(home) == []
        assert clinic_link(home).last_error is None
    finally:
        clinic.dispose()
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            server.communicate(timeout=HANG_S)
    assert server.returncode == 0


class KillsAfterFirstSession(httpx.BaseTransport):
    """The real transport; once the clinic has answered the first session's bundle (201), `kill()` runs."""

    def __init__(self, inner: httpx.BaseTransport, kill) -> None:
        self.inner, self.kill, self.killed = inner, kill, False

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        response = self.inner.handle_request(request)
        if request.method == "PUT" and response.status_code == 201 and not self.killed:
            response.read()
            self.killed = True
            self.kill()
        return response

    def close(self) -> None:
        self.inner.close()


def test_the_server_killed_after_a_session_went_the_line_names_it(clinic_url, home, tls, short_protocol_file, tmp_path):
    """Before: "server unreachable: ... (will retry at the next sync)", as if nothing had gone."""
    port, log = free_port(), tmp_path / "server.log"
    server = start_server_process(clinic_url, port, tls, log)
    clinic = open_database(clinic_url)
    try:
        assert enrol(home, f"https://127.0.0.1:{port}", code_for(clinic, PATIENT_A), tls.ca_file) == PATIENT_A
        assert sync(home).error is None  # the prescription, for the sessions to run
        for _ in range(2):
            run_session(str(home.url), PATIENT_A, short_protocol_file)
        first, second = unsynced_sessions(home)

        def kill_9():
            server.send_signal(signal.SIGKILL)
            server.wait(HANG_S)

        report = sync(home, sleep=lambda s: None, transport=KillsAfterFirstSession(transport_for(tls.ca_pem), kill_9))
        assert server.returncode == -signal.SIGKILL
        line = describe(report)
        assert line.startswith(
            f"synced 1 session ({first[:8]}) before the server became unreachable, 1 left for the next sync, "
        )
        assert "; server unreachable: " in line and line.endswith("(will retry at the next sync)")
        assert unsynced_sessions(home) == [second] and list(chunks_by_session(clinic)) == [first]
    finally:
        clinic.dispose()


def test_a_connection_cut_mid_body_stores_nothing_and_the_server_serves_on(
    clinic_url, home, tls, short_protocol_file, tmp_path
):
    port, log = free_port(), tmp_path / "server.log"
    server = start_server_process(clinic_url, port, tls, log)
    clinic = open_database(clinic_url)
    try:
        assert enrol(home, f"https://127.0.0.1:{port}", code_for(clinic, PATIENT_A), tls.ca_file) == PATIENT_A
        assert sync(home).error is None  # the prescription, for the session to run
        run_session(str(home.url), PATIENT_A, short_protocol_file)
        (global_id,) = unsynced_sessions(home)
        body = chunk_frames.encode_chunks(session_chunks(home, global_id, set(), 50_000))
        head = (
            f"POST /v1/sessions/{global_id}/chunks HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            f"Authorization: Bearer {clinic_link(home).device_token}\r\nContent-Type: {chunk_frames.MEDIA_TYPE}\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode()
        context = ssl.create_default_context(cafile=str(tls.ca_file))
        with (
            socket.create_connection(("127.0.0.1", port), timeout=HANG_S) as raw,
            context.wrap_socket(raw, server_hostname="127.0.0.1") as tls_socket,
        ):
            tls_socket.sendall(head + body[: len(body) // 2])  # then the connection closes
        wait_for_log(log, f"POST /v1/sessions/{global_id}/chunks 400", server)
        assert staged(clinic) == 0

        report = sync(home, sleep=lambda s: None)
        assert (report.pushed, report.error) == (1, None)
        assert chunks_by_session(clinic) == chunks_by_session(home)
    finally:
        clinic.dispose()
        server.send_signal(signal.SIGTERM)
        server.communicate(timeout=HANG_S)
    assert server.returncode == 0
    assert "Traceback" not in log.read_text()


def test_two_server_processes_on_one_database_let_a_code_enrol_one_device(clinic_url, tls, tmp_path):
    """Stateless servers: the same code sent to both at once is taken by exactly one."""
    ports = [free_port()]
    while len(ports) < 2:
        ports += [p for p in [free_port()] if p not in ports]
    servers = [start_server_process(clinic_url, p, tls, tmp_path / f"server-{p}.log") for p in ports]
    clinic = open_database(clinic_url)
    try:
        code = code_for(clinic, PATIENT_A)

        def redeem(port: int) -> int:
            with httpx.Client(verify=ssl.create_default_context(cafile=str(tls.ca_file))) as client:
                answer = client.post(f"https://127.0.0.1:{port}/v1/enrol", json={"code": code, "label": f"via {port}"})
                return answer.status_code

        with ThreadPoolExecutor(2) as pool:
            statuses = sorted(pool.map(redeem, ports))
        assert statuses == [201, 403]
        assert len([d for d in list_devices(clinic, PATIENT_A) if d.label.startswith("via ")]) == 1
    finally:
        clinic.dispose()
        for server in servers:
            server.send_signal(signal.SIGTERM)
            server.communicate(timeout=HANG_S)
    assert [s.returncode for s in servers] == [0, 0]
