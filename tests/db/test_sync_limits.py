"""The clinic's staging limits on SQLite and PostgreSQL (issue 28, items 5 and 6): a session id bound
to the one device that first staged it even when two stage it at the same moment, and a completed
session giving its place in the device's quota back (the HTTP side: tests/app/test_server_limits.py)."""

from __future__ import annotations

import shutil
import threading
import uuid

import pytest
from sqlalchemy import func, select

from db import sync
from db.database import open_database
from db.models import StagedChunk, StagedSession
from db.sync import ChunkRecord, SessionBound, StagingQuotaFull, session_chunks, stage_chunks
from tests.db.test_sync import BATCH_BYTES, HomeDevice, _record_at_home, clinic, device, home  # noqa: F401

HANG_S = 60.0


def staged(engine) -> list[tuple[int, str, int]]:
    """(device, session id, chunks staged) for every staged session."""
    with engine.connect() as c:
        chunks = dict(
            c.execute(select(StagedChunk.session_global_id, func.count()).group_by(StagedChunk.session_global_id)).all()
        )
        return [
            (device_id, gid, chunks.get(gid, 0))
            for device_id, gid in c.execute(
                select(StagedSession.device_id, StagedSession.session_global_id).order_by(
                    StagedSession.session_global_id
                )
            )
        ]


@pytest.fixture
def second_device(clinic, signer, tmp_path, migrated_template):  # noqa: F811
    shutil.copyfile(migrated_template, tmp_path / "second-home.db")
    engine = open_database(f"sqlite:///{tmp_path / 'second-home.db'}")
    yield HomeDevice(clinic, signer, "p-1", engine)
    engine.dispose()


def test_two_devices_staging_one_new_id_at_the_same_moment_leave_it_to_one(device, second_device, clinic):  # noqa: F811
    device.pull()
    chunks = session_chunks(device.home, _record_at_home(device.home), set(), BATCH_BYTES)
    contested = str(uuid.uuid4())
    start = threading.Barrier(2, timeout=HANG_S)
    outcomes: dict[int, object] = {}

    def stage(scope) -> None:
        start.wait()
        try:
            outcomes[scope.device_id] = stage_chunks(clinic, scope, contested, chunks)
        except Exception as error:  # the outcome the test looks at
            outcomes[scope.device_id] = error

    threads = [threading.Thread(target=stage, args=(d.scope,)) for d in (device, second_device)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(HANG_S)
    won = [d for d, outcome in outcomes.items() if outcome == len(chunks)]
    lost = [d for d, outcome in outcomes.items() if isinstance(outcome, SessionBound)]
    assert len(won) == 1 and len(lost) == 1, outcomes
    assert staged(clinic) == [(won[0], contested, len(chunks))]


def test_a_completed_session_gives_its_place_in_the_quota_back(device, clinic, monkeypatch):  # noqa: F811
    monkeypatch.setattr(sync.clinic_receive, "STAGING_MAX_SESSIONS", 2)
    device.pull()
    global_id = _record_at_home(device.home)
    first = session_chunks(device.home, global_id, set(), BATCH_BYTES)[:1]
    junk = [ChunkRecord(c.seq, c.meta, c.data) for c in first]
    stage_chunks(clinic, device.scope, str(uuid.uuid4()), junk)
    device.push(global_id)
    with pytest.raises(StagingQuotaFull, match="2 sessions staged and not completed, the limit is 2"):
        stage_chunks(clinic, device.scope, str(uuid.uuid4()), junk)
    assert device.complete(global_id) is True
    assert stage_chunks(clinic, device.scope, str(uuid.uuid4()), junk) == 1
    assert len(staged(clinic)) == 2
