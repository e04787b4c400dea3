"""Limits per device at the clinic server (issue 28, items 5 and 6): a staging quota and expiry,
session ids bound to the device that first pushed them, rate limits per token as well as per
address, and an enrolment its home record refused giving its token up (tests/app/clinic_world.py
sets the clinic and the homes up)."""

from __future__ import annotations

import base64
import hashlib
import shutil
import threading
import uuid
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import func, select

from app.server import api
from app.server.housekeeping import housekeeping
from app.sync_client import EnrolError, enrol, sync
from db import sync as db_sync
from db.database import open_database
from db.devices import device_scope, list_devices, redeem_code
from db.models import ComfortReport, StagedChunk, TherapySession
from db.store import record_comfort
from db.sync import clinic_link, session_bundle, session_chunks, stage_chunks, unsynced_sessions
from tests.app import clinician_records
from tests.app.clinic_world import HANG_S, PATIENT_A, PATIENT_B, code_for, world_from
from tests.app.test_server import (
    chunks_of,
    device_client,
    no_sleep,
    one_line_error,
    recording,
    session_ids,
    token_of,
)
from tests.app.wire_world import chunk_request

jane_template = clinician_records.jane_template


def staged_chunks(engine) -> int:
    with engine.connect() as c:
        return c.scalar(select(func.count()).select_from(StagedChunk))


def first_chunks(world, n: int = 1) -> list[dict]:
    gid = session_ids(world.home_a, PATIENT_A)[0]
    return [c.to_json() for c in session_chunks(world.home_a, gid, set(), 10_000_000)[:n]]


def empty_bundle(home, gid: str, patient: str) -> dict:
    """The home's session as a squatter would complete it: no chunks (and so no samples, as the wire
    contract wants of a session without chunks), under another device's patient."""
    bundle = session_bundle(home, gid) | {
        "patient": patient,
        "assignment_global_id": None,
        "chunk_count": 0,
        "chunks_sha256": hashlib.sha256(b"").hexdigest(),
    }
    bundle["session"] = bundle["session"] | {"sample_count": 0}
    return bundle


def second_device_of(world, patient: str, label: str = "second tablet") -> str:
    return redeem_code(world.clinic, code_for(world.clinic, patient), label).token


# --- the staging quota and expiry -------------------------------------------------------------------


def test_staging_under_more_sessions_than_the_quota_is_409_saying_the_limit(world, monkeypatch):
    monkeypatch.setattr(db_sync.clinic_receive, "STAGING_MAX_SESSIONS", 2)
    chunk = first_chunks(world)
    with device_client(world, token_of(world.home_a)) as client:
        for _ in range(2):
            assert (
                client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": chunk})).status_code
                == 200
            )
        third = client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": chunk}))
        one_line_error(third, 409, "2 sessions staged and not completed", "the limit is 2")
        assert third.json()["reason"] == api.STAGING_QUOTA
        # another device of the same patient has its own quota
        with device_client(world, second_device_of(world, PATIENT_A)) as other:
            assert (
                other.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": chunk})).status_code == 200
            )
    assert staged_chunks(world.clinic) == 3


def test_staging_past_the_quota_of_bytes_is_409_and_keeps_nothing_of_the_batch(world, monkeypatch):
    chunks = first_chunks(world, 3)
    sizes = [len(base64.b64decode(c["data"])) for c in chunks]
    limit = sum(sizes) - 1  # the first chunk fits, the next two with it do not
    monkeypatch.setattr(db_sync.clinic_receive, "STAGING_MAX_BYTES", limit)
    with device_client(world, token_of(world.home_a)) as client:
        assert (
            client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": chunks[:1]})).status_code
            == 200
        )
        over = client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": chunks[1:]}))
        one_line_error(over, 409, f"would be {sum(sizes)} bytes, the limit is {limit} bytes")
        assert over.json()["reason"] == api.STAGING_QUOTA
    assert staged_chunks(world.clinic) == 1


def test_a_real_home_pushes_under_the_default_quota(world):
    """The default limits take a home's whole finished session (and the clinic's staging is empty after)."""
    report = sync(world.home_a, sleep=no_sleep([]))
    assert (report.pushed, report.error) == (1, None)
    assert staged_chunks(world.clinic) == 0


def test_staged_chunks_of_a_session_never_completed_expire_at_the_next_stage_call(world):
    scope = device_scope(world.clinic, token_of(world.home_a))
    gid = session_ids(world.home_a, PATIENT_A)[0]
    chunks = session_chunks(world.home_a, gid, set(), 10_000_000)
    junk = str(uuid.uuid4())
    long_ago = datetime.now(UTC) - db_sync.STAGING_EXPIRY - timedelta(minutes=1)
    assert stage_chunks(world.clinic, scope, junk, chunks[:2], now=long_ago) == 2
    assert stage_chunks(world.clinic, scope, gid, chunks[:1]) == 1
    assert staged_chunks(world.clinic) == 1  # the junk went: only the fresh one is left
    with device_client(world, token_of(world.home_a)) as client:
        assert client.get(f"/v1/sessions/{junk}").json() == {"complete": False, "staged_seqs": []}


def test_the_servers_housekeeping_drops_expired_staging_when_it_starts(world):
    scope = device_scope(world.clinic, token_of(world.home_a))
    gid = session_ids(world.home_a, PATIENT_A)[0]
    chunks = session_chunks(world.home_a, gid, set(), 10_000_000)
    long_ago = datetime.now(UTC) - db_sync.STAGING_EXPIRY - timedelta(hours=1)
    stage_chunks(world.clinic, scope, gid, chunks[:1])  # fresh: kept
    stage_chunks(world.clinic, scope, str(uuid.uuid4()), chunks[:3], now=long_ago)  # as if a week ago
    said = threading.Event()
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)
        said.set()

    with housekeeping(world.clinic, log, every_s=HANG_S):
        assert said.wait(HANG_S), "the housekeeping pass said nothing"
    assert lines == [
        f"exo-session server: housekeeping dropped 1 staged sessions idle over {db_sync.STAGING_EXPIRY.days} days"
    ]
    assert staged_chunks(world.clinic) == 1


# --- session ids bound to their device ---------------------------------------------------------------


def test_another_device_cannot_complete_under_an_id_a_device_is_staging(world):
    gid = session_ids(world.home_a, PATIENT_A)[0]
    with device_client(world, token_of(world.home_a)) as owner:
        assert (
            owner.post(f"/v1/sessions/{gid}/chunks", **chunk_request({"chunks": first_chunks(world)})).status_code
            == 200
        )
    squatter_token = second_device_of(world, PATIENT_A)
    with device_client(world, squatter_token) as squatter:
        refused = squatter.put(f"/v1/sessions/{gid}", json=empty_bundle(world.home_a, gid, PATIENT_A))
        one_line_error(refused, 409, "another device is staging a session under this id first")
        assert refused.json()["reason"] == api.SESSION_BOUND
        staged = squatter.post(f"/v1/sessions/{gid}/chunks", **chunk_request({"chunks": first_chunks(world)}))
        one_line_error(staged, 409, "another device")
        one_line_error(squatter.get(f"/v1/sessions/{gid}"), 409, "another device")
    report = sync(world.home_a, sleep=no_sleep([]))
    assert (report.pushed, report.error) == (1, None)
    assert chunks_of(world.clinic, gid) == chunks_of(world.home_a, gid)


@pytest.mark.parametrize("squatter_patient", [PATIENT_A, PATIENT_B])
def test_the_owner_of_an_id_another_device_took_first_is_told_so_and_not_marked_synced(world, squatter_patient):
    gid = session_ids(world.home_a, PATIENT_A)[0]
    token = token_of(world.home_b) if squatter_patient == PATIENT_B else second_device_of(world, PATIENT_A)
    with device_client(world, token) as squatter:
        taken = squatter.put(f"/v1/sessions/{gid}", json=empty_bundle(world.home_a, gid, squatter_patient))
        assert taken.status_code == 201  # first come: the id was nobody's
    transport = recording(world)
    report = sync(world.home_a, sleep=no_sleep([]), transport=transport)
    assert report.pushed == 0 and report.already == 0
    assert f"session {gid} refused: HTTP 409: session {gid}: another device completed a session" in report.error
    assert "HTTP 404" not in report.error and PATIENT_B not in report.error
    assert unsynced_sessions(world.home_a) == [gid]  # not marked synced: its chunks never went
    assert transport.posted_seqs() == []
    with world.clinic.connect() as c:
        assert c.scalar(select(func.count()).select_from(TherapySession).where(TherapySession.global_id == gid)) == 1


# --- rate limits per token as well as per address -----------------------------------------------------


def test_wrong_codes_from_an_address_do_not_lock_out_a_valid_token_behind_it(world_template, tls, tmp_path):
    with (
        world_from(world_template, tmp_path, tls, rate_per_minute=3) as world,
        device_client(world, None) as guesser,
        device_client(world, token_of(world.home_a)) as patient,
    ):
        statuses = [
            guesser.post("/v1/enrol", json={"code": "K7QM-2XDA-9TRH-CP4W", "label": "x"}).status_code for _ in range(4)
        ]
        assert statuses == [403, 403, 403, 429]
        with device_client(world, "not-a-token-of-this-clinic") as wrong:
            one_line_error(wrong.get("/v1/prescriptions"), 429, "too many requests")
        assert patient.get("/v1/prescriptions").status_code == 200  # same address, valid token
        # each valid token has its own bucket: one spent does not stop another from the same address
        for _ in range(2):
            assert patient.get("/v1/prescriptions").status_code == 200
        one_line_error(patient.get("/v1/prescriptions"), 429, "too many requests")
        with device_client(world, token_of(world.home_b)) as neighbour:
            assert neighbour.get("/v1/prescriptions").status_code == 200


# --- an enrolment the home record refused ---------------------------------------------------------------


def test_an_enrolment_the_home_record_refuses_after_the_code_revokes_the_new_device(world):
    code = code_for(world.clinic, PATIENT_B)
    with pytest.raises(EnrolError) as refused:  # home-a is pat-a's record: it cannot be pat-b's device
        enrol(world.home_a, world.server.url, code, world.tls.ca_file, "borrowed laptop")
    said = str(refused.value)
    made = [d for d in list_devices(world.clinic, PATIENT_B) if d.label == "borrowed laptop"]
    assert [d.state for d in made] == ["revoked"]
    assert refused.value.bad_input and "\n" not in said
    assert "this record holds sessions of patient pat-a" in said and f"device {made[0].id} revoked again" in said
    assert clinic_link(world.home_a).patient_identifier == PATIENT_A  # the home's own link is untouched
    assert sync(world.home_a, sleep=no_sleep([])).error is None


def test_a_record_no_link_could_take_is_refused_before_its_code_is_used(world, jane_template, tmp_path):
    shutil.copyfile(jane_template, tmp_path / "clinicians-own.db")
    record = open_database(f"sqlite:///{tmp_path / 'clinicians-own.db'}")
    code = code_for(world.clinic, PATIENT_A)
    devices_before = len(list_devices(world.clinic))
    try:
        with pytest.raises(EnrolError) as refused:
            enrol(record, world.server.url, code, world.tls.ca_file, "clinic desktop")
        assert "clinicians of its own" in str(refused.value) and "the code was not used" in str(refused.value)
        assert clinic_link(record) is None
    finally:
        record.dispose()
    assert len(list_devices(world.clinic)) == devices_before
    assert redeem_code(world.clinic, code, "the right laptop").patient_identifier == PATIENT_A  # still good


def test_a_device_may_give_its_own_token_up_and_is_then_401(world):
    token = second_device_of(world, PATIENT_A, "spare tablet")
    with device_client(world, token) as client:
        assert client.delete("/v1/device").json() == {"revoked": True}
        one_line_error(client.get("/v1/prescriptions"), 401, "revoked")
    assert [d.state for d in list_devices(world.clinic, PATIENT_A) if d.label == "spare tablet"] == ["revoked"]


# --- found beside: a comfort report given after the session went up ----------------------------------


def test_a_comfort_report_given_after_the_sync_reaches_the_clinic_at_the_next(world):
    gid = session_ids(world.home_b, PATIENT_B)[0]  # pushed already, without a comfort report
    with world.home_b.connect() as c:
        session_id = c.scalar(select(TherapySession.id).where(TherapySession.global_id == gid))
    with world.clinic.connect() as c:
        assert c.scalar(select(func.count()).select_from(ComfortReport)) == 0
    record_comfort(world.home_b, session_id, 4, "stiff after")
    report = sync(world.home_b, sleep=no_sleep([]))
    assert (report.pushed, report.already, report.error) == (0, 1, None)
    with world.clinic.connect() as c:
        assert c.execute(select(ComfortReport.pain, ComfortReport.note)).all() == [(4, "stiff after")]
    assert unsynced_sessions(world.home_b) == []
