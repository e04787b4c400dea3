"""Exports: the same record gives the same bytes; FHIR validates; de-identification removes the person."""

import csv
import io
import json
import re
import shutil
import statistics
import warnings
import zipfile
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from statistics import median
from zoneinfo import ZoneInfo

import matplotlib.pyplot as plt
import pytest
from fhir.resources.R4B.bundle import Bundle
from matplotlib.backends.backend_agg import FigureCanvasAgg
from pydantic import ValidationError
from sqlalchemy import insert, update
from sqlalchemy.engine import Engine

from db.audit import record_session
from db.database import open_database
from db.demo import DEMO_START, generate_demo
from db.errors import InvalidRecordError, NotFoundError
from db.export import FORMATS, export_patient, gather
from db.export.collect import TABLE_COLUMNS, collect, date_shift
from db.export.fhir import write_fhir
from db.export.report import report_pages
from db.models import ComfortReport, SafetyEventRow, TherapySession
from db.recorder import SessionRecorder, event_values
from db.store import assign_protocol, update_patient
from protocols.records import SafetyAction, SafetyEvent, SessionStatus
from tests.conftest import copied_database, new_postgres_database
from tests.db.helpers import patient_and_protocol
from tests.db.report_text import read_pages, table_rows

NOW = datetime(2026, 1, 12, 12, tzinfo=UTC)
FIRST, LAST = date(2026, 1, 4), date(2026, 1, 10)


def _generate_demo(url: str) -> Engine:
    engine = open_database(url, sweep=False)
    generate_demo(engine, 9, seed=5, session_minutes=0.5)
    engine.dispose()
    return engine


@pytest.fixture(scope="module")
def sqlite_demo(tmp_path_factory, migrated_template) -> Path:
    path = tmp_path_factory.mktemp("demo") / "record.db"
    shutil.copyfile(migrated_template, path)
    _generate_demo(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="module")
def postgres_demo(postgres_server, migrated_postgres_template) -> str:
    return _generate_demo(new_postgres_database(postgres_server, migrated_postgres_template)).url.database


@pytest.fixture(params=["sqlite", "postgresql"])
def demo(request):
    """Nine days of the demo on each backend: generated once for the module, copied per test."""
    engine = open_database(copied_database(request, "sqlite_demo", "postgres_demo"))
    yield engine
    engine.dispose()


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_same_export_twice_is_byte_identical(demo, tmp_path, fmt):
    a, b = tmp_path / f"a.{fmt}", tmp_path / f"b.{fmt}"
    for path in (a, b):
        export_patient(demo, "demo-001", fmt, path, first=FIRST, last=LAST, now=NOW)
    assert a.read_bytes() == b.read_bytes() and a.stat().st_size > 500
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []


def test_the_csv_zip_has_one_file_per_table_with_headers(demo, tmp_path):
    path = export_patient(
        demo, "demo-001", "csv", tmp_path / "r.zip", first=FIRST, last=LAST, now=NOW, with_samples=True
    )
    with zipfile.ZipFile(path) as archive:
        names = sorted(archive.namelist())
        assert names == sorted(f"{t}.csv" for t in TABLE_COLUMNS)
        assert {i.date_time for i in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        tables = {n[:-4]: list(csv.DictReader(io.StringIO(archive.read(n).decode()))) for n in names}
    assert tables["patient"][0]["name"] == "Alex Demo"
    sessions = tables["sessions"]
    assert len(sessions) >= 5 and {s["status"] for s in sessions} <= {"completed", "stopped", "tripped"}
    assert sum(int(s["sample_count"]) for s in sessions) == len(tables["samples"])
    assert {s["state"] for s in tables["schedule"]} <= {"done", "overdue", "due"}
    assert float(tables["samples"][10]["t_s"]) == pytest.approx(0.10)


def test_json_is_one_document_of_the_same_tables(demo, tmp_path):
    path = export_patient(demo, "demo-001", "json", tmp_path / "r.json", first=FIRST, last=LAST, now=NOW)
    document = json.loads(path.read_text())
    assert document["format"] == "exo-session-export" and document["deidentified"] is False
    assert set(TABLE_COLUMNS) - {"samples"} <= set(document)
    assert all(set(row) == set(TABLE_COLUMNS["sessions"]) for row in document["sessions"])
    assert document["protocol_versions"][0]["content"]["name"] == "tendon-glide-standard"


def test_the_fhir_bundle_validates_and_says_degrees_and_pain(demo, tmp_path):
    path = export_patient(demo, "demo-001", "fhir", tmp_path / "r.json", first=FIRST, last=LAST, now=NOW)
    bundle = json.loads(path.read_text())
    Bundle.model_validate(bundle)  # R4B: the same as R4 for every element used
    resources = [e["resource"] for e in bundle["entry"]]
    kinds = [r["resourceType"] for r in resources]
    assert kinds[0] == "Patient" and kinds.count("Encounter") >= 5
    rom = [
        r
        for r in resources
        if r["resourceType"] == "Observation"
        and r["code"]["coding"][0]["code"].endswith("-device-assisted-passive-range-of-motion")
    ]
    assert len(rom) == 3 * kinds.count("Encounter")
    quantity = rom[0]["component"][0]["valueQuantity"]
    assert (quantity["unit"], quantity["system"], quantity["code"]) == ("deg", "http://unitsofmeasure.org", "deg")
    pain = [r for r in resources if r.get("code", {}).get("coding", [{}])[0].get("code") == "72514-3"]
    assert len(pain) == kinds.count("Encounter") and all(0 <= r["valueInteger"] <= 10 for r in pain)
    urls = {e["fullUrl"] for e in bundle["entry"]}
    assert all(r["subject"]["reference"] in urls for r in resources if "subject" in r)


def test_the_fhir_bundle_has_each_pose_per_joint_target_and_held_angle(demo, tmp_path):
    path = export_patient(demo, "demo-001", "fhir", tmp_path / "r.json", first=FIRST, last=LAST, now=NOW)
    resources = [e["resource"] for e in json.loads(path.read_text())["entry"]]
    poses = [
        r
        for r in resources
        if r["resourceType"] == "Observation" and r["code"]["coding"][0]["code"] == "device-assisted-pose"
    ]
    # each session's poses as far as it went: a completed session of the standard protocol has all six
    assert 6 <= len(poses) <= 6 * sum(r["resourceType"] == "Encounter" for r in resources)
    parts = {c["code"]["coding"][0]["code"]: c for c in poses[0]["component"]}
    assert {f"{j}-{kind}-angle" for j in ("mcp", "pip", "dip") for kind in ("target", "held")} <= set(parts)
    assert parts["pip-target-angle"]["valueQuantity"]["value"] == 95  # the hook fist of tendon-glide-standard v2
    assert 0 <= parts["repetitions-reached"]["valueInteger"] <= parts["repetitions"]["valueInteger"]


def test_the_fhir_bundle_names_the_motion_passive_with_the_projects_own_codes(demo, tmp_path):
    """The device moved the finger: no observation may say active motion, nor borrow a LOINC code."""
    path = export_patient(demo, "demo-001", "fhir", tmp_path / "r.json", first=FIRST, last=LAST, now=NOW)
    text = path.read_text()
    assert "active" not in text.lower() and "TAM" not in text
    motion = [
        e["resource"]
        for e in json.loads(text)["entry"]
        if e["resource"]["resourceType"] == "Observation"
        and e["resource"]["category"][0]["coding"][0]["code"] == "therapy"
    ]
    codes = {r["code"]["coding"][0]["code"] for r in motion}
    assert codes == {
        "mcp-device-assisted-passive-range-of-motion",
        "pip-device-assisted-passive-range-of-motion",
        "dip-device-assisted-passive-range-of-motion",
        "device-assisted-total-passive-motion",
        "device-assisted-pose",
    }
    for r in motion:
        (coding,) = r["code"]["coding"]
        assert coding["system"] == "urn:exo-session:observation"
        assert "passive" in coding["display"].lower() and "exoskeleton" in coding["display"]


@pytest.mark.parametrize(
    "column, value, element",
    [
        ("pain", "severe", "valueInteger"),
        ("started_at", "yesterday", r"Period\s+start"),
        ("ended_at", "later", r"Period\s+end"),
    ],
)
def test_a_value_that_is_not_fhir_stops_the_bundle_at_the_resource_that_holds_it(demo, column, value, element):
    data = collect(demo, "demo-001", datetime(2026, 1, 4, tzinfo=UTC), datetime(2026, 1, 11, tzinfo=UTC), now=NOW)
    write_fhir(data, io.BytesIO())
    data.tables["sessions"][0][column] = value
    with pytest.raises(ValidationError, match=element):
        write_fhir(data, io.BytesIO())


def test_deidentified_exports_drop_the_person_and_shift_dates_by_whole_weeks(demo, tmp_path):
    plain = json.loads(
        export_patient(demo, "demo-001", "json", tmp_path / "p.json", first=FIRST, last=LAST, now=NOW).read_text()
    )
    anon_path = export_patient(
        demo, "demo-001", "json", tmp_path / "a.json", first=FIRST, last=LAST, now=NOW, deidentify=True
    )
    text = anon_path.read_text()
    global_ids = [row["global_id"] for row in (*plain["sessions"], *plain["assignments"])]
    assert len(global_ids) > 5 and None not in global_ids  # they would link the export to the home's record
    for secret in ("Alex Demo", "1968-04-17", "demo-001", "hemiparesis", "Stiff this morning", *global_ids):
        assert secret not in text
    anon = json.loads(text)
    assert anon["deidentified"] is True and anon["audit_log"] == []
    shift = date_shift("demo-001")
    assert shift.days % 7 == 0 and shift >= timedelta(weeks=52)
    for before, after in zip(plain["sessions"], anon["sessions"], strict=True):
        moved = datetime.fromisoformat(before["started_at"]) - datetime.fromisoformat(after["started_at"])
        assert moved == shift
        assert before["total_passive_motion_deg"] == after["total_passive_motion_deg"]
    fhir = export_patient(
        demo, "demo-001", "fhir", tmp_path / "a.fhir", first=FIRST, last=LAST, now=NOW, deidentify=True
    )
    patient = json.loads(fhir.read_text())["entry"][0]["resource"]
    assert "name" not in patient and "birthDate" not in patient


def test_a_pdf_report_has_its_pages_and_no_creation_date(demo, tmp_path):
    path = export_patient(demo, "demo-001", "report", tmp_path / "r.pdf", first=FIRST, last=LAST, now=NOW)
    data = path.read_bytes()
    assert data.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page\b(?!s)", data)) == 5  # summary, trends, adherence, poses, safety events
    assert b"/CreationDate" not in data


def test_bad_export_input_changes_nothing(demo, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(NotFoundError):
        export_patient(demo, "nobody", "json", out / "x.json")
    with pytest.raises(InvalidRecordError, match="after"):
        export_patient(demo, "demo-001", "json", out / "x.json", first=date(2026, 2, 1), last=date(2026, 1, 1))
    assert list(out.iterdir()) == []


def test_the_demo_is_the_same_for_the_same_seed(tmp_path, migrated_template):
    from db.store import session_samples

    runs = []
    for name in ("a", "b"):
        shutil.copyfile(migrated_template, tmp_path / f"{name}.db")
        engine = open_database(f"sqlite:///{tmp_path / name}.db")
        record = generate_demo(engine, 4, seed=9, session_minutes=0.2)
        runs.append([session_samples(engine, s)["measured_deg.pip"].tobytes() for s in record.session_ids])
    assert runs[0] == runs[1] and len(runs[0]) >= 3
    assert DEMO_START.weekday() == 0


BERLIN = ZoneInfo("Europe/Berlin")


def _patient_on_a_schedule(engine, signer, starts_at, sessions=()):
    """p-1 on 9:00 and 18:00 from `starts_at`, in its zone, with completed sessions started at the given times."""
    protocol_id = patient_and_protocol(engine, signer)
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0",
        starts_at.astimezone(UTC),
        timezone_name=starts_at.tzinfo.key,
        signer=signer,
    )
    for started_at in sessions:
        SessionRecorder.open(engine, "p-1", protocol_id, started_at=started_at.astimezone(UTC)).finish(
            SessionStatus.COMPLETED
        )


def test_a_new_patient_whose_schedule_starts_tomorrow_exports_a_report_that_says_so(engine, signer, tmp_path):
    new_york = ZoneInfo("America/New_York")  # tomorrow's midnight there is tomorrow in UTC too
    now = datetime(2026, 12, 17, 15, tzinfo=new_york)
    _patient_on_a_schedule(engine, signer, datetime(2026, 12, 18, tzinfo=new_york))
    for fmt in ("report", "json", "csv", "fhir"):
        assert export_patient(engine, "p-1", fmt, tmp_path / f"new.{fmt}", now=now).stat().st_size > 200
    (summary, _), (trends, _), (adherence, _), *_ = read_pages(gather(engine, "p-1", now=now))
    assert "Period\n2026-12-17 to 2026-12-17" in summary
    assert "none recorded yet; first scheduled: Fri 2026-12-18 09:00" in summary
    assert "no session due yet" in summary
    for page in (trends, adherence):  # a message, not empty axes dated 1970
        assert "No sessions in this period" in page and "1970" not in page and "0.04" not in page


def test_a_name_with_escapes_bidi_or_dollar_signs_is_drawn_as_typed_without_a_warning(engine, signer, tmp_path):
    """A terminal escape has no glyph (matplotlib warns), a U+202E would reverse the line, "$...$"
    is mathtext (a bad one failed the export): the report shows them as the command line does."""
    _patient_on_a_schedule(engine, signer, datetime(2026, 1, 5, tzinfo=BERLIN))
    update_patient(engine, "p-1", "Eve\x1b[31m \u202eevil\u200b $\\foo$ and $5", actor="test")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "Glyph 27 missing from font(s)" among them
        assert export_patient(engine, "p-1", "report", tmp_path / "r.pdf", now=NOW).stat().st_size > 200
        (summary, _), *_ = read_pages(gather(engine, "p-1", now=NOW))
    assert "Patient\nEve\\x1b[31m \\u202eevil\\u200b $\\foo$ and $5\n" in summary


def test_days_are_the_patients_and_so_is_the_reports_period(engine, signer, tmp_path):
    """A session at 00:30 in Berlin on 5 January is 23:30 UTC on the 4th: it belongs to the 5th."""
    just_after_midnight = datetime(2026, 1, 5, 0, 30, tzinfo=BERLIN)
    _patient_on_a_schedule(engine, signer, datetime(2026, 1, 5, tzinfo=BERLIN), [just_after_midnight])
    now = datetime(2026, 1, 6, 12, tzinfo=BERLIN)
    fifth = gather(engine, "p-1", first=date(2026, 1, 5), last=date(2026, 1, 5), now=now)
    assert [s["started_at"] for s in fifth.tables["sessions"]] == ["2026-01-04T23:30:00+00:00"]  # machine time: UTC
    assert (fifth.start.isoformat(), fifth.end.isoformat()) == (
        "2026-01-05T00:00:00+01:00",
        "2026-01-06T00:00:00+01:00",
    )
    assert gather(engine, "p-1", first=date(2026, 1, 4), last=date(2026, 1, 4), now=now).tables["sessions"] == []
    whole = gather(engine, "p-1", now=now)  # the record's first day is the patient's 5th, not UTC's 4th
    [(summary, _), *_] = read_pages(whole)
    assert "Period\n2026-01-05 to 2026-01-06" in summary and "Europe/Berlin" in summary
    document = json.loads(export_patient(engine, "p-1", "json", tmp_path / "r.json", now=now).read_text())
    assert (document["from"], document["timezone"]) == ("2026-01-05T00:00:00+01:00", "Europe/Berlin")


def test_a_future_from_alone_says_it_is_after_today(engine, signer):
    _patient_on_a_schedule(engine, signer, datetime(2026, 1, 5, tzinfo=BERLIN))
    with pytest.raises(InvalidRecordError, match=r"--from 2026-02-01 is after today \(2026-01-06 in Europe/Berlin\)"):
        gather(engine, "p-1", first=date(2026, 2, 1), now=datetime(2026, 1, 6, 12, tzinfo=BERLIN))


def _weekly_lines(fig) -> list[tuple[list, list]]:
    """(weekly-median line x, that axes' per-session dots x) for each plotted figure of a page."""
    pairs = []
    for ax in fig.axes:
        dots = [x for line in ax.lines if line.get_linestyle() == "None" for x in line.get_xdata()]
        pairs += [(list(line.get_xdata()), dots) for line in ax.lines if line.get_label().startswith("weekly median")]
    return pairs


def test_weekly_median_lines_run_only_between_the_first_and_last_session(demo):
    """The demo's sessions of 5 to 7 January are a Monday to Wednesday: a line at that week's
    Thursday would end after the last session."""
    pages = read_pages(gather(demo, "demo-001", first=FIRST, last=LAST, now=NOW))
    lines = _weekly_lines(pages[1][1]) + _weekly_lines(pages[2][1])  # range of motion and total passive motion; pain
    assert len(lines) == 8
    for line, dots in lines:
        assert min(dots) <= min(line) and max(line) <= max(dots)


def _loaded_computer_record(engine) -> tuple[int, int]:
    """Twelve demo sessions; in one, 322 late ticks of a busy computer (the worst 24.0 ms late);
    after another, stopped by the patient, pain 10/10. Returns (late session, painful session)."""
    record = generate_demo(engine, 12, seed=0, session_minutes=0.5)
    late, painful = record.session_ids[3], record.session_ids[-2]
    ticks = [
        SafetyEvent(
            0.5 + 0.05 * k,
            "deadline_overrun",
            SafetyAction.WARN,
            "A control tick ran late.",
            {"late_ms": 24.0 - k % 13},
        )
        for k in range(322)
    ]
    stop = SafetyEvent(20.0, "user_stop", SafetyAction.HOLD, "The patient stopped the session.", {})
    with record_session(engine, "test") as orm:
        orm.execute(insert(SafetyEventRow), [event_values(late, e) for e in ticks] + [event_values(painful, stop)])
        orm.execute(update(TherapySession).where(TherapySession.id == painful).values(status="stopped"))
        orm.execute(update(ComfortReport).where(ComfortReport.session_id == painful).values(pain=10))
        orm.commit()
    return late, painful


def test_the_report_names_the_worst_a_clinician_must_see(engine):
    _, painful = _loaded_computer_record(engine)
    data = gather(engine, "demo-001", now=NOW)
    pages = read_pages(data)
    text = "\n".join(t for t, _ in pages)
    summary = pages[0][0].replace("\n", " ")  # its long lines wrap
    assert re.search(rf"the worst 10/10, after session {painful} \(\w{{3}} 2026-01-\d\d \d\d:\d\d, stopped\)", summary)
    assert "10/10" in pages[2][0]  # marked on the pain plot too
    lowest = min(s["total_passive_motion_deg"] for s in data.tables["sessions"])
    assert f"lowest {lowest:.0f}° (device-assisted)" in summary and f"lowest: {lowest:.0f}°" in pages[1][0]
    assert "Total passive motion (device-assisted)" in summary
    for wrong in ("active", "TAM", "ASSH", "norm"):
        assert wrong not in text, wrong
    # every stop listed; the 322 late ticks one line, with their count and the worst
    stops = [e for e in data.tables["safety_events"] if e["action"] != "warn"]
    assert text.count("patient pressed STOP") == 1 + sum(e["reason"] == "user_stop" for e in stops)  # count line too
    assert text.count("322 control ticks ran late, the worst by 24.0 ms") == 1
    assert "322 late control ticks in 1 session (the computer was busy)" in summary
    assert "  322 × control tick late (computer busy): warning only" in text
    # plain words: no check code, no action code, no text cut off
    for code in {e["reason"] for e in data.tables["safety_events"]} | {"warn", "hold", "release", "disable"}:
        assert not re.search(rf"(?<![\w-]){code}(?![\w-])", text), code
    assert "…" not in text


def test_the_pain_row_counts_every_report(engine):
    _loaded_computer_record(engine)
    data = gather(engine, "demo-001", now=NOW)
    reports = [s["pain"] for s in data.tables["sessions"] if s["pain"] is not None]
    n = max(1, min(5, len(reports) // 2))
    rows = table_rows(read_pages(data)[0][1])
    assert rows["Pain (0 none – 10 worst), every report"][1] == f"{median(reports[-n:]):.0f}"


def _legends(fig) -> list:
    return [ax for ax in fig.axes if ax.get_legend() is not None]


def test_every_legend_lies_outside_its_plot_and_names_only_what_is_drawn(engine):
    _loaded_computer_record(engine)
    pages = read_pages(gather(engine, "demo-001", now=NOW))
    with_legends = [ax for _, fig in pages for ax in _legends(fig)]
    assert len(with_legends) == 6  # the three joints, the total, the calendar, pain
    for ax in with_legends:
        renderer = FigureCanvasAgg(ax.figure).get_renderer()  # the page is closed: a canvas to measure it on
        box, legend = ax.get_window_extent(renderer), ax.get_legend().get_window_extent(renderer)
        assert not box.overlaps(legend), ax.get_title(loc="left")
        handles, labels = ax.get_legend_handles_labels()
        if not handles:  # the calendar: colour patches of the levels its image draws
            continue
        assert [t.get_text() for t in ax.get_legend().get_texts()] == labels
        for handle in handles:
            assert handle in ax.lines and handle.get_visible()
            x = handle.get_xdata()
            assert len(x) >= 1
            assert handle.get_marker() not in ("None", None, "") or len(x) >= 2, handle.get_label()


def test_time_axes_read_as_dates_in_the_patients_zone(engine):
    _loaded_computer_record(engine)
    pages = read_pages(gather(engine, "demo-001", now=NOW))
    time_axes = [ax for _, fig in pages for ax in fig.axes if ax.get_xlabel()]
    assert len(time_axes) == 2  # the trends' (shared by its four plots) and pain's
    for ax in time_axes:
        assert "local time in Europe/Berlin" in ax.get_xlabel() and "time zone" in ax.get_xlabel()
        ticks = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
        assert ticks and all(re.fullmatch(r"(Mon|Tue|Wed|Thu|Fri|Sat|Sun)\n\d\d Jan|\d\d:\d\d", t) for t in ticks), (
            ticks
        )


def test_a_week_with_nothing_due_yet_is_not_drawn_as_a_week_with_nothing_done(demo):
    """Monday noon: that week's sessions are all still to come (adherence None), not missed."""
    data = gather(demo, "demo-001", first=FIRST, last=date(2026, 1, 12), now=NOW)
    weeks = data.tables["adherence"]
    assert [w["iso_week"] for w in weeks] == ["2026-W02", "2026-W03"] and weeks[1]["adherence"] is None
    ((text, adherence_page),) = [(t, fig) for t, fig in read_pages(data) if "Adherence per ISO week" in t]
    (weekly,) = [ax for ax in adherence_page.axes if ax.get_title(loc="left").startswith("Adherence per ISO week")]
    assert [round(bar.get_height(), 6) for bar in weekly.patches] == [round(100 * weeks[0]["adherence"], 6)]
    assert "none due\nyet" in text


def test_each_change_in_the_reports_table_is_its_end_minus_its_start_as_printed(engine):
    generate_demo(engine, 12, seed=0, session_minutes=0.5)
    summary = next(report_pages(gather(engine, "demo-001", now=NOW)))
    plt.close(summary)
    number = lambda text: float(text.rstrip("°").replace("−", "-"))  # noqa: E731
    rows = table_rows(summary)
    assert len(rows) == 9  # flexion and extension deficit per joint, total passive motion, tracking error, pain
    for label, (start, end, change) in rows.items():
        assert number(start) + number(change) == pytest.approx(number(end)), (label, start, end, change)


def test_the_reports_poses_page_gives_each_joint_its_target_and_held_angle(demo):
    """Per step of the protocol, per joint: what was asked, how often every joint was held within
    tolerance, where each joint was held, and why the latest miss was missed, in words."""
    data = gather(demo, "demo-001", first=FIRST, last=LAST, now=NOW)
    (page,) = [fig for t, fig in read_pages(data) if t.startswith("Poses, per joint")]
    (table,) = [table for ax in page.axes for table in ax.tables]
    cells = table.get_celld()
    rows = [[cells[r, c].get_text().get_text() for c in range(6)] for r in sorted({r for r, _ in cells})[1:]]
    hook = next(row for row in rows if "hook-fist" in row[0])
    assert hook[1] == "0/95/65"  # tendon-glide-standard v2's hook fist
    steps = [s for s in data.step_results if s["pose"] == "hook-fist" and s["target_pip_deg"] == 95]
    reached = sum(bool(s["reached"]) for s in steps)
    assert hook[2] == f"{reached} of {len(steps)}"
    held_pip = statistics.median(s["held_pip_deg"] for s in steps)
    assert abs(float(hook[3].split("/")[1]) - held_pip) <= 0.5  # shown to the degree
    if reached < len(steps):
        assert hook[5].replace("\n", " ").startswith("held ")
