"""The therapist's review and the PDF report say the same numbers, and the review's bars show them."""

from __future__ import annotations

import re
from datetime import timedelta

import matplotlib.pyplot as plt

from app.tui.text_charts import bar_row
from db.demo import DEMO_CLINICIAN, DEMO_PASSPHRASE, DEMO_START, generate_demo
from db.export import gather
from db.export.report import report_pages
from db.progress import patient_progress
from protocols.records import JOINTS
from tests.app.apps_support import NOW, running, text_of
from tests.app.test_therapist_app import log_in, therapist_app
from tests.db.report_text import table_rows


async def _review_charts(engine, tmp_path) -> str:
    app = therapist_app(engine, tmp_path)
    async with running(app, size=(160, 40)) as pilot:
        await log_in(pilot, DEMO_CLINICIAN, DEMO_PASSPHRASE)  # the demo data's clinician signed it
        await pilot.press("f4")
        await pilot.pause()
        return text_of(app, "#r-charts")


def _row(charts: str, label: str) -> str:
    (line,) = [line for line in charts.splitlines() if line.split()[:1] == [label]]
    return line


async def test_the_review_and_the_report_give_each_joint_the_same_range_of_motion(engine, tmp_path):
    """Over 60 completed sessions, so the review's bars show only the latest while its numbers cover the period;
    6-second sessions: their angles and errors still change from the first week to the last (PIP 66° → 95°,
    error 18.3° → 4.4°), which is what both must agree on."""
    generate_demo(engine, 75, seed=3, session_minutes=0.1, start=DEMO_START - timedelta(weeks=4))  # up to NOW
    charts = await _review_charts(engine, tmp_path)
    summary = next(report_pages(gather(engine, "demo-001", now=NOW)))
    rows = table_rows(summary)
    plt.close(summary)
    for joint in JOINTS:
        start, end, _ = rows[f"{joint.upper()} flexion (largest angle)"]
        assert _row(charts, joint.upper()).endswith(f"{start} → {end}"), (joint, start, end)
    start, end, _ = rows["Tracking error (mean |measured − target|)"]
    assert _row(charts, "error").endswith(f"{start} → {end}")
    assert "first and of the last 5 completed sessions" in charts and "60 of" in charts


async def test_tracking_error_bars_show_the_real_values_on_a_scale_that_fits_them(demo_engine, tmp_path):
    charts = await _review_charts(demo_engine, tmp_path)
    top = float(re.search(r"tracking error \(?0–(\d+)°", charts).group(1))
    progress = patient_progress(demo_engine, "demo-001", NOW.replace(year=1970), NOW, now=NOW)
    errors = [s.tracking_error_deg for s in progress.sessions if s.status == "completed"]
    assert max(errors) > 15  # the demo's first days track poorly: what the bars must show
    assert max(errors) <= top < 2 * max(errors)
    assert bar_row(errors, top) in _row(charts, "error") and len(set(bar_row(errors, top))) > 2
