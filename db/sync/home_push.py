"""Home: which sessions go up, each one's bundle and its chunks, and the clinic's confirmation."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from datetime import datetime
from typing import Any

from sqlalchemy import (
    or_,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.audit import record_session
from db.errors import InvalidRecordError, NotFoundError
from db.identifiers import same_identifier
from db.models import (
    Assignment,
    ComfortReport,
    Patient,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StepResult,
    TherapySession,
)
from db.models import ClinicLink as ClinicLinkRow
from db.prescriptions import content_sha256
from db.sync.link import _linked
from db.sync.wire import (
    _CHUNK_KEY,
    _PER_SESSION,
    BUNDLE_FORMAT,
    SESSION_LOCAL,
    SYNC_ACTOR,
    ChunkRecord,
    _json_value,
    _row_json,
)

# --- home: sessions up ---------------------------------------------------------------------------


def unsynced_sessions(engine: Engine) -> list[str]:
    """Global ids of the linked patient's finished sessions recorded here that the clinic has not confirmed,
    oldest first; and those whose comfort report was given after the clinic confirmed them (a sync right
    after a session may run before the patient answers: the clinic adds the report it lacks)."""
    with Session(engine) as orm:
        link = _linked(orm)
        return list(
            orm.scalars(
                select(TherapySession.global_id)
                .join(Patient, Patient.id == TherapySession.patient_id)
                .outerjoin(ComfortReport, ComfortReport.session_id == TherapySession.id)
                .where(
                    same_identifier(Patient.identifier, link.patient_identifier),
                    TherapySession.status.is_not(None),
                    TherapySession.ended_at.is_not(None),
                    or_(TherapySession.synced_at.is_(None), ComfortReport.reported_at > TherapySession.synced_at),
                    TherapySession.device_id.is_(None),
                )
                .order_by(TherapySession.started_at, TherapySession.id)
            )
        )


def _session(orm: Session, global_id: str) -> TherapySession:
    row = orm.scalar(select(TherapySession).where(TherapySession.global_id == global_id))
    if row is None:
        raise NotFoundError(f"session {global_id}: no such session")
    return row


def session_bundle(engine: Engine, global_id: str) -> dict[str, Any]:
    """Everything of a finished session but its sample chunks' data, as JSON, with the chunks' count and digest."""
    with Session(engine) as orm:
        row = _session(orm, global_id)
        if row.status is None or row.ended_at is None:
            raise InvalidRecordError(f"session {global_id} is still being recorded: it is sent when it has ended")
        link = orm.get(ClinicLinkRow, 1)
        patient = orm.get(Patient, row.patient_id)
        if link is not None and patient.identifier != link.patient_identifier:
            raise InvalidRecordError(f"session {global_id} is patient {patient.identifier}'s, not the linked patient's")
        version = orm.get(ProtocolVersion, row.protocol_version_id)
        assignment = orm.get(Assignment, row.assignment_id) if row.assignment_id is not None else None
        connection = orm.connection()
        steps = connection.execute(
            select(StepResult.__table__)
            .where(StepResult.session_id == row.id)
            .order_by(StepResult.repetition, StepResult.step)
        ).mappings()
        events = connection.execute(
            select(SafetyEventRow.__table__).where(SafetyEventRow.session_id == row.id).order_by(SafetyEventRow.id)
        ).mappings()
        comfort = (
            connection.execute(select(ComfortReport.__table__).where(ComfortReport.session_id == row.id))
            .mappings()
            .one_or_none()
        )
        blobs = connection.execute(
            select(SampleChunk.data).where(SampleChunk.session_id == row.id).order_by(SampleChunk.seq)
        ).scalars()
        count, digest = 0, hashlib.sha256()
        for blob in blobs:
            count += 1
            digest.update(blob)
        session_values = (
            connection.execute(select(TherapySession.__table__).where(TherapySession.id == row.id)).mappings().one()
        )
        return {
            "format": BUNDLE_FORMAT,
            "session": _row_json(TherapySession.__table__, session_values, SESSION_LOCAL),
            "patient": patient.identifier,
            "protocol_version": {  # the clinic's own version, named by its digest: only the clinic signs
                "name": version.name,
                "version": version.version,
                "content_sha256": content_sha256(version.name, version.version, version.content),
            },
            "assignment_global_id": assignment.global_id if assignment else None,
            "steps": [_row_json(StepResult.__table__, s, _PER_SESSION) for s in steps],
            "events": [_row_json(SafetyEventRow.__table__, e, _PER_SESSION) for e in events],
            "comfort": _row_json(ComfortReport.__table__, comfort, _PER_SESSION) if comfort else None,
            "chunk_count": count,
            "chunks_sha256": digest.hexdigest(),
        }


def session_chunks(
    engine: Engine,
    global_id: str,
    after_seqs: set[int],
    max_bytes: int,
    size: Callable[[ChunkRecord], int] = lambda chunk: len(chunk.data),
) -> list[ChunkRecord]:
    """The session's chunks the clinic lacks (not in `after_seqs`), in seq order, at most `max_bytes`
    by `size` (the data's bytes, or what each adds to the body that carries it), but always one, if
    any is left, so a push never stalls."""
    meta_columns = [c for c in SampleChunk.__table__.columns if c.name not in _CHUNK_KEY]
    names = [c.name for c in meta_columns]
    with Session(engine) as orm:
        session_id = _session(orm, global_id).id
        seqs = orm.scalars(
            select(SampleChunk.seq).where(SampleChunk.session_id == session_id).order_by(SampleChunk.seq)
        ).all()
        first = next((seq for seq in seqs if seq not in after_seqs), None)
        chunks: list[ChunkRecord] = []
        if first is None:
            return chunks
        # One read from the first chunk wanted on (not a query per hundred), stopped once the batch is full.
        result = orm.execute(
            select(SampleChunk.seq, SampleChunk.data, *meta_columns)
            .where(SampleChunk.session_id == session_id, SampleChunk.seq >= first)
            .order_by(SampleChunk.seq)
        )
        try:
            total = 0
            for seq, data, *meta in result:
                if seq in after_seqs:
                    continue
                chunk = ChunkRecord(seq, {n: _json_value(v) for n, v in zip(names, meta, strict=True)}, bytes(data))
                cost = size(chunk)
                if chunks and total + cost > max_bytes:
                    break
                chunks.append(chunk)
                total += cost
        finally:
            result.close()
        return chunks


def mark_synced(engine: Engine, global_id: str, at: datetime) -> None:
    """The clinic confirmed it has the whole session: it is not pushed again."""
    with record_session(engine, SYNC_ACTOR) as orm:
        _session(orm, global_id).synced_at = at
        orm.commit()
