"""200 home devices push a day's sessions at once to two clinic server processes on PostgreSQL.

Real parts throughout: a throwaway PostgreSQL cluster (tests/postgres_cluster.py, as the
suite's), the clinic record on it with its first admin, 200 patients each prescribed a
10-minute standard protocol (signed) and given an enrolment code; a trustme CA and a 127.0.0.1
certificate; two `exo-session server` processes on two ports over that one database; 200 home
records (SQLite), each enrolled through app.sync_client.enrol with one server or the other
(alternating), each holding three 10-minute sessions of its own patient at 100 Hz.

The homes' sessions: simulating 600 sessions would take longer than the load itself, so one
template home is made the real way (enrolled for a patient of its own, prescription pulled,
three sessions recorded by `exo-session run --fast --patient` on the simulated finger, the
first of them synced alone: the "one session alone" figure). Each device's home is a copy of
that file, renamed inside the copy with plain SQL BEFORE the device's enrolment: the clinic
link dropped (the template's token is not this device's), the patient's identifier set to the
device's patient, the prescription's global id set to that patient's assignment at the clinic
(its signature is corrected by the first sync's pull), and every session a fresh global id and
unsynced. So link_clinic's checks pass (no other patient's sessions, only the clinic's root key).

The load: every device syncs at once (app.sync_client.sync, the product's defaults: 10 s
timeout, 4 attempts with backoff) from CLIENT_PROCESSES client processes with one thread per
device, on the same 2 cores as the servers and PostgreSQL (a process each would be 200 Python
starts; one process would hold the clients' JSON and base64 to one GIL). Each request is timed
by a transport wrapped round the client's own (`transport=`): start to the whole answer read.
Then checks: the clinic holds 600 sessions (+1 alone), each once, with the homes' steps, and
chunk bytes equal to the homes' (count, sum of lengths, one SHA-256 over all in global-id and
seq order); nothing is left staged; every home says all synced. Where the time went is printed
too: the CPU seconds of the servers, PostgreSQL, the clients and everything else on the machine
(/proc; other work on a shared machine shows there), and the connections PostgreSQL accepted.

Devices that a round left with sessions unsynced (they gave up under the load, as a home does
until its next sync) sync again, round after round, until every session has gone (MAX_ROUNDS at
most): the checks are of the end. Exit 1 when a consistency check fails (or the set-up does);
the speed goals (600 sessions < 40 s, p99 < 5 s, bodies within 1.1× the chunk bytes) hold on a
quiet machine and are printed, met or not.
"""

from __future__ import annotations

import argparse
import hashlib
import multiprocessing
import os
import re
import resource
import shutil
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import text

from app.arguments import whole_number
from app.sync_client import enrol, sync, transport_for
from db.accounts import set_up_first_admin
from db.database import open_database
from db.devices import new_enrolment_code
from db.store import add_patient, prescribe_protocol
from db.sync import clinic_link, unsynced_sessions
from protocols import Protocol, resolve_protocol, validate_protocol
from protocols.files import protocol_to_toml
from tests.postgres_cluster import PostgresUnavailable, new_postgres_database, postgres_cluster
from tests.throwaway_tls import Tls, free_port, make_tls

ROOT = Path(__file__).resolve().parents[1]
DEVICES = 200
SESSIONS_PER_DEVICE = 3
CLIENT_PROCESSES = 2
GOAL_ALONE_S = 1.0
GOAL_ALL_S = 40.0
GOAL_P99_S = 5.0
GOAL_BODY_RATIO = 1.1
CLIENT_TIMEOUT_S = 10.0  # app.sync_client.sync's default: what a device waits for an answer
TEMPLATE_PATIENT = "bench-template"
ADMIN, ADMIN_PASSPHRASE = "bench-ot", "bench admin passphrase"
#: Only a hung server or client misses these (not timing checks).
START_DEADLINE_S = 60.0
LOAD_DEADLINE_S = 600.0
#: Rounds of syncs at most: the first, then again for the devices it left with sessions unsynced.
MAX_ROUNDS = 10
_LOG_LINE = re.compile(r" (GET|POST|PUT) (\S+) (\d{3}) ([\d.]+)ms ")


class BenchFailed(Exception):
    """A part of the set-up did not come up (a server, a recorded session); one line."""


def _patient(i: int) -> str:
    return f"bench-{i:03d}"


def ten_minute_protocol() -> Protocol:
    """The standard tendon glide with 9 repetitions: about 10 minutes (as bench/session_speed.py)."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(name="tendon-glide-10min", repetitions=9)
    return validate_protocol(data, "bench")


# --- measuring requests ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Call:
    kind: str  # prescriptions, state, chunks, bundle
    status: int  # 0: no answer (a connection error or timeout)
    seconds: float
    sent: int
    received: int


_KINDS = ("prescriptions", "state", "chunks", "bundle")


def _kind(request: httpx.Request) -> str:
    path = request.url.path
    if path == "/v1/prescriptions":
        return "prescriptions"
    if path.endswith("/chunks"):
        return "chunks"
    return "bundle" if request.method == "PUT" else "state"


class TimedTransport(httpx.BaseTransport):
    """The client's own transport, each exchange timed from sending to the whole answer read."""

    def __init__(self, inner: httpx.BaseTransport) -> None:
        self.inner = inner
        self.calls: list[Call] = []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        started = time.monotonic()
        sent = len(request.content)
        try:
            response = self.inner.handle_request(request)
            body = response.read()
        except httpx.TransportError:
            self.calls.append(Call(_kind(request), 0, time.monotonic() - started, sent, 0))
            raise
        self.calls.append(Call(_kind(request), response.status_code, time.monotonic() - started, sent, len(body)))
        return httpx.Response(
            response.status_code, headers=response.headers, content=body, extensions=response.extensions
        )

    def close(self) -> None:
        self.inner.close()


@dataclass(frozen=True)
class DeviceResult:
    home: str
    pushed: int
    already: int
    error: str | None
    left_unsynced: int
    started: float  # time.monotonic(): one clock for all of the machine's processes
    ended: float
    calls: list[Call]


def sync_device(home: Path) -> DeviceResult:
    """One device's sync as `exo-session sync` runs it, its requests timed."""
    engine = open_database(f"sqlite:///{home}", sweep=False)
    try:
        link = clinic_link(engine)
        assert link is not None, f"{home}: not enrolled"
        transport = TimedTransport(transport_for(link.ca_pem))
        started = time.monotonic()
        report = sync(engine, transport=transport, timeout_s=CLIENT_TIMEOUT_S)
        ended = time.monotonic()
        return DeviceResult(
            str(home),
            report.pushed,
            report.already,
            report.error,
            len(unsynced_sessions(engine)),
            started,
            ended,
            transport.calls,
        )
    finally:
        engine.dispose()


def _client_process(homes: list[str], ready: Any, go: Any, results: Any) -> None:
    """A client machine's share of the devices: one thread each, all starting when `go` is set;
    returns their results and the CPU seconds this process spent on them."""
    with ThreadPoolExecutor(max_workers=len(homes)) as pool:
        ready.put(os.getpid())
        go.wait()
        before = _own_cpu_s()
        outcomes = list(pool.map(sync_device, [Path(h) for h in homes]))
    results.put((outcomes, _own_cpu_s() - before))


# --- where the CPU went (Linux /proc; zeros elsewhere) --------------------------------------------


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _process_cpu_s(pid: int, children_too: bool = False) -> float:
    """A process's CPU seconds (all its threads); `children_too`: and its children's that have ended."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    ticks = sum(int(v) for v in fields[11 : 15 if children_too else 13])
    return ticks / os.sysconf("SC_CLK_TCK")


def _postgres_cpu_s(socket_dir: str) -> float:
    """The cluster's CPU: its postmaster (whose PID the socket's lock file holds) and its children,
    running or ended (the backends serving the servers' connections, the WAL writer...); not the
    CPU of other clusters on the machine (the test suites')."""
    try:
        postmaster = int(next(Path(socket_dir).glob(".s.PGSQL.*.lock")).read_text().split()[0])
    except (OSError, StopIteration, ValueError, IndexError):
        return 0.0
    total = _process_cpu_s(postmaster, children_too=True)
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == postmaster:
                    total += _process_cpu_s(int(entry.name))
            except (OSError, ValueError, IndexError):
                continue
    return total


def _machine_busy_s() -> float:
    """CPU seconds the machine's CPUs have worked since boot (not idle, waiting for I/O or taken by the host)."""
    try:
        ticks = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError):
        return 0.0
    return (sum(ticks[:7]) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")  # user .. softirq, less idle, iowait


@dataclass(frozen=True)
class CpuUse:
    servers: float
    postgres: float
    clients: float
    machine: float

    @classmethod
    def now(cls, server_pids: list[int], socket_dir: str) -> CpuUse:
        return cls(sum(_process_cpu_s(p) for p in server_pids), _postgres_cpu_s(socket_dir), 0.0, _machine_busy_s())

    def since(self, before: CpuUse, clients: float) -> CpuUse:
        return CpuUse(
            self.servers - before.servers, self.postgres - before.postgres, clients, self.machine - before.machine
        )


# --- the clinic, its servers, the homes ---------------------------------------------------------


@dataclass
class ServerProcess:
    url: str
    process: subprocess.Popen[bytes]
    log: Path


@contextmanager
def server_processes(
    db_url: str, tls: Tls, folder: Path, count: int, env: dict[str, str]
) -> Iterator[list[ServerProcess]]:
    """`count` `exo-session server` processes on their own ports, killed when the block ends (Ctrl-C too)."""
    servers: list[ServerProcess] = []
    try:
        for n in range(count):
            port, log = free_port(), folder / f"server-{n}.log"
            command = [sys.executable, "-m", "app.cli", "server", "--db", db_url, "--listen", f"127.0.0.1:{port}"]
            command += ["--tls-cert", str(tls.cert_file), "--tls-key", str(tls.key_file)]
            with log.open("w") as stderr:  # one line per request: a file, never a pipe nobody reads
                process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr, env=env)
            servers.append(ServerProcess(f"https://127.0.0.1:{port}", process, log))
        for server in servers:
            _wait_serving(server)
        yield servers
    finally:
        for server in servers:
            if server.process.poll() is None:
                server.process.kill()
        for server in servers:
            server.process.wait(timeout=30)


def _wait_serving(server: ServerProcess) -> None:
    deadline = time.monotonic() + START_DEADLINE_S
    while time.monotonic() < deadline:
        if f"serving {server.url}" in server.log.read_text():
            return
        if server.process.poll() is not None:
            raise BenchFailed(f"the server exited ({server.process.returncode}): {server.log.read_text()[-1000:]}")
        time.sleep(0.05)
    raise BenchFailed(f"{server.url}: the server did not start in {START_DEADLINE_S:.0f} s")


@dataclass(frozen=True)
class Clinic:
    url: str
    codes: dict[str, str]  # patient -> enrolment code
    assignments: dict[str, str]  # patient -> the assignment's global id


def make_clinic(url: str, patients: list[str], protocol: Protocol) -> Clinic:
    engine = open_database(url, sweep=False)
    try:
        signer, _ = set_up_first_admin(engine, ADMIN, "Bench Therapist, OT", ADMIN_PASSPHRASE)
        content = protocol.model_dump(mode="json")
        starts = datetime.now(UTC) - timedelta(days=1)
        codes = {}
        for n, patient in enumerate(patients):
            add_patient(engine, patient, f"Bench Patient {n}", affected_hand="right", actor=ADMIN)
            prescribe_protocol(
                engine, patient, protocol.name, protocol.version, content, "FREQ=DAILY", starts, signer=signer
            )
            codes[patient] = new_enrolment_code(engine, signer, patient).code
        with engine.connect() as connection:
            rows = connection.execute(
                text("SELECT p.identifier, a.global_id FROM assignments a JOIN patients p ON p.id = a.patient_id")
            ).all()
        return Clinic(url, codes, dict(rows))
    finally:
        engine.dispose()


def _run_session(home: Path, protocol_file: Path, env: dict[str, str]) -> None:
    """One session recorded at home as the patient runs it: `exo-session run --fast --patient`."""
    command = [sys.executable, "-m", "app.cli", "run", "--protocol", str(protocol_file), "--fast"]
    command += ["--patient", TEMPLATE_PATIENT, "--db", f"sqlite:///{home}"]
    done = subprocess.run(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise BenchFailed(f"exo-session run failed ({done.returncode}): {done.stderr.strip()[-500:]}")


def _checkpoint(path: Path) -> None:
    """What the WAL holds moved into the file, so a copy of the file alone is the whole record."""
    with sqlite3.connect(path) as connection:
        busy, _, _ = connection.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    connection.close()
    if busy:
        raise BenchFailed(f"{path}: the WAL could not be checkpointed")


def make_template(
    folder: Path, clinic: Clinic, server: ServerProcess, tls: Tls, protocol_file: Path, env: dict[str, str]
) -> tuple[Path, DeviceResult]:
    """The template home: enrolled, three sessions recorded; the first synced alone (timed)."""
    home = folder / "template.db"
    engine = open_database(f"sqlite:///{home}", sweep=False)
    try:
        enrol(engine, server.url, clinic.codes[TEMPLATE_PATIENT], tls.ca_file, "bench template")
        first = sync(engine)  # the prescription pulled: sessions can run
        if first.error:
            raise BenchFailed(f"the template's first sync: {first.error}")
        _run_session(home, protocol_file, env)
        alone = sync_device(home)
        for _ in range(SESSIONS_PER_DEVICE - 1):
            _run_session(home, protocol_file, env)
    finally:
        engine.dispose()
    _checkpoint(home)
    return home, alone


def copy_home(template: Path, target: Path, patient: str, assignment_global_id: str, template_assignment: str) -> None:
    """The template's day as `patient`'s own, before the device is enrolled (module docstring)."""
    shutil.copyfile(template, target)
    with sqlite3.connect(target) as connection:
        connection.execute("PRAGMA foreign_keys = ON")
        # The template's link, made this patient's: its pinned root (the clinic's) stays, so the pulled
        # keys are the clinic's and the record can be enrolled (a record of keys and no link cannot).
        connection.execute("UPDATE clinic_link SET patient_identifier = ?, device_token = 'none'", (patient,))
        connection.execute("DELETE FROM prescription_sequences")  # the template patient's: this one's comes at the pull
        connection.execute("UPDATE patients SET identifier = ? WHERE identifier = ?", (patient, TEMPLATE_PATIENT))
        connection.execute(
            "UPDATE assignments SET global_id = ? WHERE global_id = ?", (assignment_global_id, template_assignment)
        )
        ids = [row[0] for row in connection.execute("SELECT id FROM sessions")]
        connection.executemany(
            "UPDATE sessions SET global_id = ?, synced_at = NULL WHERE id = ?", [(str(uuid.uuid4()), i) for i in ids]
        )
    connection.close()


# --- what the clinic holds against what the homes hold ------------------------------------------


@dataclass(frozen=True)
class Holdings:
    sessions: int
    distinct_sessions: int
    steps: int
    chunks: int
    chunk_bytes: int
    digest: str


def _holdings(rows: Iterator[tuple[str, int, bytes]], sessions: int, distinct: int, steps: int) -> Holdings:
    """Chunks (global id, seq, data) in global-id and seq order: their count, bytes and one SHA-256."""
    digest, count, size = hashlib.sha256(), 0, 0
    for global_id, seq, data in rows:
        digest.update(f"{global_id}:{seq}:".encode())
        digest.update(data)
        count, size = count + 1, size + len(data)
    return Holdings(sessions, distinct, steps, count, size, digest.hexdigest())


_CHUNKS_IN_ORDER = (
    "SELECT s.global_id, c.seq, c.data FROM sample_chunks c JOIN sessions s ON s.id = c.session_id "
    "ORDER BY s.global_id, c.seq"
)


def postgres_sessions(url: str) -> int:
    """Connections PostgreSQL has accepted to the clinic's database so far (a pool that churns shows here)."""
    engine = open_database(url, sweep=False, migrate=False)
    try:
        with engine.connect() as connection:
            return int(
                connection.execute(
                    text("SELECT sessions FROM pg_stat_database WHERE datname = current_database()")
                ).scalar_one()
            )
    finally:
        engine.dispose()


def clinic_holdings(url: str) -> tuple[Holdings, int]:
    """The clinic's sessions and chunks, and how many chunks are still staged."""
    engine = open_database(url, sweep=False)
    try:
        with engine.connect() as connection:
            sessions, distinct = connection.execute(
                text("SELECT count(*), count(DISTINCT global_id) FROM sessions")
            ).one()
            steps = connection.execute(text("SELECT count(*) FROM step_results")).scalar_one()
            staged = connection.execute(text("SELECT count(*) FROM staged_chunks")).scalar_one()
            rows = connection.execution_options(stream_results=True, yield_per=1000).execute(text(_CHUNKS_IN_ORDER))
            held = _holdings(((g, s, bytes(d)) for g, s, d in rows), sessions, distinct, steps)
        return held, staged
    finally:
        engine.dispose()


def homes_holdings(homes: list[Path]) -> Holdings:
    """The homes' sessions and chunks together, in the same order as the clinic's."""
    by_session: list[tuple[str, Path]] = []
    steps = 0
    for home in homes:
        with sqlite3.connect(home) as connection:
            ids = [row[0] for row in connection.execute("SELECT global_id FROM sessions WHERE synced_at IS NOT NULL")]
            steps += connection.execute(
                "SELECT count(*) FROM step_results r JOIN sessions s ON s.id = r.session_id "
                "WHERE s.synced_at IS NOT NULL"
            ).fetchone()[0]
        connection.close()
        by_session += [(global_id, home) for global_id in ids]
    by_session.sort()

    def rows() -> Iterator[tuple[str, int, bytes]]:
        for global_id, home in by_session:
            with sqlite3.connect(home) as connection:
                yield from connection.execute(
                    "SELECT s.global_id, c.seq, c.data FROM sample_chunks c JOIN sessions s ON s.id = c.session_id "
                    "WHERE s.global_id = ? ORDER BY c.seq",
                    (global_id,),
                )
            connection.close()

    return _holdings(rows(), len(by_session), len({g for g, _ in by_session}), steps)


# --- figures ------------------------------------------------------------------------------------


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


def _server_ms(logs: list[Path], since_line: list[int]) -> list[float]:
    """Time inside the servers per request (their log lines), from the load's first line on."""
    ms: list[float] = []
    for log, skip in zip(logs, since_line, strict=True):
        for line in log.read_text().splitlines()[skip:]:
            found = _LOG_LINE.search(line)
            if found:
                ms.append(float(found.group(4)))
    return ms


def print_alone(alone: DeviceResult) -> None:
    took = alone.ended - alone.started
    parts = ", ".join(f"{c.kind} {c.seconds * 1000:.0f} ms" for c in alone.calls)
    print(f"one session alone: sync in {took:.2f} s ({len(alone.calls)} requests: {parts})")
    print(f"  goal < {GOAL_ALONE_S:.0f} s: {_met(took < GOAL_ALONE_S and alone.pushed == 1 and not alone.error)}")


def print_load(results: list[DeviceResult], went: float, server_ms: list[float]) -> float:
    calls = [c for r in results for c in r.calls]
    total = max(r.ended for r in results) - went
    sessions, already = sum(r.pushed for r in results), sum(r.already for r in results)
    answered = [c for c in calls if c.status]
    moved_up, moved_down = sum(c.sent for c in calls), sum(c.received for c in calls)
    print(
        f"{len(results)} devices at once, {sessions + already} sessions synced: {total:.1f} s, "
        f"{len(calls)} requests ({len(calls) / total:.1f}/s), {(moved_up + moved_down) / 1e6:.0f} MB of bodies moved "
        f"({moved_up / 1e6:.0f} MB up, {moved_down / 1e6:.1f} MB down; {moved_up / total / 1e6:.1f} MB/s)"
    )
    latencies = [c.seconds for c in answered]
    print(
        f"  latency per request (client, send to answer read): p50 {_percentile(latencies, 0.5) * 1000:.0f} ms, "
        f"p99 {_percentile(latencies, 0.99) * 1000:.0f} ms, max {max(latencies) * 1000:.0f} ms"
    )
    for kind in _KINDS:
        of_kind = [c.seconds for c in answered if c.kind == kind]
        if of_kind:
            print(
                f"    {kind:13} {len(of_kind):4}: p50 {_percentile(of_kind, 0.5) * 1000:6.0f} ms, "
                f"p99 {_percentile(of_kind, 0.99) * 1000:6.0f} ms"
            )
    if server_ms:
        print(
            f"  inside the servers (their log): p50 {_percentile(server_ms, 0.5):.0f} ms, "
            f"p99 {_percentile(server_ms, 0.99):.0f} ms"
        )
    statuses: dict[int, int] = {}
    for c in calls:
        statuses[c.status] = statuses.get(c.status, 0) + 1
    unanswered = statuses.pop(0, 0)
    refused = {s: n for s, n in statuses.items() if s not in (200, 201)}
    if unanswered or refused:
        print(
            f"  retried by the client: {unanswered} requests without an answer in its {CLIENT_TIMEOUT_S:.0f} s"
            + (f", answers {refused}" if refused else "")
            + (
                f"; {already} sessions the clinic had taken before the answer was lost (their retry found them there)"
                if already
                else ""
            )
        )
    durations = [r.ended - r.started for r in results]
    print(f"  per device: sync p50 {statistics.median(durations):.1f} s, longest {max(durations):.1f} s")
    return total


def print_goals(results: list[DeviceResult], total: float, chunk_bytes: int) -> None:
    """The speed goals of a quiet machine (issue 28), met or not: under other load they may not be, and
    that alone is no failure (the consistency checks are). `chunk_bytes`: the load's sessions' chunks.
    Bodies count every attempt, as the network carries them: under load a request left without an
    answer in the client's time is sent again whole (said apart)."""
    calls = [c for r in results for c in r.calls]
    latencies = [c.seconds for c in calls if c.status]
    p99 = _percentile(latencies, 0.99) if latencies else float("inf")
    bodies = sum(c.sent + c.received for c in calls)
    resent = sum(c.sent for c in calls if not c.status)
    by_kind = {kind: sum(c.sent + c.received for c in calls if c.kind == kind) for kind in _KINDS}
    ratio = bodies / chunk_bytes if chunk_bytes else float("inf")
    sessions = len(results) * SESSIONS_PER_DEVICE
    print(f"goals (a quiet machine): {sessions} sessions < {GOAL_ALL_S:.0f} s: {_met(total < GOAL_ALL_S)}")
    print(f"  p99 latency < {GOAL_P99_S:.0f} s: {_met(p99 < GOAL_P99_S)} ({p99:.1f} s)")
    print(
        f"  bodies within {GOAL_BODY_RATIO}× the chunk bytes: {_met(ratio <= GOAL_BODY_RATIO)} "
        f"({bodies / 1e6:.1f} MB for {chunk_bytes / 1e6:.1f} MB, {ratio:.3f}×: "
        + ", ".join(f"{kind} {size / 1e6:.1f} MB" for kind, size in by_kind.items())
        + f"; of all, {resent / 1e6:.1f} MB in requests sent again after no answer in time)"
    )


def print_cpu(cpu: CpuUse, seconds: float) -> None:
    """Where the machine's CPU went during the load: the profile's first cut."""
    ours = cpu.servers + cpu.postgres + cpu.clients
    cores = os.cpu_count() or 1
    print(
        f"  CPU during the load ({cores} cores × {seconds:.0f} s = {cores * seconds:.0f} CPU-s): "
        f"servers {cpu.servers:.0f} s, "
        f"PostgreSQL {cpu.postgres:.0f} s, clients {cpu.clients:.0f} s, everything else on the machine "
        f"{max(0.0, cpu.machine - ours):.0f} s"
    )


def print_checks(results: list[DeviceResult], clinic: Holdings, staged: int, homes: Holdings) -> bool:
    expected = len(results) * SESSIONS_PER_DEVICE + 1
    errors = [r.error for r in results if r.error]
    checks = {
        f"every device: its {SESSIONS_PER_DEVICE} sessions confirmed, no error, nothing left unsynced": all(
            r.pushed + r.already == SESSIONS_PER_DEVICE and not r.error and r.left_unsynced == 0 for r in results
        ),
        f"the clinic holds {expected} sessions ({len(results)}×{SESSIONS_PER_DEVICE} + 1 alone), each once": (
            clinic.sessions == clinic.distinct_sessions == expected
        ),
        "the same sessions and steps as the homes": (clinic.sessions, clinic.steps) == (homes.sessions, homes.steps),
        "chunks: the same count, bytes and SHA-256 as the homes'": (
            (clinic.chunks, clinic.chunk_bytes, clinic.digest) == (homes.chunks, homes.chunk_bytes, homes.digest)
        ),
        "nothing left staged at the clinic": staged == 0,
    }
    print(
        f"checks: clinic {clinic.sessions} sessions, {clinic.chunks} chunks, {clinic.chunk_bytes / 1e6:.1f} MB, "
        f"sha256 {clinic.digest[:16]}…; homes {homes.sessions}, {homes.chunks}, {homes.chunk_bytes / 1e6:.1f} MB, "
        f"{homes.digest[:16]}…"
    )
    for what, ok in checks.items():
        print(f"  {what}: {'yes' if ok else 'NO'}")
    if errors:
        print(f"  first error of {len(errors)}: {errors[0]}")
    return all(checks.values())


# --- the run --------------------------------------------------------------------------------------


def run_load(homes: list[Path], processes: int) -> tuple[list[DeviceResult], float, float]:
    """Every device syncs at once: `processes` client processes, one thread per device in each.
    Returns the devices' results, when they went, and the clients' CPU seconds."""
    context = multiprocessing.get_context("spawn")
    ready, results, go = context.Queue(), context.Queue(), context.Event()
    shares = [[str(h) for h in homes[k::processes]] for k in range(processes)]
    workers = [context.Process(target=_client_process, args=(share, ready, go, results)) for share in shares if share]
    try:
        for worker in workers:
            worker.start()
        for _ in workers:
            ready.get(timeout=START_DEADLINE_S)
        went = time.monotonic()
        go.set()
        outcomes: list[DeviceResult] = []
        cpu = 0.0
        for _ in workers:
            done, spent = results.get(timeout=LOAD_DEADLINE_S)
            outcomes += done
            cpu += spent
        for worker in workers:
            worker.join(timeout=30)
        return outcomes, went, cpu
    finally:
        for worker in workers:
            if worker.is_alive():
                worker.kill()
                worker.join(timeout=10)


def _merged(before: DeviceResult, again: DeviceResult) -> DeviceResult:
    """A device's syncs as one: what each sent and confirmed, how the last one ended."""
    return DeviceResult(
        before.home,
        before.pushed + again.pushed,
        before.already + again.already,
        again.error,
        again.left_unsynced,
        before.started,
        again.ended,
        before.calls + again.calls,
    )


def sync_until_done(homes: list[Path], processes: int) -> tuple[list[DeviceResult], float, float, list[int]]:
    """Every device syncs at once; those left with sessions unsynced (they gave up under the load, as a
    home does, until its next sync) sync again at once, round after round, until none is left or
    MAX_ROUNDS. Returns each device's syncs merged, when the first round went, the clients' CPU
    seconds, and how many devices each round after the first synced again."""
    results, went, cpu = run_load(homes, processes)
    by_home = {r.home: r for r in results}
    again: list[int] = []
    while len(again) < MAX_ROUNDS - 1:
        pending = [Path(h) for h, r in by_home.items() if r.left_unsynced or r.error]
        if not pending:
            break
        again.append(len(pending))
        retried, _, spent = run_load(pending, min(processes, len(pending)))
        cpu += spent
        for result in retried:
            by_home[result.home] = _merged(by_home[result.home], result)
    return list(by_home.values()), went, cpu, again


def bench(folder: Path, devices: int, processes: int) -> bool:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "EXO_SESSION_DATA_DIR": str(folder / "user-data")}
    os.environ["EXO_SESSION_DATA_DIR"] = env["EXO_SESSION_DATA_DIR"]  # nothing of the user's own data folder
    protocol = ten_minute_protocol()
    protocol_file = folder / "ten-minutes.toml"
    protocol_file.write_text(protocol_to_toml(protocol))
    patients = [TEMPLATE_PATIENT] + [_patient(i) for i in range(devices)]
    with ExitStack() as stack:
        started = time.perf_counter()
        cluster = stack.enter_context(postgres_cluster("PostgreSQL benchmarks"))
        clinic = make_clinic(new_postgres_database(cluster), patients, protocol)
        print(
            f"clinic: PostgreSQL cluster, record, first admin, {len(patients)} patients with a signed "
            f"prescription and an enrolment code in {time.perf_counter() - started:.1f} s"
        )
        tls = make_tls(folder)
        servers = stack.enter_context(server_processes(clinic.url, tls, folder, 2, env))
        started = time.perf_counter()
        template, alone = make_template(folder, clinic, servers[0], tls, protocol_file, env)
        print(
            f"template home: enrolled, {SESSIONS_PER_DEVICE} sessions of 10 minutes recorded on the simulated "
            f"finger in {time.perf_counter() - started:.1f} s ({template.stat().st_size / 1e6:.1f} MB)"
        )
        print_alone(alone)
        started = time.perf_counter()
        homes = []
        for i in range(devices):
            home = folder / f"home-{i:03d}.db"
            copy_home(
                template, home, _patient(i), clinic.assignments[_patient(i)], clinic.assignments[TEMPLATE_PATIENT]
            )
            engine = open_database(f"sqlite:///{home}", sweep=False)
            try:
                enrol(engine, servers[i % 2].url, clinic.codes[_patient(i)], tls.ca_file, f"bench device {i}")
            finally:
                engine.dispose()
            homes.append(home)
        print(
            f"{devices} homes copied and enrolled (alternating between the 2 servers) "
            f"in {time.perf_counter() - started:.1f} s"
        )
        log_lines = [len(s.log.read_text().splitlines()) for s in servers]
        print(f"syncing {devices} devices at once from {processes} client processes ...", flush=True)
        pids = [s.process.pid for s in servers]
        connections_before = postgres_sessions(clinic.url)
        cpu_before = CpuUse.now(pids, cluster["socket_dir"])
        results, went, client_cpu, rounds = sync_until_done(homes, processes)
        cpu = CpuUse.now(pids, cluster["socket_dir"]).since(cpu_before, client_cpu)
        total = print_load(results, went, _server_ms([s.log for s in servers], log_lines))
        if rounds:
            print(f"  devices that synced again, round by round, until all had synced: {rounds}")
        print_cpu(cpu, total)
        print(
            "  PostgreSQL connections opened by the servers during the load: "
            f"{postgres_sessions(clinic.url) - connections_before - 1}"
        )
        clinic_held, staged = clinic_holdings(clinic.url)
        ok = print_checks(results, clinic_held, staged, homes_holdings([template, *homes]))
        print_goals(results, total, homes_holdings(homes).chunk_bytes)
        return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench sync", description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=whole_number(1, 999), default=DEVICES, metavar="N")
    parser.add_argument("--client-processes", type=whole_number(1, 16), default=CLIENT_PROCESSES, metavar="N")
    args = parser.parse_args(argv)
    print(
        f"sync load: {args.devices} devices × {SESSIONS_PER_DEVICE} sessions of 10 minutes at 100 Hz, "
        "two `exo-session server` processes on one PostgreSQL, TLS on loopback"
    )
    try:
        with tempfile.TemporaryDirectory(prefix="exo-bench-sync-") as folder:
            ok = bench(Path(folder), args.devices, args.client_processes)
    except KeyboardInterrupt:
        print("sync load: interrupted; the servers and the PostgreSQL cluster were stopped", file=sys.stderr)
        return 130
    except (BenchFailed, PostgresUnavailable) as error:
        print(f"sync load: {error}", file=sys.stderr)
        return 1
    if not ok:
        print("sync load: FAILED: a consistency check did not hold (above)", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
