"""The server against generated and mutated bodies on every route, into the suite's PostgreSQL: it
never answers 5xx, and a request it refuses stores nothing (issue 28, "One wire contract").

Bodies come two ways: generated from the wire models' JSON Schema (hypothesis-jsonschema), which
reach every field's type and bound, and the home's own valid bodies with one part changed
(replaced by an edge value or any JSON, removed, doubled, or joined by an unknown field), which
get past the shape to the checks behind it: the chunk's decoding, the counts, the database.
Deterministic (derandomized, no example database): the same cases on every machine. Run with
-s, the module prints how many cases each route got.
"""

from __future__ import annotations

import base64
import copy
import json
import os
import urllib.parse
import uuid
from collections import Counter
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis_jsonschema import from_schema
from sqlalchemy import delete, select, text

from db.models import TABLES_IN_ORDER, AuditEntry, TherapySession
from db.sync import wire
from tests.app.wire_world import chunk_request, wire_world
from tests.db.conftest import admin_rows  # noqa: F401 (the session fixture wire_world's admin comes from)

FUZZ = settings(
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
)
#: Cases per route and way: sized so the whole file takes about 30 s of CPU here. EXO_FUZZ_SCALE=10
#: (an environment variable) runs ten times as many, for a longer look by hand.
SCALE = int(os.environ.get("EXO_FUZZ_SCALE", "1"))
GENERATED, MUTATED = 40 * SCALE, 150 * SCALE
#: Hypothesis warns that a generated session bundle's repr is large: it is, on purpose.
pytestmark = pytest.mark.filterwarnings("ignore:Generating overly large repr")

EDGE_VALUES = [
    None,
    True,
    0,
    -1,
    -5,
    2**31,
    -(2**31) - 1,
    2**63,
    10**40,
    -100.0,
    1e308,
    "",
    "\x00",
    "a\x00b",
    "x" * 101,
    "y" * 300,
    "0001-01-01T00:00:00+01:00",
    "9999-12-31T23:59:59-01:00",
    "2999-01-01T00:00:00+00:00",
    "2026-01-01T00:00:00",
    "not a time",
    "00000000-0000-4000-8000-000000000000",
    [],
    {},
    [1, "two", None],
    {"unknown": 1},
]
ANY_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)
VALUES = st.sampled_from(EDGE_VALUES) | ANY_JSON


def small(schema: Any) -> Any:
    """The schema with lists of at most 3 items and texts of at most 300 characters: bodies the
    generator makes quickly, every bound still reached (none of ours is above those but the lists')."""
    if isinstance(schema, dict):
        schema = {k: small(v) for k, v in schema.items()}
        if schema.get("type") == "array":
            schema["maxItems"] = min(schema.get("maxItems", 3), 3)
        if schema.get("type") == "string" and "format" not in schema:
            schema["maxLength"] = min(schema.get("maxLength", 300), 300)
        return schema
    if isinstance(schema, list):
        return [small(v) for v in schema]
    return schema


CASES: Counter[str] = Counter()
SERVER_ERRORS: list[str] = []


@pytest.fixture(scope="module")
def world(tmp_path_factory, postgres_server, migrated_postgres_template, migrated_template, admin_rows):  # noqa: F811
    folder = tmp_path_factory.mktemp("server-fuzz")
    with wire_world(folder, postgres_server, migrated_postgres_template, migrated_template, admin_rows) as world:
        stage(world)
        yield world
    # The module's figures, for a run with -s (each case asserted its own answer already).
    print("\nserver fuzz cases per route:", ", ".join(f"{route} {n}" for route, n in sorted(CASES.items())))
    print(f"responses >= 500: {len(SERVER_ERRORS)}")


def stage(world) -> None:
    response = world.client.post(f"/v1/sessions/{world.global_id}/chunks", **chunk_request({"chunks": world.chunks}))
    assert response.status_code == 200, response.text


def stored_counts(world) -> tuple[int, ...]:
    """Rows in every table of the clinic but the audit log, in one query."""
    counted = ", ".join(f'(SELECT count(*) FROM "{t.name}")' for t in TABLES_IN_ORDER if t.name != "audit_log")
    with world.clinic.connect() as c:
        return tuple(c.execute(text(f"SELECT {counted}")).one())


def audit_rows(world) -> list[str]:
    with world.clinic.connect() as c:
        return list(c.scalars(select(AuditEntry.action).order_by(AuditEntry.id)))


def send(world, route: str, method: str, path: str, body: Any = None, headers: dict | None = None):
    """One case: the answer is never 5xx, and if it is a refusal nothing was stored (an enrolment's
    refusal is audited as refused, and only that)."""
    before, audit_before = stored_counts(world), audit_rows(world)
    if route == "POST /v1/sessions/{id}/chunks":  # a batch goes framed, as the home sends it
        framed = chunk_request(body)
        content, headers = framed["content"], {**(headers or {}), **framed["headers"]}
    else:
        content = None if body is None else json.dumps(body).encode()
    response = world.client.request(method, path, content=content, headers=headers)
    CASES[route] += 1
    if response.status_code >= 500:
        SERVER_ERRORS.append(f"{route}: {response.status_code} {response.text[:200]} for {content!r:.300}")
    assert response.status_code < 500, (response.status_code, response.text, world.log[-1:])
    if response.status_code >= 400:
        assert stored_counts(world) == before, (route, response.text)
        added = audit_rows(world)[len(audit_before) :]
        assert audit_rows(world)[: len(audit_before)] == audit_before
        assert all(action == "refused" for action in added), added
        assert set(response.json()) <= {"error", "field", "reason"}
    return response


def paths_of(value: Any, path: tuple = ()) -> list[tuple]:
    """Every place in a JSON value, containers included."""
    found = [path]
    if isinstance(value, dict):
        for key, item in value.items():
            found += paths_of(item, (*path, key))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            found += paths_of(item, (*path, i))
    return found


@st.composite
def mutated(draw, valid: Any) -> Any:
    """`valid` with one part changed: replaced, removed, doubled, or given an unknown field."""
    body = copy.deepcopy(valid)
    path = draw(st.sampled_from([p for p in paths_of(valid) if p]))
    parent = body
    for part in path[:-1]:
        parent = parent[part]
    last = path[-1]
    how = draw(st.sampled_from(["replace", "replace", "replace", "remove", "double", "unknown field"]))
    if how == "replace":
        parent[last] = draw(VALUES)
    elif how == "remove":
        del parent[last]
    elif how == "double" and isinstance(parent, list):
        parent.insert(last, copy.deepcopy(parent[last]))
    elif isinstance(parent, dict):
        parent["unknown_field"] = draw(VALUES)
    else:
        parent[last] = draw(VALUES)
    return body


def _random_data(draw, chunk: dict) -> dict:
    """The chunk with data that is not its own: random bytes, or its bytes cut or flipped."""
    data = base64.b64decode(chunk["data"])
    how = draw(st.sampled_from(["random", "cut", "flip", "other chunk's"]))
    if how == "random":
        data = os.urandom(len(data))
    elif how == "cut":
        data = data[: draw(st.integers(1, len(data) - 1))]
    elif how == "flip":
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :]
    else:
        data = base64.b64decode(chunk["_other"])
    return {k: v for k, v in chunk.items() if k != "_other"} | {"data": base64.b64encode(data).decode()}


def forget_if_stored(world, response) -> None:
    """A change that left the bundle valid stores the session: take it out again (and stage its
    chunks anew), so the next case meets the clinic as the first did."""
    if response.status_code == 201:
        with world.clinic.begin() as c:
            c.execute(delete(TherapySession).where(TherapySession.global_id == world.global_id))
        stage(world)


# --- PUT /v1/sessions/{id} ---------------------------------------------------------------------------


@settings(FUZZ, max_examples=GENERATED)
@given(body=from_schema(small(wire.SessionBundleWire.model_json_schema())))
def test_generated_session_bundles(world, body):
    if isinstance(body.get("session"), dict):
        body["session"]["global_id"] = world.global_id
    forget_if_stored(world, send(world, "PUT /v1/sessions/{id}", "PUT", f"/v1/sessions/{world.global_id}", body))


@settings(FUZZ, max_examples=MUTATED)
@given(data=st.data())
def test_mutated_session_bundles(world, data):
    body = data.draw(mutated(world.bundle))
    forget_if_stored(world, send(world, "PUT /v1/sessions/{id}", "PUT", f"/v1/sessions/{world.global_id}", body))


# --- POST /v1/sessions/{id}/chunks -------------------------------------------------------------------


@settings(FUZZ, max_examples=GENERATED)
@given(body=from_schema(small(wire.ChunkBatchWire.model_json_schema())))
def test_generated_chunk_batches(world, body):
    send(world, "POST /v1/sessions/{id}/chunks", "POST", f"/v1/sessions/{uuid.uuid4()}/chunks", body)


@settings(FUZZ, max_examples=MUTATED)
@given(data=st.data())
def test_mutated_chunk_batches(world, data):
    """Under a session id of its own each time, so a refusal is the chunk's and not a conflict."""
    batch = {"chunks": world.chunks[:3]}
    if data.draw(st.booleans()):
        body = data.draw(mutated(batch))
    else:
        i = data.draw(st.integers(0, 2))
        chunk = world.chunks[i] | {"_other": world.chunks[(i + 1) % 3]["data"]}
        body = {"chunks": [*batch["chunks"][:i], _random_data(data.draw, chunk), *batch["chunks"][i + 1 :]]}
    send(world, "POST /v1/sessions/{id}/chunks", "POST", f"/v1/sessions/{uuid.uuid4()}/chunks", body)


# --- POST /v1/enrol, GET /v1/sessions/{id}, GET /v1/prescriptions -----------------------------------


@settings(FUZZ, max_examples=GENERATED)
@given(body=from_schema(small(wire.EnrolWire.model_json_schema())) | ANY_JSON)
def test_generated_enrolments(world, body):
    send(world, "POST /v1/enrol", "POST", "/v1/enrol", body, headers={"Authorization": ""})


@settings(FUZZ, max_examples=GENERATED)
@given(session_id=st.text(max_size=40) | st.uuids().map(str))
def test_generated_upload_state_reads(world, session_id):
    response = send(world, "GET /v1/sessions/{id}", "GET", f"/v1/sessions/{urllib.parse.quote(session_id, safe='')}")
    if response.status_code == 200:
        wire.parsed(wire.UploadStateAnswer, response.json())  # what the home reads it as


@settings(FUZZ, max_examples=GENERATED)
@given(token=st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=200).map(str.strip))
def test_generated_tokens_on_the_prescriptions(world, token):
    response = send(world, "GET /v1/prescriptions", "GET", "/v1/prescriptions", headers={"Authorization": token})
    assert response.status_code == 401
