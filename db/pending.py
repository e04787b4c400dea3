"""What a session still has to store, and storing it: one code path for the recorder's writes
and for a spool file's replay (db/spool.py), so a replay stores exactly what the recorder would have.

`store` may run twice on the same writes (a replaying program killed between its commit
and deleting the file), so each part is stored only if the record does not have it yet: chunks
from the first pending seq are replaced, events are added only while the record holds as many as
the recorder had stored, step results only if the session has none, the end only over no status
(or over the start-up sweep's `interrupted`, a guess made without the spool), a comfort report
only if there is none. A row the record refuses by a constraint (a fault of ours) is left out
and reported, so the rest is still stored and the session still ends.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DataError, IntegrityError
from sqlalchemy.orm import Session

from db.audit import record_session
from db.engine import begin_writing, database_error_text
from db.models import ComfortReport, SafetyEventRow, SampleChunk, StepResult, TherapySession
from db.session_end import close_session
from protocols.records import SessionStatus

SWEPT = str(SessionStatus.INTERRUPTED)


@dataclass
class PendingWrites:
    """One session's writes that the record does not hold yet; `to_json` is a spool file's content."""

    session_id: int
    started_at: datetime | None  # checked at replay, so a spool never lands on another record's session
    actor: str | None = None
    chunks_from_seq: int = 0
    chunks: list[dict[str, Any]] = field(default_factory=list)  # sample_chunks rows from chunks_from_seq on
    samples_in_record: int = 0  # how many samples of chunk `chunks_from_seq` the record has (a partial row)
    events_stored: int = 0  # how many of the session's events the record has: these follow them
    events: list[dict[str, Any]] = field(default_factory=list)
    step_results: list[dict[str, Any]] = field(default_factory=list)
    end: tuple[str, datetime] | None = None  # status, ended_at
    comfort: dict[str, Any] | None = None  # pain, note, reported_at
    heartbeat_at: datetime | None = None  # a live recorder's sign of life (never spooled)

    @property
    def samples(self) -> int:
        return sum(row["sample_count"] for row in self.chunks) - self.samples_in_record

    def parts(self) -> list[str]:
        """What these writes are, in words: ["2,345 samples", "1 safety event", "the session's end"]."""
        parts = [
            _count(self.samples, "sample"),
            _count(len(self.events), "safety event"),
            _count(len(self.step_results), "step result"),
        ]
        parts = [p for p in parts if p]
        if self.end is not None:
            parts.append("the session's end")
        if self.comfort is not None:
            parts.append("the comfort report")
        return parts

    def to_json(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "started_at": _iso(self.started_at),
            "actor": self.actor,
            "chunks_from_seq": self.chunks_from_seq,
            "samples_in_record": self.samples_in_record,
            "chunks": [{**row, "data": base64.b64encode(row["data"]).decode("ascii")} for row in self.chunks],
            "events_stored": self.events_stored,
            "events": self.events,
            "step_results": self.step_results,
            "end": None if self.end is None else [self.end[0], _iso(self.end[1])],
            "comfort": None
            if self.comfort is None
            else {**self.comfort, "reported_at": _iso(self.comfort["reported_at"])},
        }

    @classmethod
    def from_json(cls, document: dict[str, Any]) -> PendingWrites:
        end, comfort = document["end"], document["comfort"]
        return cls(
            session_id=document["session_id"],
            started_at=_datetime(document["started_at"]),
            actor=document["actor"],
            chunks_from_seq=document["chunks_from_seq"],
            samples_in_record=document["samples_in_record"],
            chunks=[{**row, "data": base64.b64decode(row["data"])} for row in document["chunks"]],
            events_stored=document["events_stored"],
            events=document["events"],
            step_results=document["step_results"],
            end=None if end is None else (end[0], _datetime(end[1])),
            comfort=None if comfort is None else {**comfort, "reported_at": _datetime(comfort["reported_at"])},
        )


@dataclass(frozen=True)
class Refused:
    """Rows the record refused by a constraint: `count` of `total` of one kind, and the database's words."""

    kind: str  # "sample" | "safety event" | "step result"
    count: int
    total: int
    why: str


class NotThisRecord(Exception):
    """The writes belong to a session this record does not have (a spool beside another file)."""


def store(engine: Engine, pending: PendingWrites, lock_key: int | None = None) -> list[Refused]:
    """Store what the record does not have yet of `pending` in one transaction, and commit.

    At once, as one insert per table; if the record refuses a row, the whole transaction again
    with each row in its own savepoint, to store every other row (a savepoint for every write
    would hide a full disk: SQLite then rolls the whole transaction back, savepoints included).
    Raises the driver's error (DBAPIError) for anything else.
    """
    try:
        return _store_once(engine, pending, lock_key, careful=False)
    except (IntegrityError, DataError):
        return _store_once(engine, pending, lock_key, careful=True)


def _store_once(engine: Engine, pending: PendingWrites, lock_key: int | None, careful: bool) -> list[Refused]:
    with record_session(engine, pending.actor) as orm:
        begin_writing(orm.connection(), lock_key)
        refused = _store_pending(orm, pending, careful)
        orm.commit()
    return refused


def _store_pending(orm: Session, pending: PendingWrites, careful: bool) -> list[Refused]:
    session = orm.get(TherapySession, pending.session_id)
    if session is None or (pending.started_at is not None and session.started_at != pending.started_at):
        raise NotThisRecord(f"session {pending.session_id}")
    insert_rows = _insert_what_fits if careful else _insert_all
    refused = []
    if pending.chunks:
        orm.execute(
            delete(SampleChunk).where(
                SampleChunk.session_id == pending.session_id, SampleChunk.seq >= pending.chunks_from_seq
            )
        )
        refused.append(insert_rows(orm, SampleChunk, pending.chunks, "sample", weight="sample_count"))
    if pending.events and _count_of(orm, SafetyEventRow, pending.session_id) == pending.events_stored:
        refused.append(insert_rows(orm, SafetyEventRow, pending.events, "safety event"))
    if pending.step_results and not _count_of(orm, StepResult, pending.session_id):
        refused.append(insert_rows(orm, StepResult, pending.step_results, "step result"))
    if pending.end is not None and session.status in (None, SWEPT):
        status, ended_at = pending.end
        close_session(orm, pending.session_id, SessionStatus(status), ended_at)
    if pending.comfort is not None and not _count_of(orm, ComfortReport, pending.session_id):
        orm.add(ComfortReport(session_id=pending.session_id, **pending.comfort))
    if pending.heartbeat_at is not None:  # not through the ORM: a heartbeat is not audited
        orm.execute(
            update(TherapySession)
            .where(TherapySession.id == pending.session_id)
            .values(heartbeat_at=pending.heartbeat_at)
            .execution_options(synchronize_session=False)
        )
    return [r for r in refused if r is not None]


def _insert_all(orm: Session, model, rows: list[dict[str, Any]], kind: str, weight: str | None = None) -> None:
    orm.execute(insert(model), rows)


def _insert_what_fits(
    orm: Session, model, rows: list[dict[str, Any]], kind: str, weight: str | None = None
) -> Refused | None:
    """Insert each row in its own savepoint; say which ones the record refused, and why."""
    refused, why = [], ""
    for row in rows:
        try:
            with orm.begin_nested():
                orm.execute(insert(model), [row])
        except (IntegrityError, DataError) as error:
            refused.append(row)
            why = why or database_error_text(error)

    def size(some: list[dict[str, Any]]) -> int:
        return sum(r[weight] for r in some) if weight else len(some)

    return Refused(kind, size(refused), size(rows), why) if refused else None


def _count_of(orm: Session, model, session_id: int) -> int:
    return orm.scalar(select(func.count()).select_from(model).where(model.session_id == session_id))


@dataclass(frozen=True)
class Shortfall:
    """Part of a session that the record does not hold: kept in a spool file, or not kept at all."""

    parts: tuple[str, ...]  # what, in words (PendingWrites.parts, or "1 of 3 step results")
    why: str  # the database's words
    busy: bool = False  # the record was locked by another program
    kept_in: Path | None = None  # the spool file, stored at the next open
    spool_error: str | None = None  # why the spool file could not be written either
    refused: bool = False  # refused by a constraint: a fault of ours, never kept
    orphaned: bool = False  # the record no longer holds the session: the spool is for a person, not the next open

    @property
    def lost(self) -> bool:
        return self.kept_in is None

    def line(self) -> str:
        """For the command line: what, where it is, and when it will be stored (or that it is lost)."""
        what = _listed(self.parts)
        if self.refused:
            return (
                f"{what} were not kept: the record refused them ({self.why}), a fault in exo-session: please report it"
            )
        cause = "the record was busy" if self.busy else f"the record could not be written ({self.why})"
        if self.kept_in is None:
            return f"{cause}, and no spool file could be written beside it ({self.spool_error}): {what} were not kept"
        single = len(self.parts) == 1 and (self.parts[0].startswith("1 ") or not self.parts[0][0].isdigit())
        verb = "is" if single else "are"
        if self.orphaned:
            return (
                f"{self.why}: {what} {verb} kept in {self.kept_in} for a person to look at (the record will not "
                "take them)"
            )
        return (
            f"{cause}: {what} {verb} kept in {self.kept_in} and will be stored the next time exo-session "
            "opens the record"
        )

    def plain_words(self) -> str:
        """For the patient: whether their session is safe, and what happens next."""
        if self.lost:
            return "Part of your session could not be saved. Please tell your therapist."
        if self.orphaned:
            return (
                "The record was replaced while your session ran, so your session is kept on this computer. "
                "Please tell your therapist."
            )
        cause = "The record was busy" if self.busy else "The record could not be written"
        return (
            f"{cause}, so your session is kept on this computer for now. It will be saved for your therapist "
            "the next time the app starts."
        )


def _count(n: int, noun: str) -> str:
    return "" if n == 0 else f"{n:,} {noun}{'' if n == 1 else 's'}"


def _listed(parts: tuple[str, ...] | list[str]) -> str:
    return parts[0] if len(parts) == 1 else f"{', '.join(parts[:-1])} and {parts[-1]}"


def _iso(moment: datetime | None) -> str | None:
    return None if moment is None else moment.isoformat()


def _datetime(text: str | None) -> datetime | None:
    return None if text is None else datetime.fromisoformat(text)
