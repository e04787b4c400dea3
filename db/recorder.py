"""Recording a session from the 100 Hz control loop without ever making the loop wait.

`SessionRecorder.sample` and `.event` only append to a deque (atomic in CPython: no lock, no
I/O). A writer thread wakes every `FLUSH_INTERVAL_S`, encodes what arrived into chunks of
`CHUNK_SAMPLES` (about one second; the unfinished chunk is written too and rewritten as it
fills) and commits. So a crash or `kill -9` loses at most the last flush interval plus the
time of one commit. A write that fails keeps everything on the writer's side and is tried
again, less often while it keeps failing. `finish` stops the writer and stores the rest, the
step results, the summary and the status in one transaction, waiting out a busy record for a
while; what the record still cannot take goes to a spool file that the next `open_database`
stores (db/spool.py). A session nobody finished is marked `interrupted` by the next
`open_database` (db/session_end.py), keeping everything that was written.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from importlib import metadata
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError

from db import spool
from db.audit import record_session
from db.database import open_database
from db.engine import translate_database_error
from db.errors import (
    DatabaseBusyError,
    InvalidRecordError,
    NotFoundError,
    RecordError,
    RecordRefusedError,
    SessionNotInRecordError,
)
from db.identifiers import find_identified
from db.models import Assignment, Patient, ProtocolVersion, TherapySession, new_global_id
from db.pending import NotThisRecord, PendingWrites, Refused, Shortfall, store
from db.samples import CODEC, Columns, columns_from_samples, encode_chunk
from db.session_end import step_values
from protocols.records import JOINTS, SafetyEvent, Sample, SessionStatus
from protocols.records import StepResult as StepResultRecord

FLUSH_INTERVAL_S = 0.25
#: After failed writes the writer waits twice as long each time, up to this (the record is busy or down).
RETRY_INTERVAL_MAX_S = 2.0
#: How long `finish` waits for a busy record before keeping the rest in a spool file: longer than
#: a backup or another program's write takes, short of the patient app's 30 s for a lost screen.
FINISH_PATIENCE_S = 20.0
CHUNK_SAMPLES = 100
HEARTBEAT_INTERVAL_S = 5.0  # well inside db.session_end.HEARTBEAT_STALE_S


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
        "session_id": session_id,
        "seq": seq,
        "t_start_s": float(t[0]),
        "t_end_s": float(t[-1]),
        "sample_count": int(t.size),
        "codec": CODEC,
        "channels": channels,
        "data": data,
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
        "session_id": session_id,
        "t_s": event.t_s,
        "reason": event.reason,
        "action": str(event.action),
        "message": event.message,
        "values": {k: _finite_or_none(v) for k, v in sorted(event.values.items())},
        "channel": event.channel,
        "joint": event.joint,
    }


@dataclass
class _Unstored:
    """What the writer holds that the record does not have in full yet (the writer's alone)."""

    seq: int = 0  # the first chunk not stored in full
    full_rows: list[dict[str, Any]] = field(default_factory=list)  # chunks seq, seq + 1, ... encoded, not stored
    open_samples: list[Sample] = field(default_factory=list)  # the chunk after them, not full yet
    open_changed: bool = False  # it has samples the record has not seen
    samples_in_record: int = 0  # how many samples of chunk `seq` the record has (a partial row)
    events: list[dict[str, Any]] = field(default_factory=list)
    events_stored: int = 0


class SessionRecorder:
    """Records one session; feed it from the control loop, `finish` it at the end.

    After `finish`, `shortfalls` says what the record does not hold (empty: everything is in it),
    each kept in a spool file or not kept at all, in one line for a person.
    """

    def __init__(
        self,
        engine: Engine,
        session_id: int,
        controlled_joints: Sequence[str],
        actor: str | None,
        started_at: datetime | None = None,
    ) -> None:
        self.engine = engine
        self.session_id = session_id
        self.controlled_joints = tuple(controlled_joints)
        self.actor = actor
        self.started_at = started_at
        self.write_error: RecordError | None = None
        self.shortfalls: list[Shortfall] = []
        self._samples: deque[Sample] = deque()
        self._events: deque[SafetyEvent] = deque()
        self._unstored = _Unstored()
        self._refused: list[Refused] = []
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
        started_at = started_at or datetime.now(UTC)
        with record_session(engine, actor) as orm:
            patient = find_identified(orm, Patient, patient_id)
            if patient is None:
                raise NotFoundError(f"patient {patient_id}: no such patient")
            if orm.get(ProtocolVersion, protocol_version_id) is None:
                raise NotFoundError(f"protocol version {protocol_version_id}: no such protocol version")
            if assignment_id is None:
                assignment_id = orm.scalar(
                    select(Assignment.id)
                    .where(
                        Assignment.patient_id == patient.id,
                        Assignment.protocol_version_id == protocol_version_id,
                        Assignment.starts_at <= started_at,
                        (Assignment.ends_at.is_(None)) | (Assignment.ends_at > started_at),
                    )
                    .order_by(Assignment.starts_at.desc())
                )
            row = TherapySession(
                global_id=new_global_id(),
                patient_id=patient.id,
                protocol_version_id=protocol_version_id,
                assignment_id=assignment_id,
                scheduled_at=scheduled_at,
                started_at=started_at,
                rig=rig,
                controller=controller,
                controller_params=dict(controller_params or {}),
                controlled_joints=list(controlled_joints),
                software_version=software_version(),
                recorder_host=socket.gethostname(),
                recorder_pid=os.getpid(),
                heartbeat_at=started_at,
            )
            orm.add(row)
            orm.commit()
            return cls(engine, row.id, controlled_joints, actor, started_at)

    # --- called from the control loop: append only -------------------------------------------

    def sample(self, sample: Sample) -> None:
        self._samples.append(sample)

    def event(self, event: SafetyEvent) -> None:
        self._events.append(event)

    # --- the writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        """Flush every FLUSH_INTERVAL_S; after a failure wait twice as long, up to RETRY_INTERVAL_MAX_S."""
        wait = FLUSH_INTERVAL_S
        while not self._stop.wait(wait):
            stored = self._flush_quietly()
            wait = FLUSH_INTERVAL_S if stored else min(2 * wait, RETRY_INTERVAL_MAX_S)

    def _flush_quietly(self) -> bool:
        try:
            self.flush()
        except RecordError as error:  # kept in memory; the next flush tries again
            self.write_error = error
            return False
        self.write_error = None
        return True

    def flush(self) -> None:
        """Write what has arrived. Runs on the writer thread (and in tests)."""
        with self._flush_lock:
            self._take_what_arrived()
            if (
                self._unstored.full_rows
                or self._unstored.open_changed
                or self._unstored.events
                or self._heartbeat_due()
            ):
                self._store(replace(self._pending(), heartbeat_at=datetime.now(UTC)))

    def _take_what_arrived(self) -> None:
        """Move what the loop appended to the writer's side, encoding every chunk that is full (once)."""
        unstored = self._unstored
        samples = _drain(self._samples)
        unstored.events += [event_values(self.session_id, e) for e in _drain(self._events)]
        if not samples:
            return
        waiting = unstored.open_samples + samples
        full = len(waiting) - len(waiting) % CHUNK_SAMPLES
        for start in range(0, full, CHUNK_SAMPLES):
            chunk = waiting[start : start + CHUNK_SAMPLES]
            unstored.full_rows.append(self._chunk_row(unstored.seq + len(unstored.full_rows), chunk))
        unstored.open_samples = waiting[full:]
        unstored.open_changed = True

    def _chunk_row(self, seq: int, samples: list[Sample]) -> dict[str, Any]:
        return chunk_values(self.session_id, seq, columns_from_samples(samples), self.controlled_joints)

    def _pending(
        self, end: tuple[str, datetime] | None = None, step_results: Iterable[StepResultRecord] = ()
    ) -> PendingWrites:
        unstored = self._unstored
        rows = list(unstored.full_rows)
        if unstored.open_samples and unstored.open_changed:
            rows.append(self._chunk_row(unstored.seq + len(rows), unstored.open_samples))
        return PendingWrites(
            session_id=self.session_id,
            started_at=self.started_at,
            actor=self.actor,
            chunks_from_seq=unstored.seq,
            chunks=rows,
            samples_in_record=unstored.samples_in_record if rows else 0,
            events_stored=unstored.events_stored,
            events=list(unstored.events),
            step_results=[step_values(self.session_id, r) for r in step_results],
            end=end,
        )

    def _store(self, pending: PendingWrites) -> None:
        """Store `pending` in one transaction; on success the writer's side forgets it. RecordError if not."""
        try:
            refused = store(self.engine, pending)
        except DBAPIError as error:  # nothing was committed: the writer's side keeps everything for the next try
            raise translate_database_error(self.engine, error) from None
        except NotThisRecord:  # e.g. a backup restored onto the record while the session ran
            raise SessionNotInRecordError(
                f"the record no longer holds session {self.session_id} (it was replaced or restored while the session ran)"
            ) from None
        self._refused += refused
        self._stored(pending, sum(r.count for r in refused if r.kind == "safety event"))

    def _stored(self, pending: PendingWrites, events_refused: int) -> None:
        unstored = self._unstored
        if pending.chunks:
            unstored.seq += len(unstored.full_rows)
            unstored.full_rows = []
            unstored.samples_in_record = len(unstored.open_samples)
            unstored.open_changed = False
        unstored.events_stored += len(unstored.events) - events_refused
        unstored.events = []
        self._last_heartbeat = time.monotonic()

    def _heartbeat_due(self) -> bool:
        return time.monotonic() - self._last_heartbeat >= HEARTBEAT_INTERVAL_S

    # --- the end ---------------------------------------------------------------------------------

    def finish(self, status: SessionStatus, step_results: Iterable[StepResultRecord] = ()) -> int:
        """Store everything, the step results, the summary and the status. Returns the session id.

        A busy record is waited for, with backoff, for up to FINISH_PATIENCE_S; one that stays
        busy or cannot be written gets the rest kept in a spool file (db/spool.py). Either way
        the session is over here: `shortfalls` says what the record does not hold.
        """
        if self._finished:
            raise InvalidRecordError(f"session {self.session_id} is finished already")
        status = SessionStatus(status)
        if status is SessionStatus.INTERRUPTED:
            raise InvalidRecordError("interrupted is set by the start-up sweep, not by a recorder")
        self._stop.set()
        self._writer.join()
        with self._flush_lock:
            self._take_what_arrived()
            pending = self._pending(end=(str(status), datetime.now(UTC)), step_results=step_results)
            error = self._store_patiently(pending)
            if error is not None:
                self.shortfalls.append(self._keep(pending, error))
        self.shortfalls[:0] = [
            Shortfall((f"{r.count:,} of {r.total:,} {r.kind}s",), r.why, refused=True) for r in self._refused
        ]
        self._finished = True
        return self.session_id

    def _store_patiently(self, pending: PendingWrites) -> RecordError | None:
        """Store the end, waiting out a busy record for up to FINISH_PATIENCE_S; the error if it could not."""
        deadline = time.monotonic() + FINISH_PATIENCE_S
        wait = FLUSH_INTERVAL_S
        while True:
            try:
                self._store(pending)
                return None
            except DatabaseBusyError as error:
                if time.monotonic() + wait > deadline:
                    return error
            except RecordError as error:  # not busy: full, read-only, unreachable; waiting will not help now
                return error
            time.sleep(wait)
            wait = min(2 * wait, RETRY_INTERVAL_MAX_S)

    def _keep(self, pending: PendingWrites, error: RecordError) -> Shortfall:
        """Put what the record could not take in a spool file, and say so (what it refuses would never be stored)."""
        busy = isinstance(error, DatabaseBusyError)
        orphaned = isinstance(error, SessionNotInRecordError)
        why = error.detail or str(error)
        if isinstance(error, RecordRefusedError):
            return Shortfall(tuple(pending.parts()), why, refused=True)
        try:
            path = spool.write_spool(self.engine, pending, "end")
        except OSError as failure:
            return Shortfall(tuple(pending.parts()), why, busy=busy, spool_error=str(failure))
        return Shortfall(tuple(pending.parts()), why, busy=busy, kept_in=path, orphaned=orphaned)


def _drain(queue: deque) -> list:
    items = []
    while True:
        try:
            items.append(queue.popleft())
        except IndexError:
            return items
