"""Every change to the record, and who made it: an ORM flush listener writes the audit log.

All writes that a person or the app makes go through `record_session(engine, actor)`. The
recorder's high-rate appends (sample chunks, safety events, step results) are not audited row
by row: the session row they belong to is, when it starts and when it ends.
"""

from __future__ import annotations

import getpass
import os
from datetime import UTC, date, datetime
from typing import Any

from sqlalchemy import event, insert, inspect
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from db.errors import InvalidRecordError
from db.models import (
    Assignment,
    AuditEntry,
    Clinician,
    ClinicianKey,
    ComfortReport,
    Patient,
    ProtocolVersion,
    TherapySession,
)

AUDITED = (Patient, Clinician, ClinicianKey, ProtocolVersion, Assignment, TherapySession, ComfortReport)
#: Columns whose values the log names as changed but never copies (a passphrase hash is a secret too).
REDACTED_COLUMNS = frozenset({"passphrase_hash", "sealed_private_key"})
REDACTED = "(redacted)"
#: Login bookkeeping: its events ("failed", "locked", "unlock") are logged as such (log_event), not as updates.
QUIET_COLUMNS = frozenset({"failed_logins", "last_failed_at", "locked_at"})
#: What a stored protocol version may still gain: the signature of a version made before signing.
SIGNATURE_COLUMNS = frozenset({"signed_by_key_id", "signature"})


class RecordSession(Session):
    """An ORM session whose flushes are written to the audit log under `info["actor"]`."""


def default_actor() -> str:
    """The person at the keyboard: EXO_SESSION_ACTOR, else the login name."""
    try:
        return os.environ.get("EXO_SESSION_ACTOR") or getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


def record_session(engine: Engine, actor: str | None = None) -> RecordSession:
    return RecordSession(engine, info={"actor": actor or default_actor()}, expire_on_commit=False)


def _jsonable(value: Any) -> Any:
    if isinstance(value, (datetime, date)):
        return value.isoformat()
    return value


def _logged(key: str, value: Any) -> Any:
    if key in REDACTED_COLUMNS and value is not None:
        return REDACTED
    return _jsonable(value)


def _columns(obj) -> dict[str, Any]:
    mapper = inspect(obj).mapper
    return {c.key: _logged(c.key, getattr(obj, c.key)) for c in mapper.column_attrs}


def _changes(obj) -> dict[str, Any]:
    state = inspect(obj)
    changed = {}
    for attr in state.mapper.column_attrs:
        history = state.attrs[attr.key].history
        if history.has_changes() and attr.key not in QUIET_COLUMNS:
            old = history.deleted[0] if history.deleted else None
            new = history.added[0] if history.added else None
            changed[attr.key] = {"old": _logged(attr.key, old), "new": _logged(attr.key, new)}
    return changed


def _only_signed(version: ProtocolVersion) -> bool:
    """Whether the only change to a stored version is a first signature (re-signing at set-up)."""
    changes = _changes(version)
    return set(changes) <= SIGNATURE_COLUMNS and all(c["old"] is None for c in changes.values())


def log_event(orm: Session, row: Any, action: str, changes: dict[str, Any] | None = None) -> None:
    """An audit row for what is not a column change: a login, a failed one, a lock, a refused prescription."""
    orm.add(
        AuditEntry(
            at=datetime.now(UTC),
            actor=orm.info.get("actor") or "unknown",
            table_name=row.__tablename__,
            row_id=str(row.id),
            action=action,
            changes=changes or {},
        )
    )


@event.listens_for(RecordSession, "before_flush")
def _collect(session: Session, flush_context, instances) -> None:
    pending = session.info.setdefault("audit_pending", [])
    for obj in session.dirty:
        if isinstance(obj, ProtocolVersion) and not _only_signed(obj):
            raise InvalidRecordError(
                f"protocol {obj.name} version {obj.version} is immutable: store the edit as a new version"
            )
        if isinstance(obj, AUDITED) and (changes := _changes(obj)):
            pending.append(("update", obj, changes))
    for obj in session.deleted:
        if isinstance(obj, AUDITED):
            pending.append(("delete", obj, _columns(obj)))
    for obj in session.new:
        if isinstance(obj, AUDITED):
            pending.append(("insert", obj, None))


@event.listens_for(RecordSession, "after_flush")
def _write(session: Session, flush_context) -> None:
    pending = session.info.pop("audit_pending", [])
    if not pending:
        return
    now = datetime.now(UTC)
    rows = [
        {
            "at": now,
            "actor": session.info.get("actor") or "unknown",
            "table_name": obj.__tablename__,
            "row_id": str(inspect(obj).identity[0] if inspect(obj).identity else getattr(obj, "id", "")),
            "action": action,
            "changes": changes if changes is not None else _columns(obj),
        }
        for action, obj, changes in pending
    ]
    session.connection().execute(insert(AuditEntry), rows)
