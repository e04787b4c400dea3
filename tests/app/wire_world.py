"""A clinic on the suite's PostgreSQL behind the server's ASGI app, and one enrolled home with one
finished session, for the wire-contract and fuzz tests (the server under uvicorn in a thread, plain
HTTP on loopback): what a hostile device sends goes through
the real routes into the real database (the column types that refuse what SQLite would keep).

The home's bundle and chunks are what `exo-session sync` would send; the tests change them.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import func, select
from sqlalchemy.engine import Engine

from db.database import open_database
from db.devices import device_scope, new_enrolment_code, redeem_code
from db.models import TABLES_IN_ORDER, Assignment, ProtocolVersion, TherapySession
from db.recorder import SessionRecorder
from db.store import add_patient, prescribe_protocol, record_comfort
from db.sync import (
    ChunkRecord,
    apply_prescription_bundle,
    chunk_frames,
    link_clinic,
    prescription_bundle,
    session_bundle,
    session_chunks,
)
from protocols.records import SafetyAction, SafetyEvent, SessionStatus
from protocols.records import StepResult as StepRecord
from tests.app.clinic_world import running_server
from tests.db.conftest import AdminRows, add_admin
from tests.db.helpers import PROTOCOL, sample
from tests.postgres_cluster import new_postgres_database

PATIENT = "p-1"
RRULE = "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0"
SAMPLES = 1234  # 13 chunks, the last one part full


def wire(value: Any) -> Any:
    """What the other side reads: the value through JSON, as over HTTP."""
    return json.loads(json.dumps(value, allow_nan=False))


@dataclass
class WireWorld:
    clinic: Engine
    home: Engine
    client: httpx.Client
    token: str
    global_id: str
    #: The session's bundle and its chunks as the home sends them (JSON).
    bundle: dict[str, Any]
    chunks: list[dict[str, Any]]
    log: list[str]

    def counts(self) -> dict[str, int]:
        """Rows in each of the clinic's tables: what a refused request must leave as it was."""
        with self.clinic.connect() as c:
            return {t.name: c.scalar(select(func.count()).select_from(t)) for t in TABLES_IN_ORDER}

    def stored(self, global_id: str) -> bool:
        with self.clinic.connect() as c:
            return c.scalar(select(TherapySession.id).where(TherapySession.global_id == global_id)) is not None


def _record_session(home: Engine) -> str:
    """One finished session at home: samples, a safety event, two steps, a comfort report."""
    with home.connect() as c:
        version_id = c.scalar(select(ProtocolVersion.id).where(ProtocolVersion.name == PROTOCOL["name"]))
        assignment_id = c.scalar(select(Assignment.id))
    recorder = SessionRecorder.open(
        home,
        PATIENT,
        version_id,
        assignment_id=assignment_id,
        controller_params={"kp": 2.35},
        controlled_joints=("pip",),
    )
    for k in range(SAMPLES):
        recorder.sample(sample(k))
    recorder.event(SafetyEvent(3.2, "stale_sensor", SafetyAction.HOLD, "The DIP sensor stopped.", {"age_s": math.nan}))
    steps = [
        StepRecord(0, 0, "hook", (0.0, 90.0, 70.0), True, 1.5, 2.25, 1.1),
        StepRecord(0, 1, "fist", (80.0, 90.0, 70.0), True, 1.7, 2.0, 1.3),
    ]
    session_id = recorder.finish(SessionStatus.COMPLETED, steps)
    record_comfort(home, session_id, 3, "a little stiff")
    with home.connect() as c:
        return c.scalar(select(TherapySession.global_id).where(TherapySession.id == session_id))


@contextmanager
def wire_world(
    folder: Path, postgres_server: Any, postgres_template: str, sqlite_template: Path, admin_rows: AdminRows
) -> Iterator[WireWorld]:
    with pytest.MonkeyPatch.context() as env:
        env.setenv("EXO_SESSION_DATA_DIR", str(folder / "user-data"))
        env.setenv("EXO_SESSION_ACTOR", "test-clinician")
        clinic = open_database(new_postgres_database(postgres_server, postgres_template))
        shutil.copyfile(sqlite_template, folder / "home.db")
        home = open_database(f"sqlite:///{folder / 'home.db'}")
        try:
            signer = add_admin(clinic, admin_rows)
            add_patient(clinic, PATIENT, "Ann Example", affected_hand="right")
            start = datetime.now(UTC) - timedelta(days=1)
            prescribe_protocol(
                clinic, PATIENT, PROTOCOL["name"], PROTOCOL["version"], PROTOCOL, RRULE, start, signer=signer
            )
            enrolled = redeem_code(clinic, new_enrolment_code(clinic, signer, PATIENT).code, "kitchen laptop")
            link = link_clinic(home, "https://clinic.test", enrolled.token, None, PATIENT, enrolled.root_public_key)
            scope = device_scope(clinic, enrolled.token)
            apply_prescription_bundle(home, wire(prescription_bundle(clinic, scope)), link.root_public_key)
            global_id = _record_session(home)
            bundle = wire(session_bundle(home, global_id))
            chunks = [wire(c.to_json()) for c in session_chunks(home, global_id, set(), 10**9)]
            with (
                running_server(clinic, None, rate_per_minute=10**9) as server,
                httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {enrolled.token}"}) as client,
            ):
                yield WireWorld(clinic, home, client, enrolled.token, global_id, bundle, chunks, server.log)
        finally:
            home.dispose()
            clinic.dispose()


def _blob(data: Any) -> bytes:
    """A chunk's data as JSON writes it (base64) as its bytes; other text as its UTF-8."""
    try:
        return base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        return str(data).encode("utf-8", "surrogatepass")


def chunk_request(body: Any) -> dict[str, Any]:
    """A batch of chunks written as JSON ({"chunks": [{"seq", "meta", "data" (base64)}]}) as the binary
    body the server takes (db/sync/chunk_frames.py), for `client.post(..., **chunk_request(body))`. A
    body that is no such batch goes as its JSON text under the frames' media type: the server must
    refuse it as a malformed frame."""
    try:
        records = [ChunkRecord(c["seq"], c["meta"], _blob(c["data"])) for c in body["chunks"]]
        content = chunk_frames.encode_chunks(records)
    except (TypeError, KeyError, ValueError, AttributeError, IndexError):
        content = json.dumps(body).encode()
    return {"content": content, "headers": {"Content-Type": chunk_frames.MEDIA_TYPE}}
