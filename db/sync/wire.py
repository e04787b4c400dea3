"""The sync's wire: what a session bundle, a chunk and an upload state are, and the checks on them."""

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
)

from db.errors import InvalidRecordError, RecordError
from db.models import (
    SampleChunk,
)
from db.types import UTCDateTime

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
