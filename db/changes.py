"""What changed in the record since a screen read it: a stamp per patient of what the therapist's
screens show, so an open app reads again only when, and only for whom, something changed.

A session begun or ended (whoever recorded it: `run --patient`, the patient app, a spool
replayed, a sync received), a comfort report, a device's push or revocation, a review, a
patient added or renamed: each changes that patient's stamp. A handful of grouped queries over
indexed keys, however many sessions; no session's rows are read. Comparing two stamps says
which patients changed (`changed_patients`).
"""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError

from db.engine import translate_database_error
from db.models import ComfortReport, Device, Patient, PatientReview, TherapySession

#: Per patient identifier: a tuple that differs whenever what the screens show of them does.
Stamp = dict[str, tuple]


def record_stamp(engine: Engine) -> Stamp:
    """Every patient's stamp now; RecordError (one line) when the record cannot be read."""
    session = TherapySession
    queries = (
        select(
            session.patient_id,
            func.count(),
            func.max(session.id),
            func.count(session.ended_at),  # a session that ended (the newest may not end last)
            func.max(session.ended_at),
            func.max(session.received_at),
        ).group_by(session.patient_id),
        select(session.patient_id, func.count(), func.max(ComfortReport.id))
        .join(ComfortReport, ComfortReport.session_id == session.id)
        .group_by(session.patient_id),
        select(Device.patient_id, func.count(), func.count(Device.revoked_at), func.max(Device.last_push_at)).group_by(
            Device.patient_id
        ),
        select(PatientReview.patient_id, func.max(PatientReview.id)).group_by(PatientReview.patient_id),
    )
    try:
        with engine.connect() as connection:
            patients = connection.execute(select(Patient.id, Patient.identifier, Patient.name)).all()
            parts = [{row[0]: tuple(row[1:]) for row in connection.execute(query)} for query in queries]
    except DBAPIError as error:
        raise translate_database_error(engine, error) from None
    return {identifier: (name, *(part.get(pid) for part in parts)) for pid, identifier, name in patients}


def changed_patients(before: Stamp, after: Stamp) -> frozenset[str]:
    """The patients whose stamp differs (added ones included)."""
    return frozenset(p for p in before.keys() | after.keys() if before.get(p) != after.get(p))
