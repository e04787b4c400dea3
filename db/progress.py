"""How a patient is doing: range of motion, total passive motion, tracking, overshoot, pain and adherence over time.

Definitions (docs/record.md, "Progress"), all from the *measured* angles (what the sensors saw:
the record of a real rig has no true angle; `true_deg` exists only in simulation):
- maximum flexion of a joint: the largest measured angle in the session (0° = straight);
- maximum extension: the smallest measured angle; its extension deficit is max(0, that angle),
  so hyperextension (a negative angle) counts as no deficit;
- total passive motion (device-assisted): sum of MCP, PIP and DIP maximum flexion minus the sum
  of their extension deficits, while the exoskeleton moved the finger. Passive, not active: the
  device does the moving, and only as far as the protocol's poses ask, so no norm for active
  motion (nor an examiner's passive maximum) applies to it;
- tracking error: mean |measured − target| over every sample of the controlled joints;
- overshoot: the largest `max_overshoot_deg` of the session's step results;
- comfort: the patient's pain report (0–10) after the session;
- a figure's start and end over a period (what the review and the report show as "57 → 85"):
  its median over the first and over the last completed sessions of the period, five at each
  end, or half of them (rounded down, at least one) when there are fewer than ten; pain's from
  every report, stopped sessions' too.
Everything is read from the session rows' summary columns, so a year of sessions is one query.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from statistics import median

from sqlalchemy import inspect, select
from sqlalchemy.engine import Engine

from db.audit import record_session
from db.models import ComfortReport, TherapySession
from db.schedule import LOOKBACK_WEEKS, WeekAdherence, occurrences, weekly_adherence
from db.store import get_patient
from protocols.records import JOINTS, SessionStatus
from protocols.records import StepResult as StepResultRecord

#: Completed sessions at each end of a period whose median is its start and its end figure.
PERIOD_END_SESSIONS = 5


@dataclass(frozen=True)
class SessionProgress:
    session_id: int
    started_at: datetime
    status: str | None
    sample_count: int
    recorded_s: float | None
    flexion_max_deg: dict[str, float | None]
    extension_min_deg: dict[str, float | None]
    tracking_error_deg: float | None
    max_overshoot_deg: float | None
    pain: int | None

    @property
    def extension_deficit_deg(self) -> dict[str, float | None]:
        return {j: None if v is None else max(0.0, v) for j, v in self.extension_min_deg.items()}

    @property
    def total_passive_motion_deg(self) -> float | None:
        """Total passive motion (device-assisted); None unless all three joints were measured."""
        flexion = list(self.flexion_max_deg.values())
        deficit = list(self.extension_deficit_deg.values())
        if any(v is None for v in flexion + deficit):
            return None
        return sum(flexion) - sum(deficit)

    def as_dict(self) -> dict:
        return {
            "session_id": self.session_id,
            "started_at": self.started_at.isoformat(),
            "status": self.status,
            "sample_count": self.sample_count,
            "recorded_s": self.recorded_s,
            "flexion_max_deg": self.flexion_max_deg,
            "extension_min_deg": self.extension_min_deg,
            "extension_deficit_deg": self.extension_deficit_deg,
            "total_passive_motion_deg": self.total_passive_motion_deg,
            "tracking_error_deg": self.tracking_error_deg,
            "max_overshoot_deg": self.max_overshoot_deg,
            "pain": self.pain,
        }


@dataclass(frozen=True)
class Progress:
    patient_identifier: str
    start: datetime
    end: datetime
    sessions: list[SessionProgress]
    weeks: list[WeekAdherence] = field(default_factory=list)  # the period's last LOOKBACK_WEEKS at most

    @property
    def adherence(self) -> float | None:
        """Of the sessions due so far in the period, the share done (WeekAdherence.ratio over all weeks)."""
        decided = sum(w.decided for w in self.weeks)
        return sum(w.done for w in self.weeks) / decided if decided else None


@dataclass(frozen=True)
class PeriodChange:
    """A figure at the start and at the end of a period, and how many sessions make each end."""

    start: float | None
    end: float | None
    sessions: int

    @property
    def change(self) -> float | None:
        return None if self.start is None or self.end is None else self.end - self.start


def period_change(
    sessions: Sequence[SessionProgress],
    figure: Callable[[SessionProgress], float | None],
    *,
    completed_only: bool = True,
) -> PeriodChange:
    """The figure's median over the first and over the last completed sessions (in time order) that have it.

    Completed only (by default): a session stopped or tripped part way did not go through every
    pose. A median of several, not one session, so that one bad day does not make the trend.
    """
    values = [
        v
        for s in sessions
        if (s.status == SessionStatus.COMPLETED or not completed_only) and (v := figure(s)) is not None
    ]
    if not values:
        return PeriodChange(None, None, 0)
    n = max(1, min(PERIOD_END_SESSIONS, len(values) // 2))
    return PeriodChange(median(values[:n]), median(values[-n:]), n)


def pain_change(sessions: Sequence[SessionProgress]) -> PeriodChange:
    """Pain at the start and the end of a period, from every report: a session stopped because it
    hurt, not only a completed one, is a report a clinician must see."""
    return period_change(sessions, lambda s: s.pain, completed_only=False)


#: The session columns progress needs: a year of sessions is one narrow query.
PROGRESS_COLUMNS = [
    getattr(TherapySession, name)
    for name in (
        "id",
        "started_at",
        "status",
        "sample_count",
        "recorded_s",
        "tracking_error_deg",
        "max_overshoot_deg",
        *[f"{j}_flexion_max_deg" for j in JOINTS],
        *[f"{j}_extension_min_deg" for j in JOINTS],
    )
]


def session_progress(row, pain: int | None = None) -> SessionProgress:
    """The progress figures of a session row (an ORM row's pain comes from its loaded comfort report)."""
    if pain is None and isinstance(row, TherapySession) and "comfort" not in inspect(row).unloaded and row.comfort:
        pain = row.comfort.pain
    return SessionProgress(
        session_id=row.id,
        started_at=row.started_at,
        status=row.status,
        sample_count=row.sample_count,
        recorded_s=row.recorded_s,
        flexion_max_deg={j: getattr(row, f"{j}_flexion_max_deg") for j in JOINTS},
        extension_min_deg={j: getattr(row, f"{j}_extension_min_deg") for j in JOINTS},
        tracking_error_deg=row.tracking_error_deg,
        max_overshoot_deg=row.max_overshoot_deg,
        pain=pain,
    )


def patient_progress(
    engine: Engine,
    patient_identifier: str,
    start: datetime,
    end: datetime,
    now: datetime | None = None,
    *,
    adherence: bool = True,
) -> Progress:
    """Per-session progress for sessions started in [start, end) and, with `adherence`, adherence
    per ISO week over the period's last LOOKBACK_WEEKS at most (a count costs the occurrences it
    counts, and the review's period runs from 1970)."""
    patient = get_patient(engine, patient_identifier)
    with record_session(engine) as orm:
        rows = orm.execute(
            select(*PROGRESS_COLUMNS, ComfortReport.pain)
            .outerjoin(ComfortReport, ComfortReport.session_id == TherapySession.id)
            .where(
                TherapySession.patient_id == patient.id,
                TherapySession.started_at >= start,
                TherapySession.started_at < end,
            )
            .order_by(TherapySession.started_at, TherapySession.id)
        ).all()
        sessions = [session_progress(row, row.pain) for row in rows]
    if not adherence:
        return Progress(patient_identifier, start, end, sessions)
    since = max(start, end - timedelta(weeks=LOOKBACK_WEEKS))
    weeks = weekly_adherence(occurrences(engine, patient_identifier, since, end, now or datetime.now(UTC)))
    return Progress(patient_identifier, start, end, sessions, weeks)


def session_steps(engine: Engine, session_id: int) -> tuple[list[StepResultRecord], float | None]:
    """A session's step results in order, as the driver made them, and its protocol's overshoot
    tolerance (what "reached" was judged by; None if the stored protocol lacks it)."""
    from db.models import StepResult

    with record_session(engine) as orm:
        session = orm.get(TherapySession, session_id)
        if session is None:
            return [], None
        tolerance = session.protocol_version.content.get("overshoot_tolerance_deg")
        rows = orm.scalars(
            select(StepResult)
            .where(StepResult.session_id == session_id)
            .order_by(StepResult.repetition, StepResult.step)
        ).all()
        return [step_record(r) for r in rows], tolerance if isinstance(tolerance, int | float) else None


def step_record(row) -> StepResultRecord:
    """A stored step result row (anything with its column attributes) as the driver made it."""

    def triple(prefix: str) -> tuple[float, float, float] | None:
        values = [getattr(row, f"{prefix}_{j}_deg") for j in JOINTS]
        if any(v is None for v in values):
            return None
        mcp, pip, dip = values
        return mcp, pip, dip

    target = triple("target")
    assert target is not None, "every step result has its targets"
    return StepResultRecord(
        row.repetition,
        row.step,
        row.pose,
        target,
        row.reached,
        row.time_to_reach_s,
        row.max_overshoot_deg,
        row.mean_error_deg,
        triple("held"),
        triple("past"),
    )
