"""The clinic server and the sync client over real TLS on loopback: enrolment, scope, limits, revocation,
idempotent and resumable pushes (tests/app/clinic_world.py sets the clinic and the homes up)."""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime, timedelta

import httpx
import pytest
from sqlalchemy import func, insert, inspect, select, text

from app import sync_client
from app.server import api
from app.sync_client import REVOKED, EnrolError, enrol, sync, tls_context, transport_for
from db.database import open_database
from db.devices import list_devices, redeem_code, revoke_device
from db.models import (
    Assignment,
    AuditEntry,
    ComfortReport,
    Patient,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StagedChunk,
    StepResult,
    TherapySession,
)
from db.prescriptions import content_sha256
from db.store import end_assignment, protocol_versions
from db.sync import ChunkRecord, chunk_frames, clinic_link, session_bundle, session_chunks, unsynced_sessions
from tests.app import clinician_records
from tests.app.clinic_world import PATIENT_A, PATIENT_B, World, code_for, jane, world_from

jane_template = clinician_records.jane_template


# --- what the tests look at ----------------------------------------------------------------------


def session_ids(engine, patient: str) -> list[str]:
    with engine.connect() as c:
        return list(
            c.scalars(
                select(TherapySession.global_id)
                .join(Patient, Patient.id == TherapySession.patient_id)
                .where(Patient.identifier == patient)
                .order_by(TherapySession.started_at)
            )
        )


def chunks_of(engine, global_id: str) -> list[tuple[int, bytes]]:
    with engine.connect() as c:
        return [
            (seq, bytes(data))
            for seq, data in c.execute(
                select(SampleChunk.seq, SampleChunk.data)
                .join(TherapySession, TherapySession.id == SampleChunk.session_id)
                .where(TherapySession.global_id == global_id)
                .order_by(SampleChunk.seq)
            )
        ]


COUNTED = (TherapySession, SampleChunk, StagedChunk, StepResult, SafetyEventRow, ComfortReport, AuditEntry)


def counts(engine) -> dict[str, int]:
    with engine.connect() as c:
        return {m.__tablename__: c.scalar(select(func.count()).select_from(m)) for m in COUNTED}


def session_rows(engine, global_id: str) -> dict[str, int]:
    """A session's own rows: steps, events, comfort report, chunks."""
    with engine.connect() as c:
        sid = c.scalar(select(TherapySession.id).where(TherapySession.global_id == global_id))
        return {
            m.__tablename__: c.scalar(select(func.count()).select_from(m).where(m.session_id == sid))
            for m in (StepResult, SafetyEventRow, ComfortReport, SampleChunk)
        }


def device_client(world: World, token: str | None, connections: set | None = None) -> httpx.Client:
    """A client of the test's server; `connections` collects the local address of each response's connection."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}

    def note(response: httpx.Response) -> None:
        if connections is not None:
            connections.add(response.extensions["network_stream"].get_extra_info("client_addr"))

    return httpx.Client(
        base_url=world.server.url,
        verify=tls_context(world.tls.ca_pem),
        headers=headers,
        event_hooks={"response": [note]},
    )


def token_of(home) -> str:
    return clinic_link(home).device_token


def one_line_error(response: httpx.Response, status: int, *words: str) -> str:
    assert response.status_code == status, response.text
    said = response.json()["error"]
    assert "\n" not in said and "Traceback" not in said
    for word in words:
        assert word in said, said
    return said


class Recording(httpx.BaseTransport):
    """The client's real transport, noting each request (method, path, JSON body); after `cut_after`
    requests every further one fails as a dropped connection would."""

    def __init__(self, inner: httpx.BaseTransport, cut_after: int | None = None, fail_first: int = 0) -> None:
        self.inner, self.cut_after, self.fail_first = inner, cut_after, fail_first
        self.sent: list[tuple[str, str, object]] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if self.cut_after is not None and len(self.sent) >= self.cut_after:
            raise httpx.ConnectError("connection cut by the test", request=request)
        body = request.read()
        if request.url.path.endswith("/chunks"):
            sent = {"chunks": [{"seq": c.seq} for c in chunk_frames.decode_chunks(body)]}
        else:
            sent = json.loads(body) if body else None
        self.sent.append((request.method, request.url.path, sent))
        if self.fail_first:
            self.fail_first -= 1
            return httpx.Response(503, json={"error": "busy (the test's)"}, request=request)
        return self.inner.handle_request(request)

    def close(self) -> None:
        self.inner.close()

    def posted_seqs(self) -> list[int]:
        return [c["seq"] for method, path, body in self.sent if path.endswith("/chunks") for c in body["chunks"]]


def framed(*chunks) -> dict:
    """A chunk batch's request as the sync client sends it (db/sync/chunk_frames.py)."""
    return {"content": chunk_frames.encode_chunks(chunks), "headers": {"Content-Type": chunk_frames.MEDIA_TYPE}}


def recording(world: World, **kwargs) -> Recording:
    return Recording(transport_for(world.tls.ca_pem), **kwargs)


def no_sleep(sleeps: list[float]):
    return sleeps.append


# --- enrolment -------------------------------------------------------------------------------------


def test_a_good_code_enrols_a_new_home_which_then_holds_its_verified_prescription(world, migrated_template):
    shutil.copyfile(migrated_template, world.folder / "new-home.db")
    home = open_database(f"sqlite:///{world.folder / 'new-home.db'}")
    try:
        patient = enrol(home, world.server.url, code_for(world.clinic, PATIENT_A), world.tls.ca_file, "kitchen laptop")
        assert patient == PATIENT_A
        link = clinic_link(home)
        assert link.ca_pem == world.tls.ca_pem and link.patient_identifier == PATIENT_A
        report = sync(home, sleep=no_sleep([]))
        assert report.error is None and report.prescriptions.assignments == 1
        with home.connect() as c:
            assert c.scalars(select(Patient.identifier)).all() == [PATIENT_A]  # pat-b's profile never came
    finally:
        home.dispose()
    labels = [d.label for d in list_devices(world.clinic, PATIENT_A)]
    assert "kitchen laptop" in labels


@pytest.mark.parametrize("kind", ["wrong", "expired", "used"])
def test_wrong_expired_and_used_codes_are_refused_and_enrol_nothing(world, migrated_template, kind):
    if kind == "wrong":
        code = "K7QM-2XDA-9TRH-CP4W"
    elif kind == "expired":
        code = code_for(world.clinic, PATIENT_A, now=datetime.now(UTC) - timedelta(hours=25))
    else:
        code = code_for(world.clinic, PATIENT_A)
        redeem_code(world.clinic, code, "first device")
    devices_before = len(list_devices(world.clinic))
    shutil.copyfile(migrated_template, world.folder / "new-home.db")
    home = open_database(f"sqlite:///{world.folder / 'new-home.db'}")
    try:
        with pytest.raises(EnrolError) as refused:
            enrol(home, world.server.url, code, world.tls.ca_file)
        assert refused.value.bad_input and "refused" in str(refused.value) and "\n" not in str(refused.value)
        assert clinic_link(home) is None
    finally:
        home.dispose()
    assert len(list_devices(world.clinic)) == devices_before
    with world.clinic.connect() as c:
        why = c.scalars(select(AuditEntry.changes).where(AuditEntry.action == "refused")).all()[-1]["why"]
    assert {"wrong": "wrong code", "expired": "expired", "used": "used already"}[kind] in why


def test_a_server_whose_certificate_the_pinned_ca_did_not_sign_is_refused(world, migrated_template, tmp_path):
    import trustme

    other_ca = tmp_path / "other-ca.pem"
    trustme.CA().cert_pem.write_to_path(str(other_ca))
    shutil.copyfile(migrated_template, tmp_path / "new-home.db")
    home = open_database(f"sqlite:///{tmp_path / 'new-home.db'}")
    try:
        with pytest.raises(EnrolError) as refused:
            enrol(home, world.server.url, code_for(world.clinic, PATIENT_A), other_ca)
        assert "certificate is not trusted" in str(refused.value) and clinic_link(home) is None
    finally:
        home.dispose()


def test_plain_http_is_refused_off_loopback():
    with pytest.raises(EnrolError, match="plain http only to this machine"):
        sync_client.check_server_url("http://clinic.example:8080")
    assert sync_client.check_server_url("https://clinic.example:8443/") == "https://clinic.example:8443"


# --- scope -----------------------------------------------------------------------------------------


def test_device_a_gets_nothing_of_patient_b_and_changes_nothing(world):
    b_session = session_ids(world.home_b, PATIENT_B)[0]
    b_bundle = session_bundle(world.home_b, b_session)
    b_chunk = session_chunks(world.home_b, b_session, set(), 10_000)[0]
    before = counts(world.clinic)
    with world.clinic.connect() as c:
        b_row_before = c.execute(select(TherapySession.__table__).where(TherapySession.global_id == b_session)).one()
    path = f"/v1/sessions/{b_session}"
    with device_client(world, token_of(world.home_a)) as a:
        read = a.get(path)  # the id is bound to the device that pushed it; nothing of it is said
        one_line_error(read, 409, "another device completed a session under this id")
        assert PATIENT_B not in read.text
        one_line_error(a.post(f"{path}/chunks", **framed(b_chunk)), 409, "another device")
        one_line_error(a.put(path, json=b_bundle), 403)
        as_if_a = b_bundle | {"patient": PATIENT_A}
        one_line_error(a.put(path, json=as_if_a), 409, "another device")
        prescriptions = a.get("/v1/prescriptions")
        assert prescriptions.status_code == 200
        assert PATIENT_B not in prescriptions.text and "Ben Baker" not in prescriptions.text
        assert "passphrase" not in prescriptions.text and "sealed" not in prescriptions.text
    assert counts(world.clinic) == before
    with world.clinic.connect() as c:
        assert c.execute(select(TherapySession.__table__).where(TherapySession.global_id == b_session)).one() == (
            b_row_before
        )


def test_no_token_or_an_unknown_one_is_401_on_every_endpoint(world):
    gid = session_ids(world.home_b, PATIENT_B)[0]
    calls = [("GET", "/v1/prescriptions", None), ("GET", f"/v1/sessions/{gid}", None)]
    calls += [("POST", f"/v1/sessions/{gid}/chunks", {"chunks": []}), ("PUT", f"/v1/sessions/{gid}", {})]
    before = counts(world.clinic)
    for token in (None, "not-a-token-of-this-clinic"):
        with device_client(world, token) as client:
            for method, path, body in calls:
                response = client.request(method, path, json=body)
                one_line_error(response, 401, "enrol this device")
                assert response.headers["www-authenticate"] == "Bearer"
    assert counts(world.clinic) == before


def test_the_clinics_version_is_answered_without_a_token_as_the_home_reads_it(world):
    from importlib import metadata

    from db.database import head_revision
    from db.sync import wire

    with device_client(world, None) as client:
        response = client.get("/v1/version")
    assert response.status_code == 200, response.text
    answer = wire.parsed(wire.VersionAnswer, response.json())
    assert answer.software_version == metadata.version("exo-session")
    assert answer.schema_revision == head_revision()


# --- limits and malformed input --------------------------------------------------------------------


def test_oversized_and_malformed_bodies_are_refused_and_the_server_keeps_serving(world_template, tls, tmp_path):
    with world_from(world_template, tmp_path, tls, max_body_bytes=4096) as world:
        gid = session_ids(world.home_a, PATIENT_A)[0]
        path = f"/v1/sessions/{gid}"
        before = counts(world.clinic)
        big = framed(ChunkRecord(0, {}, b"A" * 8000))["content"]
        kind = {"Content-Type": chunk_frames.MEDIA_TYPE}
        no_zlib = chunk_frames.MAGIC + b"\x00\x00\x00\x04" + b"nope"

        def streamed():
            yield big[:3000]
            yield big[3000:]

        connections: set = set()
        with device_client(world, token_of(world.home_a), connections) as client:
            refusals = [
                (client.post(f"{path}/chunks", content=big, headers=kind), 413, "limit is 4096 bytes"),
                (client.post(f"{path}/chunks", content=streamed(), headers=kind), 413, "limit is 4096 bytes"),
                (client.post(f"{path}/chunks", json={"chunks": []}), 415, chunk_frames.MEDIA_TYPE),
                (client.post(f"{path}/chunks", content=b"{not frames", headers=kind), 400, "expected"),
                (client.post(f"{path}/chunks", content=no_zlib, headers=kind), 400, "not zlib"),
                (client.post(f"{path}/chunks", **framed(ChunkRecord(-1, {}, b"x"))), 400, "chunks[0].seq"),
                (
                    client.post(
                        f"{path}/chunks", content=framed(ChunkRecord(0, {}, b"abc"))["content"] + b"x", headers=kind
                    ),
                    400,
                    "after the last chunk",
                ),
                (client.put(path, json={"session": "no"}), 400, "format: required"),
                (client.put(path, json={"session": {"global_id": gid}}), 400, "format: required"),
                (client.get("/v1/sessions/not-a-uuid"), 400, "UUID"),
                (client.get("/v1/nothing-here"), 404, "Not Found"),
                (client.delete(path), 405, "Method Not Allowed"),
            ]
            for response, status, words in refusals:
                one_line_error(response, status, words)
                assert client.get("/v1/prescriptions").status_code == 200  # still served
        assert len(connections) == 1  # and on the same connection: a refused body did not cost it
        assert counts(world.clinic) == before
        lines = world.server.log
        assert all("Traceback" not in line and "\n" not in line for line in lines)
        assert sum(" 413 " in line for line in lines) == 2 and sum(" 400 " in line for line in lines) == 7
        assert sum(" 415 " in line for line in lines) == 1


def test_past_its_rate_a_device_gets_429_and_the_client_backs_off_as_retry_after_says(world_template, tls, tmp_path):
    with world_from(world_template, tmp_path, tls, rate_per_minute=2) as world:
        sleeps: list[float] = []
        report = sync(world.home_a, sleep=no_sleep(sleeps), rng=lambda: 0.0)
        assert report.error.startswith("server unreachable: HTTP 429: too many requests")
        assert sleeps == [30.0, 30.0, 30.0]  # Retry-After, capped, between the four attempts
        assert unsynced_sessions(world.home_a)  # not pushed: the next sync does it
        assert clinic_link(world.home_a).last_error == report.error


# --- revocation ------------------------------------------------------------------------------------


def test_a_revoked_device_is_401_and_the_client_says_revoked_without_retrying(world):
    device_id = next(d.id for d in list_devices(world.clinic, PATIENT_A))
    revoke_device(world.clinic, jane(world.clinic), device_id)
    sleeps: list[float] = []
    transport = recording(world)
    report = sync(world.home_a, sleep=no_sleep(sleeps), transport=transport)
    assert report.revoked and report.error == REVOKED and report.pushed == 0
    assert sleeps == [] and len(transport.sent) == 1
    assert clinic_link(world.home_a).revoked_at is not None
    again = recording(world)
    assert sync(world.home_a, transport=again).revoked and again.sent == []  # known now: nothing sent
    with device_client(world, token_of(world.home_a)) as client:
        one_line_error(client.get("/v1/prescriptions"), 401, "revoked")


# --- pushes ----------------------------------------------------------------------------------------


def test_a_push_lands_whole_and_the_same_push_twice_stores_nothing_twice(world):
    gid = session_ids(world.home_a, PATIENT_A)[0]
    report = sync(world.home_a, sleep=no_sleep([]))
    assert (report.pushed, report.already, report.error) == (1, 0, None)
    assert chunks_of(world.clinic, gid) == chunks_of(world.home_a, gid) and chunks_of(world.clinic, gid)
    assert session_rows(world.clinic, gid) == session_rows(world.home_a, gid)
    assert unsynced_sessions(world.home_a) == []
    after_first = counts(world.clinic)

    with world.home_a.begin() as c:  # as if the confirmation had been lost: the home pushes again
        c.execute(text("UPDATE sessions SET synced_at = NULL"))
    transport = recording(world)
    again = sync(world.home_a, sleep=no_sleep([]), transport=transport)
    assert (again.pushed, again.already, again.error) == (0, 1, None)
    assert transport.posted_seqs() == []  # the server said it has it all: no chunk sent
    with device_client(world, token_of(world.home_a)) as client:
        replay = client.put(f"/v1/sessions/{gid}", json=session_bundle(world.home_a, gid))
        assert replay.status_code == 200 and replay.json() == {"created": False}
        first = session_chunks(world.home_a, gid, set(), 10_000)[0]
        assert client.post(f"/v1/sessions/{gid}/chunks", **framed(first)).status_code == 200
    assert counts(world.clinic) == after_first
    with world.clinic.connect() as c:
        pushed = c.execute(
            select(TherapySession.device_id, TherapySession.received_at).where(TherapySession.global_id == gid)
        ).one()
        actors = set(c.scalars(select(AuditEntry.actor).where(AuditEntry.table_name == "sessions")))
    assert pushed.device_id is not None and pushed.received_at is not None
    assert f"device {pushed.device_id}" in actors


def test_a_push_cut_half_way_resumes_where_it_stood_and_completes(world, monkeypatch):
    monkeypatch.setattr(sync_client, "CHUNK_BATCH_BYTES", 16_000)  # several batches for one short session
    gid = session_ids(world.home_a, PATIENT_A)[0]
    home_chunks = chunks_of(world.home_a, gid)
    cut = recording(world, cut_after=4)  # prescriptions, the upload state, two batches: then the line drops
    first = sync(world.home_a, sleep=no_sleep([]), transport=cut)
    assert first.error.startswith("server unreachable") and first.pushed == 0 and not first.revoked
    sent_before = cut.posted_seqs()
    assert sent_before and len(sent_before) < len(home_chunks)
    assert chunks_of(world.clinic, gid) == [] and unsynced_sessions(world.home_a) == [gid]

    resumed = recording(world)
    second = sync(world.home_a, sleep=no_sleep([]), transport=resumed)
    assert (second.pushed, second.error) == (1, None)
    sent_after = resumed.posted_seqs()
    assert not set(sent_before) & set(sent_after)  # nothing sent twice
    assert sorted(sent_before + sent_after) == [seq for seq, _ in home_chunks]  # nothing left out
    assert chunks_of(world.clinic, gid) == home_chunks
    assert session_rows(world.clinic, gid) == session_rows(world.home_a, gid)
    assert counts(world.clinic)["staged_chunks"] == 0
    assert unsynced_sessions(world.home_a) == [] and clinic_link(world.home_a).last_error is None


def test_5xx_answers_are_retried_with_full_jitter_then_the_sync_completes(world):
    sleeps: list[float] = []
    transport = recording(world, fail_first=2)
    report = sync(world.home_a, sleep=no_sleep(sleeps), rng=lambda: 1.0, transport=transport)
    assert (report.pushed, report.error) == (1, None)
    assert sleeps == [0.5, 1.0]  # base * 2^n times the jitter's draw (1.0 here), before each retry


def test_a_server_that_is_down_is_noted_and_nothing_raises(world, unused_port):
    with world.home_a.begin() as c:
        c.execute(text("UPDATE clinic_link SET server_url = :url"), {"url": f"https://127.0.0.1:{unused_port}"})
    sleeps: list[float] = []
    report = sync(world.home_a, sleep=no_sleep(sleeps), rng=lambda: 1.0)
    assert report.error.startswith("server unreachable: ") and not report.revoked
    assert sleeps == [0.5, 1.0, 2.0]
    link = clinic_link(world.home_a)
    assert link.last_error == report.error and link.last_attempt_at is not None and link.revoked_at is None
    assert unsynced_sessions(world.home_a)


@pytest.fixture
def unused_port() -> int:
    """A port nothing listens on (bound and closed: nothing else takes it in the moment the test needs)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_every_request_is_one_log_line_with_its_status_time_and_device(world):
    sync(world.home_a, sleep=no_sleep([]))
    device_id = next(d.id for d in list_devices(world.clinic, PATIENT_A))
    lines = [line for line in world.server.log if "/v1/" in line]
    assert lines and all(f"device={device_id}" in line and "ms " in line for line in lines)
    methods = [line.split()[2] for line in lines]
    assert methods[0] == "GET" and "POST" in methods and methods[-1] == "PUT"
    assert all(" 200 " in line or " 201 " in line for line in lines)


def test_a_request_whose_client_left_before_its_turn_is_not_done(world):
    """A client that gave up waiting (under load; its sync retries) has gone when the server's turn
    for the database comes: nothing is done, so an enrolment code is not used up for an answer
    nobody gets, and the log says 499 (the client closed the request)."""
    import anyio

    code = code_for(world.clinic, PATIENT_A)
    lines: list[str] = []
    app = api.make_server_app(world.clinic, log=lines.append)
    body = json.dumps({"code": code, "label": "kitchen laptop"}).encode()
    arriving = [{"type": "http.request", "body": body, "more_body": False}]
    sent: list[dict] = []

    async def receive():
        return arriving.pop(0) if arriving else {"type": "http.disconnect"}  # then the client is gone

    async def send(message):
        sent.append(message)

    request = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "https",
        "path": "/v1/enrol",
        "raw_path": b"/v1/enrol",
        "query_string": b"",
        "root_path": "",
        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        "client": ("127.0.0.1", 50000),
        "server": ("127.0.0.1", 8443),
    }
    devices_before = len(list_devices(world.clinic))
    anyio.run(app, request, receive, send)
    assert sent[0]["status"] == api.CLIENT_GONE
    assert " POST /v1/enrol 499 " in lines[-1]
    assert len(list_devices(world.clinic)) == devices_before
    assert redeem_code(world.clinic, code, "kitchen laptop").patient_identifier == PATIENT_A  # still unused


# --- only the clinic signs ----------------------------------------------------------------------------


def test_a_session_of_a_version_made_at_home_is_refused_naming_the_field_and_the_clinic_lists_no_new_version(world):
    """A home's own version (here a row put in the home record by hand) never enters the clinic's list."""
    gid = session_ids(world.home_a, PATIENT_A)[0]
    gentle = {"name": "tendon-glide-gentle", "version": 2, "steps": []}
    with world.home_a.begin() as c:
        c.execute(
            insert(ProtocolVersion).values(
                name=gentle["name"],
                version=2,
                content=gentle,
                content_sha256=content_sha256(gentle["name"], 2, gentle),
                created_at=datetime.now(UTC),
            )
        )
        c.execute(text("UPDATE sessions SET protocol_version_id = (SELECT max(id) FROM protocol_versions)"))
    listed = [(v.name, v.version) for v in protocol_versions(world.clinic)]
    before = counts(world.clinic)
    report = sync(world.home_a, sleep=no_sleep([]))
    assert report.pushed == 0
    assert f"session {gid} refused: HTTP 400" in report.error
    assert "protocol_version content_sha256" in report.error and "the clinic holds no such version" in report.error
    assert [(v.name, v.version) for v in protocol_versions(world.clinic)] == listed
    assert {t: n for t, n in counts(world.clinic).items() if t != "staged_chunks"} == {
        t: n for t, n in before.items() if t != "staged_chunks"
    }
    assert unsynced_sessions(world.home_a) == [gid]  # not marked synced: the next sync says why again


def _ended_at_home_then_restored(world, tables: tuple[str, ...]) -> None:
    """pat-a's prescription ended at the clinic and synced home; then the clinic's older signed rows put
    back, as restoring a backup of the database made before the end would."""
    signer = jane(world.clinic)
    with world.clinic.connect() as c:
        present = [t for t in tables if inspect(c).has_table(t)]  # a record from before 0007 has no sequences
        backup = {t: [dict(r) for r in c.execute(text(f"SELECT * FROM {t}")).mappings()] for t in present}
        (assignment_id,) = c.scalars(select(Assignment.id).join(Patient).where(Patient.identifier == PATIENT_A)).all()
    end_assignment(world.clinic, assignment_id, (datetime.now(UTC) + timedelta(days=2)).date(), signer=signer)
    assert sync(world.home_a, sleep=no_sleep([])).prescriptions.assignments == 1
    with world.clinic.begin() as c:
        for table, rows in backup.items():
            for row in rows:
                sets = ", ".join(f"{k} = :{k}" for k in row if k != "id")
                c.execute(text(f"UPDATE {table} SET {sets} WHERE id = :id"), row)


def _ended_at_home(world) -> bool:
    with world.home_a.connect() as c:
        return c.scalars(select(Assignment.ends_at)).all() != [None]


def test_an_older_signed_assignment_restored_at_the_clinic_is_not_served_and_the_sync_line_says_why(world):
    _ended_at_home_then_restored(world, ("assignments",))
    report = sync(world.home_a, sleep=no_sleep([]))
    assert "prescriptions not taken: HTTP 409" in report.error
    assert "no longer match what a clinician last signed (sequence 2)" in report.error
    assert _ended_at_home(world)
    (logged,) = [line for line in world.server.log if "GET /v1/prescriptions 409" in line]
    assert "error=the clinic's prescriptions of this patient no longer match" in logged


def test_a_clinic_restored_to_an_older_signed_state_does_not_un_end_the_prescription_at_home(world):
    _ended_at_home_then_restored(world, ("assignments", "prescription_sequences"))
    report = sync(world.home_a, sleep=no_sleep([]))
    assert "prescriptions not taken:" in report.error
    assert "prescription sequence 1 is older than sequence 2, which this record applied" in report.error
    assert _ended_at_home(world)
