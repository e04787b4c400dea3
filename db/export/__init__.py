"""Exporting a patient's record: CSV (zip), JSON, FHIR R4 bundle, PDF report, iCalendar schedule.

`export_patient` writes through protocols.atomic_write: a failed export leaves nothing behind,
an existing file is replaced only by a complete one, and never the record (db.record_files).
The writers write as they read (db.export.collect): the file grows, the memory does not.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, date, datetime
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.engine import Engine

from db.audit import record_session
from db.export.collect import ExportData, collect, export_range
from db.models import Assignment, TherapySession
from db.record_files import protected_files
from db.schedule import patient_zone, schedule_ics
from db.store import get_patient
from protocols.atomic_write import check_output, write_atomically

FORMATS = ("csv", "json", "fhir", "report", "ics")


def _writer(fmt: str) -> Callable:
    if fmt == "csv":
        from db.export.tabular import write_csv_zip as writer
    elif fmt == "json":
        from db.export.tabular import write_json as writer
    elif fmt == "fhir":
        from db.export.fhir import write_fhir as writer
    elif fmt == "report":
        from db.export.report import write_report as writer
    else:
        raise ValueError(f"unknown export format {fmt!r}; choose from {', '.join(FORMATS)}")
    return writer


def _record_start(engine: Engine, identifier: str) -> datetime | None:
    """The earliest assignment start or session start of the patient (None for an empty record)."""
    patient = get_patient(engine, identifier)
    with record_session(engine) as orm:
        firsts = [
            orm.scalar(select(func.min(Assignment.starts_at)).where(Assignment.patient_id == patient.id)),
            orm.scalar(select(func.min(TherapySession.started_at)).where(TherapySession.patient_id == patient.id)),
        ]
    known = [f for f in firsts if f is not None]
    return min(known) if known else None


def gather(
    engine: Engine,
    identifier: str,
    *,
    first: date | None = None,
    last: date | None = None,
    deidentify: bool = False,
    with_samples: bool = False,
    now: datetime | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ExportData:
    """The patient's record for the inclusive days [first, last] in the patient's zone (db.schedule.patient_zone)."""
    now = now or datetime.now(UTC)
    start, end = export_range(first, last, _record_start(engine, identifier), now, patient_zone(engine, identifier))
    return collect(
        engine, identifier, start, end, deidentify=deidentify, with_samples=with_samples, now=now, progress=progress
    )


def export_patient(
    engine: Engine,
    identifier: str,
    fmt: str,
    path: Path,
    *,
    first: date | None = None,
    last: date | None = None,
    deidentify: bool = False,
    with_samples: bool = False,
    now: datetime | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the patient's record for the inclusive days [first, last] (the patient's) to `path` in `fmt`.

    A path that may not be written (the record among them) is refused before the record is read.
    The file is its owner's alone (0600) unless de-identified: it names the patient (docs/security.md)."""
    protected = protected_files(engine.url)
    check_output(path, protected=protected)
    identifier = get_patient(engine, identifier).identifier  # as written: its pseudonym and date shift derive from it
    if fmt == "ics":
        payload = schedule_ics(engine, identifier, deidentify=deidentify)
        return write_atomically(path, lambda out: out.write(payload), protected=protected, private=not deidentify)
    writer = _writer(fmt)
    report = progress or (lambda done, total: None)
    report(0, 2)  # two halves: gathering the record, then writing the file (the samples' sessions as they pass)
    data = gather(
        engine,
        identifier,
        first=first,
        last=last,
        deidentify=deidentify,
        with_samples=with_samples,
        now=now,
        progress=lambda done, total: report(total + done, 2 * total),
    )
    report(1, 2)
    written = write_atomically(path, lambda out: writer(data, out), protected=protected, private=not deidentify)
    report(2, 2)
    return written
