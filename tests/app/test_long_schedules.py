"""A schedule given from 1900 costs each reader what one given last week does: every reader
expands the window it shows, never the years since the start (issue 27, item 3).

The cost is counted, never timed: `expanded` counts the occurrences dateutil generates (its
rrule walk), and stops a walk that runs past a budget that a century of hourly sessions
(about 1.1 million) would pass.
"""

from __future__ import annotations

import json
from datetime import UTC, date, datetime, timedelta
from pathlib import Path

import pytest
from dateutil.rrule import rrule

from app.tui.components.caseload import day, detail_text
from app.tui.patient_data import home_data
from db.caseload import caseload
from db.database import open_database
from db.progress import patient_progress
from db.store import add_patient
from tests.app import clinician_records
from tests.app.apps_support import copy_database
from tests.app.clinician_records import JANE_PASSPHRASE
from tests.cli import run_cli

jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record

#: More occurrences than any reader of a window needs; a walk from 1900 passes it in 1% of the way.
BUDGET = 200_000
HOURLY = "FREQ=HOURLY"


class Expanded:
    """The occurrences dateutil has generated since the last `clear`, which starts the budget."""

    def __init__(self) -> None:
        self.count = 0
        self.budgeted = False

    def clear(self) -> int:
        counted, self.count, self.budgeted = self.count, 0, True
        return counted


@pytest.fixture
def expanded(monkeypatch) -> Expanded:
    seen = Expanded()
    walk = rrule._iter

    def counted(self):
        for occurrence in walk(self):
            seen.count += 1
            if seen.budgeted and seen.count > BUDGET:
                raise AssertionError(f"more than {BUDGET} occurrences expanded: a walk from the start")
            yield occurrence

    monkeypatch.setattr(rrule, "_iter", counted)
    return seen


def _assign(capsys, db: str, patient: str, start: date, *more: str) -> str:
    code, out, err = run_cli(
        capsys,
        "assign",
        "--patient",
        patient,
        "--protocol",
        "tendon-glide-standard",
        "--rrule",
        HOURLY,
        "--start",
        start.isoformat(),
        *more,
        "--db",
        db,
        "--passphrase-stdin",
        stdin=JANE_PASSPHRASE + "\n",
    )
    assert (code, err) == (0, ""), (code, out, err)
    return out


def _record(template: Path, folder: Path, *patients: str) -> str:
    folder.mkdir()
    url = copy_database(template, folder)
    engine = open_database(url)
    for patient in patients:
        add_patient(engine, patient, f"Patient {patient}")
    engine.dispose()
    return url


def test_an_hourly_schedule_from_1900_is_assigned_for_what_one_from_last_week_costs(
    capsys, jane_template, tmp_path, expanded
):
    db = _record(jane_template, tmp_path / "record", "OLD", "NEW")
    expanded.clear()
    old = _assign(capsys, db, "OLD", date(1900, 1, 1))
    from_1900 = expanded.clear()
    new = _assign(capsys, db, "NEW", date.today() - timedelta(days=7))
    from_last_week = expanded.clear()
    assert "from 1900-01-01 00:00 UTC" in old
    for said in (old, new):
        (line,) = [line for line in said.splitlines() if line.startswith("next: ")]
        assert line.count(":00") == 3  # the next three hours
    assert from_1900 <= from_last_week


def test_the_patient_app_and_the_review_read_an_hourly_schedule_from_1900_as_one_from_last_week(
    capsys, jane_template, tmp_path, expanded
):
    now = datetime.now(UTC).replace(minute=30, second=0, microsecond=0)
    db = _record(jane_template, tmp_path / "record", "OLD", "NEW")
    _assign(capsys, db, "OLD", date(1900, 1, 1))
    _assign(capsys, db, "NEW", now.date() - timedelta(days=7))
    engine = open_database(db)
    try:
        costs, homes = [], []
        for patient in ("OLD", "NEW"):
            expanded.clear()
            homes.append(home_data(engine, patient, now))
            costs.append(expanded.clear())
        old, new = homes
        assert len(old.today) == len(new.today) == 24  # every hour of today
        assert [item.state for item in old.today] == [item.state for item in new.today]
        assert (old.week_done, old.week_to_come) == (new.week_done, new.week_to_come)
        assert costs[0] <= costs[1]
        expanded.clear()
        review = patient_progress(engine, "OLD", datetime(1970, 1, 1, tzinfo=UTC), now + timedelta(days=1), now=now)
        assert expanded.clear() <= 24 * 7 * 53 + 2 * 24  # 52 weeks of hours and the day walked to reach them
        assert review.adherence == 0.0 and 52 <= len(review.weeks) <= 54
    finally:
        engine.dispose()


def test_the_caseload_counts_missed_sessions_of_a_schedule_from_1900_over_the_last_52_weeks(
    capsys, jane_template, tmp_path, expanded
):
    now = datetime.now(UTC)
    rows, costs = [], []
    for start in (date(1900, 1, 1), date(2000, 1, 1)):
        db = _record(jane_template, tmp_path / str(start.year), "P")
        _assign(capsys, db, "P", start)
        engine = open_database(db)
        try:
            expanded.clear()
            (row,) = caseload(engine, now)
            costs.append(expanded.clear())
            rows.append(row)
        finally:
            engine.dispose()
    old, newer = rows
    year_ago = now.date() - timedelta(weeks=52)
    assert old.prescribed_since == date(1900, 1, 1) and old.missed_counted_since == year_ago
    # every hour missed from a midnight 52 weeks ago to the end of yesterday (today's are still due)
    assert old.missed_since_start == newer.missed_since_start == 24 * 52 * 7
    assert costs[0] == costs[1]
    said = detail_text(old, now, UTC).plain
    assert f"{old.missed_since_start} since {day(year_ago, now, UTC)} (the last 52 weeks; " in said
    assert "the prescription began Mon 1 Jan 1900)." in said


def test_the_json_export_of_an_hourly_schedule_from_1900_lists_its_last_five_years(
    capsys, jane_template, tmp_path, expanded
):
    db = _record(jane_template, tmp_path / "record", "P")
    _assign(capsys, db, "P", date(1900, 1, 1))
    out = tmp_path / "p.json"
    expanded.clear()
    code, stdout, err = run_cli(
        capsys,
        "export",
        "--patient",
        "P",
        "--format",
        "json",
        "-o",
        out,
        "--db",
        db,
        "--passphrase-stdin",
        stdin=JANE_PASSPHRASE + "\n",
    )
    cost = expanded.clear()
    assert (code, err) == (0, ""), (code, stdout, err)
    document = json.loads(out.read_text(encoding="utf-8"))
    assert document["from"] == "1900-01-01T00:00:00+00:00"  # its sessions' range: the whole record
    today = datetime.now(UTC).date()  # the schedule is in UTC
    first = today - timedelta(weeks=261)
    monday = first - timedelta(days=first.weekday())  # the schedule's: five years, from a Monday
    days = [row["local_day"] for row in document["schedule"]]
    assert days[0] == monday.isoformat() and days[-1] == today.isoformat()
    assert len(days) == 24 * ((today - monday).days + 1)
    iso = monday.isocalendar()
    assert document["adherence"][0]["iso_week"] == f"{iso.year}-W{iso.week:02d}"
    assert cost <= len(days) + 2 * 24  # the five years, and the day walked to reach them
