"""What an export holds: a patient's record as plain tables, optionally de-identified.

Every format is written from this one `ExportData`, so they agree with each other. Rows are in
a fixed order and hold only JSON-able values (NaN becomes None), so the same record always
gives the same bytes. Timestamps are ISO 8601 in UTC; the days of the range and of the schedule
are the patient's (`timezone`, db.schedule.patient_zone).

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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, timedelta
from typing import Any
from zoneinfo import ZoneInfo

from sqlalchemy import select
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
from db.samples import REQUIRED, Columns, decode_chunk
from db.schedule import Occurrence, WeekAdherence, local_days, occurrences, patient_zone, weekly_adherence
from db.store import get_patient
from protocols.records import JOINTS

Progress = Callable[[int, int], None]
#: The schedule and adherence tables cover the range's last SCHEDULE_WEEKS at most (five years,
#: from a Monday): they list each occurrence, and a schedule may have been given from 1900.
SCHEDULE_WEEKS = 261


@dataclass
class ExportData:
    patient_identifier: str
    start: datetime
    end: datetime
    deidentified: bool
    timezone: str = "UTC"  # the patient's: the zone of the range's days and of the report's times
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
    """The patient's rows for the range, as the database gives them (`_gather`), before any projection."""

    patient: Patient
    sessions: list[TherapySession]
    assignments: list[Assignment]
    protocols: list[ProtocolVersion]
    steps: list[Row]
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
    """Gather the patient's record for sessions started in [start, end)."""
    now = now or datetime.now(UTC)
    zone = patient_zone(engine, identifier)
    record = _gather(engine, identifier, start, end, deidentify, now, zone)
    shift = date_shift(identifier) if deidentify else timedelta(0)
    s = _Shifter(shift)
    data = ExportData(
        pseudonym(identifier) if deidentify else identifier,
        start - shift,
        end - shift,
        deidentify,
        zone.key,
        progress=record.progress,
    )
    by_id = {p.session_id: p for p in record.progress}
    t = data.tables
    t["patient"] = [_patient_row(record.patient, data.patient_identifier, deidentify, s)]
    t["protocol_versions"] = [_protocol_row(p, record.pseudonyms.get(p.name), s) for p in record.protocols]
    t["assignments"] = [_assignment_row(a, deidentify, shift, s) for a in record.assignments]
    t["sessions"] = [_session_row(row, by_id[row.id], deidentify, s) for row in record.sessions]
    t["step_results"] = [_step_row(r) for r in record.steps]
    t["safety_events"] = [event_row(e) for e in record.events]
    t["comfort_reports"] = [_comfort_row(c, deidentify, s) for c in record.comfort]
    t["schedule"] = [_occurrence_row(o, s) for o in record.schedule]
    t["adherence"] = [_adherence_row(w, shift) for w in weekly_adherence(record.schedule)]
    t["audit_log"] = [_audit_row(a, s) for a in record.audit]
    session_ids = [row.id for row in record.sessions]
    t["samples"] = (
        [
            _sample_row(session_id, columns, k)
            for session_id, columns, count in _sample_chunks(engine, session_ids, progress)
            for k in range(count)
        ]
        if with_samples
        else []
    )
    for name, rows in t.items():
        t[name] = [{k: _clean(v) for k, v in row.items()} for row in rows]
    return data


def _gather(
    engine: Engine, identifier: str, start: datetime, end: datetime, deidentify: bool, now: datetime, zone: ZoneInfo
) -> _Record:
    """Every row the export needs, from the database: the audit log and pseudonyms only as asked."""
    patient = get_patient(engine, identifier)
    in_range = (
        TherapySession.patient_id == patient.id,
        TherapySession.started_at >= start,
        TherapySession.started_at < end,
    )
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
        steps = _rows(orm, StepResult, in_range, (StepResult.session_id, StepResult.repetition, StepResult.step))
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
        steps,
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
    rows = orm.scalars(select(AuditEntry).where(AuditEntry.table_name.in_(tables)).order_by(AuditEntry.id)).all()
    return [row for row in rows if (row.table_name, row.row_id) in wanted]


def _sample_chunks(
    engine: Engine, session_ids: list[int], progress: Progress | None
) -> Iterator[tuple[int, Columns, int]]:
    """Each session's chunks decoded, in order: (session id, columns, sample count), session by session."""
    for n, session_id in enumerate(session_ids):
        if progress:
            progress(n, len(session_ids))
        with engine.connect() as connection:
            chunks = connection.execute(
                select(SampleChunk.data, SampleChunk.channels, SampleChunk.sample_count, SampleChunk.t_start_s)
                .where(SampleChunk.session_id == session_id)
                .order_by(SampleChunk.seq)
            ).all()
        for chunk in chunks:
            yield session_id, decode_chunk(*chunk), chunk.sample_count


def _sample_row(session_id: int, columns: Columns, k: int) -> dict[str, Any]:
    """Tick k of a chunk: NaN (a dropout) as None, the segment as a whole number."""
    row: dict[str, Any] = {"session_id": session_id}
    for name in columns:
        value = float(columns[name][k])
        row[name] = int(value) if name == "segment" else (None if math.isnan(value) else round(value, 6))
    return row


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
