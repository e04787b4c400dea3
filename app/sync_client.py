"""The home side's HTTPS client: enrol this record with a clinic server, then sync with it (docs/server.md).

The home record stays the truth for its sessions and nothing in a session waits on the network:
`sync` runs after the fact, pulls the patient's prescriptions (verified against the root key
pinned at enrolment before anything is written), then pushes each finished session not yet
confirmed: it asks the server what it holds first, so a push cut half way resumes where it
stood, and the server applies the same push twice as once. Connection failures, 5xx and 429
are retried with exponential backoff and full jitter; 401 means the clinic revoked this device
and is not retried. Network trouble never raises: it is recorded on the link (last error,
last attempt) and said in the report.
"""

from __future__ import annotations

import random
import socket
import ssl
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy.engine import Engine

from app.printable import printable
from app.server.addresses import server_url_problem
from app.session_lock import SyncRunning, take_sync_lock
from db.device_token import token_file
from db.errors import RecordError
from db.models import SYNC_UNREACHABLE
from db.sync import (
    AppliedCounts,
    BundleRefused,
    ClinicLink,
    apply_prescription_bundle,
    check_linkable,
    chunk_frames,
    clinic_link,
    link_clinic,
    mark_synced,
    note_sync,
    session_bundle,
    session_chunks,
    unsynced_sessions,
    wire,
)

#: A chunk batch's body as sent, at most: half the server's MAX_BODY_BYTES (app/server/api.py; a test
#: keeps it so), the chunks' bytes and their framing (db/sync/chunk_frames.py) counted alike.
CHUNK_BATCH_BYTES = 1024 * 1024
#: The longest wait a 429's Retry-After may ask of one retry.
MAX_RETRY_AFTER_S = 30.0
MAX_CA_FILE_BYTES = 1024 * 1024
REVOKED = "this device was revoked by the clinic: ask your therapist"


@dataclass(frozen=True)
class SyncReport:
    """What one sync did: sessions the clinic took now, ones it had already, the prescriptions pulled;
    `went`: the global ids of both, in the order they went; `refused`: the sessions the clinic refused;
    `left`: the finished sessions still not confirmed when it ended (refused or not reached);
    `error`: what went wrong, one line (the refusals, the network), None if nothing did."""

    pushed: int
    already: int
    prescriptions: AppliedCounts | None
    error: str | None
    revoked: bool
    went: tuple[str, ...] = ()
    refused: int = 0
    left: int = 0
    unreachable: bool = False
    busy: bool = False


class EnrolError(Exception):
    """Enrolment did not happen; one line. `bad_input`: the URL, code or CA file (exit 2), else the network (1)."""

    def __init__(self, message: str, bad_input: bool) -> None:
        super().__init__(message)
        self.bad_input = bad_input


class NotEnrolled(Exception):
    """Sync on a record that no clinic enrolled."""


def _now() -> datetime:
    return datetime.now(UTC)


def check_server_url(text: str) -> str:
    """The clinic server's base URL: https, or http on a loopback address only; without a trailing slash."""
    problem = server_url_problem(text)
    if problem:
        raise EnrolError(f"server URL {printable(text)!r}: {problem}", bad_input=True)
    return text.rstrip("/")


def read_ca_file(path: Path) -> str:
    """A CA certificate (PEM) to pin: the server's certificate must chain to it and to nothing else."""
    try:
        with path.open("rb") as file:
            raw = file.read(MAX_CA_FILE_BYTES + 1)
    except OSError as error:
        raise EnrolError(f"--ca-file {path}: {error.strerror or error}", bad_input=True) from None
    try:
        pem = raw.decode("ascii")
        if len(raw) > MAX_CA_FILE_BYTES or "-----BEGIN CERTIFICATE-----" not in pem:
            raise ValueError
        ssl.create_default_context(cadata=pem)
    except (ValueError, ssl.SSLError):
        raise EnrolError(
            f"--ca-file {path}: expected a CA certificate in PEM (-----BEGIN CERTIFICATE-----)", bad_input=True
        ) from None
    return pem


def tls_context(ca_pem: str | None) -> ssl.SSLContext:
    """The pinned CA only when one was given at enrolment, else the system's CAs."""
    return ssl.create_default_context(cadata=ca_pem) if ca_pem else ssl.create_default_context()


def transport_for(ca_pem: str | None) -> httpx.HTTPTransport:
    return httpx.HTTPTransport(verify=tls_context(ca_pem), retries=0)


def default_label() -> str:
    name = printable(socket.gethostname()).strip()[:200]
    return name or "home device"


def _server_says(response: httpx.Response) -> str:
    """The server's one-line reason (its JSON "error"), else the status's phrase."""
    try:
        said: str | None = wire.ErrorAnswer.model_validate(response.json()).error
    except ValueError:  # not JSON, or not an error body (pydantic's ValidationError is a ValueError)
        said = None
    text = said or response.reason_phrase or "no reason given"
    return f"HTTP {response.status_code}: {printable(text)[:300]}"


def _network_reason(error: httpx.TransportError) -> str:
    """A failed exchange in words; a certificate the pinned CA (or the system) does not trust says so."""
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, ssl.SSLCertVerificationError):
            return f"the server's certificate is not trusted ({printable(cause.verify_message or cause)})"
        cause = cause.__cause__ or cause.__context__
    if isinstance(error, httpx.TimeoutException):
        return "no answer in time"
    detail = printable(str(error)).strip() or type(error).__name__
    return f"{type(error).__name__}: {detail[:300]}"


def enrol(
    engine: Engine,
    server_url: str,
    code: str,
    ca_file: Path | str | None = None,
    label: str | None = None,
    *,
    timeout_s: float = 10.0,
    transport: httpx.BaseTransport | None = None,
) -> str:
    """Exchange a one-time code for this device's token and link the home record; returns the patient's ID.

    Not retried: a code is single use, and a lost answer to a redeemed one cannot be had again
    (the clinic makes a new code). A record no link could take is refused before the code is
    used; one that refuses the code's patient after it gives the new token up (DELETE /v1/device),
    so the clinic lists no active device whose token no one holds.
    """
    url = check_server_url(server_url)
    ca_pem = read_ca_file(Path(ca_file)) if ca_file is not None else None
    label = label or default_label()
    if printable(label) != label or not 1 <= len(label) <= 200:
        raise EnrolError("--label: expected text of 1 to 200 characters on one line", bad_input=True)
    try:
        check_linkable(engine)
    except RecordError as error:
        raise EnrolError(f"{error} (the code was not used)", bad_input=True) from None
    client = httpx.Client(
        base_url=url, timeout=timeout_s, transport=transport or transport_for(ca_pem), follow_redirects=False
    )
    with client:
        return _enrolled(engine, client, url, code, label, ca_pem)


def _enrolled(engine: Engine, client: httpx.Client, url: str, code: str, label: str, ca_pem: str | None) -> str:
    try:
        response = client.post("/v1/enrol", json={"code": code.strip().upper(), "label": label})
    except httpx.TransportError as error:
        raise EnrolError(f"cannot reach {url}: {_network_reason(error)}", bad_input=False) from None
    if response.status_code in (400, 403):
        raise EnrolError(f"the clinic refused the enrolment: {_server_says(response)}", bad_input=True)
    if response.status_code != 201:
        raise EnrolError(f"enrolment failed: {_server_says(response)}", bad_input=False)
    try:
        answer = wire.parsed(wire.EnrolAnswer, response.json())
    except (ValueError, BundleRefused) as error:
        why = f" ({error})" if isinstance(error, BundleRefused) else ""
        raise EnrolError(
            f"{url} answered the enrolment with something else than a device token{why}", bad_input=False
        ) from None
    try:
        link_clinic(engine, url, answer.token, ca_pem, answer.patient, answer.root_public_key)
    except RecordError as error:
        raise EnrolError(f"{error} ({_given_up(client, answer.token, answer.device_id)})", bad_input=True) from None
    return answer.patient


def _given_up(client: httpx.Client, token: str, device_id: Any) -> str:
    """Revoke the token of an enrolment the home record refused; what the clinic now knows, in words."""
    device = f"device {device_id}" if isinstance(device_id, int) else "the new device"
    try:
        response = client.delete("/v1/device", headers={"Authorization": f"Bearer {token}"})
    except httpx.TransportError as error:
        why = _network_reason(error)
    else:
        if response.status_code in (200, 401):  # 401: revoked already
            return f"the code is used now and {device} revoked again: ask the clinic for a new one"
        why = _server_says(response)
    return f"the code is used now and {device} could not be revoked ({why}): ask the clinic to revoke it"


class _Revoked(Exception):
    pass


class _Unreachable(Exception):
    pass


class _Refused(Exception):
    """A 4xx other than 401 and 429: this request is wrong for the server, and would be again."""


class _Calls:
    """Requests with retries: connection errors, 5xx and 429 back off base * 2^n with full jitter."""

    def __init__(
        self,
        client: httpx.Client,
        attempts: int,
        base_delay_s: float,
        sleep: Callable[[float], None],
        rng: Callable[[], float],
    ) -> None:
        self.client, self.attempts, self.base_delay_s = client, max(1, attempts), base_delay_s
        self.sleep, self.rng = sleep, rng

    def request(
        self, method: str, path: str, body: Any = None, content: bytes | None = None, media_type: str = ""
    ) -> httpx.Response:
        """`body` as JSON, or `content` as it is (of `media_type`)."""
        headers = {"Content-Type": media_type} if content is not None else None
        last = "no attempt made"
        delay = 0.0
        for attempt in range(self.attempts):
            if attempt:
                self.sleep(max(delay, self.rng() * self.base_delay_s * 2 ** (attempt - 1)))
            delay = 0.0
            try:
                response = self.client.request(method, path, json=body, content=content, headers=headers)
            except httpx.TransportError as error:
                last = _network_reason(error)
                if last.startswith("the server's certificate"):
                    raise _Unreachable(last) from None  # the same certificate again: not worth a retry
                continue
            status = response.status_code
            if status == 401:
                raise _Revoked
            if status == 429 or status >= 500:
                last = _server_says(response)
                delay = _retry_after(response)
                continue
            if status >= 400:
                raise _Refused(_server_says(response))
            return response
        raise _Unreachable(last)

    def json(self, method: str, path: str, body: Any = None) -> Any:
        response = self.request(method, path, body)
        try:
            return response.json()
        except ValueError:
            raise _Refused(f"{method} {path}: the server's answer is not JSON") from None


def _retry_after(response: httpx.Response) -> float:
    value = response.headers.get("retry-after", "")
    return min(float(value), MAX_RETRY_AFTER_S) if value.isdigit() else 0.0


def _push(calls: _Calls, engine: Engine, global_id: str) -> bool:
    """One session to the clinic: what it lacks of the chunks, then the bundle. True: the clinic took it now."""
    path = f"/v1/sessions/{global_id}"
    try:
        state = wire.parsed(wire.UploadStateAnswer, calls.json("GET", path))
    except BundleRefused as error:
        raise _Refused(f"GET {path}: the server's answer is not an upload state ({error})") from None
    if state.complete:  # the bundle still goes: it carries a comfort report given after the sync
        calls.request("PUT", path, session_bundle(engine, global_id))
        return False
    staged = set(state.staged_seqs)
    # Each batch sized by the body that carries it, so no session of any length meets the server's limit.
    budget = CHUNK_BATCH_BYTES - chunk_frames.FRAME_OVERHEAD
    while batch := session_chunks(engine, global_id, staged, budget, chunk_frames.framed_size):
        body = chunk_frames.encode_chunks(batch)
        calls.request("POST", f"{path}/chunks", content=body, media_type=chunk_frames.MEDIA_TYPE)
        staged.update(c.seq for c in batch)
    return calls.request("PUT", path, session_bundle(engine, global_id)).status_code == 201


def sync(
    engine: Engine,
    *,
    attempts: int = 4,
    base_delay_s: float = 0.5,
    timeout_s: float = 10.0,
    sleep: Callable[[float], None] = time.sleep,
    rng: Callable[[], float] = random.random,
    transport: httpx.BaseTransport | None = None,
    now: Callable[[], datetime] = _now,
    program: str = "exo-session sync",
) -> SyncReport:
    """Pull the prescriptions, push every finished unsynced session; the outcome noted on the link.

    A session the server refuses (a 4xx) is said in the report and the others still go; network
    trouble stops the sync (the rest would fail the same way) and the next one resumes. One sync at
    a time per record (app/session_lock.py's sync lock): while another holds it this one does
    nothing and says so (`busy`), the other's outcome left on the link.
    """
    link = clinic_link(engine)
    if link is None:
        raise NotEnrolled("this record is not enrolled with a clinic: exo-session enrol --server URL --code CODE")
    if link.revoked_at is not None:
        return SyncReport(0, 0, None, REVOKED, True)
    if link.device_token is None:
        raise NotEnrolled(
            f"this record's device token ({token_file(engine.url)}) is not there: a record moved or copied to "
            "another computer is enrolled again there (a new code from the clinic): "
            "exo-session enrol --server URL --code CODE"
        )
    try:
        lock = take_sync_lock(engine.url, program)
    except SyncRunning as running:
        return SyncReport(0, 0, None, str(running), False, busy=True)
    with lock:
        return _sync(engine, link, attempts, base_delay_s, timeout_s, sleep, rng, transport, now)


def _sync(
    engine: Engine,
    link: ClinicLink,
    attempts: int,
    base_delay_s: float,
    timeout_s: float,
    sleep: Callable[[float], None],
    rng: Callable[[], float],
    transport: httpx.BaseTransport | None,
    now: Callable[[], datetime],
) -> SyncReport:
    pushed = already = refused = 0
    went: list[str] = []
    prescriptions: AppliedCounts | None = None
    problems: list[str] = []

    def report(error: str | None, revoked: bool = False, unreachable: bool = False) -> SyncReport:
        note_sync(engine, now(), error=error, revoked=revoked)
        left = len(unsynced_sessions(engine))
        return SyncReport(
            pushed, already, prescriptions, error, revoked, tuple(went), refused, left, unreachable=unreachable
        )

    try:
        with httpx.Client(
            base_url=link.server_url,
            headers={"Authorization": f"Bearer {link.device_token}"},
            timeout=timeout_s,
            transport=transport or transport_for(link.ca_pem),
            follow_redirects=False,
        ) as client:
            calls = _Calls(client, attempts, base_delay_s, sleep, rng)
            try:
                bundle = calls.json("GET", "/v1/prescriptions")
                prescriptions = apply_prescription_bundle(engine, bundle, link.root_public_key)
            except (_Refused, RecordError) as refusal:
                problems.append(f"prescriptions not taken: {printable(refusal)}")
            for global_id in unsynced_sessions(engine):
                try:
                    created = _push(calls, engine, global_id)
                except _Refused as refusal:
                    problems.append(f"session {global_id} refused: {refusal}")
                    refused += 1
                    continue
                pushed, already = pushed + created, already + (not created)
                went.append(global_id)
                mark_synced(engine, global_id, now())
    except _Revoked:
        return report(REVOKED, revoked=True)
    except _Unreachable as unreachable:
        return report("; ".join([f"{SYNC_UNREACHABLE}: {unreachable}", *problems]), unreachable=True)
    return report("; ".join(problems) or None)
