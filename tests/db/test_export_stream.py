"""Exports are written as they are read: the same bytes as the code that built them whole in memory,
and memory that does not grow with the record."""

from __future__ import annotations

import json
import shutil
import tracemalloc
from pathlib import Path

import pytest

from db.database import open_database
from db.demo import generate_demo
from db.export import export_patient
from tests.db.fixtures.export_reference import EXPORTS, NOW, RECORD, REFERENCE, export_digests


def test_every_export_is_byte_for_byte_what_the_whole_in_memory_export_wrote():
    """tests/db/fixtures/export-reference.json holds the digests of the exports that commit bc98e8d
    wrote of the fixture record, each built whole in memory; the streamed ones are the same bytes."""
    reference = json.loads(REFERENCE.read_text())
    assert set(reference) == set(EXPORTS)
    # Compared by their bytes: the exports whose bytes are decimal text the code rounds itself.
    # Not the PDF (matplotlib's floats: their last bits are the machine's, as issue 25 says) nor
    # the iCalendar file (not streamed; its VTIMEZONE now covers the schedule's span on purpose).
    reference = {name: d for name, d in reference.items() if EXPORTS[name]["fmt"] in BYTE_FOR_BYTE}
    written = export_digests(RECORD, names=reference)
    assert {name: d["bytes"] for name, d in written.items()} == {name: d["bytes"] for name, d in reference.items()}
    assert written == reference


BYTE_FOR_BYTE = ("csv", "json", "fhir")
SESSIONS = 4  # the small record's; the large one has four times as many, of the same length


@pytest.fixture(scope="module")
def records(tmp_path_factory, migrated_template) -> dict[int, Path]:
    """Two demo records of 6-second sessions (600 samples each): SESSIONS and 4 × SESSIONS of them."""
    folder = tmp_path_factory.mktemp("records")
    paths = {}
    for count in (SESSIONS, 4 * SESSIONS):
        paths[count] = folder / f"{count}.db"
        shutil.copyfile(migrated_template, paths[count])
        engine = open_database(f"sqlite:///{paths[count]}", sweep=False)
        generate_demo(engine, count, seed=1, session_minutes=0.1)
        engine.dispose()
    return paths


def _export(engine, fmt: str, samples: bool, path: Path) -> float:
    """The export's peak of memory allocated through Python (numpy's arrays included), in MB."""
    tracemalloc.start()
    try:
        export_patient(engine, "demo-001", fmt, path, with_samples=samples, now=NOW)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("fmt, samples", [("csv", True), ("json", True), ("fhir", False)])
def test_an_export_of_four_times_the_record_needs_about_the_same_memory(records, tmp_path, fmt, samples):
    """Built whole, the exports of the large record took four times the small one's memory, about
    3 KB a sample (commit bc98e8d, of sessions twice as long as these: csv 5.2 MB against 21 MB,
    json 15 MB against 61 MB; fhir, its resources, 1.1 MB against 4.1 MB). Written as they are
    read, each takes under 1 MB for either (here csv 0.65 and 0.8 MB, json 0.43 and 0.6, fhir 0.34
    and 0.52). The tolerance, 1.5 × the small one's peak + 1 MB,
    leaves room for what is held per session on purpose (its row of `sessions`, of the schedule,
    of the audit log: a few KB each) and for what a first query of a kind caches; twelve more
    sessions' samples held whole would be over 20 MB. Sessions of 600 samples keep that margin
    tenfold at half the export time of 1,200."""
    engines = {count: open_database(f"sqlite:///{path}") for count, path in records.items()}
    try:
        peaks, sizes = {}, {}
        for count, engine in engines.items():
            # imports, statement caches; not traced (tracemalloc slows all it watches some threefold)
            export_patient(engine, "demo-001", fmt, tmp_path / "warm-up", with_samples=samples, now=NOW)
            peaks[count] = _export(engine, fmt, samples, tmp_path / f"{count}.out")
            sizes[count] = (tmp_path / f"{count}.out").stat().st_size
    finally:
        for engine in engines.values():
            engine.dispose()
    small, large = peaks[SESSIONS], peaks[4 * SESSIONS]
    assert sizes[4 * SESSIONS] > 3 * sizes[SESSIONS]  # the large record's export is that much larger
    assert large <= 1.5 * small + 1.0, (
        f"{fmt}: {large:.2f} MB for {4 * SESSIONS} sessions, {small:.2f} MB for {SESSIONS}"
    )


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_an_export_stopped_halfway_through_its_samples_leaves_the_file_it_was_to_replace(records, tmp_path, fmt):
    """Ctrl-C while the samples are being written: what was written of them goes (its temporary
    file with them), the file the export was to replace stays as it was."""
    folder = tmp_path / "exports"
    folder.mkdir()
    target = folder / f"patient.{fmt}"
    target.write_bytes(b"last week's export")
    written_before_the_stop = []

    def progress(done: int, total: int) -> None:
        sessions = total // 2  # the second half is the samples', a session at a time
        if done >= sessions + 2:
            written_before_the_stop.extend(p.stat().st_size for p in folder.iterdir() if p != target)
            raise KeyboardInterrupt

    engine = open_database(f"sqlite:///{records[SESSIONS]}")
    try:
        with pytest.raises(KeyboardInterrupt):
            export_patient(engine, "demo-001", fmt, target, with_samples=True, now=NOW, progress=progress)
    finally:
        engine.dispose()
    assert len(written_before_the_stop) == 1 and written_before_the_stop[0] > 0  # it was written as it was read
    assert target.read_bytes() == b"last week's export"
    assert list(folder.iterdir()) == [target]
