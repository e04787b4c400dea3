"""What a sync sends and what it says: a session as long as a protocol allows goes up whole, the line
names what went and what did not, and one sync at a time per home record (issue 28, items 1 and 6)."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

import httpx
from sqlalchemy import func, select

from app import sync_client
from app.server import api
from app.sync_client import sync, transport_for
from db.models import SampleChunk, TherapySession
from db.store import prescribe_protocol
from db.sync import chunk_frames, session_chunks, unsynced_sessions
from protocols import planned_duration_s, validate_protocol
from protocols.builtins import resolve_protocol
from protocols.files import protocol_to_toml
from protocols.models import LONGEST_SESSION_S
from tests.app import clinician_records
from tests.app.clinic_world import HANG_S, PATIENT_A, jane, run_session, world_from
from tests.cli import run_cli

jane_template = clinician_records.jane_template


def chunk_totals(engine, global_id: str) -> tuple[int, int]:
    """A session's chunks: how many, and their bytes."""
    with engine.connect() as c:
        return tuple(
            c.execute(
                select(func.count(), func.coalesce(func.sum(func.length(SampleChunk.data)), 0))
                .join(TherapySession, TherapySession.id == SampleChunk.session_id)
                .where(TherapySession.global_id == global_id)
            ).one()
        )


def longest_protocol():
    """The standard tendon glide with as many repetitions as fit in the longest session a protocol may plan."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(name="tendon-glide-hour", max_session_s=LONGEST_SESSION_S)
    longest = None
    for repetitions in range(data["warmup_cycles"], 1000):
        data.update(repetitions=repetitions)
        candidate = validate_protocol(data, "test")
        if planned_duration_s(candidate) > LONGEST_SESSION_S - 90:  # within a repetition of the hour
            return candidate
        longest = candidate
    raise AssertionError(f"no repetitions fill an hour: {longest}")


def test_a_session_as_long_as_a_protocol_allows_goes_up_whole_in_bodies_the_server_takes(world, capsys, tmp_path):
    """Before: 1 MiB of chunk data per POST, as base64 in JSON, went over the server's 2 MiB limit (413)
    on every sync for any session past about half an hour; and the line began "no new sessions to sync"."""
    hour = longest_protocol()
    hour_file = tmp_path / "hour.toml"
    hour_file.write_text(protocol_to_toml(hour))
    starts = datetime.now(UTC) - timedelta(days=1)
    content = hour.model_dump(mode="json")
    prescribe_protocol(
        world.clinic, PATIENT_A, hour.name, hour.version, content, "FREQ=DAILY", starts, signer=jane(world.clinic)
    )
    home = world.home_a.url.render_as_string(hide_password=False)
    assert run_cli(capsys, "sync", "--db", home).returncode == 0  # pat-a's short session, the hour's prescription
    run_session(home, PATIENT_A, hour_file)
    (global_id,) = unsynced_sessions(world.home_a)
    count, size = chunk_totals(world.home_a, global_id)
    assert (
        count >= (LONGEST_SESSION_S - 90) * 0.9 and size > api.MAX_BODY_BYTES
    )  # an hour at 100 Hz: more than a body may be

    synced = run_cli(capsys, "sync", "--db", home)
    assert (synced.returncode, synced.stdout, synced.stderr) == (0, "synced 1 session, prescriptions up to date\n", "")
    assert chunk_totals(world.clinic, global_id) == (count, size)
    assert unsynced_sessions(world.home_a) == []
    posts = [line for line in world.server.log if " POST /v1/sessions/" in line]
    assert posts and all(" 200 " in line for line in posts)


def test_a_batch_body_stays_within_its_size_and_a_tenth_of_the_chunks_bytes(world):
    gid = unsynced_sessions(world.home_a)[0]
    budget = sync_client.CHUNK_BATCH_BYTES - chunk_frames.FRAME_OVERHEAD
    assert sync_client.CHUNK_BATCH_BYTES * 2 <= api.MAX_BODY_BYTES
    for limit in (2_000, 16_000, budget):
        batch = session_chunks(world.home_a, gid, set(), limit, chunk_frames.framed_size)
        body = chunk_frames.encode_chunks(batch)
        assert len(body) <= limit + chunk_frames.FRAME_OVERHEAD
        assert chunk_frames.decode_chunks(body) == batch
    assert len(batch) == len(session_chunks(world.home_a, gid, set(), 10**9))  # the whole session in one
    assert len(body) <= 1.1 * sum(len(c.data) for c in batch)


def test_a_refused_session_is_said_and_never_no_new_sessions_to_sync(world_template, tls, tmp_path, capsys):
    """Before: "no new sessions to sync, prescriptions up to date; session ... refused: HTTP 413 ..."."""
    with world_from(world_template, tmp_path, tls, max_body_bytes=3_000) as world:
        gid = unsynced_sessions(world.home_a)[0]
        ran = run_cli(capsys, "sync", "--db", world.home_a.url.render_as_string(hide_password=False))
        assert ran.returncode == 1 and ran.stdout == ""
        (line,) = ran.stderr.splitlines()
        assert line.startswith("exo-session sync: no session synced, 1 session refused by the clinic, ")
        assert f"session {gid} refused: HTTP 413" in line and "no new sessions" not in line
        assert unsynced_sessions(world.home_a) == [gid]


class Unplugged(httpx.BaseTransport):
    """The real transport until the first session has been taken (its PUT answered), then no answer ever
    again: what a home sees of a server killed mid-sync."""

    def __init__(self, inner: httpx.BaseTransport) -> None:
        self.inner, self.gone = inner, False

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if self.gone:
            raise httpx.ConnectError("[Errno 111] Connection refused", request=request)
        response = self.inner.handle_request(request)
        self.gone = request.method == "PUT" and response.status_code == 201
        return response

    def close(self) -> None:
        self.inner.close()


def test_a_server_gone_mid_sync_the_line_names_what_went_before(world, short_protocol_file):
    """Before: "server unreachable: ... (will retry at the next sync)", though a session had gone."""
    from app.commands.sync import describe

    home = world.home_a.url.render_as_string(hide_password=False)
    run_session(home, PATIENT_A, short_protocol_file)
    first, second = unsynced_sessions(world.home_a)
    report = sync(world.home_a, sleep=lambda s: None, transport=Unplugged(transport_for(world.tls.ca_pem)))
    line = describe(report)
    assert line.startswith(
        f"synced 1 session ({first[:8]}) before the server became unreachable, 1 left for the next sync"
    )
    assert line.endswith("(will retry at the next sync)") and "server unreachable: ConnectError" in line
    assert unsynced_sessions(world.home_a) == [second]


class Held(httpx.BaseTransport):
    """The real transport, its first session push held (at the upload state's request) until released."""

    def __init__(self, inner: httpx.BaseTransport) -> None:
        self.inner, self.reached, self.release = inner, threading.Event(), threading.Event()

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if request.method == "GET" and request.url.path.startswith("/v1/sessions/") and not self.reached.is_set():
            self.reached.set()
            assert self.release.wait(HANG_S), "the test never released the held sync"
        return self.inner.handle_request(request)

    def close(self) -> None:
        self.inner.close()


def test_a_second_sync_while_one_runs_says_so_and_does_nothing(world, capsys):
    """Before: both syncs pushed the same sessions, and both said "synced 1 session"."""
    home = world.home_a.url.render_as_string(hide_password=False)
    held = Held(transport_for(world.tls.ca_pem))
    reports = []
    first = threading.Thread(target=lambda: reports.append(sync(world.home_a, transport=held)))
    first.start()
    try:
        assert held.reached.wait(HANG_S)
        requests_before = len(world.server.log)
        second = run_cli(capsys, "sync", "--db", home)
        assert second.returncode == 1 and second.stdout == ""
        (line,) = second.stderr.splitlines()
        assert line.startswith("exo-session sync: another sync of this record is running (exo-session sync, since ")
        assert line.endswith("): this one did nothing")
        assert len(world.server.log) == requests_before  # it asked the server nothing
    finally:
        held.release.set()
        first.join(HANG_S)
    (report,) = reports
    assert (report.pushed, report.already, report.error) == (1, 0, None)
    after = run_cli(capsys, "sync", "--db", home)  # the lock went with the first sync
    assert after.stdout == "no new sessions to sync, prescriptions up to date\n"
