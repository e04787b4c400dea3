"""Clinic: a device's pushed session, its chunks staged, then stored whole in one transaction."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    delete,
    func,
    insert,
    literal,
    select,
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
    StepResult,
    TherapySession,
)
from db.prescriptions import protocol_version_problem
from db.sync.wire import (
    _PER_SESSION,
    BUNDLE_FORMAT,
    FINISHED,
    MAX_SEQ,
    SESSION_LOCAL,
    BundleRefused,
    ChunkRecord,
    OutOfScope,
    SyncConflict,
    UploadState,
    _checked_chunk,
    _checked_global_id,
    _chunks_digest,
    _row_from_json,
)

# --- clinic: sessions in -------------------------------------------------------------------------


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
        if _in_scope(orm, scope, global_id) is not None:
            return UploadState(True, [])
        return UploadState(False, _staged_seqs(orm, scope, global_id))


def stage_chunks(engine: Engine, scope: DeviceScope, global_id: str, chunks: list[ChunkRecord]) -> int:
    """Stage the chunks the clinic lacks; returns how many were new. A seq staged with other bytes is
    a SyncConflict (nothing of the batch is kept); the same bytes again change nothing."""
    global_id = _checked_global_id(global_id)
    batch: dict[int, tuple[ChunkRecord, dict[str, Any]]] = {}
    for chunk in chunks:
        meta = _checked_chunk(chunk)
        if chunk.seq in batch and batch[chunk.seq][0].data != chunk.data:
            raise SyncConflict(f"session {global_id} chunk {chunk.seq}: sent twice with other bytes")
        batch[chunk.seq] = (chunk, meta)
    for attempt in (1, 2):  # a second request of the same device inserting the same seqs at once
        try:
            return _stage(engine, scope, global_id, batch)
        except IntegrityError:
            if attempt == 2:
                raise
    return 0  # pragma: no cover


def _stage(engine: Engine, scope: DeviceScope, global_id: str, batch: dict[int, tuple[ChunkRecord, dict]]) -> int:
    with Session(engine) as orm:
        begin_writing(orm.connection())
        if _in_scope(orm, scope, global_id) is not None or not batch:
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
            orm.connection().execute(insert(StagedChunk.__table__), rows)  # Core: no ORM work per row
        orm.commit()
        return len(rows)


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
    if not isinstance(bundle, dict):
        raise BundleRefused("session bundle: give an object")
    expected = {
        "format",
        "session",
        "patient",
        "protocol_version",
        "assignment_global_id",
        "steps",
        "events",
        "comfort",
        "chunk_count",
        "chunks_sha256",
    }
    if set(bundle) != expected:
        missing = sorted(expected - set(bundle)) or sorted(set(bundle) - expected)
        raise BundleRefused(f"session bundle: field {missing[0]!r} missing or unknown")
    if bundle["format"] != BUNDLE_FORMAT:
        raise BundleRefused(f"session bundle format {bundle['format']!r}: this clinic reads format {BUNDLE_FORMAT}")
    if bundle["patient"] != scope.patient_identifier:
        raise OutOfScope(f"session bundle: patient {bundle['patient']!r} is not this device's patient")
    session = _row_from_json(TherapySession.__table__, bundle["session"], SESSION_LOCAL, "session")
    global_id = _checked_global_id(session["global_id"])
    session["global_id"] = global_id
    if session["status"] not in FINISHED or session["ended_at"] is None:
        raise BundleRefused(f"session status {session['status']!r}: give a finished session ({', '.join(FINISHED)})")
    version = bundle["protocol_version"]
    if not isinstance(version, dict) or set(version) != {"name", "version", "content_sha256"}:
        raise BundleRefused("protocol_version: give the name, version and content_sha256 of the clinic's version run")
    if (
        not isinstance(version["name"], str)
        or isinstance(version["version"], bool)
        or not isinstance(version["version"], int)
        or not isinstance(version["content_sha256"], str)
    ):
        raise BundleRefused("protocol_version: give a name, a whole version number and content_sha256 as text")
    if len(version["content_sha256"]) != 64 or not set(version["content_sha256"]) <= set("0123456789abcdef"):
        raise BundleRefused("protocol_version content_sha256: give the version's SHA-256 as 64 lowercase hex digits")
    if len(version["name"]) > 100:
        raise BundleRefused("protocol_version name: give at most 100 characters")
    assignment = bundle["assignment_global_id"]
    if assignment is not None:
        assignment = _checked_global_id(assignment, "assignment_global_id")
    for field in ("steps", "events"):
        if not isinstance(bundle[field], list):
            raise BundleRefused(f"{field}: give a list")
    steps = [_row_from_json(StepResult.__table__, s, _PER_SESSION, "step") for s in bundle["steps"]]
    events = [_row_from_json(SafetyEventRow.__table__, e, _PER_SESSION, "event") for e in bundle["events"]]
    comfort = bundle["comfort"]
    if comfort is not None:
        comfort = _row_from_json(ComfortReport.__table__, comfort, _PER_SESSION, "comfort")
        if not 0 <= comfort["pain"] <= 10:
            raise BundleRefused(f"comfort pain {comfort['pain']}: give a whole number from 0 to 10")
    count = bundle["chunk_count"]
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_SEQ:
        raise BundleRefused(f"chunk_count {count!r}: give a whole number from 0 to {MAX_SEQ}")
    digest = bundle["chunks_sha256"]
    if not isinstance(digest, str) or len(digest) != 64:
        raise BundleRefused("chunks_sha256: give the SHA-256 of the chunks' data as 64 hex digits")
    return _CheckedBundle(global_id, session, version, assignment, steps, events, comfort, count, digest.lower())


def complete_upload(engine: Engine, scope: DeviceScope, bundle: dict[str, Any], now: datetime | None = None) -> bool:
    """Store a pushed session whose chunks are all staged, in one transaction: True if it is new here,
    False if the clinic had it already (then nothing changes, but a comfort report it lacked)."""
    now = now or datetime.now(UTC)
    checked = _checked_bundle(bundle, scope)
    try:
        return _complete(engine, scope, checked, now)
    except IntegrityError:  # the same session completed by another request at this moment
        with Session(engine) as orm:
            if _in_scope(orm, scope, checked.global_id) is not None:
                return False
        raise


def _complete(engine: Engine, scope: DeviceScope, checked: _CheckedBundle, now: datetime) -> bool:
    actor = f"device {scope.device_id}"
    with record_session(engine, actor) as orm:
        begin_writing(orm.connection())
        existing = _in_scope(orm, scope, checked.global_id)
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
        blobs = orm.execute(select(staged.c.seq, staged.c.data).where(*where).order_by(staged.c.seq)).all()
        if [seq for seq, _ in blobs] != list(range(checked.chunk_count)):
            raise SyncConflict(
                f"session {checked.global_id}: the clinic has {len(blobs)} of its {checked.chunk_count} chunks; "
                "push the rest first"
            )
        if _chunks_digest(bytes(data) for _, data in blobs) != checked.chunks_sha256:
            orm.rollback()
            with Session(engine) as cleanup:
                cleanup.execute(delete(StagedChunk).where(*where))
                cleanup.commit()
            raise SyncConflict(
                f"session {checked.global_id}: the staged chunks are not the session's (their digest differs); "
                "they were dropped: push them again"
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
    if row is None:
        return None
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
