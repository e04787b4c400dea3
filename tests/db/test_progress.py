"""Progress figures from what the sensors measured: ROM per joint, total passive motion, tracking, overshoot, pain."""

import math
from datetime import UTC, datetime, timedelta

import pytest

from db.progress import SessionProgress, pain_change, patient_progress, period_change
from db.recorder import SessionRecorder
from db.store import record_comfort
from protocols.records import JOINTS, Sample, SessionStatus, StepResult
from tests.db.helpers import patient_and_protocol


def _record(engine, protocol_id, measured, target=(0.0, 0.0, 0.0), started_at=None, steps=()):
    recorder = SessionRecorder.open(engine, "p-1", protocol_id, started_at=started_at)
    for k, angles in enumerate(measured):
        recorder.sample(Sample(0.01 * k, target, angles, (0, 0), (0, 0), (0, 0), 0))
    return recorder.finish(SessionStatus.COMPLETED, steps)


def test_total_passive_motion_is_flexion_minus_extension_deficits_with_hyperextension_counting_none(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    measured = [(5.0, -3.0, 10.0), (80.0, 95.0, 65.0), (40.0, math.nan, 30.0)]
    steps = [
        StepResult(0, 0, "full_fist", (85, 100, 70), False, None, 1.5, 4.0),
        StepResult(0, 1, "straight", (0, 0, 0), True, 2.0, 3.25, 1.0),
    ]
    session_id = _record(engine, protocol_id, measured, steps=steps)
    record_comfort(engine, session_id, 2)
    start = datetime.now(UTC) - timedelta(days=1)
    [session] = patient_progress(engine, "p-1", start, start + timedelta(days=2)).sessions
    assert session.flexion_max_deg == pytest.approx({"mcp": 80.0, "pip": 95.0, "dip": 65.0})
    assert session.extension_min_deg == pytest.approx({"mcp": 5.0, "pip": -3.0, "dip": 10.0})
    assert session.extension_deficit_deg == pytest.approx({"mcp": 5.0, "pip": 0.0, "dip": 10.0})
    assert session.total_passive_motion_deg == pytest.approx(80 + 95 + 65 - 5 - 0 - 10)
    assert session.max_overshoot_deg == 3.25
    assert session.pain == 2
    # tracking error: mean |measured − target| over the controlled joints' samples that were measured
    values = [abs(v) for row in measured for v in row if not math.isnan(v)]
    assert session.tracking_error_deg == pytest.approx(sum(values) / len(values), abs=0.01)


def test_progress_over_time_is_in_order_and_limited_to_the_range(engine, signer):
    protocol_id = patient_and_protocol(engine, signer)
    day = datetime(2026, 2, 2, 9, tzinfo=UTC)
    for n, flexion in enumerate((50.0, 60.0, 70.0)):
        _record(engine, protocol_id, [(0.0, 0.0, 0.0), (flexion, flexion, flexion)], started_at=day + timedelta(days=n))
    progress = patient_progress(engine, "p-1", day + timedelta(days=1), day + timedelta(days=3))
    assert [s.flexion_max_deg["pip"] for s in progress.sessions] == [60.0, 70.0]
    assert [s.total_passive_motion_deg for s in progress.sessions] == [180.0, 210.0]
    assert progress.adherence is None  # nothing was scheduled


def _progress(n: int, mcp: float | None, status: str = "completed", pain: int | None = None) -> SessionProgress:
    return SessionProgress(
        n,
        datetime(2026, 2, 2, tzinfo=UTC) + timedelta(hours=n),
        status,
        100,
        60.0,
        {"mcp": mcp, "pip": None, "dip": None},
        dict.fromkeys(JOINTS),
        None,
        None,
        pain,
    )


def test_a_period_runs_from_the_median_of_its_first_completed_sessions_to_that_of_its_last():
    mcp = lambda s: s.flexion_max_deg["mcp"]  # noqa: E731
    sessions = [
        _progress(0, 20.0, "tripped"),
        *[_progress(n, 50.0 + n) for n in range(1, 13)],
        _progress(13, 5.0, "stopped"),
        _progress(14, None),
    ]
    change = period_change(
        sessions, mcp
    )  # 12 completed with a value: 5 at each end; stopped, tripped, missing left out
    assert (change.start, change.end, change.change, change.sessions) == (53.0, 60.0, 7.0, 5)
    three = period_change([_progress(n, v) for n, v in enumerate((40.0, 90.0, 45.0))], mcp)
    assert (three.start, three.end, three.sessions) == (40.0, 45.0, 1)  # fewer than 10: half of them at each end
    one = period_change([_progress(0, 40.0)], mcp)
    assert (one.start, one.end, one.change) == (40.0, 40.0, 0.0)
    none = period_change([_progress(0, 40.0, "stopped")], mcp)
    assert (none.start, none.end, none.change, none.sessions) == (None, None, None, 0)


def test_pain_over_a_period_counts_every_report_stopped_sessions_too():
    """A session stopped because it hurt is the report that matters most: it is not left out."""
    sessions = [_progress(0, 50.0, pain=2), _progress(1, 50.0, pain=2)]
    sessions += [_progress(2, 20.0, "stopped", pain=9), _progress(3, 20.0, "tripped", pain=10)]
    change = pain_change(sessions)
    assert (change.start, change.end, change.sessions) == (2, pytest.approx(9.5, abs=1e-9), 2)
    assert period_change(sessions, lambda s: s.pain).end == 2  # completed only, as range of motion is
