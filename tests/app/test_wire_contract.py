"""The clinic's boundary (issue 28, items 3 and 4): every body a hostile or faulty device sent that got
a 500, or was stored and then broke the clinic's exports, is refused with a 4xx whose body names the
field's path, and nothing of it is stored. Through the real routes into the suite's PostgreSQL."""

from __future__ import annotations

import base64
import copy
import hashlib
import os
import uuid
from datetime import UTC, datetime, timedelta

import pytest

from db.models import ComfortReport, SafetyEventRow, SampleChunk, StepResult, TherapySession
from db.sync import SESSION_LOCAL
from tests.app.wire_world import chunk_request, wire_world
from tests.db.conftest import admin_rows  # noqa: F401 (the session fixture wire_world's admin comes from)

INT32_BEYOND = 2**31


@pytest.fixture(scope="module")
def world(tmp_path_factory, postgres_server, migrated_postgres_template, migrated_template, admin_rows):  # noqa: F811
    """The clinic with the session's chunks staged (valid ones, as the home sent them), not completed."""
    folder = tmp_path_factory.mktemp("wire-contract")
    with wire_world(folder, postgres_server, migrated_postgres_template, migrated_template, admin_rows) as world:
        staged = world.client.post(f"/v1/sessions/{world.global_id}/chunks", **chunk_request({"chunks": world.chunks}))
        assert staged.status_code == 200, staged.text
        yield world


def refused(world, response, field: str) -> None:
    """A 4xx whose body is one line starting with the field's path, and names it in `field`."""
    assert 400 <= response.status_code < 500, (response.status_code, response.text)
    body = response.json()
    assert body["field"] == field, body
    assert body["error"].startswith(f"{field}: ") and "\n" not in body["error"], body


# --- the session bundle ----------------------------------------------------------------------------


def _repeated_step(bundle: dict) -> None:
    bundle["steps"][1] = copy.deepcopy(bundle["steps"][0])


def _signed_long(bundle: dict) -> None:
    """A device sending a signature of its own (the clinic signs; it takes none from a device)."""
    bundle["protocol_version"]["signature"] = "s" * 150


def _no_chunks(bundle: dict) -> None:
    bundle.update(chunk_count=0, chunks_sha256=hashlib.sha256(b"").hexdigest())
    bundle["session"]["sample_count"] = 37_123


def _months_ahead(bundle: dict) -> None:
    for name in ("started_at", "ended_at"):
        at = datetime.fromisoformat(bundle["session"][name]) + timedelta(days=90)
        bundle["session"][name] = at.isoformat()


def _ends_before_it_starts(bundle: dict) -> None:
    started = datetime.fromisoformat(bundle["session"]["started_at"])
    bundle["session"]["ended_at"] = (started - timedelta(minutes=1)).isoformat()


def _session(**values):
    def change(bundle: dict) -> None:
        bundle["session"].update(values)

    return change


def _version(**values):
    def change(bundle: dict) -> None:
        bundle["protocol_version"].update(values)

    return change


def _first(part: str, **values):
    def change(bundle: dict) -> None:
        bundle[part][0].update(values)

    return change


BUNDLE_CASES = {
    # item 3: answered 500 before
    "sample_count beyond int32": (_session(sample_count=INT32_BEYOND), "session.sample_count"),
    "recorder_pid beyond int32": (_session(recorder_pid=INT32_BEYOND), "session.recorder_pid"),
    "repetition beyond int32": (_first("steps", repetition=INT32_BEYOND), "steps[0].repetition"),
    "version beyond int32": (_version(version=INT32_BEYOND), "protocol_version.version"),
    "NUL in the rig": (_session(rig="sim\x00rig"), "session.rig"),
    "NUL in an event's message": (_first("events", message="stopped\x00"), "events[0].message"),
    "protocol name of 101 characters": (_version(name="n" * 101), "protocol_version.name"),
    "signature of 150 characters": (_signed_long, "protocol_version.signature"),
    "repeated repetition and step": (_repeated_step, "steps[1]"),
    "started 0001-01-01 with an offset": (_session(started_at="0001-01-01T00:00:00+01:00"), "session.started_at"),
    "started 9999-12-31 with an offset": (_session(started_at="9999-12-31T23:59:59-01:00"), "session.started_at"),
    # item 4: stored before
    "ends before it starts": (_ends_before_it_starts, "session.ended_at"),
    "sample_count -5": (_session(sample_count=-5), "session.sample_count"),
    "recorded_s -100": (_session(recorded_s=-100.0), "session.recorded_s"),
    "37,123 samples in 0 chunks": (_no_chunks, "session.sample_count"),
    "samples that its chunks do not hold": (_session(sample_count=1233), "session.sample_count"),
    "unknown assignment id": (lambda b: b.update(assignment_global_id=str(uuid.uuid4())), "assignment_global_id"),
    "session times months in the future": (_months_ahead, "session.started_at"),
}


@pytest.mark.parametrize("case", list(BUNDLE_CASES))
def test_a_session_bundle_the_clinic_cannot_store_or_read_back_is_refused_naming_the_field(world, case):
    change, field = BUNDLE_CASES[case]
    bundle = copy.deepcopy(world.bundle)
    change(bundle)
    before = world.counts()
    refused(world, world.client.put(f"/v1/sessions/{world.global_id}", json=bundle), field)
    assert world.counts() == before
    assert not world.stored(world.global_id)


def test_the_session_as_the_home_sent_it_is_then_stored(world):
    """The refusals above were the changes', not the session's: sent as it is, it lands (last)."""
    response = world.client.put(f"/v1/sessions/{world.global_id}", json=world.bundle)
    assert response.status_code == 201, response.text
    assert world.stored(world.global_id)


# --- chunks ----------------------------------------------------------------------------------------


def _meta(**values):
    def change(chunk: dict) -> None:
        chunk["meta"].update(values)

    return change


def _random_bytes(chunk: dict) -> None:
    """Valid base64 of random bytes, as long as the real data (its digest would be made to match)."""
    chunk["data"] = base64.b64encode(os.urandom(len(base64.b64decode(chunk["data"])))).decode()


def _t_end_before_start(chunk: dict) -> None:
    chunk["meta"]["t_end_s"] = chunk["meta"]["t_start_s"] - 1.0


def _more_samples_than_its_data(chunk: dict) -> None:
    chunk["meta"]["sample_count"] += 1


def _later_end_than_its_data(chunk: dict) -> None:
    chunk["meta"]["t_end_s"] += 0.5


CHUNK_CASES = {
    "sample_count beyond int32": (_meta(sample_count=INT32_BEYOND), "chunks[0].meta.sample_count"),
    "NUL in the channels": (_meta(channels="t_s\x00"), "chunks[0].meta.channels"),
    "random bytes": (_random_bytes, "chunks[0].data"),
    "codec 99": (_meta(codec=99), "chunks[0].meta.codec"),
    "ends before it starts": (_t_end_before_start, "chunks[0].meta.t_end_s"),
    "a sample count its data disagrees with": (_more_samples_than_its_data, "chunks[0].data"),
    "an end its data's samples do not reach": (_later_end_than_its_data, "chunks[0].meta.t_end_s"),
}


@pytest.mark.parametrize("case", list(CHUNK_CASES))
def test_a_chunk_whose_data_or_metadata_the_clinic_could_not_read_back_is_refused_before_it_is_staged(world, case):
    """Under a session id of its own, so nothing staged before could make it a conflict instead."""
    change, field = CHUNK_CASES[case]
    chunk = copy.deepcopy(world.chunks[1])
    change(chunk)
    before = world.counts()
    response = world.client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": [chunk]}))
    refused(world, response, field)
    assert world.counts() == before


def test_the_chunk_as_the_home_sent_it_is_staged(world):
    response = world.client.post(f"/v1/sessions/{uuid.uuid4()}/chunks", **chunk_request({"chunks": [world.chunks[1]]}))
    assert response.status_code == 200 and response.json() == {"received": 1}


def test_the_session_times_allow_a_home_clock_a_little_ahead(world):
    """A home clock an hour ahead is not refused for it (the bound is now + a day)."""
    from db.sync import wire

    session = copy.deepcopy(world.bundle["session"])
    ahead = datetime.now(UTC) + timedelta(hours=1)
    session.update(started_at=ahead.isoformat(), ended_at=(ahead + timedelta(minutes=5)).isoformat())
    assert wire.parsed(wire.SessionWire, session).started_at == ahead


@pytest.mark.parametrize(
    "model, table, left_out",
    [
        ("SessionWire", TherapySession, SESSION_LOCAL),
        ("StepWire", StepResult, {"id", "session_id"}),
        ("EventWire", SafetyEventRow, {"id", "session_id"}),
        ("ComfortWire", ComfortReport, {"id", "session_id"}),
        ("ChunkMetaWire", SampleChunk, {"session_id", "seq", "data"}),
    ],
)
def test_each_row_model_has_exactly_the_columns_the_home_sends(model, table, left_out):
    """The home sends a row's every column but its own ids (db/sync/home_push.py): a column added to
    the table and not to its wire model would have every session refused for an unknown field."""
    from db.sync import wire

    columns = {c.name for c in table.__table__.columns} - set(left_out)
    assert set(getattr(wire, model).model_fields) == columns
