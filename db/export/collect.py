"""What an export holds: a patient's record as plain tables, optionally de-identified.

Every format is written from this one `ExportData`, so they agree with each other. Rows are in
a fixed order and hold only JSON-able values (NaN becomes None), so the same record always
gives the same bytes. Timestamps are ISO 8601 in UTC; the days of the range and of the schedule
are the patient's (`timezone`, db.schedule.patient_zone).

The tables a session adds a row or two to are held whole (`tables`); the two that grow with
every pose and every tick are read from the record as they are written: `step_results` (a
StepRows, read anew each time it is iterated) and `samples` (a SampleRows, chunk by chunk,
decoded as it goes), so an export of a year needs the memory of an export of a day.

De-identification (docs/record.md): the name, birth date and every free-text note are dropped,
the patient identifier becomes a pseudonym, the audit log is left out (it names people and
quotes changed values), so are the sessions' and assignments' global ids (the same in the
home's and the clinic's record, they would link the export to both), a protocol keeps its name
only if it is a built-in's and loses its description, and every date and time (an RRULE's
UNTIL too) is moved back by the same whole number of weeks — so weekdays, times of day,
intervals and ISO-week adherence are kept. The pseudonyms and the offset are
db.deidentify's, as the iCalendar export's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, timedelta
from typing import Any
from zoneinfo import ZoneInfo

from sqlalchemy import Select, func, select
from sqlalchemy.engine import Engine, Row

from db.audit import record_session
from db.deidentify import date_shift, deidentified_content, protocol_pseudonyms, pseudonym, shifted_rule
from db.errors import InvalidRecordError
from db.models import (
    Assignment,
    AuditEntry,
    ComfortReport,
    Patient,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StepResult,
    TherapySession,
)
from db.progress import SessionProgress, patient_progress
from db.samples import REQUIRED, decode_rounded
from db.schedule import Occurrence, WeekAdherence, local_days, occurrences, patient_zone, weekly_adherence
from db.store import get_patient
from protocols.records import JOINTS

Progress = Callable[[int, int], None]
#: Rows a streamed query fetches at a time (PostgreSQL: through a server-side cursor).
ROWS_AT_ONCE = 500
#: Sample chunks (about a second of samples each) fetched at a time.
CHUNKS_AT_ONCE = 50


class StepRows:
    """The step results of the sessions in range, in order of session, repetition and step: read
    from the record each time they are iterated, a few hundred rows at a time (a year has tens of
    thousands)."""

    def __init__(self, engine: Engine, in_range: Sequence[Any]) -> None:
        self._engine = engine
        self._query = (
            select(*StepResult.__table__.columns)
            .join(TherapySession, TherapySession.id == StepResult.session_id)
            .where(*in_range)
        )

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return self._rows(self._query.order_by(StepResult.session_id, StepResult.repetition, StepResult.step))

    def of_session(self, session_id: int) -> list[dict[str, Any]]:
        """One session's, in order of repetition and step."""
        query = self._query.where(StepResult.session_id == session_id)
        return list(self._rows(query.order_by(StepResult.repetition, StepResult.step)))

    def size(self) -> tuple[int, int]:
        """How many rows there are, and the longest pose name's length in characters."""
        rows = self._query.subquery()
        query = select(func.count(), func.coalesce(func.max(func.length(rows.c.pose)), 0))
        with self._engine.connect() as connection:
            count, longest = connection.execute(query).one()
        return int(count), int(longest)

    def _rows(self, query: Select) -> Iterator[dict[str, Any]]:
        with self._engine.connect() as connection:
            for row in connection.execution_options(yield_per=ROWS_AT_ONCE).execute(query):
                yield _cleaned(_step_row(row))


@dataclass(frozen=True)
class SampleBlock:
    """One chunk of a session's samples as the exports write them: per channel (the chunk's own, in
    codec order), each tick's value rounded to 6 decimals, None for a dropout, the segment a whole number."""

    session_id: int
    columns: dict[str, list[Any]]
    count: int


class SampleRows:
    """Every sample of the sessions in range, session by session, chunk by chunk: each chunk read
    and decoded as it is written, CHUNKS_AT_ONCE fetched at a time. `progress(n, sessions)` is
    called as session n (from 0) begins."""

    def __init__(
        self, engine: Engine, session_ids: Sequence[int], in_range: Sequence[Any], progress: Progress | None = None
    ) -> None:
        self._engine = engine
        self._session_ids = list(session_ids)  # in the order of the sessions table
        self._in_range = in_range  # the same sessions, for the count
        self._progress = progress

    def __iter__(self) -> Iterator[SampleBlock]:
        for n, session_id in enumerate(self._session_ids):
            if self._progress:
                self._progress(n, len(self._session_ids))
            with self._engine.connect() as connection:
                chunks = connection.execution_options(yield_per=CHUNKS_AT_ONCE).execute(
                    select(SampleChunk.data, SampleChunk.channels, SampleChunk.sample_count, SampleChunk.t_start_s)
                    .where(SampleChunk.session_id == session_id)
                    .order_by(SampleChunk.seq)
                )
                for chunk in chunks:
                    yield SampleBlock(session_id, _sample_values(chunk), chunk.sample_count)

    def count(self) -> int:
        """How many samples there are."""
        if not self._session_ids:
            return 0
        query = (
            select(func.coalesce(func.sum(SampleChunk.sample_count), 0))
            .join(TherapySession, TherapySession.id == SampleChunk.session_id)
            .where(*self._in_range)
        )
        with self._engine.connect() as connection:
            return int(connection.execute(query).scalar_one())


#: The schedule and adherence tables cover the range's last SCHEDULE_WEEKS at most (five years,
#: from a Monday): they list each occurrence, and a schedule may have been given from 1900.
SCHEDULE_WEEKS = 261


@dataclass
class ExportData:
    patient_identifier: str
    start: datetime
    end: datetime
    deidentified: bool
    step_results: StepRows
    samples: SampleRows  # none unless asked for
    timezone: str = "UTC"  # the patient's: the zone of the range's days and of the report's times
    #: Every other table (TABLE_COLUMNS), held whole: a row or two a session.
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    progress: list[SessionProgress] = field(default_factory=list)


def export_range(
    first: date | None, last: date | None, record_start: datetime | None, now: datetime, zone: ZoneInfo
) -> tuple[datetime, datetime]:
    """[start, end) for the inclusive days --from and --to in the patient's zone.

    Defaults: from the record's first day (its first assignment or session), or the last day
    when the record starts later (a schedule that begins tomorrow), to today.
    """
    today = now.astimezone(zone).date()
    if first and last and first > last:
        raise InvalidRecordError(f"--from {first.isoformat()} is after --to {last.isoformat()}")
    if first and not last and first > today:
        raise InvalidRecordError(f"--from {first.isoformat()} is after today ({today.isoformat()} in {zone.key})")
    last = last or today
    first = first or min(record_start.astimezone(zone).date() if record_start else last, last)
    return local_days(first, last, zone)


def _clean(value: Any) -> Any:
    """JSON-able: non-finite floats become None, mappings get sorted keys."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in sorted(value.items())}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


class _Shifter:
    def __init__(self, shift: timedelta) -> None:
        self.shift = shift

    def at(self, value: datetime | None) -> str | None:
        return None if value is None else (value - self.shift).astimezone(UTC).isoformat()

    def day(self, value: date | None) -> str | None:
        return None if value is None else (value - self.shift).isoformat()


@dataclass
class _Record:
    """The patient's rows for the range, as the database gives them (`_gather`), before any projection;
    not the step results and samples (ExportData reads them as they are written)."""

    patient: Patient
    sessions: list[TherapySession]
    assignments: list[Assignment]
    protocols: list[ProtocolVersion]
    events: list[Row]
    comfort: list[Row]
    audit: list[AuditEntry]
    pseudonyms: dict[str, str]  # protocol name -> its de-identified name (empty unless de-identifying)
    progress: list[SessionProgress]
    schedule: list[Occurrence]


def collect(
    engine: Engine,
    identifier: str,
    start: datetime,
    end: datetime,
    *,
    deidentify: bool = False,
    with_samples: bool = False,
    now: datetime | None = None,
    progress: Progress | None = None,
) -> ExportData:
    """Gather the patient's record for sessions started in [start, end); the step results and
    the samples are read as they are written (`progress` is the samples', see SampleRows)."""
    now = now or datetime.now(UTC)
    zone = patient_zone(engine, identifier)
    record = _gather(engine, identifier, start, end, deidentify, now, zone)
    shift = date_shift(identifier) if deidentify else timedelta(0)
    s = _Shifter(shift)
    in_range = _in_range(record.patient, start, end)
    data = ExportData(
        pseudonym(identifier) if deidentify else identifier,
        start - shift,
        end - shift,
        deidentify,
        StepRows(engine, in_range),
        SampleRows(engine, [row.id for row in record.sessions] if with_samples else [], in_range, progress),
        zone.key,
        progress=record.progress,
    )
    by_id = {p.session_id: p for p in record.progress}
    t = data.tables
    t["patient"] = [_patient_row(record.patient, data.patient_identifier, deidentify, s)]
    t["protocol_versions"] = [_protocol_row(p, record.pseudonyms.get(p.name), s) for p in record.protocols]
    t["assignments"] = [_assignment_row(a, deidentify, shift, s) for a in record.assignments]
    t["sessions"] = [_session_row(row, by_id[row.id], deidentify, s) for row in record.sessions]
    t["safety_events"] = [event_row(e) for e in record.events]
    t["comfort_reports"] = [_comfort_row(c, deidentify, s) for c in record.comfort]
    t["schedule"] = [_occurrence_row(o, s) for o in record.schedule]
    t["adherence"] = [_adherence_row(w, shift) for w in weekly_adherence(record.schedule)]
    t["audit_log"] = [_audit_row(a, s) for a in record.audit]
    for name, rows in t.items():
        t[name] = [_cleaned(row) for row in rows]
    return data


def _in_range(patient: Patient, start: datetime, end: datetime) -> tuple[Any, ...]:
    """The patient's sessions started in [start, end)."""
    return (
        TherapySession.patient_id == patient.id,
        TherapySession.started_at >= start,
        TherapySession.started_at < end,
    )


def _cleaned(row: dict[str, Any]) -> dict[str, Any]:
    return {k: _clean(v) for k, v in row.items()}


def _gather(
    engine: Engine, identifier: str, start: datetime, end: datetime, deidentify: bool, now: datetime, zone: ZoneInfo
) -> _Record:
    """Every row the export needs, from the database: the audit log and pseudonyms only as asked."""
    patient = get_patient(engine, identifier)
    in_range = _in_range(patient, start, end)
    with record_session(engine) as orm:
        sessions = list(
            orm.scalars(select(TherapySession).where(*in_range).order_by(TherapySession.started_at, TherapySession.id))
        )
        assignments = list(
            orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id))
        )
        protocol_ids = sorted({a.protocol_version_id for a in assignments} | {r.protocol_version_id for r in sessions})
        protocols = list(
            orm.scalars(
                select(ProtocolVersion).where(ProtocolVersion.id.in_(protocol_ids)).order_by(ProtocolVersion.id)
            )
        )
        events = _rows(
            orm, SafetyEventRow, in_range, (SafetyEventRow.session_id, SafetyEventRow.t_s, SafetyEventRow.id)
        )
        comfort = _rows(orm, ComfortReport, in_range, (ComfortReport.session_id,))
        audit = [] if deidentify else _audit_entries(orm, patient.id, assignments, sessions, comfort)
        pseudonyms = protocol_pseudonyms(orm, patient.id) if deidentify else {}
    return _Record(
        patient,
        sessions,
        assignments,
        protocols,
        events,
        comfort,
        audit,
        pseudonyms,
        progress=patient_progress(engine, identifier, start, end, now, adherence=False).sessions,
        schedule=occurrences(engine, identifier, *_schedule_span(start, min(end, _end_of_today(now, zone)), zone), now),
    )


def _patient_row(patient: Patient, shown_identifier: str, deidentify: bool, s: _Shifter) -> dict[str, Any]:
    return {
        "identifier": shown_identifier,
        "name": None if deidentify else patient.name,
        "birth_date": None if deidentify else (patient.birth_date.isoformat() if patient.birth_date else None),
        "affected_hand": patient.affected_hand,
        "notes": None if deidentify else patient.notes,
        "created_at": s.at(patient.created_at),
    }


def _assignment_row(a: Assignment, deidentify: bool, shift: timedelta, s: _Shifter) -> dict[str, Any]:
    return {
        "id": a.id,
        "global_id": None if deidentify else a.global_id,
        "protocol_version_id": a.protocol_version_id,
        "rrule": shifted_rule(a.rrule, shift),
        "timezone": a.timezone,
        "starts_at": s.at(a.starts_at),
        "ends_at": s.at(a.ends_at),
        "created_at": s.at(a.created_at),
    }


def _step_row(r: Row) -> dict[str, Any]:
    return {
        "session_id": r.session_id,
        "repetition": r.repetition,
        "step": r.step,
        "pose": r.pose,
        **{f"target_{j}_deg": getattr(r, f"target_{j}_deg") for j in JOINTS},
        "reached": r.reached,
        "time_to_reach_s": r.time_to_reach_s,
        "max_overshoot_deg": r.max_overshoot_deg,
        "mean_error_deg": r.mean_error_deg,
        **{f"held_{j}_deg": getattr(r, f"held_{j}_deg") for j in JOINTS},
        **{f"error_{j}_deg": _difference(getattr(r, f"held_{j}_deg"), getattr(r, f"target_{j}_deg")) for j in JOINTS},
        **{f"past_{j}_deg": getattr(r, f"past_{j}_deg") for j in JOINTS},
    }


def _difference(held: float | None, target: float) -> float | None:
    """Held minus target, rounded as the record keeps angles (None before per-joint figures)."""
    return None if held is None else round(held - target, 3)


def event_row(e) -> dict[str, Any]:
    return {
        "session_id": e.session_id,
        "t_s": e.t_s,
        "reason": e.reason,
        "action": e.action,
        "message": e.message,
        "values": _clean(e.values),
        "channel": e.channel,
        "joint": e.joint,
    }


def _comfort_row(c: Row, deidentify: bool, s: _Shifter) -> dict[str, Any]:
    return {
        "session_id": c.session_id,
        "pain": c.pain,
        "note": None if deidentify else c.note,
        "reported_at": s.at(c.reported_at),
    }


def _occurrence_row(o: Occurrence, s: _Shifter) -> dict[str, Any]:
    return {
        "assignment_id": o.assignment_id,
        "due_at": s.at(o.due_at),
        "local_day": s.day(o.local_day),
        "state": o.state,
        "session_id": o.session_id,
    }


def _adherence_row(w: WeekAdherence, shift: timedelta) -> dict[str, Any]:
    return {
        "iso_week": _shifted_week(w.iso_year, w.iso_week, shift),
        "scheduled": w.scheduled,
        "done": w.done,
        "overdue": w.overdue,
        "adherence": w.ratio,
    }


def _audit_row(a: AuditEntry, s: _Shifter) -> dict[str, Any]:
    return {
        "at": s.at(a.at),
        "actor": a.actor,
        "table": a.table_name,
        "row_id": a.row_id,
        "action": a.action,
        "changes": _clean(a.changes),
    }


def _protocol_row(version: ProtocolVersion, shown_name: str | None, s: _Shifter) -> dict[str, Any]:
    """A stored protocol version; de-identified, under `shown_name`, without its description and
    without its content's hash, which would confirm a guess at the real name."""
    row = {
        "id": version.id,
        "name": version.name,
        "version": version.version,
        "content_sha256": version.content_sha256,
        "content": _clean(version.content),
        "created_at": s.at(version.created_at),
    }
    if shown_name is None:
        return row
    return row | {
        "name": shown_name,
        "content_sha256": None,
        "content": _clean(deidentified_content(version.content, shown_name)),
    }


def _schedule_span(start: datetime, end: datetime, zone: ZoneInfo) -> tuple[datetime, datetime]:
    """[start, end), or its last SCHEDULE_WEEKS from a Monday when it is longer."""
    first = (end.astimezone(zone) - timedelta(weeks=SCHEDULE_WEEKS)).date()
    monday = first - timedelta(days=first.weekday())
    return max(start, local_days(monday, monday, zone)[0]), end


def _end_of_today(now: datetime, zone: ZoneInfo) -> datetime:
    today = now.astimezone(zone).date()
    return local_days(today, today, zone)[1]


def _shifted_week(year: int, week: int, shift: timedelta) -> str:
    monday = date.fromisocalendar(year, week, 1) - shift
    iso = monday.isocalendar()
    return f"{iso.year}-W{iso.week:02d}"


def _session_row(row: TherapySession, progress: SessionProgress, deidentify: bool, s: _Shifter) -> dict[str, Any]:
    """A session with its progress figures; its `global_id` (the same in the home's and the clinic's
    record: docs/record.md) is left out of a de-identified export, which it would link to both."""
    return {
        "id": row.id,
        "global_id": None if deidentify else row.global_id,
        "assignment_id": row.assignment_id,
        "protocol_version_id": row.protocol_version_id,
        "scheduled_at": s.at(row.scheduled_at),
        "started_at": s.at(row.started_at),
        "ended_at": s.at(row.ended_at),
        "status": row.status or "recording",
        "rig": row.rig,
        "controller": row.controller,
        "controller_params": row.controller_params,
        "controlled_joints": ",".join(row.controlled_joints),
        "software_version": row.software_version,
        "sample_count": row.sample_count,
        "recorded_s": row.recorded_s,
        **{f"{j}_flexion_max_deg": progress.flexion_max_deg[j] for j in JOINTS},
        **{f"{j}_extension_min_deg": progress.extension_min_deg[j] for j in JOINTS},
        "total_passive_motion_deg": progress.total_passive_motion_deg,
        "tracking_error_deg": row.tracking_error_deg,
        "max_overshoot_deg": row.max_overshoot_deg,
        "pain": progress.pain,
    }


def _rows(orm, model, in_range, order) -> list:
    """Plain rows (attribute access) of a per-session table for the sessions in range, in order."""
    query = (
        select(*model.__table__.columns)
        .join(TherapySession, TherapySession.id == model.session_id)
        .where(*in_range)
        .order_by(*order)
    )
    return orm.execute(query).all()


def _audit_entries(orm, patient_id, assignments, sessions, comfort) -> list[AuditEntry]:
    wanted = {("patients", str(patient_id))} | {("assignments", str(a.id)) for a in assignments}
    wanted |= {("sessions", str(r.id)) for r in sessions} | {("comfort_reports", str(c.id)) for c in comfort}
    tables = sorted({table for table, _ in wanted})
    query = select(AuditEntry).where(AuditEntry.table_name.in_(tables)).order_by(AuditEntry.id)
    # Every patient's rows of these tables pass by (a clinic's record has many): read a few at a time.
    rows = orm.scalars(query.execution_options(yield_per=ROWS_AT_ONCE))
    return [row for row in rows if (row.table_name, row.row_id) in wanted]


def _sample_values(chunk: Row) -> dict[str, list[Any]]:
    """Per channel, each tick: rounded to 6 decimals, None for a dropout, the segment a whole number."""
    columns = decode_rounded(chunk.data, chunk.channels, chunk.sample_count, chunk.t_start_s)
    if "segment" in columns:
        columns["segment"] = [None if v is None else int(v) for v in columns["segment"]]
    return columns


SAMPLE_COLUMNS = ["session_id", *REQUIRED, *[f"true_deg.{j}" for j in JOINTS]]
_JOINT_FIGURES = [f"{j}_flexion_max_deg" for j in JOINTS] + [f"{j}_extension_min_deg" for j in JOINTS]
#: Every table's columns, in order (the CSV headers, also of empty tables).
TABLE_COLUMNS: dict[str, list[str]] = {
    "patient": ["identifier", "name", "birth_date", "affected_hand", "notes", "created_at"],
    "protocol_versions": ["id", "name", "version", "content_sha256", "content", "created_at"],
    "assignments": [
        "id",
        "global_id",
        "protocol_version_id",
        "rrule",
        "timezone",
        "starts_at",
        "ends_at",
        "created_at",
    ],
    "sessions": [
        "id",
        "global_id",
        "assignment_id",
        "protocol_version_id",
        "scheduled_at",
        "started_at",
        "ended_at",
        "status",
        "rig",
        "controller",
        "controller_params",
        "controlled_joints",
        "software_version",
        "sample_count",
        "recorded_s",
        *_JOINT_FIGURES,
        "total_passive_motion_deg",
        "tracking_error_deg",
        "max_overshoot_deg",
        "pain",
    ],
    "step_results": [
        "session_id",
        "repetition",
        "step",
        "pose",
        *[f"target_{j}_deg" for j in JOINTS],
        "reached",
        "time_to_reach_s",
        "max_overshoot_deg",
        "mean_error_deg",
        *[f"held_{j}_deg" for j in JOINTS],
        *[f"error_{j}_deg" for j in JOINTS],
        *[f"past_{j}_deg" for j in JOINTS],
    ],
    "safety_events": ["session_id", "t_s", "reason", "action", "message", "values", "channel", "joint"],
    "comfort_reports": ["session_id", "pain", "note", "reported_at"],
    "schedule": ["assignment_id", "due_at", "local_day", "state", "session_id"],
    "adherence": ["iso_week", "scheduled", "done", "overdue", "adherence"],
    "audit_log": ["at", "actor", "table", "row_id", "action", "changes"],
    "samples": SAMPLE_COLUMNS,
}
