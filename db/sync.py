"""What moves between a home record and the clinic's: sessions up, prescriptions down. No HTTP here.

The home record (SQLite) is the truth for its sessions; the clinic's (PostgreSQL) for
prescriptions, profiles and clinicians. A session and an assignment carry a global id (a uuid4
made where they were born), so the same push twice is one row, and a pull is one row at home
however often it comes. A session goes up in two steps: its sample chunks staged in batches
under the pushing device (a cut connection resumes from what the clinic has), then its bundle,
which the clinic checks against the staged chunks and stores, session and all, in one
transaction. Prescriptions come down as a bundle of signed rows that is verified against the
clinic's root key pinned at enrolment before anything is written (docs/security.md).

Home: `link_clinic`, `clinic_link`, `note_sync`, `unsynced_sessions`, `session_bundle`,
`session_chunks`, `mark_synced`, `apply_prescription_bundle`. Clinic, each refusing anything
outside the device's patient (`OutOfScope`): `upload_state`, `stage_chunks`, `complete_upload`,
`prescription_bundle`.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import math
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, date, datetime
from typing import Any

from sqlalchemy import JSON as JSONType
from sqlalchemy import (
    Boolean,
    Date,
    Float,
    Integer,
    LargeBinary,
    String,
    Table,
    delete,
    func,
    insert,
    literal,
    or_,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.audit import log_event, record_session
from db.devices import DeviceScope
from db.engine import begin_writing
from db.errors import InvalidRecordError, NotFoundError, RecordError
from db.identifiers import find_identified, same_identifier
from db.models import (
    Assignment,
    Clinician,
    ClinicianKey,
    ComfortReport,
    Device,
    Patient,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StagedChunk,
    StepResult,
    TherapySession,
)
from db.models import ClinicLink as ClinicLinkRow
from db.prescriptions import content_sha256, prescription_problem, statement_time
from db.store import HANDS, check_identifier, check_name
from db.types import UTCDateTime
from protocols import signing

BUNDLE_FORMAT = 1
SYNC_ACTOR = "exo-session sync"
#: Session columns a bundle leaves out: the record's own row ids and its sync bookkeeping.
SESSION_LOCAL = frozenset(
    {"id", "patient_id", "protocol_version_id", "assignment_id", "device_id", "synced_at", "received_at"}
)
_PER_SESSION = frozenset({"id", "session_id"})
_CHUNK_KEY = frozenset({"session_id", "seq", "data"})
FINISHED = ("completed", "stopped", "tripped", "interrupted")
MAX_SEQ = 10_000_000
_MAX_CHAIN = 32


class OutOfScope(InvalidRecordError):
    """A device asked for, or sent, what is not its patient's: refused, nothing read or changed."""


class SyncConflict(InvalidRecordError):
    """What a device sent disagrees with what the clinic holds (a chunk with other bytes, chunks missing)."""


class BundleRefused(InvalidRecordError):
    """A session bundle or chunk that is malformed: one line naming the field."""


class PrescriptionBundleRefused(RecordError):
    """A prescription bundle that does not verify against the pinned root key: nothing was written."""

    bad_input = True

    def __init__(self, reason: str) -> None:
        super().__init__(f"the clinic's prescriptions were refused: {reason}")
        self.reason = reason


@dataclass(frozen=True)
class ClinicLink:
    """The home record's clinic: where it is, this device's token, the pinned CA and root key, the last sync."""

    server_url: str
    ca_pem: str | None
    device_token: str
    patient_identifier: str
    root_public_key: str
    enrolled_at: datetime
    last_sync_at: datetime | None
    last_attempt_at: datetime | None
    last_error: str | None
    revoked_at: datetime | None


@dataclass(frozen=True)
class ChunkRecord:
    """One sample chunk in transit: its seq, its other columns (`meta`) and the blob, byte for byte."""

    seq: int
    meta: dict[str, Any]
    data: bytes

    def to_json(self) -> dict[str, Any]:
        return {"seq": self.seq, "meta": self.meta, "data": base64.b64encode(self.data).decode("ascii")}

    @classmethod
    def from_json(cls, value: Any) -> ChunkRecord:
        """A chunk as `to_json` wrote it; BundleRefused naming what is wrong."""
        if not isinstance(value, dict) or set(value) != {"seq", "meta", "data"}:
            raise BundleRefused("chunk: give an object with seq, meta and data")
        if not isinstance(value["data"], str):
            raise BundleRefused("chunk data: give the blob as base64 text")
        try:
            data = base64.b64decode(value["data"].encode("ascii"), validate=True)
        except (binascii.Error, UnicodeEncodeError):
            raise BundleRefused("chunk data: not base64") from None
        chunk = cls(value["seq"], value["meta"], data)
        _checked_chunk(chunk)
        return chunk


@dataclass(frozen=True)
class UploadState:
    """What the clinic has of a session: all of it (`complete`), or these staged chunks."""

    complete: bool
    staged_seqs: list[int]


@dataclass(frozen=True)
class AppliedCounts:
    """Rows a prescription bundle added or changed at home (0 everywhere: nothing new)."""

    clinicians: int = 0
    keys: int = 0
    protocol_versions: int = 0
    assignments: int = 0
    patient: int = 0

    @property
    def total(self) -> int:
        return self.clinicians + self.keys + self.protocol_versions + self.assignments + self.patient


# --- JSON for rows ------------------------------------------------------------------------------


def _aware_time(value: Any) -> datetime | None:
    """An ISO 8601 text with its UTC offset as a UTC datetime; None for anything else (a bundle's times)."""
    try:
        parsed = datetime.fromisoformat(value) if isinstance(value, str) else None
    except ValueError:
        return None
    return parsed.astimezone(UTC) if parsed is not None and parsed.tzinfo is not None else None


def _utc_text(value: datetime) -> str:
    return value.astimezone(UTC).isoformat()


def _json_value(value: Any) -> Any:
    if isinstance(value, datetime):
        return _utc_text(value)
    if isinstance(value, date):
        return value.isoformat()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _row_json(table: Table, row: Mapping[str, Any], leave_out: Iterable[str]) -> dict[str, Any]:
    skip = set(leave_out)
    return {c.name: _json_value(row[c.name]) for c in table.columns if c.name not in skip}


#: A column's kind for `_column_value`, in the order its checks go (UTCDateTime before anything else).
_KINDS = (
    (UTCDateTime, "time"),
    (Date, "date"),
    (Boolean, "bool"),
    (Integer, "int"),
    (Float, "float"),
    (String, "text"),  # Text too
    (JSONType, "json"),
    (LargeBinary, "bytes"),
)
#: (table, columns left out) -> the columns a row as JSON carries, each with its kind, and their names:
#: found once, not for each of a pushed session's hundreds of chunks.
_SENT_COLUMNS: dict[tuple[str, frozenset[str]], tuple[list[tuple[Any, str]], frozenset[str]]] = {}


def _kind(column) -> str:
    return next((name for kind, name in _KINDS if isinstance(column.type, kind)), "unsendable")


def _column_value(column, value: Any, what: str, kind: str | None = None) -> Any:
    """`value` checked against the column (of `kind`, `_kind(column)` if not given); BundleRefused naming it."""
    if value is None:
        if not column.nullable:
            raise BundleRefused(f"{what} {column.name}: required, and missing")
        return None
    kind = kind or _kind(column)
    if kind == "float":
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        return _bad(f"{what} {column.name}", "a finite number")
    if kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        return _bad(f"{what} {column.name}", "a whole number")
    if kind == "text":
        length = column.type.length
        if not isinstance(value, str) or (length is not None and len(value) > length):
            return _bad(f"{what} {column.name}", f"text of at most {length} characters" if length else "text")
        return value
    if kind == "time":
        parsed = _aware_time(value)
        if parsed is None:
            raise BundleRefused(f"{what} {column.name}: give an ISO 8601 time with its UTC offset")
        return parsed
    if kind == "date":
        try:
            return (
                date.fromisoformat(value)
                if isinstance(value, str)
                else _bad(f"{what} {column.name}", "an ISO 8601 date")
            )
        except ValueError:
            return _bad(f"{what} {column.name}", "an ISO 8601 date")
    if kind == "bool":
        return value if isinstance(value, bool) else _bad(f"{what} {column.name}", "true or false")
    if kind == "json":
        return value
    if kind == "bytes":
        return value if isinstance(value, bytes) else _bad(f"{what} {column.name}", "bytes")
    raise BundleRefused(f"{what} {column.name}: cannot be sent")  # pragma: no cover - every column's kind is above


def _bad(name: str, allowed: str):
    raise BundleRefused(f"{name}: give {allowed}")


def _sent_columns(table: Table, leave_out: Iterable[str]) -> tuple[list[tuple[Any, str]], frozenset[str]]:
    key = (table.name, frozenset(leave_out))
    found = _SENT_COLUMNS.get(key)
    if found is None:
        columns = [(c, _kind(c)) for c in table.columns if c.name not in key[1]]
        found = _SENT_COLUMNS[key] = (columns, frozenset(c.name for c, _ in columns))
    return found


def _row_from_json(table: Table, data: Any, leave_out: Iterable[str], what: str) -> dict[str, Any]:
    """Column values from a row as `_row_json` wrote it, each checked against its column."""
    if not isinstance(data, dict):
        raise BundleRefused(f"{what}: give an object")
    columns, names = _sent_columns(table, leave_out)
    if not names.issuperset(data):
        raise BundleRefused(f"{what}: unknown field {sorted(set(data) - names)[0]!r}")
    return {c.name: _column_value(c, data.get(c.name), what, kind) for c, kind in columns}


def _checked_global_id(value: Any, what: str = "session global_id") -> str:
    try:
        if isinstance(value, str) and len(value) == 36 and str(uuid.UUID(value)) == value.lower():
            return value.lower()
    except ValueError:
        pass
    raise BundleRefused(f"{what}: give a UUID such as 0f8fad5b-d9cb-469f-a165-70867728950e")


def _checked_chunk(chunk: ChunkRecord) -> dict[str, Any]:
    if isinstance(chunk.seq, bool) or not isinstance(chunk.seq, int) or not 0 <= chunk.seq < MAX_SEQ:
        raise BundleRefused(f"chunk seq {chunk.seq!r}: give a whole number from 0 to {MAX_SEQ - 1}")
    if not isinstance(chunk.data, bytes) or not chunk.data:
        raise BundleRefused(f"chunk {chunk.seq} data: give the blob's bytes")
    return _row_from_json(SampleChunk.__table__, chunk.meta, _CHUNK_KEY, f"chunk {chunk.seq}")


def _chunks_digest(blobs: Iterable[bytes]) -> str:
    digest = hashlib.sha256()
    for blob in blobs:
        digest.update(blob)
    return digest.hexdigest()


# --- home: the link -------------------------------------------------------------------------------


def _link_value(row: ClinicLinkRow) -> ClinicLink:
    return ClinicLink(
        row.server_url,
        row.ca_pem,
        row.device_token,
        row.patient_identifier,
        row.root_public_key,
        row.enrolled_at,
        row.last_sync_at,
        row.last_attempt_at,
        row.last_error,
        row.revoked_at,
    )


def link_clinic(
    engine: Engine,
    server_url: str,
    device_token: str,
    ca_pem: str | None,
    patient_identifier: str,
    root_public_key: str,
    now: datetime | None = None,
) -> ClinicLink:
    """Make this home record the clinic's device for one patient (enrolment; again after a new one).

    Refused on a record holding another patient's sessions, or clinicians' keys of its own: its
    prescriptions would then be trusted from two roots.
    """
    now = now or datetime.now(UTC)
    check_identifier(patient_identifier)
    if not server_url or not device_token or not root_public_key:
        raise InvalidRecordError("clinic link: the server URL, the device token and the root key are all required")
    with record_session(engine, SYNC_ACTOR) as orm:
        begin_writing(orm.connection())
        other = orm.scalar(
            select(Patient.identifier)
            .join(TherapySession, TherapySession.patient_id == Patient.id)
            .where(~same_identifier(Patient.identifier, patient_identifier))
            .limit(1)
        )
        if other is not None:
            raise InvalidRecordError(
                f"this record holds sessions of patient {other}: enrol a record of patient "
                f"{patient_identifier}'s own (e.g. --db sqlite:///home.db)"
            )
        own_root = orm.scalar(
            select(ClinicianKey.public_key).where(
                ClinicianKey.trusted_by_key_id.is_(None), ClinicianKey.public_key != root_public_key
            )
        )
        if own_root is not None:
            raise InvalidRecordError(
                "this record has clinicians of its own: a home record takes its prescriptions from the clinic only; "
                "enrol a record of its own (e.g. --db sqlite:///home.db)"
            )
        row = orm.get(ClinicLinkRow, 1)
        if row is not None and row.patient_identifier != patient_identifier:
            raise InvalidRecordError(
                f"this record is linked to the clinic for patient {row.patient_identifier}, not {patient_identifier}"
            )
        if row is None:
            row = ClinicLinkRow(id=1)
            orm.add(row)
        row.server_url, row.device_token, row.ca_pem = server_url, device_token, ca_pem
        row.patient_identifier, row.root_public_key, row.enrolled_at = patient_identifier, root_public_key, now
        row.last_sync_at = row.last_attempt_at = row.last_error = row.revoked_at = None
        orm.flush()
        log_event(orm, row, "link", {"server_url": server_url, "patient": patient_identifier})
        orm.commit()
        return _link_value(row)


def clinic_link(engine: Engine) -> ClinicLink | None:
    with Session(engine) as orm:
        row = orm.get(ClinicLinkRow, 1)
        return _link_value(row) if row is not None else None


def _linked(orm: Session) -> ClinicLinkRow:
    row = orm.get(ClinicLinkRow, 1)
    if row is None:
        raise InvalidRecordError(
            "this record is not linked to a clinic: enrol it (exo-session enrol --server URL --code CODE)"
        )
    return row


def note_sync(engine: Engine, at: datetime, error: str | None = None, revoked: bool = False) -> None:
    """Note a sync attempt: a success (`error` None) is the last sync; `revoked`: the clinic refused the token."""
    with Session(engine) as orm:
        row = _linked(orm)
        row.last_attempt_at = at
        if error is None:
            row.last_sync_at, row.last_error = at, None
        else:
            row.last_error = error
        if revoked and row.revoked_at is None:
            row.revoked_at = at
        orm.commit()


# --- home: sessions up ---------------------------------------------------------------------------


def unsynced_sessions(engine: Engine) -> list[str]:
    """Global ids of the linked patient's finished sessions recorded here that the clinic has not confirmed,
    oldest first; and those whose comfort report was given after the clinic confirmed them (a sync right
    after a session may run before the patient answers: the clinic adds the report it lacks)."""
    with Session(engine) as orm:
        link = _linked(orm)
        return list(
            orm.scalars(
                select(TherapySession.global_id)
                .join(Patient, Patient.id == TherapySession.patient_id)
                .outerjoin(ComfortReport, ComfortReport.session_id == TherapySession.id)
                .where(
                    same_identifier(Patient.identifier, link.patient_identifier),
                    TherapySession.status.is_not(None),
                    TherapySession.ended_at.is_not(None),
                    or_(TherapySession.synced_at.is_(None), ComfortReport.reported_at > TherapySession.synced_at),
                    TherapySession.device_id.is_(None),
                )
                .order_by(TherapySession.started_at, TherapySession.id)
            )
        )


def _session(orm: Session, global_id: str) -> TherapySession:
    row = orm.scalar(select(TherapySession).where(TherapySession.global_id == global_id))
    if row is None:
        raise NotFoundError(f"session {global_id}: no such session")
    return row


def session_bundle(engine: Engine, global_id: str) -> dict[str, Any]:
    """Everything of a finished session but its sample chunks' data, as JSON, with the chunks' count and digest."""
    with Session(engine) as orm:
        row = _session(orm, global_id)
        if row.status is None or row.ended_at is None:
            raise InvalidRecordError(f"session {global_id} is still being recorded: it is sent when it has ended")
        link = orm.get(ClinicLinkRow, 1)
        patient = orm.get(Patient, row.patient_id)
        if link is not None and patient.identifier != link.patient_identifier:
            raise InvalidRecordError(f"session {global_id} is patient {patient.identifier}'s, not the linked patient's")
        version = orm.get(ProtocolVersion, row.protocol_version_id)
        signer = orm.get(ClinicianKey, version.signed_by_key_id) if version.signed_by_key_id is not None else None
        assignment = orm.get(Assignment, row.assignment_id) if row.assignment_id is not None else None
        connection = orm.connection()
        steps = connection.execute(
            select(StepResult.__table__)
            .where(StepResult.session_id == row.id)
            .order_by(StepResult.repetition, StepResult.step)
        ).mappings()
        events = connection.execute(
            select(SafetyEventRow.__table__).where(SafetyEventRow.session_id == row.id).order_by(SafetyEventRow.id)
        ).mappings()
        comfort = (
            connection.execute(select(ComfortReport.__table__).where(ComfortReport.session_id == row.id))
            .mappings()
            .one_or_none()
        )
        blobs = connection.execute(
            select(SampleChunk.data).where(SampleChunk.session_id == row.id).order_by(SampleChunk.seq)
        ).scalars()
        count, digest = 0, hashlib.sha256()
        for blob in blobs:
            count += 1
            digest.update(blob)
        session_values = (
            connection.execute(select(TherapySession.__table__).where(TherapySession.id == row.id)).mappings().one()
        )
        return {
            "format": BUNDLE_FORMAT,
            "session": _row_json(TherapySession.__table__, session_values, SESSION_LOCAL),
            "patient": patient.identifier,
            "protocol_version": {
                "name": version.name,
                "version": version.version,
                "content": version.content,
                "content_sha256": version.content_sha256,
                "signature": version.signature,
                "signer_public_key": signer.public_key if signer else None,
            },
            "assignment_global_id": assignment.global_id if assignment else None,
            "steps": [_row_json(StepResult.__table__, s, _PER_SESSION) for s in steps],
            "events": [_row_json(SafetyEventRow.__table__, e, _PER_SESSION) for e in events],
            "comfort": _row_json(ComfortReport.__table__, comfort, _PER_SESSION) if comfort else None,
            "chunk_count": count,
            "chunks_sha256": digest.hexdigest(),
        }


def session_chunks(engine: Engine, global_id: str, after_seqs: set[int], max_bytes: int) -> list[ChunkRecord]:
    """The session's chunks the clinic lacks (not in `after_seqs`), in seq order, at most `max_bytes`
    of data (but always one, if any is left, so a push never stalls)."""
    meta_columns = [c for c in SampleChunk.__table__.columns if c.name not in _CHUNK_KEY]
    names = [c.name for c in meta_columns]
    with Session(engine) as orm:
        session_id = _session(orm, global_id).id
        seqs = orm.scalars(
            select(SampleChunk.seq).where(SampleChunk.session_id == session_id).order_by(SampleChunk.seq)
        ).all()
        first = next((seq for seq in seqs if seq not in after_seqs), None)
        chunks: list[ChunkRecord] = []
        if first is None:
            return chunks
        # One read from the first chunk wanted on (not a query per hundred), stopped once the batch is full.
        result = orm.execute(
            select(SampleChunk.seq, SampleChunk.data, *meta_columns)
            .where(SampleChunk.session_id == session_id, SampleChunk.seq >= first)
            .order_by(SampleChunk.seq)
        )
        try:
            size = 0
            for seq, data, *meta in result:
                if seq in after_seqs:
                    continue
                if chunks and size + len(data) > max_bytes:
                    break
                chunks.append(
                    ChunkRecord(seq, {n: _json_value(v) for n, v in zip(names, meta, strict=True)}, bytes(data))
                )
                size += len(data)
        finally:
            result.close()
        return chunks


def mark_synced(engine: Engine, global_id: str, at: datetime) -> None:
    """The clinic confirmed it has the whole session: it is not pushed again."""
    with record_session(engine, SYNC_ACTOR) as orm:
        _session(orm, global_id).synced_at = at
        orm.commit()


# --- clinic: sessions in -------------------------------------------------------------------------


def _in_scope(orm: Session, scope: DeviceScope, global_id: str) -> TherapySession | None:
    """The clinic's session of this global id, if any; OutOfScope if it is another patient's."""
    row = orm.scalar(select(TherapySession).where(TherapySession.global_id == global_id))
    if row is not None and row.patient_id != scope.patient_id:
        raise OutOfScope(f"session {global_id}: not patient {scope.patient_identifier}'s")
    return row


def _staged_seqs(orm: Session, scope: DeviceScope, global_id: str) -> list[int]:
    return list(
        orm.scalars(
            select(StagedChunk.seq)
            .where(StagedChunk.device_id == scope.device_id, StagedChunk.session_global_id == global_id)
            .order_by(StagedChunk.seq)
        )
    )


def upload_state(engine: Engine, scope: DeviceScope, global_id: str) -> UploadState:
    global_id = _checked_global_id(global_id)
    with Session(engine) as orm:
        if _in_scope(orm, scope, global_id) is not None:
            return UploadState(True, [])
        return UploadState(False, _staged_seqs(orm, scope, global_id))


def stage_chunks(engine: Engine, scope: DeviceScope, global_id: str, chunks: list[ChunkRecord]) -> int:
    """Stage the chunks the clinic lacks; returns how many were new. A seq staged with other bytes is
    a SyncConflict (nothing of the batch is kept); the same bytes again change nothing."""
    global_id = _checked_global_id(global_id)
    batch: dict[int, tuple[ChunkRecord, dict[str, Any]]] = {}
    for chunk in chunks:
        meta = _checked_chunk(chunk)
        if chunk.seq in batch and batch[chunk.seq][0].data != chunk.data:
            raise SyncConflict(f"session {global_id} chunk {chunk.seq}: sent twice with other bytes")
        batch[chunk.seq] = (chunk, meta)
    for attempt in (1, 2):  # a second request of the same device inserting the same seqs at once
        try:
            return _stage(engine, scope, global_id, batch)
        except IntegrityError:
            if attempt == 2:
                raise
    return 0  # pragma: no cover


def _stage(engine: Engine, scope: DeviceScope, global_id: str, batch: dict[int, tuple[ChunkRecord, dict]]) -> int:
    with Session(engine) as orm:
        begin_writing(orm.connection())
        if _in_scope(orm, scope, global_id) is not None or not batch:
            return 0  # complete already: a late retry of a batch it had
        staged = dict(
            orm.execute(
                select(StagedChunk.seq, StagedChunk.data).where(
                    StagedChunk.device_id == scope.device_id,
                    StagedChunk.session_global_id == global_id,
                    StagedChunk.seq.in_(sorted(batch)),
                )
            ).all()
        )
        for seq, data in staged.items():
            if bytes(data) != batch[seq][0].data:
                raise SyncConflict(f"session {global_id} chunk {seq}: the clinic has other bytes for it")
        rows = [
            {"device_id": scope.device_id, "session_global_id": global_id, "seq": seq, "data": chunk.data, **meta}
            for seq, (chunk, meta) in sorted(batch.items())
            if seq not in staged
        ]
        if rows:
            orm.connection().execute(insert(StagedChunk.__table__), rows)  # Core: no ORM work per row
        orm.commit()
        return len(rows)


@dataclass(frozen=True)
class _CheckedBundle:
    global_id: str
    session: dict[str, Any]
    version: dict[str, Any]
    assignment_global_id: str | None
    steps: list[dict[str, Any]]
    events: list[dict[str, Any]]
    comfort: dict[str, Any] | None
    chunk_count: int
    chunks_sha256: str


def _checked_bundle(bundle: Any, scope: DeviceScope) -> _CheckedBundle:
    if not isinstance(bundle, dict):
        raise BundleRefused("session bundle: give an object")
    expected = {
        "format",
        "session",
        "patient",
        "protocol_version",
        "assignment_global_id",
        "steps",
        "events",
        "comfort",
        "chunk_count",
        "chunks_sha256",
    }
    if set(bundle) != expected:
        missing = sorted(expected - set(bundle)) or sorted(set(bundle) - expected)
        raise BundleRefused(f"session bundle: field {missing[0]!r} missing or unknown")
    if bundle["format"] != BUNDLE_FORMAT:
        raise BundleRefused(f"session bundle format {bundle['format']!r}: this clinic reads format {BUNDLE_FORMAT}")
    if bundle["patient"] != scope.patient_identifier:
        raise OutOfScope(f"session bundle: patient {bundle['patient']!r} is not this device's patient")
    session = _row_from_json(TherapySession.__table__, bundle["session"], SESSION_LOCAL, "session")
    global_id = _checked_global_id(session["global_id"])
    session["global_id"] = global_id
    if session["status"] not in FINISHED or session["ended_at"] is None:
        raise BundleRefused(f"session status {session['status']!r}: give a finished session ({', '.join(FINISHED)})")
    version = bundle["protocol_version"]
    if not isinstance(version, dict) or set(version) != {
        "name",
        "version",
        "content",
        "content_sha256",
        "signature",
        "signer_public_key",
    }:
        raise BundleRefused(
            "protocol_version: give name, version, content, content_sha256, signature, signer_public_key"
        )
    if (
        not isinstance(version["name"], str)
        or not isinstance(version["version"], int)
        or not isinstance(version["content"], dict)
    ):
        raise BundleRefused("protocol_version: give a name, a whole version number and the content as an object")
    if content_sha256(version["name"], version["version"], version["content"]) != version["content_sha256"]:
        raise BundleRefused("protocol_version content_sha256: not the digest of its name, version and content")
    assignment = bundle["assignment_global_id"]
    if assignment is not None:
        assignment = _checked_global_id(assignment, "assignment_global_id")
    for field in ("steps", "events"):
        if not isinstance(bundle[field], list):
            raise BundleRefused(f"{field}: give a list")
    steps = [_row_from_json(StepResult.__table__, s, _PER_SESSION, "step") for s in bundle["steps"]]
    events = [_row_from_json(SafetyEventRow.__table__, e, _PER_SESSION, "event") for e in bundle["events"]]
    comfort = bundle["comfort"]
    if comfort is not None:
        comfort = _row_from_json(ComfortReport.__table__, comfort, _PER_SESSION, "comfort")
        if not 0 <= comfort["pain"] <= 10:
            raise BundleRefused(f"comfort pain {comfort['pain']}: give a whole number from 0 to 10")
    count = bundle["chunk_count"]
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_SEQ:
        raise BundleRefused(f"chunk_count {count!r}: give a whole number from 0 to {MAX_SEQ}")
    digest = bundle["chunks_sha256"]
    if not isinstance(digest, str) or len(digest) != 64:
        raise BundleRefused("chunks_sha256: give the SHA-256 of the chunks' data as 64 hex digits")
    return _CheckedBundle(global_id, session, version, assignment, steps, events, comfort, count, digest.lower())


def complete_upload(engine: Engine, scope: DeviceScope, bundle: dict[str, Any], now: datetime | None = None) -> bool:
    """Store a pushed session whose chunks are all staged, in one transaction: True if it is new here,
    False if the clinic had it already (then nothing changes, but a comfort report it lacked)."""
    now = now or datetime.now(UTC)
    checked = _checked_bundle(bundle, scope)
    try:
        return _complete(engine, scope, checked, now)
    except IntegrityError:  # the same session completed by another request at this moment
        with Session(engine) as orm:
            if _in_scope(orm, scope, checked.global_id) is not None:
                return False
        raise


def _complete(engine: Engine, scope: DeviceScope, checked: _CheckedBundle, now: datetime) -> bool:
    actor = f"device {scope.device_id}"
    with record_session(engine, actor) as orm:
        begin_writing(orm.connection())
        existing = _in_scope(orm, scope, checked.global_id)
        if existing is not None:
            if (
                checked.comfort is not None
                and orm.scalar(select(ComfortReport.id).where(ComfortReport.session_id == existing.id)) is None
            ):
                orm.add(ComfortReport(session_id=existing.id, **checked.comfort))
                orm.commit()
            return False
        staged = StagedChunk.__table__
        where = (staged.c.device_id == scope.device_id, staged.c.session_global_id == checked.global_id)
        blobs = orm.execute(select(staged.c.seq, staged.c.data).where(*where).order_by(staged.c.seq)).all()
        if [seq for seq, _ in blobs] != list(range(checked.chunk_count)):
            raise SyncConflict(
                f"session {checked.global_id}: the clinic has {len(blobs)} of its {checked.chunk_count} chunks; "
                "push the rest first"
            )
        if _chunks_digest(bytes(data) for _, data in blobs) != checked.chunks_sha256:
            orm.rollback()
            with Session(engine) as cleanup:
                cleanup.execute(delete(StagedChunk).where(*where))
                cleanup.commit()
            raise SyncConflict(
                f"session {checked.global_id}: the staged chunks are not the session's (their digest differs); "
                "they were dropped: push them again"
            )
        version_id = _version_id(orm, checked.version)
        assignment_id = _assignment_id(orm, scope, checked.assignment_global_id)
        session = TherapySession(
            **checked.session,
            patient_id=scope.patient_id,
            protocol_version_id=version_id,
            assignment_id=assignment_id,
            device_id=scope.device_id,
            received_at=now,
        )
        orm.add(session)
        orm.flush()
        if checked.steps:
            orm.execute(insert(StepResult), [{**s, "session_id": session.id} for s in checked.steps])
        if checked.events:
            orm.execute(insert(SafetyEventRow), [{**e, "session_id": session.id} for e in checked.events])
        if checked.comfort is not None:
            orm.add(ComfortReport(session_id=session.id, **checked.comfort))
        names = [c.name for c in SampleChunk.__table__.columns if c.name != "session_id"]
        orm.execute(
            insert(SampleChunk).from_select(
                ["session_id", *names], select(literal(session.id), *[staged.c[n] for n in names]).where(*where)
            )
        )
        orm.execute(delete(StagedChunk).where(*where))
        device = orm.get(Device, scope.device_id)
        if device is not None:
            device.last_push_at = now
        orm.commit()
        return True


def _version_id(orm: Session, version: Mapping[str, Any]) -> int:
    """The clinic's row of the session's protocol version (content-addressed), stored if new."""
    found = orm.scalar(select(ProtocolVersion.id).where(ProtocolVersion.content_sha256 == version["content_sha256"]))
    if found is not None:
        return found
    if orm.scalar(
        select(ProtocolVersion.id).where(
            ProtocolVersion.name == version["name"], ProtocolVersion.version == version["version"]
        )
    ):
        raise SyncConflict(
            f"protocol {version['name']} version {version['version']}: the clinic has other content under that version"
        )
    key_id = (
        orm.scalar(select(ClinicianKey.id).where(ClinicianKey.public_key == version["signer_public_key"]))
        if version["signer_public_key"]
        else None
    )
    row = ProtocolVersion(
        name=version["name"],
        version=version["version"],
        content=version["content"],
        content_sha256=version["content_sha256"],
        created_at=datetime.now(UTC),
        signed_by_key_id=key_id,
        signature=version["signature"] if key_id is not None else None,
    )
    orm.add(row)
    orm.flush()
    return row.id


def _assignment_id(orm: Session, scope: DeviceScope, global_id: str | None) -> int | None:
    if global_id is None:
        return None
    row = orm.scalar(select(Assignment).where(Assignment.global_id == global_id))
    if row is None:
        return None
    if row.patient_id != scope.patient_id:
        raise OutOfScope(f"assignment {global_id}: not patient {scope.patient_identifier}'s")
    return row.id


# --- clinic: prescriptions out -------------------------------------------------------------------


def _key_json(orm: Session, key: ClinicianKey) -> dict[str, Any]:
    clinician = orm.get(Clinician, key.clinician_id)
    truster = orm.get(ClinicianKey, key.trusted_by_key_id) if key.trusted_by_key_id is not None else None
    return {
        "clinician": clinician.identifier,
        "public_key": key.public_key,
        "is_admin": bool(key.is_admin),
        "trusted_by": truster.public_key if truster else None,
        "trust_signature": key.trust_signature,
        "created_at": _utc_text(key.created_at),
        "retired_at": _json_value(key.retired_at),
    }


def prescription_bundle(engine: Engine, scope: DeviceScope) -> dict[str, Any]:
    """The device's patient's profile and signed prescriptions, with the clinicians and keys that verify them
    (never a passphrase hash or a sealed key). Unsigned rows are left out: no home could verify them."""
    with Session(engine) as orm:
        patient = orm.get(Patient, scope.patient_id)
        if patient is None:
            raise OutOfScope(f"patient {scope.patient_identifier}: not in this record")
        assignments = list(
            orm.scalars(
                select(Assignment)
                .where(Assignment.patient_id == patient.id, Assignment.signature.is_not(None))
                .order_by(Assignment.id)
            )
        )
        versions = {
            v.id: v
            for v in orm.scalars(
                select(ProtocolVersion).where(
                    ProtocolVersion.id.in_({a.protocol_version_id for a in assignments}),
                    ProtocolVersion.signature.is_not(None),
                )
            )
        }
        assignments = [a for a in assignments if a.protocol_version_id in versions]
        keys: dict[int, ClinicianKey] = {}
        pending = [r.signed_by_key_id for r in (*assignments, *versions.values()) if r.signed_by_key_id is not None]
        while pending:
            key_id = pending.pop()
            if key_id in keys or len(keys) > 10 * _MAX_CHAIN:
                continue
            key = orm.get(ClinicianKey, key_id)
            if key is None:
                continue
            keys[key_id] = key
            if key.trusted_by_key_id is not None:
                pending.append(key.trusted_by_key_id)
        clinician_ids = {k.clinician_id for k in keys.values()} | {
            a.clinician_id for a in assignments if a.clinician_id is not None
        }
        clinicians = orm.scalars(
            select(Clinician).where(Clinician.id.in_(clinician_ids)).order_by(Clinician.identifier)
        )
        public = {k.id: k.public_key for k in keys.values()}
        prescribers = {
            c.id: c.identifier for c in orm.scalars(select(Clinician).where(Clinician.id.in_(clinician_ids)))
        }
        return {
            "format": BUNDLE_FORMAT,
            "patient": {
                "identifier": patient.identifier,
                "name": patient.name,
                "birth_date": _json_value(patient.birth_date),
                "affected_hand": patient.affected_hand,
            },
            "clinicians": [
                {"identifier": c.identifier, "name": c.name, "created_at": _utc_text(c.created_at)} for c in clinicians
            ],
            "keys": [_key_json(orm, k) for _, k in sorted(keys.items())],
            "protocol_versions": [
                {
                    "name": v.name,
                    "version": v.version,
                    "content": v.content,
                    "content_sha256": v.content_sha256,
                    "created_at": _utc_text(v.created_at),
                    "signature": v.signature,
                    "signer_public_key": public.get(v.signed_by_key_id),
                }
                for _, v in sorted(versions.items())
            ],
            "assignments": [
                {
                    "global_id": a.global_id,
                    "protocol_content_sha256": versions[a.protocol_version_id].content_sha256,
                    "prescriber": prescribers.get(a.clinician_id),
                    "rrule": a.rrule,
                    "timezone": a.timezone,
                    "starts_at": _utc_text(a.starts_at),
                    "ends_at": _json_value(a.ends_at),
                    "created_at": _utc_text(a.created_at),
                    "signature": a.signature,
                    "signer_public_key": public.get(a.signed_by_key_id),
                }
                for a in assignments
            ],
        }


# --- home: prescriptions in ----------------------------------------------------------------------


def _need(value: Any, kind: type | tuple[type, ...], what: str, nullable: bool = False) -> Any:
    if value is None and nullable:
        return None
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise PrescriptionBundleRefused(f"{what}: malformed")
    return value


def _time(value: Any, what: str, nullable: bool = False) -> datetime | None:
    if value is None and nullable:
        return None
    parsed = _aware_time(value)
    if parsed is None:
        raise PrescriptionBundleRefused(f"{what}: not an ISO 8601 time with its offset")
    return parsed


@dataclass(frozen=True)
class _Pulled:
    patient: dict[str, Any]
    clinicians: dict[str, dict[str, Any]]
    keys: dict[str, dict[str, Any]]
    versions: dict[str, dict[str, Any]]
    assignments: list[dict[str, Any]]


def _pulled(bundle: Any) -> _Pulled:
    """The bundle's parts, each field of the right type (signatures are checked after)."""
    if not isinstance(bundle, dict) or bundle.get("format") != BUNDLE_FORMAT:
        raise PrescriptionBundleRefused(f"not a prescription bundle of format {BUNDLE_FORMAT}")
    patient = _need(bundle.get("patient"), dict, "patient")
    _need(patient.get("identifier"), str, "patient identifier")
    _need(patient.get("name"), str, "patient name")
    birth = _need(patient.get("birth_date"), str, "patient birth_date", nullable=True)
    try:
        birth_date = date.fromisoformat(birth) if birth else None
    except ValueError:
        raise PrescriptionBundleRefused("patient birth_date: not an ISO 8601 date") from None
    if patient.get("affected_hand") not in (*HANDS, None):
        raise PrescriptionBundleRefused("patient affected_hand: left, right or none")
    patient = {**patient, "birth_date": birth_date}
    clinicians = {}
    for c in _need(bundle.get("clinicians"), list, "clinicians"):
        _need(c, dict, "clinician")
        clinicians[_need(c.get("identifier"), str, "clinician identifier")] = {
            "name": _need(c.get("name"), str, "clinician name"),
            "created_at": _time(c.get("created_at"), "clinician created_at"),
        }
    keys = {}
    for k in _need(bundle.get("keys"), list, "keys"):
        _need(k, dict, "key")
        keys[_need(k.get("public_key"), str, "key public_key")] = {
            "clinician": _need(k.get("clinician"), str, "key clinician"),
            "is_admin": _need(k.get("is_admin"), bool, "key is_admin"),
            "trusted_by": _need(k.get("trusted_by"), str, "key trusted_by", nullable=True),
            "trust_signature": _need(k.get("trust_signature"), str, "key trust_signature"),
            "created_at": _time(k.get("created_at"), "key created_at"),
            "retired_at": _time(k.get("retired_at"), "key retired_at", nullable=True),
        }
    versions = {}
    for v in _need(bundle.get("protocol_versions"), list, "protocol_versions"):
        _need(v, dict, "protocol version")
        versions[_need(v.get("content_sha256"), str, "protocol version content_sha256")] = {
            "name": _need(v.get("name"), str, "protocol version name"),
            "version": _need(v.get("version"), int, "protocol version number"),
            "content": _need(v.get("content"), dict, "protocol version content"),
            "created_at": _time(v.get("created_at"), "protocol version created_at"),
            "signature": _need(v.get("signature"), str, "protocol version signature"),
            "signer_public_key": _need(v.get("signer_public_key"), str, "protocol version signer_public_key"),
        }
    assignments = []
    for a in _need(bundle.get("assignments"), list, "assignments"):
        _need(a, dict, "assignment")
        assignments.append(
            {
                "global_id": _checked_pulled_id(a.get("global_id")),
                "protocol_content_sha256": _need(a.get("protocol_content_sha256"), str, "assignment protocol"),
                "prescriber": _need(a.get("prescriber"), str, "assignment prescriber", nullable=True),
                "rrule": _need(a.get("rrule"), str, "assignment rrule"),
                "timezone": _need(a.get("timezone"), str, "assignment timezone"),
                "starts_at": _time(a.get("starts_at"), "assignment starts_at"),
                "ends_at": _time(a.get("ends_at"), "assignment ends_at", nullable=True),
                "created_at": _time(a.get("created_at"), "assignment created_at"),
                "signature": _need(a.get("signature"), str, "assignment signature"),
                "signer_public_key": _need(a.get("signer_public_key"), str, "assignment signer_public_key"),
            }
        )
    return _Pulled(patient, clinicians, keys, versions, assignments)


def _checked_pulled_id(value: Any) -> str:
    try:
        return _checked_global_id(value, "assignment global_id")
    except BundleRefused as error:
        raise PrescriptionBundleRefused(str(error)) from None


def _key_chain_problem(pulled: _Pulled, public_key: str, root_public_key: str) -> str | None:
    """Why this key of the bundle does not chain to the pinned root through admins' signatures; None if it does."""
    seen: set[str] = set()
    current, need_admin = public_key, False
    while True:
        key = pulled.keys.get(current)
        if key is None:
            return f"key {current} is not in the bundle"
        if current in seen or len(seen) > _MAX_CHAIN:
            return f"key {current}'s trust goes round in a circle"
        seen.add(current)
        if need_admin and not key["is_admin"]:
            return f"key {current} is not an admin's, yet vouches for another key"
        statement = {
            "clinician": key["clinician"],
            "public_key": current,
            "admin": key["is_admin"],
            "trusted_by": key["trusted_by"],
        }
        truster = key["trusted_by"] or current
        if not signing.verify(truster, "key-trust", statement, key["trust_signature"]):
            return f"key {current} of {key['clinician']}: its trust does not verify"
        if key["trusted_by"] is None:
            return None if current == root_public_key else f"key {current} is a root, but not the clinic's pinned root"
        current, need_admin = key["trusted_by"], True


def _verification_problem(pulled: _Pulled, root_public_key: str) -> str | None:
    """The first thing in the bundle that does not verify, as db/prescriptions.py would find it; None if all do."""
    for public_key, key in pulled.keys.items():
        if key["clinician"] not in pulled.clinicians:
            return f"key {public_key}: its clinician {key['clinician']} is not in the bundle"
        problem = _key_chain_problem(pulled, public_key, root_public_key)
        if problem:
            return problem
    for digest, v in pulled.versions.items():
        what = f"protocol {v['name']} version {v['version']}"
        try:
            actual = content_sha256(v["name"], v["version"], v["content"])
        except InvalidRecordError as error:
            return str(error)
        if actual != digest:
            return f"{what}: its content is not the content signed"
        if v["signer_public_key"] not in pulled.keys:
            return f"{what}: signed by a key not in the bundle"
        statement = {"name": v["name"], "version": v["version"], "content_sha256": actual}
        if not signing.verify(v["signer_public_key"], "protocol-version", statement, v["signature"]):
            return f"{what}: its signature does not verify (changed after it was signed)"
    for a in pulled.assignments:
        what = f"assignment {a['global_id']}"
        version = pulled.versions.get(a["protocol_content_sha256"])
        if version is None:
            return f"{what}: its protocol version is not in the bundle"
        if a["prescriber"] is not None and a["prescriber"] not in pulled.clinicians:
            return f"{what}: its prescriber is not in the bundle"
        if a["signer_public_key"] not in pulled.keys:
            return f"{what}: signed by a key not in the bundle"
        statement = {
            "patient": pulled.patient["identifier"],
            "protocol": {
                "name": version["name"],
                "version": version["version"],
                "content_sha256": a["protocol_content_sha256"],
            },
            "rrule": a["rrule"],
            "timezone": a["timezone"],
            "starts_at": statement_time(a["starts_at"]),
            "ends_at": statement_time(a["ends_at"]),
            "prescriber": a["prescriber"],
        }
        if not signing.verify(a["signer_public_key"], "assignment", statement, a["signature"]):
            return f"{what}: its signature does not verify (changed after it was signed)"
    return None


def _set(row: Any, values: Mapping[str, Any]) -> int:
    """Set the values that differ; 1 if any did (the row changed), else 0."""
    changed = 0
    for key, value in values.items():
        if getattr(row, key) != value:
            setattr(row, key, value)
            changed = 1
    return changed


def apply_prescription_bundle(engine: Engine, bundle: Any, root_public_key: str) -> AppliedCounts:
    """Store the clinic's prescriptions at home, after verifying every key, version and assignment
    against the pinned root key; PrescriptionBundleRefused, and nothing written, if anything fails.

    Clinicians come without a passphrase (nobody logs in at home), keys without their private half.
    """
    pulled = _pulled(bundle)
    problem = _verification_problem(pulled, root_public_key)
    if problem is not None:
        raise PrescriptionBundleRefused(problem)
    identifier = pulled.patient["identifier"]
    try:
        check_identifier(identifier)
        name = check_name(pulled.patient["name"])
    except InvalidRecordError as error:
        raise PrescriptionBundleRefused(str(error)) from None
    with record_session(engine, SYNC_ACTOR) as orm:
        begin_writing(orm.connection())
        link = orm.get(ClinicLinkRow, 1)
        if link is not None and link.patient_identifier != identifier:
            raise PrescriptionBundleRefused(
                f"it is patient {identifier}'s, and this record is {link.patient_identifier}'s"
            )
        patient = find_identified(orm, Patient, identifier)
        profile = {
            "identifier": identifier,  # the clinic's spelling, should the record have another (IDs are case-blind)
            "name": name,
            "birth_date": pulled.patient["birth_date"],
            "affected_hand": pulled.patient["affected_hand"],
        }
        if patient is None:
            patient = Patient(created_at=datetime.now(UTC), **profile)
            orm.add(patient)
            patient_changes = 1
        else:
            patient_changes = _set(patient, profile)
        counts = {"clinicians": 0, "keys": 0, "protocol_versions": 0, "assignments": 0}
        clinicians = _apply_clinicians(orm, pulled, counts)
        keys = _apply_keys(orm, pulled, clinicians, counts)
        versions = _apply_versions(orm, pulled, keys, counts)
        orm.flush()
        rows = _apply_assignments(orm, pulled, patient, clinicians, keys, versions, counts)
        orm.flush()
        for row in rows:  # the record's own check, on what is now in it: what the patient app will run
            problem = prescription_problem(orm, row)
            if problem is not None:
                orm.rollback()
                raise PrescriptionBundleRefused(problem)
        orm.commit()
        return AppliedCounts(patient=patient_changes, **counts)


def _apply_clinicians(orm: Session, pulled: _Pulled, counts: dict[str, int]) -> dict[str, Clinician]:
    rows = {}
    for identifier, c in pulled.clinicians.items():
        row = find_identified(orm, Clinician, identifier)
        if row is None:
            row = Clinician(identifier=identifier, name=c["name"], created_at=c["created_at"], passphrase_hash=None)
            orm.add(row)
            counts["clinicians"] += 1
        else:
            counts["clinicians"] += _set(row, {"identifier": identifier, "name": c["name"], "passphrase_hash": None})
        rows[identifier] = row
    orm.flush()
    return rows


def _apply_keys(
    orm: Session, pulled: _Pulled, clinicians: dict[str, Clinician], counts: dict[str, int]
) -> dict[str, ClinicianKey]:
    """Keys by public key, each after the key that trusts it (the root first)."""
    rows: dict[str, ClinicianKey] = {}
    waiting = dict(pulled.keys)
    while waiting:
        ready = [pk for pk, k in waiting.items() if k["trusted_by"] is None or k["trusted_by"] in rows]
        if not ready:  # cannot happen after verification: every chain ends at the root
            raise PrescriptionBundleRefused("the keys' trust does not end at the root")
        for public_key in ready:
            key = waiting.pop(public_key)
            values = {
                "clinician_id": clinicians[key["clinician"]].id,
                "is_admin": key["is_admin"],
                "trusted_by_key_id": rows[key["trusted_by"]].id if key["trusted_by"] else None,
                "trust_signature": key["trust_signature"],
                "retired_at": key["retired_at"],
            }
            row = orm.scalar(select(ClinicianKey).where(ClinicianKey.public_key == public_key))
            if row is None:
                row = ClinicianKey(public_key=public_key, sealed_private_key="", created_at=key["created_at"], **values)
                orm.add(row)
                counts["keys"] += 1
            else:
                counts["keys"] += _set(row, values)
            orm.flush()
            rows[public_key] = row
    return rows


def _apply_versions(
    orm: Session, pulled: _Pulled, keys: dict[str, ClinicianKey], counts: dict[str, int]
) -> dict[str, ProtocolVersion]:
    rows = {}
    for digest, v in pulled.versions.items():
        row = orm.scalar(select(ProtocolVersion).where(ProtocolVersion.content_sha256 == digest))
        signed = {"signed_by_key_id": keys[v["signer_public_key"]].id, "signature": v["signature"]}
        if row is None:
            if orm.scalar(
                select(ProtocolVersion.id).where(
                    ProtocolVersion.name == v["name"], ProtocolVersion.version == v["version"]
                )
            ):
                raise PrescriptionBundleRefused(
                    f"protocol {v['name']} version {v['version']}: this record holds other content under that version"
                )
            row = ProtocolVersion(
                name=v["name"],
                version=v["version"],
                content=v["content"],
                content_sha256=digest,
                created_at=v["created_at"],
                **signed,
            )
            orm.add(row)
            counts["protocol_versions"] += 1
        elif row.signature is None:  # stored here unsigned: it gains the clinic's signature
            counts["protocol_versions"] += _set(row, signed)
        rows[digest] = row
    return rows


def _apply_assignments(
    orm: Session,
    pulled: _Pulled,
    patient: Patient,
    clinicians: dict[str, Clinician],
    keys: dict[str, ClinicianKey],
    versions: dict[str, ProtocolVersion],
    counts: dict[str, int],
) -> list[Assignment]:
    rows = []
    for a in pulled.assignments:
        values = {
            "patient_id": patient.id,
            "protocol_version_id": versions[a["protocol_content_sha256"]].id,
            "clinician_id": clinicians[a["prescriber"]].id if a["prescriber"] else None,
            "rrule": a["rrule"],
            "timezone": a["timezone"],
            "starts_at": a["starts_at"],
            "ends_at": a["ends_at"],
            "signed_by_key_id": keys[a["signer_public_key"]].id,
            "signature": a["signature"],
        }
        row = orm.scalar(select(Assignment).where(Assignment.global_id == a["global_id"]))
        if row is None:
            row = Assignment(global_id=a["global_id"], created_at=a["created_at"], **values)
            orm.add(row)
            counts["assignments"] += 1
        elif row.patient_id != patient.id:
            raise PrescriptionBundleRefused(f"assignment {a['global_id']} is another patient's in this record")
        else:
            counts["assignments"] += _set(row, values)
        rows.append(row)
    return rows


def staged_count(engine: Engine, scope: DeviceScope) -> int:
    """How many chunks this device has staged and not completed (for the server's limits and tests)."""
    with Session(engine) as orm:
        return (
            orm.scalar(select(func.count()).select_from(StagedChunk).where(StagedChunk.device_id == scope.device_id))
            or 0
        )
