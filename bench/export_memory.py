"""Memory of an export with its samples: a year of a patient's record, each format in its own process.

One patient on tendon-glide-standard twice a day for 365 days: 730 sessions of 69,100 samples
(100 Hz, 11 min 31 s each), 50.4 M samples in all. Four sessions are recorded through
db.recorder.SessionRecorder at the real sample rate (a synthetic finger that lags its target,
with sensor noise and dropouts, as the simulator's samples carry `true_deg`), one for each
quarter's stage of recovery; every other session is opened and finished by the recorder too,
its chunks copied from its quarter's recording, so the export reads and decodes every one of
them. Generated once into .bench-cache/ and reused. Each format is then exported by
`exo-session export` in a process of its own (`--samples` for csv and json, the formats that
take it) and its peak resident memory read from the kernel (/proc's VmHWM, see
EXPORT_COMMAND). Goal: under 300 MB for each format, the year as for a day.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from datetime import UTC, date, datetime, timedelta
from pathlib import Path

import numpy as np
from sqlalchemy import func, insert, literal, select, update

from db.accounts import set_up_first_admin
from db.database import open_database
from db.models import SampleChunk, TherapySession
from db.recorder import SessionRecorder
from db.store import add_patient, assign_protocol, store_protocol_version
from protocols import load_builtin_protocol
from protocols.records import Sample, SessionStatus, StepResult
from protocols.trajectory import build_trajectory

CACHE = Path(__file__).resolve().parents[1] / ".bench-cache"
PATIENT = "bench-001"
CLINICIAN, PASSPHRASE = "bench-ot", "bench passphrase"
ZONE = "Europe/Berlin"
RRULE = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
FIRST = date(2026, 1, 5)
DAYS = 365
QUARTERS = 4
GOAL_MB = 300.0
SUFFIX = {"csv": "zip", "json": "json", "fhir": "fhir.json", "report": "pdf", "ics": "ics"}
WITH_SAMPLES = ("csv", "json")
CONTROLLED = ("mcp", "pip")
#: About what a sample adds to the file (measured), to check the disk can take it first.
BYTES_PER_SAMPLE = {"json": 500, "csv": 25}


def _recorded_template(
    engine, protocol, protocol_id: int, started: datetime, recovery: float, seed: int
) -> tuple[int, list[StepResult]]:
    """One session through the recorder: every sample at 100 Hz, then its step results."""
    rng = np.random.default_rng(seed)
    trajectory = build_trajectory(protocol)
    target = np.asarray(trajectory.targets_deg)
    reach = np.array([0.7, 0.75, 0.8]) + 0.25 * recovery
    finger = np.empty_like(target)
    finger[0] = target[0]
    for k in range(1, len(target)):  # a first-order lag, 0.25 s
        finger[k] = finger[k - 1] + (target[k] * reach - finger[k - 1]) * 0.04
    measured = finger + rng.normal(0.0, 0.15, finger.shape)
    for _ in range(3):  # short sensor dropouts
        start = int(rng.integers(0, len(measured) - 30))
        measured[start : start + 20, int(rng.integers(0, 3))] = np.nan
    share = np.stack([finger[:, 0] / 85.0, finger[:, 1:].mean(axis=1) / 85.0], axis=1)
    effort = np.clip(0.25 * share + 0.8 * np.gradient(share, axis=0) * 100 + rng.normal(0, 0.002, share.shape), -1, 1)
    pressure = 15e3 + 85e3 * share + rng.normal(0, 50.0, share.shape)
    recorder = SessionRecorder.open(engine, PATIENT, protocol_id, started_at=started, controlled_joints=CONTROLLED)
    for k in range(len(target)):
        recorder.sample(
            Sample(
                float(trajectory.t_s[k]),
                tuple(target[k]),
                tuple(measured[k]),
                tuple(effort[k]),
                tuple(0.025 * share[k]),
                tuple(pressure[k]),
                int(trajectory.segment_index[k]),
                tuple(finger[k]),
            )
        )
    steps = _steps(trajectory, finger)
    recorder.finish(SessionStatus.COMPLETED, steps)
    return recorder.session_id, steps


def _steps(trajectory, finger: np.ndarray) -> list[StepResult]:
    """Each hold's figures: the finger's median over the hold against the target."""
    steps = []
    for segment in trajectory.segments:
        if segment.kind != "hold" or segment.step is None:
            continue
        held = np.median(finger[segment.start_index : segment.stop_index], axis=0)
        target = np.array(segment.target_deg)
        error = held - target
        steps.append(
            StepResult(
                segment.repetition,
                segment.step,
                segment.pose or "",
                tuple(float(v) for v in target),
                bool(np.all(np.abs(error) <= 5.0)),
                1.5,
                round(float(max(0.0, error.max())), 3),
                round(float(np.abs(error).mean()), 4),
                tuple(round(float(v), 3) for v in held),
                tuple(round(float(max(0.0, v)), 3) for v in error),
            )
        )
    return steps


def build_record(path: Path, days: int = DAYS) -> int:
    """The patient, the prescription, and two sessions a day for `days` days (the module's docstring);
    the number of samples."""
    engine = open_database(f"sqlite:///{path}")
    signer, _ = set_up_first_admin(engine, CLINICIAN, "Bench Clinician", PASSPHRASE)
    protocol = load_builtin_protocol("tendon-glide-standard")
    content = protocol.model_dump(mode="json")
    version = store_protocol_version(engine, content["name"], content["version"], content, signer=signer)
    add_patient(engine, PATIENT, "Bench Patient", birth_date=date(1960, 3, 1), affected_hand="left")
    start = datetime.combine(FIRST, datetime.min.time(), tzinfo=UTC)
    assign_protocol(engine, PATIENT, version.id, RRULE, start, timezone_name=ZONE, signer=signer)
    times = [
        start + timedelta(days=day, hours=hour - 1, minutes=round(7 * math.sin(day + hour)))  # 9:00 and 18:00 in Berlin
        for day in range(days)
        for hour in (9, 18)
    ]
    templates: dict[int, tuple[int, list[StepResult]]] = {}
    chunk_columns = [c for c in SampleChunk.__table__.columns if c.name != "session_id"]
    for n, started in enumerate(times):
        quarter = n * QUARTERS // len(times)
        if quarter not in templates:
            templates[quarter] = _recorded_template(
                engine, protocol, version.id, started, (quarter + 1) / QUARTERS, quarter
            )
            continue
        template, steps = templates[quarter]
        recorder = SessionRecorder.open(engine, PATIENT, version.id, started_at=started, controlled_joints=CONTROLLED)
        with engine.begin() as connection:
            connection.execute(
                insert(SampleChunk).from_select(
                    ["session_id", *[c.name for c in chunk_columns]],
                    select(literal(recorder.session_id), *chunk_columns).where(SampleChunk.session_id == template),
                )
            )
        recorder.finish(SessionStatus.COMPLETED, steps)
        if n % 100 == 0:
            print(f"  {n}/{len(times)} sessions", flush=True)
    with engine.begin() as connection:  # a recorder ends a session when it is finished, here a year later
        rows = connection.execute(select(TherapySession.id, TherapySession.started_at, TherapySession.recorded_s)).all()
        for session_id, started, recorded in rows:
            connection.execute(
                update(TherapySession)
                .where(TherapySession.id == session_id)
                .values(ended_at=started + timedelta(seconds=recorded or 0.0))
            )
        samples = connection.execute(select(func.sum(SampleChunk.sample_count))).scalar_one()
    engine.dispose()
    with sqlite3.connect(path) as raw:
        raw.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    raw.close()
    return int(samples)


def _record(days: int) -> tuple[Path, int]:
    """The cached record of `days` days (made once) and its number of samples."""
    path = CACHE / f"export-{days}-days-v1.db"
    if not path.exists():
        CACHE.mkdir(exist_ok=True)
        partial = path.with_suffix(".partial")
        for leftover in CACHE.glob(partial.name + "*"):
            leftover.unlink()
        print(f"recording {2 * days} sessions into {path} (once) ...", flush=True)
        started = time.perf_counter()
        build_record(partial, days)
        partial.rename(path)
        print(f"  recorded in {time.perf_counter() - started:.0f} s", flush=True)
    with sqlite3.connect(path) as raw:
        (samples,) = raw.execute("SELECT sum(sample_count) FROM sample_chunks").fetchone()
    raw.close()
    return path, int(samples)


#: The export command, which at its exit writes its peak resident memory (VmHWM, kB) to the file
#: named by PEAK_FILE. Not the rusage of wait4 or RUSAGE_CHILDREN: Linux carries a process's
#: high-water mark across exec, so a child's ru_maxrss is at least the RSS of the parent that
#: forked it (this benchmark's, some 200 MB under `python -m bench`); VmHWM is the new image's.
EXPORT_COMMAND = """
import atexit, os, sys

def peak():
    with open("/proc/self/status") as status:
        line = next(line for line in status if line.startswith("VmHWM:"))
    with open(os.environ["PEAK_FILE"], "w") as out:
        out.write(line.split()[1])

atexit.register(peak)
from app.cli import main
sys.exit(main(sys.argv[1:]))
"""


def export_in_a_process(record: Path, fmt: str, output: Path, peak_file: Path, *extra: str) -> tuple[float, float]:
    """`exo-session export` of the record in a process of its own: its peak resident memory (MB) and wall time (s)."""
    peak_file.unlink(missing_ok=True)
    command = [
        sys.executable,
        "-c",
        EXPORT_COMMAND,
        *("--db", f"sqlite:///{record}", "export", "--patient", PATIENT, "--format", fmt, "-o", str(output)),
        *("--clinician", CLINICIAN, "--passphrase-stdin", *extra),
    ]
    started = time.perf_counter()
    done = subprocess.run(
        command,
        input=PASSPHRASE.encode() + b"\n",
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PEAK_FILE": str(peak_file)},
        check=False,
    )
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        errors = done.stderr.decode(errors="replace").strip()[-2000:]
        raise SystemExit(f"bench export-memory: export {fmt} exited {done.returncode}: {errors}")
    return int(peak_file.read_text()) / 1024, elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench export-memory", description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=DAYS, help=f"days of two sessions (default {DAYS})")
    parser.add_argument("--formats", nargs="+", default=list(SUFFIX), choices=list(SUFFIX))
    args = parser.parse_args(argv)
    record, samples = _record(args.days)
    day_samples = samples // args.days  # the first day's two sessions
    print(f"record: {2 * args.days} sessions, {samples / 1e6:.1f} M samples, {record.stat().st_size / 1e6:.0f} MB")
    folder = Path(tempfile.mkdtemp(prefix="export-memory-", dir=CACHE))  # beside the record: the disk that has room
    peak_file = folder / "peak"
    missed = []
    try:
        for fmt in args.formats:
            extra = ("--samples",) if fmt in WITH_SAMPLES else ()
            output = folder / f"export.{SUFFIX[fmt]}"
            if shutil.disk_usage(folder).free < 1.2 * samples * BYTES_PER_SAMPLE.get(fmt if extra else "", 0):
                print(f"  {fmt}: not enough free disk for the file here: written to /dev/null", flush=True)
                output = Path(os.devnull)
            day_mb, _ = export_in_a_process(
                record, fmt, output, peak_file, "--from", FIRST.isoformat(), "--to", FIRST.isoformat(), *extra
            )
            peak_mb, elapsed = export_in_a_process(record, fmt, output, peak_file, *extra)
            size = output.stat().st_size
            if output != Path(os.devnull):
                output.unlink()
            met = peak_mb < GOAL_MB
            missed += [] if met else [fmt]
            growth = (
                f", {(peak_mb - day_mb) / max(1, samples - day_samples) * 1000:+.4f} MB per 1000 samples more"
                if extra
                else ""
            )
            rate = f", {elapsed / samples * 1e6:.1f} µs a sample" if extra else ""
            print(
                f"  {fmt:6} {' '.join(extra):9} peak {peak_mb:6.0f} MB (one day's export {day_mb:4.0f} MB: "
                f"{peak_mb / day_mb:.2f}x{growth}); {elapsed:6.0f} s{rate}, {size / 1e6:8.1f} MB written; "
                f"goal < {GOAL_MB:.0f} MB: {'met' if met else 'NOT met'}",
                flush=True,
            )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    if missed:
        raise SystemExit(f"bench export-memory: peak memory over {GOAL_MB:.0f} MB for {', '.join(missed)}")


if __name__ == "__main__":
    main()
