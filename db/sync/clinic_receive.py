"""Clinic: a device's pushed session, its chunks staged, then stored whole in one transaction."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import (
    delete,
    func,
    insert,
    literal,
    select,
    update,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.audit import record_session
from db.devices import DeviceScope
from db.engine import begin_writing
from db.models import (
    Assignment,
    ComfortReport,
    Device,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StagedChunk,
    StagedSession,
    StepResult,
    TherapySession,
)
from db.prescriptions import protocol_version_problem
from db.sync.wire import (
    BundleRefused,
    ChunkRecord,
    OutOfScope,
    SessionBundleWire,
    SyncConflict,
    UploadState,
    _checked_global_id,
    _chunks_digest,
    checked_chunk,
    parsed,
)

# --- clinic: sessions in -------------------------------------------------------------------------

#: A device's staging quota: sessions staged and not completed, and their chunk data. A home pushes
#: one session at a time; one of the longest a protocol allows (an hour: 3,600 chunks of 100
#: samples, measured 0.72 kB each on average and 1.14 kB at most from `run --fast`) is 2.6 to 4.1
#: MB. A home whose finished sessions the clinic keeps refusing at completion (their chunks stay
#: staged till they expire) may hold 48 of them, a week of sessions several times a day; 48 hours
#: at the largest chunks measured are 197 MB, under the bytes, so the count is met first.
STAGING_MAX_SESSIONS = 48
STAGING_MAX_BYTES = 256 * 1024 * 1024
#: Staged chunks of a session that no chunk was added to for this long are dropped (its home, if
#: it is still pushing, sends them again: a push resumes from what the clinic holds).
STAGING_EXPIRY = timedelta(days=7)


class SessionBound(SyncConflict):
    """The session id belongs to another device: the one that first staged or completed it."""


class StagingQuotaFull(SyncConflict):
    """The device's staging would pass STAGING_MAX_SESSIONS or STAGING_MAX_BYTES."""


def _bound_elsewhere(global_id: str, done: str) -> SessionBound:
    return SessionBound(
        f"session {global_id}: another device {done} a session under this id first; "
        "this device cannot push under it (the clinic keeps what that device sent)"
    )


def _check_bound(orm: Session, scope: DeviceScope, global_id: str) -> TherapySession | None:
    """The device's own completed session of this id, if any; SessionBound if another device holds
    the id (completed it, or is staging it). Before the patient's scope: the owner of an id another
    device took must hear that, not "not found" (nothing of the other device or patient is named)."""
    row = orm.scalar(select(TherapySession).where(TherapySession.global_id == global_id))
    holder = (
        row.device_id
        if row is not None
        else orm.scalar(select(StagedSession.device_id).where(StagedSession.session_global_id == global_id))
    )
    if (row is not None or holder is not None) and holder != scope.device_id:
        raise _bound_elsewhere(global_id, "completed" if row is not None else "is staging")
    return _in_scope(orm, scope, global_id)


def drop_expired_staging(engine: Engine, now: datetime | None = None) -> int:
    """Housekeeping: drop every device's staged sessions idle past STAGING_EXPIRY; how many went."""
    now = now or datetime.now(UTC)
    with Session(engine) as orm:
        begin_writing(orm.connection())
        dropped = _drop_expired(orm, now)
        orm.commit()
        return dropped


def _drop_expired(orm: Session, now: datetime) -> int:
    expired = orm.execute(
        select(StagedSession.device_id, StagedSession.session_global_id).where(
            StagedSession.staged_at < now - STAGING_EXPIRY
        )
    ).all()
    for device, global_id in expired:
        orm.execute(
            delete(StagedChunk).where(StagedChunk.device_id == device, StagedChunk.session_global_id == global_id)
        )
        orm.execute(delete(StagedSession).where(StagedSession.session_global_id == global_id))
    return len(expired)


def _in_scope(orm: Session, scope: DeviceScope, global_id: str) -> TherapySession | None:
    """The clinic's session of this global id, if any; OutOfScope if it is another patient's."""
    row = orm.scalar(select(TherapySession).where(TherapySession.global_id == global_id))
    if row is not None and row.patient_id != scope.patient_id:
        raise OutOfScope(f"session {global_id}: not patient {scope.patient_identifier}'s")
    return row


def _staged_seqs(orm: Session, scope: DeviceScope, global_id: str) -> list[int]:
    return list(
        orm.scalars(
            select(StagedChunk.seq)
            .where(StagedChunk.device_id == scope.device_id, StagedChunk.session_global_id == global_id)
            .order_by(StagedChunk.seq)
        )
    )


def upload_state(engine: Engine, scope: DeviceScope, global_id: str) -> UploadState:
    global_id = _checked_global_id(global_id)
    with Session(engine) as orm:
        if _check_bound(orm, scope, global_id) is not None:
            return UploadState(True, [])
        return UploadState(False, _staged_seqs(orm, scope, global_id))


def stage_chunks(
    engine: Engine, scope: DeviceScope, global_id: str, chunks: list[ChunkRecord], now: datetime | None = None
) -> int:
    """Stage the chunks the clinic lacks; returns how many were new. A seq staged with other bytes is
    a SyncConflict (nothing of the batch is kept); the same bytes again change nothing. The first
    chunk staged binds the session id to this device (SessionBound for any other); past the
    device's quota, StagingQuotaFull. Expired staging (any device's) is dropped first."""
    now = now or datetime.now(UTC)
    global_id = _checked_global_id(global_id)
    batch: dict[int, tuple[ChunkRecord, dict[str, Any]]] = {}
    for i, chunk in enumerate(chunks):
        row = checked_chunk(chunk.seq, chunk.meta, chunk.data, f"chunks[{i}]")
        meta = {k: v for k, v in row.items() if k not in ("seq", "data")}
        if chunk.seq in batch and batch[chunk.seq][0].data != chunk.data:
            raise SyncConflict(f"session {global_id} chunk {chunk.seq}: sent twice with other bytes")
        batch[chunk.seq] = (chunk, meta)
    for attempt in (1, 2):  # a second request of the same device inserting the same seqs at once
        try:
            return _stage(engine, scope, global_id, batch, now)
        except IntegrityError:  # then the second attempt sees the other's row (the same device's or not)
            if attempt == 2:
                raise
    return 0  # pragma: no cover


def _stage(
    engine: Engine, scope: DeviceScope, global_id: str, batch: dict[int, tuple[ChunkRecord, dict]], now: datetime
) -> int:
    with Session(engine) as orm:
        begin_writing(orm.connection())
        _drop_expired(orm, now)  # anyone's: an expired id is free again
        if _check_bound(orm, scope, global_id) is not None or not batch:
            orm.commit()
            return 0  # complete already: a late retry of a batch it had
        staged = dict(
            orm.execute(
                select(StagedChunk.seq, StagedChunk.data).where(
                    StagedChunk.device_id == scope.device_id,
                    StagedChunk.session_global_id == global_id,
                    StagedChunk.seq.in_(sorted(batch)),
                )
            ).all()
        )
        for seq, data in staged.items():
            if bytes(data) != batch[seq][0].data:
                raise SyncConflict(f"session {global_id} chunk {seq}: the clinic has other bytes for it")
        rows = [
            {"device_id": scope.device_id, "session_global_id": global_id, "seq": seq, "data": chunk.data, **meta}
            for seq, (chunk, meta) in sorted(batch.items())
            if seq not in staged
        ]
        if rows:
            _count_staging(orm, scope, global_id, sum(len(row["data"]) for row in rows), now)
            orm.connection().execute(insert(StagedChunk.__table__), rows)  # Core: no ORM work per row
        orm.commit()
        return len(rows)


def _count_staging(orm: Session, scope: DeviceScope, global_id: str, new_bytes: int, now: datetime) -> None:
    """Count `new_bytes` more staged under the session (its row made if new, binding the id to the
    device), or StagingQuotaFull if the device's staging would pass its quota."""
    sessions, staged_bytes = orm.execute(
        select(func.count(), func.coalesce(func.sum(StagedSession.staged_bytes), 0)).where(
            StagedSession.device_id == scope.device_id
        )
    ).one()
    holder = orm.execute(
        select(StagedSession.device_id, StagedSession.staged_bytes).where(StagedSession.session_global_id == global_id)
    ).one_or_none()
    if holder is not None and holder.device_id != scope.device_id:  # another took it since _check_bound read
        raise _bound_elsewhere(global_id, "is staging")
    held = holder.staged_bytes if holder is not None else None
    if held is None and sessions + 1 > STAGING_MAX_SESSIONS:
        raise StagingQuotaFull(
            f"session {global_id}: this device has {sessions} sessions staged and not completed, "
            f"the limit is {STAGING_MAX_SESSIONS}; complete them (or they are dropped after "
            f"{STAGING_EXPIRY.days} days without a chunk)"
        )
    if staged_bytes + new_bytes > STAGING_MAX_BYTES:
        raise StagingQuotaFull(
            f"session {global_id}: this device's staged chunks would be {staged_bytes + new_bytes} bytes, "
            f"the limit is {STAGING_MAX_BYTES} bytes; complete its sessions (or they are dropped after "
            f"{STAGING_EXPIRY.days} days without a chunk)"
        )
    if held is None:
        orm.add(StagedSession(session_global_id=global_id, device_id=scope.device_id, staged_at=now, staged_bytes=0))
        orm.flush()  # IntegrityError here: another request took the id at this moment (stage_chunks retries)
    orm.execute(
        update(StagedSession)
        .where(StagedSession.session_global_id == global_id)
        .values(staged_bytes=StagedSession.staged_bytes + new_bytes, staged_at=now)
    )


@dataclass(frozen=True)
class _CheckedBundle:
    global_id: str
    session: dict[str, Any]
    version: dict[str, Any]
    assignment_global_id: str | None
    steps: list[dict[str, Any]]
    events: list[dict[str, Any]]
    comfort: dict[str, Any] | None
    chunk_count: int
    chunks_sha256: str


def _checked_bundle(bundle: Any, scope: DeviceScope) -> _CheckedBundle:
    """The bundle as the wire's SessionBundleWire reads it: BundleRefused naming the field's path."""
    checked = parsed(SessionBundleWire, bundle)
    if checked.patient != scope.patient_identifier:
        raise OutOfScope(f"session bundle: patient {checked.patient!r} is not this device's patient")
    return _CheckedBundle(
        checked.session.global_id,
        checked.session.model_dump(),
        checked.protocol_version.model_dump(),
        checked.assignment_global_id,
        [s.model_dump() for s in checked.steps],
        [e.model_dump() for e in checked.events],
        checked.comfort.model_dump() if checked.comfort is not None else None,
        checked.chunk_count,
        checked.chunks_sha256,
    )


def complete_upload(engine: Engine, scope: DeviceScope, bundle: dict[str, Any], now: datetime | None = None) -> bool:
    """Store a pushed session whose chunks are all staged, in one transaction: True if it is new here,
    False if the clinic had it already (then nothing changes, but a comfort report it lacked)."""
    now = now or datetime.now(UTC)
    checked = _checked_bundle(bundle, scope)
    try:
        return _complete(engine, scope, checked, now)
    except IntegrityError:  # the same session completed by another request at this moment
        with Session(engine) as orm:
            if _check_bound(orm, scope, checked.global_id) is not None:
                return False
        raise


def _complete(engine: Engine, scope: DeviceScope, checked: _CheckedBundle, now: datetime) -> bool:
    actor = f"device {scope.device_id}"
    with record_session(engine, actor) as orm:
        begin_writing(orm.connection())
        _drop_expired(orm, now)  # an expired id of another device's is free again
        existing = _check_bound(orm, scope, checked.global_id)
        if existing is not None:
            if (
                checked.comfort is not None
                and orm.scalar(select(ComfortReport.id).where(ComfortReport.session_id == existing.id)) is None
            ):
                orm.add(ComfortReport(session_id=existing.id, **checked.comfort))
                orm.commit()
            return False
        staged = StagedChunk.__table__
        where = (staged.c.device_id == scope.device_id, staged.c.session_global_id == checked.global_id)
        blobs = orm.execute(
            select(staged.c.seq, staged.c.data, staged.c.sample_count).where(*where).order_by(staged.c.seq)
        ).all()
        if [seq for seq, _, _ in blobs] != list(range(checked.chunk_count)):
            raise SyncConflict(
                f"session {checked.global_id}: the clinic has {len(blobs)} of its {checked.chunk_count} chunks; "
                "push the rest first"
            )
        if _chunks_digest(bytes(data) for _, data, _ in blobs) != checked.chunks_sha256:
            orm.rollback()
            with Session(engine) as cleanup:
                cleanup.execute(delete(StagedChunk).where(*where))
                cleanup.execute(delete(StagedSession).where(StagedSession.session_global_id == checked.global_id))
                cleanup.commit()
            raise SyncConflict(
                f"session {checked.global_id}: the staged chunks are not the session's (their digest differs); "
                "they were dropped: push them again"
            )
        samples = sum(count for _, _, count in blobs)
        if samples != checked.session["sample_count"]:
            raise BundleRefused(
                f"session.sample_count: {checked.session['sample_count']} samples, and its chunks hold {samples}: "
                "give the samples its chunks hold",
                field="session.sample_count",
            )
        version_id = _version_id(orm, checked.version)
        assignment_id = _assignment_id(orm, scope, checked.assignment_global_id)
        session = TherapySession(
            **checked.session,
            patient_id=scope.patient_id,
            protocol_version_id=version_id,
            assignment_id=assignment_id,
            device_id=scope.device_id,
            received_at=now,
        )
        orm.add(session)
        orm.flush()
        if checked.steps:
            orm.execute(insert(StepResult), [{**s, "session_id": session.id} for s in checked.steps])
        if checked.events:
            orm.execute(insert(SafetyEventRow), [{**e, "session_id": session.id} for e in checked.events])
        if checked.comfort is not None:
            orm.add(ComfortReport(session_id=session.id, **checked.comfort))
        names = [c.name for c in SampleChunk.__table__.columns if c.name != "session_id"]
        orm.execute(
            insert(SampleChunk).from_select(
                ["session_id", *names], select(literal(session.id), *[staged.c[n] for n in names]).where(*where)
            )
        )
        orm.execute(delete(StagedChunk).where(*where))
        orm.execute(delete(StagedSession).where(StagedSession.session_global_id == checked.global_id))
        device = orm.get(Device, scope.device_id)
        if device is not None:
            device.last_push_at = now
        orm.commit()
        return True


def _version_id(orm: Session, version: Mapping[str, Any]) -> int:
    """The clinic's row of the version the session ran, found by its content digest and signed by a
    clinician the clinic trusts. Only the clinic signs: a device never adds a version here."""
    what = f"protocol_version content_sha256 {version['content_sha256']!r} ({version['name']} v{version['version']})"
    row = orm.scalar(select(ProtocolVersion).where(ProtocolVersion.content_sha256 == version["content_sha256"]))
    if row is None or (row.name, row.version) != (version["name"], version["version"]):
        raise BundleRefused(f"{what}: the clinic holds no such version; only versions the clinic signed are taken")
    problem = protocol_version_problem(orm, row)
    if problem is not None:
        raise BundleRefused(f"{what}: not signed by the clinic ({problem}); only versions the clinic signed are taken")
    return row.id


def _assignment_id(orm: Session, scope: DeviceScope, global_id: str | None) -> int | None:
    if global_id is None:
        return None
    row = orm.scalar(select(Assignment).where(Assignment.global_id == global_id))
    if row is None:  # refused, not stored unlinked: the session would lose what it was prescribed as
        raise BundleRefused(
            f"assignment_global_id: the clinic has no assignment {global_id}: give one of the patient's or null",
            field="assignment_global_id",
        )
    if row.patient_id != scope.patient_id:
        raise OutOfScope(f"assignment {global_id}: not patient {scope.patient_identifier}'s")
    return row.id


def staged_count(engine: Engine, scope: DeviceScope) -> int:
    """How many chunks this device has staged and not completed (for the server's limits and tests)."""
    with Session(engine) as orm:
        return (
            orm.scalar(select(func.count()).select_from(StagedChunk).where(StagedChunk.device_id == scope.device_id))
            or 0
        )
