"""The clinic server's HTTP API (Starlette): enrolment, prescriptions, session pushes (docs/server.md).

Each endpoint checks its input here, so a malformed body is a 400 with one line and never a
500, then calls db/devices.py or db/sync/ in a worker thread: the engine is synchronous
SQLAlchemy and the event loop must not wait on the database (at most DB_CALLS_AT_ONCE at a
time). A device's bearer token is its only credential; the scope it maps to (one patient) goes
with every db call, which refuses anything outside it. Limits: the body's size (from
Content-Length, and counted while it is read, for a body that does not say or lies) and a token
bucket of requests per device kept in this process's memory, so N server processes on one
database allow N times the rate. Every request is one line in the server's log; no answer ever
carries a traceback.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
import traceback
import uuid
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import anyio
import anyio.to_thread
from pydantic import BaseModel
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError
from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect, Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.printable import printable
from db import devices, sync
from db.database import HEAD_REVISION
from db.errors import DatabaseUnavailableError, RecordError
from db.recorder import software_version
from db.sync import chunk_frames, wire

#: A request body's limit; the sync client's chunk batches are at most half of it, counted as sent.
MAX_BODY_BYTES = 2 * 1024 * 1024
#: Requests per minute per device (and per client address for enrolments and refused tokens).
RATE_PER_MINUTE = 600
MAX_TOKEN_CHARS = 128
#: Database calls at once per server process: as many as the engine's pool keeps (SQLAlchemy's 5).
#: More threads would not go faster (one GIL, one database) and, past the pool, would open
#: connections only to close them again; under load the requests wait their turn in order instead
#: of all slowing down together (bench/sync_load.py).
DB_CALLS_AT_ONCE = 5
#: The status logged for a request whose client closed the connection before it was served (nginx's).
CLIENT_GONE = 499

LogLine = Callable[[str], None]
M = TypeVar("M", bound=BaseModel)


#: An error body's "reason" for the refusals a client acts on (docs/server.md, "Errors").
SESSION_BOUND = "session_bound"
STAGING_QUOTA = "staging_quota"


class Refusal(Exception):
    """An answer other than success: its status and one line for the client (and a `reason` it can act on)."""

    def __init__(
        self,
        status: int,
        message: str,
        headers: dict[str, str] | None = None,
        field: str | None = None,
        reason: str | None = None,
    ) -> None:
        super().__init__(message)
        self.status, self.message, self.headers = status, message, headers or {}
        self.field, self.reason = field, reason


def error_response(
    status: int,
    message: str,
    headers: dict[str, str] | None = None,
    field: str | None = None,
    reason: str | None = None,
) -> JSONResponse:
    """A refusal's body (db.sync.wire.ErrorAnswer): one line, the path of the field at fault if one is,
    and a `reason` a client acts on if there is one."""
    body: dict[str, str] = {"error": message}
    if field is not None:
        body["field"] = field
    if reason is not None:
        body["reason"] = reason
    return JSONResponse(body, status_code=status, headers=headers)


def _wire(model: type[M], value: Any) -> M:
    """`value` as the wire's `model`: a 400 naming the field's path if it is not that."""
    try:
        return wire.parsed(model, value)
    except sync.BundleRefused as refused:
        raise Refusal(400, str(refused), field=refused.field) from None


def log_to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class TokenBucket:
    """Requests per minute per key, with a burst of one minute's worth; kept in this process only."""

    MAX_KEYS = 10_000

    def __init__(self, per_minute: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.capacity = float(per_minute)
        self.per_second = per_minute / 60.0
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, when counted)

    def _tokens(self, key: str, now: float) -> float:
        tokens, at = self._buckets.get(key, (self.capacity, now))
        return min(self.capacity, tokens + (now - at) * self.per_second)

    def wait_s(self, key: str) -> float:
        """Seconds until `key` may make a request (0: now), taking nothing."""
        return max(0.0, (1.0 - self._tokens(key, self.clock())) / self.per_second)

    def take(self, key: str) -> float:
        """Take a request for `key`: 0 if allowed, else the seconds until one is."""
        now = self.clock()
        tokens = self._tokens(key, now)
        if tokens < 1.0:
            self._buckets[key] = (tokens, now)
            return (1.0 - tokens) / self.per_second
        if len(self._buckets) >= self.MAX_KEYS and key not in self._buckets:
            self._forget_full(now)
        self._buckets[key] = (tokens - 1.0, now)
        return 0.0

    def _forget_full(self, now: float) -> None:
        """Drop the buckets that have filled up again: they hold nothing a new one would not."""
        for key in [k for k in self._buckets if self._tokens(k, now) >= self.capacity]:
            del self._buckets[key]


async def read_body(request: Request, limit: int) -> bytes:
    """The body's bytes: 413 beyond `limit` bytes (said or counted)."""
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.isdigit():
            raise Refusal(400, "Content-Length: expected a whole number of bytes")
        if int(declared) > limit:
            raise Refusal(413, f"body of {int(declared)} bytes: the limit is {limit} bytes")
    body = bytearray()
    try:
        async for piece in request.stream():
            body += piece
            if len(body) > limit:
                raise Refusal(413, f"body over {limit} bytes: the limit is {limit} bytes")
    except ClientDisconnect:  # the connection closed mid-body: nothing to answer, nothing stored
        raise Refusal(400, "the body ended early: the connection closed") from None
    return bytes(body)


async def read_json(request: Request, limit: int) -> Any:
    """The body as JSON: 413 beyond `limit` bytes (said or counted), 400 if it is not JSON."""
    body = await read_body(request, limit)
    try:
        return json.loads(body, parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise Refusal(400, f"body is not JSON: {_one_line(error)}") from None


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _one_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return printable(text[0] if text else type(error).__name__)


def _global_id(text: str) -> str:
    """A session's global id as the record writes it: a UUID in lower-case hex with dashes."""
    try:
        if str(uuid.UUID(text)) == text:
            return text
    except ValueError:
        pass
    raise Refusal(400, "session id: expected a UUID such as 0b8e5a6c-1f2d-4c3b-9a8e-7d6c5b4a3f21")


def _chunk_records(request: Request, body: bytes) -> list[Any]:
    """The batch's chunks as db.sync.ChunkRecord, from the binary body db/sync/chunk_frames.py frames
    (db.sync.stage_chunks checks each chunk's metadata against its data)."""
    media_type = request.headers.get("content-type", "").partition(";")[0].strip().lower()
    if media_type != chunk_frames.MEDIA_TYPE:
        raise Refusal(
            415,
            f"Content-Type {printable(media_type or 'none')!r}: chunks go as {chunk_frames.MEDIA_TYPE} "
            "(update exo-session on this device)",
        )
    try:
        return chunk_frames.decode_chunks(body)
    except sync.BundleRefused as refused:
        raise Refusal(400, _one_line(refused), field=refused.field) from None


class ClinicApi:
    """The endpoints, over one record; limits and the log as `make_server_app` was given them."""

    def __init__(self, engine: Engine, max_body_bytes: int, rate_per_minute: int) -> None:
        self.engine = engine
        self.max_body_bytes = max_body_bytes
        self.limiter = TokenBucket(rate_per_minute)
        self.db_calls = anyio.CapacityLimiter(DB_CALLS_AT_ONCE)

    async def _db(
        self, call: Callable[..., Any], *args: Any, reading: bool = False, read: Request | None = None
    ) -> Any:
        """`call(engine, *args)` in a worker thread once one of the DB_CALLS_AT_ONCE is free, its
        refusals as HTTP answers. `read`: the request, its body read; not done if its client has gone
        by then (it gave up waiting and will retry: under load that work would only delay the
        requests still waiting, and an enrolment code would be used up for an answer nobody gets).
        Only once the body is read: Starlette's disconnect check takes the next message, body or not."""
        try:
            async with self.db_calls:
                if read is not None and await read.is_disconnected():
                    raise Refusal(CLIENT_GONE, "the client closed the connection before its turn")
                return await anyio.to_thread.run_sync(functools.partial(call, self.engine, *args))
        except devices.EnrolmentRefused as error:
            raise Refusal(403, _one_line(error)) from None
        except sync.SessionBound as error:
            raise Refusal(409, _one_line(error), reason=SESSION_BOUND) from None
        except sync.StagingQuotaFull as error:
            raise Refusal(409, _one_line(error), reason=STAGING_QUOTA) from None
        except sync.OutOfScope:  # the message could name another patient's things: a fixed line instead
            if reading:
                raise Refusal(404, "not found") from None
            raise Refusal(403, "outside this device's patient") from None
        except sync.SyncConflict as error:
            raise Refusal(409, _one_line(error)) from None
        except DatabaseUnavailableError as error:
            raise Refusal(503, f"the clinic's record is unavailable: {_one_line(error)}") from None
        except RecordError as error:
            if error.bad_input:
                raise Refusal(400, _one_line(error), field=getattr(error, "field", None)) from None
            raise
        except DBAPIError as error:
            if error.connection_invalidated or type(error.orig).__name__ == "OperationalError":
                raise Refusal(503, "the clinic's record is unavailable: try again later") from None
            raise

    def _client(self, request: Request) -> str:
        return f"address {request.client.host}" if request.client else "address unknown"

    def _throttle(self, key: str) -> None:
        wait = self.limiter.take(key)
        if wait:
            seconds = max(1, math.ceil(wait))
            raise Refusal(429, f"too many requests: try again in {seconds} s", {"Retry-After": str(seconds)})

    async def _device(self, request: Request) -> Any:
        """The token's DeviceScope (401 without one), its request counted against its device's rate only:
        refused tokens count against the address (429 once it has sent too many), but a valid token is
        never refused for what others behind the same address (a shared NAT) spent it on."""
        client = self._client(request)
        header = request.headers.get("authorization", "")
        scheme, _, token = header.partition(" ")
        scope = None
        if scheme.lower() == "bearer" and 0 < len(token) <= MAX_TOKEN_CHARS and token.isascii():
            scope = await self._db(devices.device_scope, token.strip())
        if scope is None:
            self._throttle(client)
            why = "no device token" if not header else "this device token is unknown or was revoked"
            raise Refusal(401, f"{why}: enrol this device with a code from the clinic", {"WWW-Authenticate": "Bearer"})
        request.state.device_id = scope.device_id
        self._throttle(f"device {scope.device_id}")
        return scope

    async def enrol(self, request: Request) -> Response:
        self._throttle(self._client(request))
        asked = _wire(wire.EnrolWire, await read_json(request, self.max_body_bytes))
        enrolled = await self._db(devices.redeem_code, asked.code, asked.label, read=request)
        request.state.device_id = enrolled.device_id
        return JSONResponse(
            {
                "device_id": enrolled.device_id,
                "token": enrolled.token,
                "patient": enrolled.patient_identifier,
                "root_public_key": enrolled.root_public_key,
            },
            status_code=201,
        )

    async def version(self, request: Request) -> Response:
        """The server's software version (the one its sessions record) and record schema: no token
        needed, nothing of the record read; counted against the address like an enrolment."""
        self._throttle(self._client(request))
        return JSONResponse({"software_version": software_version(), "schema_revision": HEAD_REVISION})

    async def withdraw(self, request: Request) -> Response:
        """The device revokes its own token (its home record refused the enrolment it came from)."""
        scope = await self._device(request)
        await self._db(devices.revoke_own_token, scope)
        return JSONResponse({"revoked": True})

    async def prescriptions(self, request: Request) -> Response:
        scope = await self._device(request)
        try:
            return JSONResponse(await self._db(sync.prescription_bundle, scope, reading=True))
        except Refusal as refusal:  # not served (its rows no longer match their signed sequence): the log says why
            request.state.log_note = refusal.message
            raise

    async def session_state(self, request: Request) -> Response:
        scope = await self._device(request)
        global_id = _global_id(request.path_params["global_id"])
        state = await self._db(sync.upload_state, scope, global_id, reading=True)
        return JSONResponse({"complete": state.complete, "staged_seqs": list(state.staged_seqs)})

    async def session_chunks(self, request: Request) -> Response:
        scope = await self._device(request)
        global_id = _global_id(request.path_params["global_id"])
        records = _chunk_records(request, await read_body(request, self.max_body_bytes))
        await self._db(sync.stage_chunks, scope, global_id, records, read=request)
        return JSONResponse({"received": len(records)})

    async def session_bundle(self, request: Request) -> Response:
        scope = await self._device(request)
        global_id = _global_id(request.path_params["global_id"])
        bundle = await read_json(request, self.max_body_bytes)
        session = bundle.get("session") if isinstance(bundle, dict) else None
        if isinstance(session, dict) and session.get("global_id") != global_id:
            raise Refusal(400, "session.global_id: must equal the session id in the path", field="session.global_id")
        created = await self._db(sync.complete_upload, scope, bundle, read=request)
        return JSONResponse({"created": created}, status_code=201 if created else 200)


def answering(handler: Callable[[Request], Awaitable[Response]]) -> Callable[[Request], Awaitable[Response]]:
    """An endpoint whose refusals are their status and one line, and whose failures a 500 with one line.

    A failure's type, message and place go to the server's log (RequestLog), not to the client.
    """

    async def endpoint(request: Request) -> Response:
        try:
            return await handler(request)
        except Refusal as refusal:
            return error_response(refusal.status, refusal.message, refusal.headers, refusal.field, refusal.reason)
        except Exception as error:
            request.state.log_note = _where(error)
            return error_response(500, "internal error: the server's log has the details")

    return endpoint


def _where(error: BaseException) -> str:
    """The failure for the log, on one line: its type, message and the innermost place in our code."""
    frames = traceback.extract_tb(error.__traceback__)
    ours = [f for f in frames if "/site-packages/" not in f.filename] or frames
    place = f" at {Path(ours[-1].filename).name}:{ours[-1].lineno}" if ours else ""
    return f"{type(error).__name__}: {_one_line(error)}{place}"


class RequestLog:
    """ASGI middleware: one line per request in the server's log (time, client, method, path, status, ms, device)."""

    def __init__(self, app: ASGIApp, log: LogLine) -> None:
        self.app, self.log = app, log

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def sending(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, sending)
        except Exception as error:  # beyond our endpoints (Starlette itself): answered 500 by its outer layer
            scope.setdefault("state", {})["log_note"] = _where(error)
            raise
        finally:
            state = scope.get("state") or {}
            client = scope.get("client")
            note = state.get("log_note")
            self.log(
                f"{datetime.now(UTC).isoformat(timespec='milliseconds')} {client[0] if client else '-'} "
                f"{scope['method']} {printable(scope['path'])} {status} "
                f"{(time.perf_counter() - started) * 1000:.1f}ms device={state.get('device_id', '-')}"
                + (f" error={note}" if note else "")
            )


async def _http_error(request: Request, error: Exception) -> Response:
    """Starlette's own refusals (no such path, a method the path does not take) as one JSON line."""
    assert isinstance(error, HTTPException)
    return error_response(error.status_code, printable(error.detail), error.headers)


def make_server_app(
    engine: Engine,
    *,
    max_body_bytes: int = MAX_BODY_BYTES,
    rate_per_minute: int = RATE_PER_MINUTE,
    log: LogLine | None = None,
) -> ASGIApp:
    """The clinic server as an ASGI app over `engine` (a clinic record at the current schema)."""
    api = ClinicApi(engine, max_body_bytes, rate_per_minute)
    app = Starlette(
        routes=[
            Route("/v1/version", answering(api.version), methods=["GET"]),
            Route("/v1/enrol", answering(api.enrol), methods=["POST"]),
            Route("/v1/device", answering(api.withdraw), methods=["DELETE"]),
            Route("/v1/prescriptions", answering(api.prescriptions), methods=["GET"]),
            Route("/v1/sessions/{global_id}", answering(api.session_state), methods=["GET"]),
            Route("/v1/sessions/{global_id}", answering(api.session_bundle), methods=["PUT"]),
            Route("/v1/sessions/{global_id}/chunks", answering(api.session_chunks), methods=["POST"]),
        ],
        exception_handlers={HTTPException: _http_error},
    )
    return RequestLog(app, log or log_to_stderr)
