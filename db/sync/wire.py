"""The sync's wire: every JSON shape that crosses between a home and the clinic, as pydantic models
(the one contract the server, the home client and db/sync read through), and the checks on them.

`parsed(Model, value)` reads a body, BundleRefused naming the field's path if it is not that;
`checked_chunk(seq, meta, data)` checks one chunk whole (its data decoded) as the row to stage.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import math
import re
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from typing import Annotated, Any, Literal, NoReturn, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    Strict,
    ValidationError,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import PydanticCustomError
from sqlalchemy import Table

from db.errors import InvalidRecordError, RecordError
from db.samples import CODEC, BadChunk, chunk_time_offsets
from protocols.printable import printable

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
    """A session bundle or chunk that is malformed: one line naming the field, and its path (`field`)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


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
        shape = parsed(ChunkWire, value, "chunk")
        try:
            data = base64.b64decode(shape.data, validate=True)
        except binascii.Error:
            raise BundleRefused("chunk.data: not valid base64", field="chunk.data") from None
        chunk = cls(shape.seq, value["meta"], data)
        checked_chunk(chunk.seq, chunk.meta, chunk.data)
        return chunk


@dataclass(frozen=True)
class UploadState:
    """What the clinic has of a session: all of it (`complete`), or these staged chunks."""

    complete: bool
    staged_seqs: list[int]


# --- JSON for rows ------------------------------------------------------------------------------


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


def _checked_global_id(value: Any, what: str = "session global_id") -> str:
    try:
        if isinstance(value, str) and len(value) == 36 and str(uuid.UUID(value)) == value.lower():
            return value.lower()
    except ValueError:
        pass
    raise BundleRefused(f"{what}: give a UUID such as 0f8fad5b-d9cb-469f-a165-70867728950e")


def _checked_chunk(chunk: ChunkRecord) -> dict[str, Any]:
    """`checked_chunk` of a ChunkRecord: its meta columns, checked (the row less its seq and data).
    Kept for code written against the earlier checks; new code calls `checked_chunk`."""
    row = checked_chunk(chunk.seq, chunk.meta, chunk.data)
    return {k: v for k, v in row.items() if k not in ("seq", "data")}


def _chunks_digest(blobs: Iterable[bytes]) -> str:
    digest = hashlib.sha256()
    for blob in blobs:
        digest.update(blob)
    return digest.hexdigest()


# --- the wire contract: every JSON shape that crosses it, as pydantic models ---------------------
#
# Each bound is what the clinic's columns can hold (db/models.py: String lengths, no NUL in text,
# int32 for Integer columns, finite floats, times whose UTC value cannot overflow) or what a
# session is (it ends after it starts, its counts match, its chunks decode). A value is checked
# here once, by the model of its shape; a refusal names the field's path, e.g.
# `steps[3].repetition: give a whole number from 0 to 2147483647`.

INT32_MAX = 2**31 - 1
#: Session times: none before this, none later than now + CLOCK_SKEW (a home's clock a little ahead).
EARLIEST_SESSION = datetime(2000, 1, 1, tzinfo=UTC)
CLOCK_SKEW = timedelta(days=1)
#: Any other time: a range whose every value, with any UTC offset, is a datetime (no overflow).
EARLIEST_TIME = datetime(1900, 1, 1, tzinfo=UTC)
LATEST_TIME = datetime(9000, 1, 1, tzinfo=UTC)
#: The most samples one chunk may hold (the recorder writes about 100, a second's worth): bounds
#: the memory a chunk's decoding takes.
MAX_CHUNK_SAMPLES = 100_000
#: |t_start_s + the last sample's offset in the blob - t_end_s| allowed: codec 1 keeps times to 10 µs.
CHUNK_TIME_TOLERANCE_S = 1e-4
MAX_LIST = 100_000
MAX_CHUNKS_PER_BATCH = 4096
_MAX_JSON_DEPTH = 32
_HEX64 = re.compile(r"[0-9a-fA-F]{64}")


def _refuse(message: str) -> NoReturn:
    raise PydanticCustomError("wire", message)


def whole(lo: int = 0, hi: int = INT32_MAX) -> Any:
    """A whole number from `lo` to `hi` (never true/false, never 1.0)."""

    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            _refuse(f"give a whole number from {lo} to {hi}")
        return value

    return Annotated[int, PlainValidator(check), WithJsonSchema({"type": "integer", "minimum": lo, "maximum": hi})]


def number(lo: float | None = None) -> Any:
    """A finite number (at least `lo` if given)."""

    def check(value: Any) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or (lo is not None and value < lo)
        ):
            _refuse("give a finite number" + (f" of at least {lo:g}" if lo is not None else ""))
        return float(value)

    schema: dict[str, Any] = {"type": "number"}
    if lo is not None:
        schema["minimum"] = lo
    return Annotated[float, PlainValidator(check), WithJsonSchema(schema)]


def text(max_length: int | None = None, min_length: int = 0, one_line: bool = False) -> Any:
    """Text the clinic can store: no NUL (PostgreSQL's text cannot hold it), at most `max_length`
    characters (the column's String length); `one_line`: nothing printable() would escape."""
    wanted = f"give text of {min_length} to {max_length} characters" if max_length else "give text"
    wanted += " on one line" if one_line else (", without NUL characters" if max_length else " without NUL characters")

    def check(value: Any) -> str:
        if (
            not isinstance(value, str)
            or "\x00" in value
            or len(value) < min_length
            or (max_length is not None and len(value) > max_length)
            or (one_line and printable(value) != value)
        ):
            _refuse(wanted)
        return value

    schema: dict[str, Any] = {"type": "string", "minLength": min_length, "pattern": "^[^\\x00]*$"}
    if max_length is not None:
        schema["maxLength"] = max_length
    return Annotated[str, PlainValidator(check), WithJsonSchema(schema)]


def _range_text(lo: datetime, hi: datetime) -> str:
    return f"give an ISO 8601 time with its UTC offset, from {lo.date()} to {hi.date()}"


def time_between(earliest: datetime, latest: Callable[[], datetime]) -> Any:
    """An ISO 8601 time with its UTC offset, from `earliest` to `latest()` (a bound checked as it is
    read: now + CLOCK_SKEW for a session's times), as an aware UTC datetime."""

    def check(value: Any) -> datetime:
        hi = latest()
        try:
            parsed = datetime.fromisoformat(value) if isinstance(value, str) and len(value) <= 64 else None
            utc = parsed.astimezone(UTC) if parsed is not None and parsed.tzinfo is not None else None
        except (ValueError, OverflowError):
            utc = None
        if utc is None or not earliest <= utc <= hi:
            _refuse(_range_text(earliest, hi))
        return utc

    return Annotated[
        datetime, PlainValidator(check), WithJsonSchema({"type": "string", "format": "date-time", "maxLength": 64})
    ]


def _session_latest() -> datetime:
    return datetime.now(UTC) + CLOCK_SKEW


def _latest() -> datetime:
    return LATEST_TIME


def _check_date(value: Any) -> date:
    try:
        parsed = date.fromisoformat(value) if isinstance(value, str) and len(value) == 10 else None
    except ValueError:
        parsed = None
    if parsed is None or parsed.year < 1900:
        _refuse("give an ISO 8601 date such as 1970-01-31, from 1900 on")
    return parsed


def _check_uuid(value: Any) -> str:
    try:
        if isinstance(value, str) and len(value) == 36 and str(uuid.UUID(value)) == value.lower():
            return value.lower()
    except ValueError:
        pass
    _refuse("give a UUID such as 0f8fad5b-d9cb-469f-a165-70867728950e")


def _check_hex64(value: Any) -> str:
    if not isinstance(value, str) or not _HEX64.fullmatch(value):
        _refuse("give a SHA-256 as 64 hex digits")
    return value.lower()


def _check_bool(value: Any) -> bool:
    if not isinstance(value, bool):
        _refuse("give true or false")
    return value


def _json_problem(value: Any, depth: int = 0) -> str | None:
    if depth > _MAX_JSON_DEPTH:
        return f"nested more than {_MAX_JSON_DEPTH} deep"
    if isinstance(value, str):
        return "text with a NUL character" if "\x00" in value else None
    if isinstance(value, float):
        return None if math.isfinite(value) else "a number that is not finite"
    if value is None or isinstance(value, (bool, int)):
        return None
    if isinstance(value, list):
        return next((p for p in (_json_problem(v, depth + 1) for v in value) if p), None)
    if isinstance(value, dict):
        for key, item in value.items():
            problem = _json_problem(key, depth + 1) or _json_problem(item, depth + 1)
            if problem:
                return problem
        return None
    return "something JSON cannot hold"


def _check_json_object(value: Any) -> dict[str, Any]:
    problem = "not an object" if not isinstance(value, dict) else _json_problem(value)
    if problem:
        _refuse(f"give a JSON object without NUL characters, nested at most {_MAX_JSON_DEPTH} deep ({problem})")
    return value


def _check_codec(value: Any) -> int:
    if isinstance(value, bool) or value != CODEC:
        _refuse(f"give codec {CODEC}, the sample blob format this clinic reads (docs/record.md)")
    return CODEC


M = TypeVar("M", bound=BaseModel)
WholeCount = whole()
Int32 = whole(-(2**31), INT32_MAX)
Finite = number()
NonNegative = number(0.0)
SessionTime = time_between(EARLIEST_SESSION, _session_latest)
AnyTime = time_between(EARLIEST_TIME, _latest)
Uuid = Annotated[str, PlainValidator(_check_uuid), WithJsonSchema({"type": "string", "format": "uuid"})]
Hex64 = Annotated[str, PlainValidator(_check_hex64), WithJsonSchema({"type": "string", "pattern": "^[0-9a-f]{64}$"})]
Bool = Annotated[bool, PlainValidator(_check_bool), WithJsonSchema({"type": "boolean"})]
Day = Annotated[date, PlainValidator(_check_date), WithJsonSchema({"type": "string", "format": "date"})]
JsonObject = Annotated[dict[str, Any], PlainValidator(_check_json_object), WithJsonSchema({"type": "object"})]


class Wire(BaseModel):
    """A shape a device sends the clinic: every field known, none left over."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Answer(BaseModel):
    """A shape the clinic answers with: read at home, fields it does not know (a newer clinic's) ignored."""

    model_config = ConfigDict(extra="ignore", frozen=True)


class JointRangeWire(Wire):
    mcp_flexion_max_deg: Finite | None = None
    pip_flexion_max_deg: Finite | None = None
    dip_flexion_max_deg: Finite | None = None
    mcp_extension_min_deg: Finite | None = None
    pip_extension_min_deg: Finite | None = None
    dip_extension_min_deg: Finite | None = None


class SessionWire(JointRangeWire):
    """A finished session's row, less what is the home record's own (SESSION_LOCAL)."""

    global_id: Uuid
    scheduled_at: AnyTime | None = None
    started_at: SessionTime
    ended_at: SessionTime
    status: Literal["completed", "stopped", "tripped", "interrupted"]
    rig: text(200)
    controller: text(50)
    controller_params: JsonObject
    controlled_joints: Annotated[list[text(8)], Field(max_length=8)]
    software_version: text(50)
    recorder_host: text(255) | None = None
    recorder_pid: Int32 | None = None
    heartbeat_at: SessionTime | None = None
    sample_count: WholeCount
    recorded_s: NonNegative | None = None
    tracking_error_deg: Finite | None = None
    max_overshoot_deg: Finite | None = None

    @model_validator(mode="after")
    def _ends_after_it_starts(self) -> SessionWire:
        if self.ended_at < self.started_at:
            raise _FieldRefused("ended_at", "give an end no earlier than the session's started_at")
        return self


class StepWire(Wire):
    repetition: WholeCount
    step: WholeCount
    pose: text(50)
    target_mcp_deg: Finite
    target_pip_deg: Finite
    target_dip_deg: Finite
    reached: Bool
    time_to_reach_s: NonNegative | None = None
    max_overshoot_deg: Finite
    mean_error_deg: Finite
    held_mcp_deg: Finite | None = None
    held_pip_deg: Finite | None = None
    held_dip_deg: Finite | None = None
    past_mcp_deg: Finite | None = None
    past_pip_deg: Finite | None = None
    past_dip_deg: Finite | None = None


class EventWire(Wire):
    t_s: Finite
    reason: text(50)
    action: text(16)
    message: text()
    values: JsonObject
    channel: text(16) | None = None
    joint: text(8) | None = None


class ComfortWire(Wire):
    pain: whole(0, 10)
    note: text() | None = None
    reported_at: SessionTime


class ProtocolVersionWire(Wire):
    """The clinic's protocol version a session ran, named by the id both records share: the clinic
    stores no version a device sends, and takes a session only on a version it signed."""

    name: text(100, min_length=1)
    version: whole(1, INT32_MAX)
    content_sha256: Hex64


class SessionBundleWire(Wire):
    """PUT /v1/sessions/{id}: a finished session but its chunks' data, with their count and digest."""

    format: Literal[1]
    session: SessionWire
    patient: text(64, min_length=1)
    protocol_version: ProtocolVersionWire
    assignment_global_id: Uuid | None
    steps: Annotated[list[StepWire], Field(max_length=MAX_LIST)]
    events: Annotated[list[EventWire], Field(max_length=MAX_LIST)]
    comfort: ComfortWire | None
    chunk_count: whole(0, MAX_SEQ)
    chunks_sha256: Hex64

    @model_validator(mode="after")
    def _counts_match(self) -> SessionBundleWire:
        seen: dict[tuple[int, int], int] = {}
        for i, s in enumerate(self.steps):
            key = (s.repetition, s.step)
            if key in seen:
                raise _FieldRefused(
                    f"steps[{i}]", f"repetition {key[0]} step {key[1]} is steps[{seen[key]}] already: give each once"
                )
            seen[key] = i
        if (self.chunk_count == 0) != (self.session.sample_count == 0) or self.chunk_count > self.session.sample_count:
            raise _FieldRefused(
                "session.sample_count",
                f"{self.session.sample_count} samples in {self.chunk_count} chunks: "
                "give the samples its chunks hold (each chunk holds at least one)",
            )
        return self


class ChunkMetaWire(JointRangeWire):
    """A sample chunk's columns but its session, seq and data (db/models.py SampleChunk)."""

    t_start_s: Finite
    t_end_s: Finite
    sample_count: whole(1, MAX_CHUNK_SAMPLES)
    codec: Annotated[int, PlainValidator(_check_codec), WithJsonSchema({"type": "integer", "enum": [CODEC]})]
    channels: text(2000, min_length=1)
    abs_error_sum_deg: NonNegative
    abs_error_count: WholeCount

    @model_validator(mode="after")
    def _ends_after_it_starts(self) -> ChunkMetaWire:
        if self.t_end_s < self.t_start_s:
            raise _FieldRefused("t_end_s", "give an end no earlier than t_start_s")
        return self


class ChunkWire(Wire):
    """One chunk of POST /v1/sessions/{id}/chunks, its data as base64."""

    seq: whole(0, MAX_SEQ - 1)
    meta: ChunkMetaWire
    data: Annotated[str, Field(min_length=1, pattern="^[A-Za-z0-9+/]*={0,2}$"), Strict()]


class ChunkBatchWire(Wire):
    chunks: Annotated[list[ChunkWire], Field(min_length=1, max_length=MAX_CHUNKS_PER_BATCH)]


class EnrolWire(Wire):
    """POST /v1/enrol."""

    code: text(64, min_length=1, one_line=True)
    label: text(200, min_length=1, one_line=True)


class EnrolAnswer(Answer):
    device_id: whole(1)
    token: text(128, min_length=1, one_line=True)
    patient: text(64, min_length=1, one_line=True)
    root_public_key: text(64, min_length=1, one_line=True)


class UploadStateAnswer(Answer):
    """GET /v1/sessions/{id}: all of it is here (`complete`), or these chunks are staged."""

    complete: Bool
    staged_seqs: Annotated[list[whole(0, MAX_SEQ - 1)], Field(max_length=MAX_SEQ)]


class VersionAnswer(Answer):
    """GET /v1/version (no token): the clinic's software and the record schema it writes, for a
    clinician comparing a home's `exo-session --version` with the clinic's."""

    software_version: text(50, min_length=1, one_line=True)
    schema_revision: text(32, min_length=1, one_line=True)


class ErrorAnswer(Answer):
    """Every refusal's body: one line, the path of the field at fault when one is, and a `reason` a
    client acts on for some (app/server/api.py: session_bound, staging_quota)."""

    error: str
    field: str | None = None
    reason: str | None = None


class PrescribedPatient(Answer):
    identifier: text(64, min_length=1)
    name: text(200, min_length=1)
    birth_date: Day | None = None
    affected_hand: Literal["left", "right"] | None = None


class PrescribedClinician(Answer):
    identifier: text(64, min_length=1)
    name: text(200, min_length=1)
    created_at: AnyTime


class PrescribedKey(Answer):
    clinician: text(64, min_length=1)
    public_key: text(64, min_length=1)
    is_admin: Bool
    trusted_by: text(64) | None = None
    trust_signature: text(100, min_length=1)
    created_at: AnyTime
    retired_at: AnyTime | None = None


class PrescribedVersion(Answer):
    name: text(100, min_length=1)
    version: whole(1, INT32_MAX)
    content: JsonObject
    content_sha256: Hex64
    created_at: AnyTime
    signature: text(100, min_length=1)
    signer_public_key: text(64, min_length=1)


class PrescribedAssignment(Answer):
    global_id: Uuid
    protocol_content_sha256: Hex64
    prescriber: text(64) | None = None
    rrule: text(min_length=1)
    timezone: text(64, min_length=1)
    starts_at: AnyTime
    ends_at: AnyTime | None = None
    created_at: AnyTime
    signature: text(100, min_length=1)
    signer_public_key: text(64, min_length=1)


class PrescriptionSequence(Answer):
    """The signed, increasing number of the patient's prescriptions: a home refuses an older one (a rollback)."""

    sequence: whole(1, INT32_MAX)
    assignments_sha256: Hex64
    signed_at: AnyTime
    signature: text(100, min_length=1)
    signer_public_key: text(64, min_length=1)


class PrescriptionBundleAnswer(Answer):
    """GET /v1/prescriptions: the patient's profile, signed prescriptions, and what verifies them."""

    format: Literal[1]
    patient: PrescribedPatient
    clinicians: Annotated[list[PrescribedClinician], Field(max_length=MAX_LIST)]
    keys: Annotated[list[PrescribedKey], Field(max_length=MAX_LIST)]
    protocol_versions: Annotated[list[PrescribedVersion], Field(max_length=MAX_LIST)]
    assignments: Annotated[list[PrescribedAssignment], Field(max_length=MAX_LIST)]
    sequence: PrescriptionSequence | None = None


#: Every route's request body, for docs and the fuzz test's generated bodies (their JSON Schema).
REQUESTS: dict[str, type[BaseModel]] = {
    "POST /v1/enrol": EnrolWire,
    "POST /v1/sessions/{id}/chunks": ChunkBatchWire,
    "PUT /v1/sessions/{id}": SessionBundleWire,
}


class _FieldRefused(ValueError):
    """A model validator's refusal of one field below the model (its path from the model's)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.path, self.message = path, message


_PLAIN_MESSAGES = {
    "missing": "required, and missing",
    "extra_forbidden": "unknown field: leave it out",
    "model_type": "give an object",
    "model_attributes_type": "give an object",
    "dict_type": "give an object",
    "list_type": "give a list",
    "string_type": "give text",
    "too_short": "give at least {min_length} items",
    "too_long": "give at most {max_length} items",
    "string_pattern_mismatch": "give base64 text",
    "string_too_short": "give text",
}


def field_path(loc: Iterable[int | str], prefix: str = "") -> str:
    """A pydantic error's place as a path: ("steps", 3, "repetition") -> "steps[3].repetition"."""
    path = prefix
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        elif part:
            path += f".{part}" if path else str(part)
    return path


def _refusal(error: ValidationError, prefix: str) -> tuple[str, str]:
    """The first of a ValidationError's errors as (field path, one line naming it and what to give)."""
    first = error.errors(include_url=False)[0]
    loc = [p for p in first["loc"] if not (isinstance(p, str) and p.startswith(("function-", "literal[")))]
    path = field_path(loc, prefix)
    context = first.get("ctx") or {}
    found = context.get("error")
    if isinstance(found, _FieldRefused):
        return field_path([found.path], path), found.message
    if first["type"] == "literal_error":
        return path, f"give {context.get('expected', 'one of the values allowed')}"
    template = _PLAIN_MESSAGES.get(first["type"])
    message = template.format(**context) if template else first["msg"].removeprefix("Value error, ")
    return path, printable(message)[:300]


def parsed(model: type[M], value: Any, prefix: str = "", refused: type[BundleRefused] | None = None) -> M:
    """`value` (JSON as json.loads gives it) as `model`; else BundleRefused (or `refused`) naming the field."""
    try:
        return model.model_validate(value)
    except ValidationError as error:
        path, message = _refusal(error, prefix)
        raise (refused or BundleRefused)(f"{path or 'body'}: {message}", field=path or None) from None


def chunk_row(seq: int, meta: ChunkMetaWire, data: bytes, where: str = "chunk") -> dict[str, Any]:
    """The staged row of a chunk whose metadata is checked: its data decoded by db/samples.py (the
    exports' decoder) and found to hold `sample_count` samples from `t_start_s` to `t_end_s`."""
    try:
        offsets = chunk_time_offsets(data, meta.channels, meta.sample_count)
    except BadChunk as error:
        raise BundleRefused(f"{where}.data: {error}", field=f"{where}.data") from None
    ends = meta.t_start_s + float(offsets[-1])
    if offsets[0] != 0 or abs(ends - meta.t_end_s) > CHUNK_TIME_TOLERANCE_S or bool((offsets[1:] < offsets[:-1]).any()):
        raise BundleRefused(
            f"{where}.meta.t_end_s: its data's samples run from {meta.t_start_s:g} s to {ends:g} s, "
            f"not to {meta.t_end_s:g} s",
            field=f"{where}.meta.t_end_s",
        )
    return {"seq": seq, "data": data, **meta.model_dump()}


def checked_chunk(seq: Any, meta: Any, data: Any, where: str = "chunk") -> dict[str, Any]:
    """A chunk as it arrives (its seq, its metadata as JSON, its data's bytes) checked whole, as the
    row to stage: seq, data and the meta columns. BundleRefused naming the field's path (from
    `where`, e.g. "chunks[3]") if anything is wrong, its data decoded and counted against its
    metadata included: what is staged, every export of the clinic can read."""
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < MAX_SEQ:
        raise BundleRefused(f"{where}.seq: give a whole number from 0 to {MAX_SEQ - 1}", field=f"{where}.seq")
    if not isinstance(data, bytes) or not data:
        raise BundleRefused(f"{where}.data: give the blob's bytes", field=f"{where}.data")
    return chunk_row(seq, parsed(ChunkMetaWire, meta, f"{where}.meta"), data, where)
