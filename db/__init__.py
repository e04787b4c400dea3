"""The session record: database, recording, schedules, progress and exports (docs/record.md).

Imports protocols only (never exo_driver, app or textual). The names below are what the
command line and the apps use; each module's docstring says more.
"""

import importlib

#: Each public name and the module it lives in, imported when first asked for (PEP 562): the
#: command line's error handling needs db.errors at every start, SQLAlchemy only when a command
#: opens the record.
_HOMES = {
    "database_url": "engine",
    "open_database": "database",
    "DatabaseUnavailableError": "errors",
    "InvalidRecordError": "errors",
    "NewerSchemaError": "errors",
    "NotFoundError": "errors",
    "RecordError": "errors",
    "SessionRecorder": "recorder",
    "sweep_unfinished_sessions": "session_end",
    **dict.fromkeys(
        (
            "add_patient",
            "assign_protocol",
            "change_assignment",
            "end_assignment",
            "get_clinician",
            "get_patient",
            "list_clinicians",
            "list_patients",
            "patient_assignments",
            "patient_sessions",
            "protocol_versions",
            "record_comfort",
            "session_samples",
            "store_protocol_version",
            "update_patient",
        ),
        "store",
    ),
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'db' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"db.{_HOMES[name]}"), name)
    globals()[name] = value
    return value
