"""The session record: database, recording, schedules, progress and exports (docs/record.md).

Imports protocols only (never exo_driver, app or textual). The names below are what the
command line and the apps use; each module's docstring says more.
"""

from db.database import database_url, open_database
from db.errors import DatabaseUnavailableError, InvalidRecordError, NewerSchemaError, NotFoundError, RecordError
from db.recorder import SessionRecorder, sweep_unfinished_sessions
from db.store import (
    add_clinician, add_patient, assign_protocol, get_clinician, get_patient, list_clinicians, list_patients,
    patient_assignments, patient_sessions, protocol_versions, record_comfort, session_samples,
    set_clinician_passphrase_hash, store_protocol_version, update_patient,
)

__all__ = [
    "DatabaseUnavailableError", "InvalidRecordError", "NewerSchemaError", "NotFoundError", "RecordError",
    "SessionRecorder", "add_clinician", "add_patient", "assign_protocol", "database_url", "get_clinician",
    "get_patient", "list_clinicians", "list_patients", "set_clinician_passphrase_hash", "update_patient", "open_database", "patient_assignments", "patient_sessions", "protocol_versions",
    "record_comfort", "session_samples", "store_protocol_version", "sweep_unfinished_sessions",
]
