"""A year of the record: storage per session-minute, export times, progress query, recorder throughput.

One patient, three 10-minute sessions a day at 100 Hz for a year (about one in ten missed, as
in the demo), generated once into .bench-cache/ and reused. Goals: ≤ 150 KB of database per
session-minute, a progress query ≤ 100 ms, a recorder far above the 100 samples/s that a
session needs.
"""

from __future__ import annotations

import sqlite3
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from db.accounts import set_up_first_admin
from db.database import open_database
from db.demo import DEMO_START, generate_demo
from db.export import FORMATS, export_patient
from db.progress import patient_progress
from db.recorder import SessionRecorder
from db.store import add_patient, store_protocol_version
from protocols.records import Sample, SessionStatus

CACHE = Path(__file__).resolve().parents[1] / ".bench-cache"
YEAR_DB = CACHE / "record-year-v1.db"
SESSIONS = 3 * 365
FIRST, LAST = DEMO_START.date(), DEMO_START.date() + timedelta(days=364)
NOW = datetime.combine(LAST + timedelta(days=1), datetime.min.time(), tzinfo=UTC)
GOAL_KB_PER_MINUTE = 150.0
GOAL_PROGRESS_MS = 100.0
REALTIME_SAMPLES_PER_S = 100.0


def _year_database():
    if not YEAR_DB.exists():
        CACHE.mkdir(exist_ok=True)
        partial = YEAR_DB.with_suffix(".partial")
        for leftover in CACHE.glob(partial.name + "*"):
            leftover.unlink()
        print(f"generating a year of sessions into {YEAR_DB} (once; a few minutes) ...", flush=True)
        engine = open_database(f"sqlite:///{partial}")
        started = time.perf_counter()
        generate_demo(
            engine, SESSIONS, seed=2026, progress=lambda k, n: k % 100 == 0 and print(f"  {k}/{n}", flush=True)
        )
        engine.dispose()
        with sqlite3.connect(partial) as raw:
            raw.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        raw.close()
        partial.rename(YEAR_DB)
        print(f"  generated in {time.perf_counter() - started:.0f} s")
    return open_database(f"sqlite:///{YEAR_DB}")


def _storage(engine) -> None:
    with engine.connect() as connection:
        minutes = connection.exec_driver_sql("SELECT sum(recorded_s) / 60.0, count(*) FROM sessions").one()
        blob = connection.exec_driver_sql("SELECT sum(length(data)), sum(sample_count) FROM sample_chunks").one()
    size = YEAR_DB.stat().st_size
    per_minute_kb = size / minutes[0] / 1000
    print(
        f"database: {size / 1e6:.0f} MB for {minutes[1]} sessions, {minutes[0]:.0f} session-minutes, {blob[1] / 1e6:.1f} M samples"
    )
    print(
        f"  {per_minute_kb:.1f} KB per session-minute (sample blobs alone {blob[0] / minutes[0] / 1000:.1f} KB), "
        f"goal <= {GOAL_KB_PER_MINUTE:.0f} KB: {GOAL_KB_PER_MINUTE / per_minute_kb:.1f}x under, "
        f"{'met' if per_minute_kb <= GOAL_KB_PER_MINUTE else 'NOT met'}"
    )
    print(f"  {blob[0] / blob[1]:.1f} bytes per sample in the blobs against {8 * 14} as float64 columns")


def _exports(engine, folder: Path) -> None:
    print("export of the year (one run each):")
    suffix = {"csv": "zip", "json": "json", "fhir": "json", "report": "pdf", "ics": "ics"}
    for fmt in FORMATS:
        path = folder / f"year.{suffix[fmt]}"
        started = time.perf_counter()
        export_patient(engine, "demo-001", fmt, path, first=FIRST, last=LAST, now=NOW)
        elapsed = time.perf_counter() - started
        print(f"  {fmt:7} {elapsed:6.2f} s  {path.stat().st_size / 1e6:7.2f} MB")


def _progress(engine) -> None:
    start = datetime.combine(FIRST, datetime.min.time(), tzinfo=UTC)
    end = datetime.combine(LAST + timedelta(days=1), datetime.min.time(), tzinfo=UTC)
    best = float("inf")
    for _ in range(5):
        started = time.perf_counter()
        progress = patient_progress(engine, "demo-001", start, end, NOW)
        best = min(best, time.perf_counter() - started)
    ms = best * 1000
    print(
        f"progress query for the year ({len(progress.sessions)} sessions, {len(progress.weeks)} weeks): best of 5 {ms:.1f} ms, "
        f"goal <= {GOAL_PROGRESS_MS:.0f} ms: {GOAL_PROGRESS_MS / ms:.1f}x, {'met' if ms <= GOAL_PROGRESS_MS else 'NOT met'}"
    )


def _recorder(folder: Path) -> None:
    engine = open_database(f"sqlite:///{folder / 'recorder.db'}")
    add_patient(engine, "p-1", "Bench Patient")
    signer, _ = set_up_first_admin(engine, "bench-ot", "Bench Clinician", "bench passphrase")
    protocol = store_protocol_version(engine, "bench", 1, {"name": "bench"}, signer=signer)
    count = 360_000  # one hour of samples
    samples = [
        Sample(
            0.01 * k,
            (10.0, 20.0, 30.0),
            (10.0 + (k % 97) * 0.01, 20.0, 30.0),
            (0.1, 0.2),
            (0.001, 0.002),
            (5e4, 6e4),
            k // 800,
        )
        for k in range(count)
    ]
    recorder = SessionRecorder.open(engine, "p-1", protocol.id)
    started = time.perf_counter()
    for s in samples:
        recorder.sample(s)
    fed = time.perf_counter() - started
    recorder.finish(SessionStatus.COMPLETED)
    elapsed = time.perf_counter() - started
    rate = count / elapsed
    print(
        f"recorder: {count} samples fed in {fed * 1e3:.0f} ms ({fed / count * 1e9:.0f} ns per sample() call, the loop's cost)"
    )
    print(
        f"  written and committed in {elapsed:.2f} s: {rate:,.0f} samples/s against the {REALTIME_SAMPLES_PER_S:.0f}/s "
        f"a session needs: {rate / REALTIME_SAMPLES_PER_S:,.0f}x"
    )
    engine.dispose()


def main() -> None:
    engine = _year_database()
    _storage(engine)
    with tempfile.TemporaryDirectory() as folder:
        _progress(engine)
        _exports(engine, Path(folder))
        _recorder(Path(folder))
    engine.dispose()


if __name__ == "__main__":
    main()
