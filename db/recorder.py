"""Recording a session from the 100 Hz control loop without ever making the loop wait.

`SessionRecorder.sample` and `.event` only append to a deque (atomic in CPython: no lock, no
I/O). A writer thread wakes every `FLUSH_INTERVAL_S`, encodes what arrived into chunks of
`CHUNK_SAMPLES` (about one second; the unfinished chunk is written too and rewritten as it
fills) and commits. So a crash or `kill -9` loses at most the last flush interval plus the
time of one commit. `finish` stops the writer, stores the step results and the summary, and
sets the status. A session nobody finished is marked `interrupted` by the next
`open_database` (`sweep_unfinished_sessions`), keeping everything that was written.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from importlib import metadata
from typing import Any

import numpy as np
from sqlalchemy import func, insert, select, update
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from db.audit import record_session
from db.database import open_database, translate_database_error
from db.errors import InvalidRecordError, NotFoundError, RecordError
from db.models import Assignment, Patient, ProtocolVersion, SafetyEventRow, SampleChunk, StepResult, TherapySession
from db.samples import CODEC, Columns, columns_from_samples, encode_chunk
from protocols.records import JOINTS, SafetyEvent, Sample, SessionStatus
from protocols.records import StepResult as StepResultRecord

FLUSH_INTERVAL_S = 0.25
CHUNK_SAMPLES = 100
HEARTBEAT_INTERVAL_S = 5.0
#: A recording on another machine whose heartbeat is older than this is taken for dead.
HEARTBEAT_STALE_S = 120.0

SUMMARY_COLUMNS = [f"{j}_flexion_max_deg" for j in JOINTS] + [f"{j}_extension_min_deg" for j in JOINTS]


def software_version() -> str:
    try:
        return metadata.version("exo-session")
    except metadata.PackageNotFoundError:
        return "unknown"


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def chunk_values(session_id: int, seq: int, columns: Columns, controlled_joints: Sequence[str]) -> dict[str, Any]:
    """One sample_chunks row: the blob plus the per-chunk figures that progress reads without decoding."""
    data, channels = encode_chunk(columns)
    t = columns["t_s"]
    row: dict[str, Any] = {
        "session_id": session_id, "seq": seq, "t_start_s": float(t[0]), "t_end_s": float(t[-1]),
        "sample_count": int(t.size), "codec": CODEC, "channels": channels, "data": data,
    }
    errors = []
    for joint in JOINTS:
        measured = columns[f"measured_deg.{joint}"]
        seen = measured[~np.isnan(measured)]
        row[f"{joint}_flexion_max_deg"] = float(seen.max()) if seen.size else None
        row[f"{joint}_extension_min_deg"] = float(seen.min()) if seen.size else None
        if joint in controlled_joints:
            error = np.abs(measured - columns[f"target_deg.{joint}"])
            errors.append(error[~np.isnan(error)])
    error = np.concatenate(errors) if errors else np.empty(0)
    row["abs_error_sum_deg"] = float(error.sum())
    row["abs_error_count"] = int(error.size)
    return row


def event_values(session_id: int, event: SafetyEvent) -> dict[str, Any]:
    return {
        "session_id": session_id, "t_s": event.t_s, "reason": event.reason, "action": str(event.action),
        "message": event.message, "values": {k: _finite_or_none(v) for k, v in sorted(event.values.items())},
        "channel": event.channel, "joint": event.joint,
    }


def step_values(session_id: int, result: StepResultRecord) -> dict[str, Any]:
    return {
        "session_id": session_id, "repetition": result.repetition, "step": result.step, "pose": result.pose,
        **{f"target_{j}_deg": float(v) for j, v in zip(JOINTS, result.target_deg)},
        "reached": bool(result.reached), "time_to_reach_s": result.time_to_reach_s,
        "max_overshoot_deg": result.max_overshoot_deg, "mean_error_deg": result.mean_error_deg,
    }


def summarise_session(connection: Connection, session_id: int) -> dict[str, Any]:
    """The session's summary columns, aggregated from its chunk rows and step results."""
    c = SampleChunk
    row = connection.execute(
        select(
            func.coalesce(func.sum(c.sample_count), 0), func.max(c.t_end_s),
            *[func.max(getattr(c, f"{j}_flexion_max_deg")) for j in JOINTS],
            *[func.min(getattr(c, f"{j}_extension_min_deg")) for j in JOINTS],
            func.coalesce(func.sum(c.abs_error_sum_deg), 0.0), func.coalesce(func.sum(c.abs_error_count), 0),
        ).where(c.session_id == session_id)
    ).one()
    overshoot = connection.execute(
        select(func.max(StepResult.max_overshoot_deg)).where(StepResult.session_id == session_id)
    ).scalar()
    error_sum, error_count = row[-2], row[-1]
    return {
        "sample_count": int(row[0]), "recorded_s": row[1], **dict(zip(SUMMARY_COLUMNS, row[2:8])),
        "tracking_error_deg": float(error_sum) / error_count if error_count else None,
        "max_overshoot_deg": overshoot,
    }


def close_session(orm: Session, session_id: int, status: SessionStatus, ended_at: datetime,
                  step_results: Iterable[StepResultRecord] = ()) -> TherapySession:
    """Store the step results, the summary and the final status of a session (not committed)."""
    steps = [step_values(session_id, r) for r in step_results]
    if steps:
        orm.execute(insert(StepResult), steps)
    row = orm.get(TherapySession, session_id)
    for key, value in summarise_session(orm.connection(), session_id).items():
        setattr(row, key, value)
    row.status = str(status)
    row.ended_at = ended_at
    return row


@dataclass
class _WriterState:
    """What the writer has committed: the open chunk's samples and whether a partial row exists."""

    seq: int = 0
    open_chunk: list[Sample] | None = None
    partial_written: bool = False


class SessionRecorder:
    """Records one session; feed it from the control loop, `finish` it at the end."""

    def __init__(self, engine: Engine, session_id: int, controlled_joints: Sequence[str], actor: str | None) -> None:
        self.engine = engine
        self.session_id = session_id
        self.controlled_joints = tuple(controlled_joints)
        self.actor = actor
        self.write_error: RecordError | None = None
        self._samples: deque[Sample] = deque()
        self._events: deque[SafetyEvent] = deque()
        self._state = _WriterState(open_chunk=[])
        self._last_heartbeat = 0.0
        self._stop = threading.Event()
        self._flush_lock = threading.Lock()  # flush runs on the writer, or in finish; never in the loop
        self._finished = False
        self._writer = threading.Thread(target=self._run, name=f"recorder-{session_id}", daemon=True)
        self._writer.start()

    @classmethod
    def open(
        cls,
        engine_or_url: Engine | str | None,
        patient_id: str,
        protocol_version_id: int,
        scheduled_at: datetime | None = None,
        rig: str = "sim",
        controller: str = "pi",
        controller_params: dict[str, Any] | None = None,
        *,
        assignment_id: int | None = None,
        controlled_joints: Sequence[str] = JOINTS,
        started_at: datetime | None = None,
        actor: str | None = None,
    ) -> SessionRecorder:
        """Start a session for the patient with identifier `patient_id` and start its writer.

        `assignment_id` defaults to the patient's assignment of this protocol version that is
        in force now, if any: that is what the schedule counts the session against.
        """
        engine = engine_or_url if isinstance(engine_or_url, Engine) else open_database(engine_or_url)
        unknown = [j for j in controlled_joints if j not in JOINTS]
        if unknown or not controlled_joints:
            raise InvalidRecordError(f"controlled_joints: {unknown or 'none'} is not a subset of {', '.join(JOINTS)}")
        started_at = started_at or datetime.now(timezone.utc)
        with record_session(engine, actor) as orm:
            patient = orm.scalar(select(Patient).where(Patient.identifier == patient_id))
            if patient is None:
                raise NotFoundError(f"patient {patient_id}: no such patient")
            if orm.get(ProtocolVersion, protocol_version_id) is None:
                raise NotFoundError(f"protocol version {protocol_version_id}: no such protocol version")
            if assignment_id is None:
                assignment_id = orm.scalar(
                    select(Assignment.id).where(
                        Assignment.patient_id == patient.id, Assignment.protocol_version_id == protocol_version_id,
                        Assignment.starts_at <= started_at,
                        (Assignment.ends_at.is_(None)) | (Assignment.ends_at > started_at),
                    ).order_by(Assignment.starts_at.desc())
                )
            row = TherapySession(
                patient_id=patient.id, protocol_version_id=protocol_version_id, assignment_id=assignment_id,
                scheduled_at=scheduled_at, started_at=started_at, rig=rig, controller=controller,
                controller_params=dict(controller_params or {}), controlled_joints=list(controlled_joints),
                software_version=software_version(), recorder_host=socket.gethostname(), recorder_pid=os.getpid(),
                heartbeat_at=started_at,
            )
            orm.add(row)
            orm.commit()
            return cls(engine, row.id, controlled_joints, actor)

    # --- called from the control loop: append only -------------------------------------------

    def sample(self, sample: Sample) -> None:
        self._samples.append(sample)

    def event(self, event: SafetyEvent) -> None:
        self._events.append(event)

    # --- the writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.wait(FLUSH_INTERVAL_S):
            self._flush_quietly()

    def _flush_quietly(self) -> None:
        try:
            self.flush()
            self.write_error = None
        except RecordError as error:  # kept in memory; the next flush tries again
            self.write_error = error

    def flush(self) -> None:
        """Write what has arrived. Runs on the writer thread (and once more in `finish`)."""
        with self._flush_lock:
            self._flush()

    def _flush(self) -> None:
        samples = _drain(self._samples)
        events = _drain(self._events)
        state = self._state
        open_chunk = state.open_chunk + samples
        if not samples and not events and not self._heartbeat_due():
            return
        seq, partial_written = state.seq, state.partial_written
        try:
            with self.engine.begin() as connection:
                start = 0
                while len(open_chunk) - start >= CHUNK_SAMPLES or (len(open_chunk) > start and samples):
                    chunk = open_chunk[start:start + CHUNK_SAMPLES]
                    values = chunk_values(self.session_id, seq, columns_from_samples(chunk), self.controlled_joints)
                    if partial_written:
                        connection.execute(
                            update(SampleChunk).where(SampleChunk.session_id == self.session_id, SampleChunk.seq == seq),
                            values,
                        )
                    else:
                        connection.execute(insert(SampleChunk), values)
                    if len(chunk) < CHUNK_SAMPLES:
                        partial_written = True
                        break
                    start, seq, partial_written = start + CHUNK_SAMPLES, seq + 1, False
                if events:
                    connection.execute(insert(SafetyEventRow), [event_values(self.session_id, e) for e in events])
                connection.execute(
                    update(TherapySession).where(TherapySession.id == self.session_id)
                    .values(heartbeat_at=datetime.now(timezone.utc))
                )
        except DBAPIError as error:
            self._samples.extendleft(reversed(samples))  # nothing was committed: keep everything for the next try
            self._events.extendleft(reversed(events))
            raise translate_database_error(self.engine, error) from None
        self._state = _WriterState(seq=seq, open_chunk=open_chunk[start:], partial_written=partial_written)
        self._last_heartbeat = time.monotonic()

    def _heartbeat_due(self) -> bool:
        return time.monotonic() - self._last_heartbeat >= HEARTBEAT_INTERVAL_S

    # --- the end ---------------------------------------------------------------------------------

    def finish(self, status: SessionStatus, step_results: Iterable[StepResultRecord] = ()) -> int:
        """Flush everything, store the step results and the summary, set the status. Returns the session id."""
        if self._finished:
            raise InvalidRecordError(f"session {self.session_id} is finished already")
        status = SessionStatus(status)
        if status is SessionStatus.INTERRUPTED:
            raise InvalidRecordError("interrupted is set by the start-up sweep, not by a recorder")
        self._stop.set()
        self._writer.join()
        self.flush()
        try:
            with record_session(self.engine, self.actor) as orm:
                close_session(orm, self.session_id, status, datetime.now(timezone.utc), step_results)
                orm.commit()
        except DBAPIError as error:
            raise translate_database_error(self.engine, error) from None
        self._finished = True
        return self.session_id


def _drain(queue: deque) -> list:
    items = []
    while True:
        try:
            items.append(queue.popleft())
        except IndexError:
            return items


def _recorder_is_gone(row: TherapySession, now: datetime) -> bool:
    """True when the process that was writing this session is dead (same machine) or silent too long."""
    if row.recorder_host == socket.gethostname() and row.recorder_pid:
        try:
            os.kill(row.recorder_pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            pass
    heartbeat = row.heartbeat_at or row.started_at
    return now - heartbeat > timedelta(seconds=HEARTBEAT_STALE_S)


def sweep_unfinished_sessions(engine: Engine, now: datetime | None = None) -> list[int]:
    """Mark sessions whose recorder died as interrupted, with the summary of what they recorded."""
    now = now or datetime.now(timezone.utc)
    with record_session(engine, "exo-session start-up sweep") as orm:
        rows = orm.scalars(select(TherapySession).where(TherapySession.status.is_(None))).all()
        swept = []
        for row in rows:
            if not _recorder_is_gone(row, now):
                continue
            for key, value in summarise_session(orm.connection(), row.id).items():
                setattr(row, key, value)
            row.status = str(SessionStatus.INTERRUPTED)
            row.ended_at = row.started_at + timedelta(seconds=row.recorded_s or 0.0)
            swept.append(row.id)
        if swept:
            orm.commit()
        return swept
