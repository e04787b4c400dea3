"""The clinic's caseload: one row per patient with what a therapist looks at first, and flags
where they should look first (docs/apps.md, "Caseload").

A clinic has hundreds of patients, so each table is read for all of them at once (a few queries
in all, however many patients; none per patient). The figures keep the record's definitions:

- **adherence this week** and **missed** sessions are db/schedule.py's: an occurrence is done
  when a completed session of its assignment started on its local day (the k-th of the day
  fulfils the k-th), overdue ("missed") once its day has ended undone. This week is the ISO
  week of now in the patient's zone (their newest assignment's, as `patient_zone`). "Since the
  start" counts the missed sessions of the prescriptions in force now, each from its first day
  but at most `LOOKBACK_WEEKS` back (to the day): counting costs the occurrences counted, and a
  prescription may have been given from 1900.
- **safety stops**: safety events that stopped the motors (hold, release, disable; the patient's
  own STOP is one too) and tripped sessions with no such event, since the patient's last review.
  A stop is seen by the clinic when its session arrived (`received_at`, pushed by a device), or
  when it happened for a session recorded here: a session synced today from last week counts as
  new however long ago it ran, because no one could have reviewed it.
- **pain trend**: the mean of the last 3 comfort reports against the 3 before (fewer: half of
  them each), rising or falling by at least `PAIN_CHANGE` points, else steady.
- **range-of-motion trend**: each joint's maximum flexion over the last 10 completed sessions,
  by db/progress.period_change (median of the first half against the last); worse when a joint
  lost `ROM_CHANGE_DEG` or more, better when one gained that much and none lost it.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field, replace
from datetime import UTC, date, datetime, time, timedelta
from zoneinfo import ZoneInfo

from sqlalchemy import exists, func, or_, select
from sqlalchemy.engine import Engine
from sqlalchemy.exc import DBAPIError

from db.audit import log_event, record_session
from db.engine import translate_database_error
from db.errors import NotFoundError
from db.identifiers import find_identified
from db.models import (
    Assignment,
    Clinician,
    ComfortReport,
    Device,
    Patient,
    PatientReview,
    SafetyEventRow,
    TherapySession,
)
from db.progress import PERIOD_END_SESSIONS, PROGRESS_COLUMNS, SessionProgress, period_change, session_progress
from db.schedule import LOOKBACK_WEEKS
from db.schedule_rules import occurrences_between
from protocols.records import JOINTS, SafetyAction, SessionStatus

#: Actions that stopped the motors: a warning alone is no stop.
STOP_ACTIONS = (str(SafetyAction.HOLD), str(SafetyAction.RELEASE), str(SafetyAction.DISABLE))
#: Comfort reports on each side of the pain trend, and the change in mean pain (0–10) that is one.
PAIN_REPORTS = 3
PAIN_CHANGE = 1.0
#: Completed sessions the range-of-motion trend looks at (period_change's two ends), and the
#: change of a joint's maximum flexion that is one: above session-to-session scatter.
ROM_SESSIONS = 2 * PERIOD_END_SESSIONS
ROM_CHANGE_DEG = 5.0
#: An enrolled device silent this long is flagged; so are this many missed sessions in a week.
SYNC_LATE = timedelta(days=3)
MISSED_IN_A_WEEK = 2

RISING, FALLING, STEADY, NO_TREND = "rising", "falling", "steady", "none"
BETTER, WORSE = "better", "worse"
_COMPLETED = str(SessionStatus.COMPLETED)
_TRIPPED = str(SessionStatus.TRIPPED)


@dataclass(frozen=True)
class SafetyStop:
    at: datetime  # when the clinic could see it (see the module's docstring)
    reason: str  # the check's name, e.g. "hard_limit", "user_stop"; "tripped" for a trip without its event
    action: str


@dataclass(frozen=True)
class CaseloadRow:
    identifier: str
    name: str
    last_session_at: datetime | None  # None: no session yet
    last_session_status: str | None  # None while it is being recorded
    enrolled: bool  # a home device is enrolled and not revoked
    last_sync_at: datetime | None  # the newest push of any of the patient's devices; None: never
    week_done: int
    week_decided: int  # this week's sessions done or missed so far (what adherence is out of)
    missed_this_week: int
    missed_since_start: int  # of the prescriptions in force, each since its first day (LOOKBACK_WEEKS at most)
    prescribed_since: date | None  # the first day of the oldest prescription in force, in its own zone
    reviewed_at: datetime | None  # the last review; None: never reviewed
    stops: tuple[SafetyStop, ...]  # since the last review, oldest first
    pain: str  # rising | falling | steady | none
    pain_means: tuple[float, float] | None  # (before, recent)
    rom: str  # better | worse | steady | none
    rom_change_deg: dict[str, float] = field(default_factory=dict)  # per joint with a trend
    flags: tuple[str, ...] = ()
    missed_counted_since: date | None = None  # the day missed_since_start counts from: the first, or LOOKBACK_WEEKS ago

    @property
    def adherence(self) -> float | None:
        """Done / (done + missed) this week; None before anything was due."""
        return self.week_done / self.week_decided if self.week_decided else None


def caseload(engine: Engine, now: datetime | None = None, zone: ZoneInfo | None = None) -> list[CaseloadRow]:
    """Every patient's row, the most flagged first (then the most safety stops, then by ID, as a person sorts).

    `zone`: the week of a patient with no prescription (they have no sessions due: it only
    bounds an empty week); default UTC.
    """
    now = now or datetime.now(UTC)
    fallback = zone or ZoneInfo("UTC")
    with engine.connect() as orm:  # Core rows: no ORM objects for tens of thousands of sessions
        patients = orm.execute(select(Patient.id, Patient.identifier, Patient.name)).all()
        assignments = orm.execute(
            select(
                Assignment.id,
                Assignment.patient_id,
                Assignment.rrule,
                Assignment.timezone,
                Assignment.starts_at,
                Assignment.ends_at,
            ).order_by(Assignment.id)
        ).all()
        by_patient: dict[int, list] = defaultdict(list)
        for row in assignments:
            by_patient[row.patient_id].append(row)
        zones = {pid: ZoneInfo(rows[-1].timezone) for pid, rows in by_patient.items()}
        weeks = {p.id: _week_of(now, zones.get(p.id, fallback)) for p in patients}
        windows = {a.id: _window(a, weeks[a.patient_id], now) for a in assignments}
        starts = [w[0] for w in windows.values() if w is not None]
        done_by_day = _completed_by_day(orm, min(starts) if starts else now, by_patient)
        last = _last_sessions(orm)
        syncs = _device_syncs(orm)
        reviews = dict(
            orm.execute(
                select(PatientReview.patient_id, func.max(PatientReview.reviewed_at)).group_by(PatientReview.patient_id)
            ).all()
        )
        stops = _stops_since_review(orm, reviews, now)
        pains = _recent_pain(orm)
        roms = _recent_rom(orm)
    result = []
    for patient in patients:
        counts = Counter[str]()
        since: date | None = None
        counted_since: date | None = None
        for a in by_patient.get(patient.id, []):
            window = windows[a.id]
            if window is None:
                continue
            in_force = a.starts_at <= now and (a.ends_at is None or a.ends_at > now)
            counts += _occurrence_counts(a, window, weeks[patient.id], now, done_by_day, in_force)
            if in_force:  # its first day as the prescription says it (the Patients tab's "from ..."), not UTC's
                first = a.starts_at.astimezone(ZoneInfo(a.timezone)).date()
                since = first if since is None else min(since, first)
                counted = window[0].astimezone(ZoneInfo(a.timezone)).date()
                counted_since = counted if counted_since is None else min(counted_since, counted)
        session_at, status = last.get(patient.id, (None, None))
        enrolled, enrolled_since, synced = syncs.get(patient.id, (False, None, None))
        pain, pain_means = _pain_trend(pains.get(patient.id, []))
        rom, rom_change = _rom_trend(roms.get(patient.id, []))
        row = CaseloadRow(
            identifier=patient.identifier,
            name=patient.name,
            last_session_at=session_at,
            last_session_status=status,
            enrolled=enrolled,
            last_sync_at=synced,
            week_done=counts["week_done"],
            week_decided=counts["week_done"] + counts["week_missed"],
            missed_this_week=counts["week_missed"],
            missed_since_start=counts["missed_since_start"],
            prescribed_since=since,
            missed_counted_since=counted_since,
            reviewed_at=reviews.get(patient.id),
            stops=tuple(sorted(stops.get(patient.id, []), key=lambda s: s.at)),
            pain=pain,
            pain_means=pain_means,
            rom=rom,
            rom_change_deg=rom_change,
        )
        result.append(replace(row, flags=_flags(row, enrolled_since, now)))
    result.sort(key=lambda r: (-len(r.flags), -len(r.stops), r.identifier.casefold(), r.identifier))
    return result


def mark_reviewed(engine: Engine, signer, patient_identifier: str, now: datetime | None = None) -> datetime:
    """The clinician (a logged-in `Signer`) has reviewed the patient: "since the last review"
    counts from `now`. One review row, and the patient's audit row under the clinician."""
    now = now or datetime.now(UTC)
    with record_session(engine, signer.clinician) as orm:
        patient = find_identified(orm, Patient, patient_identifier)
        if patient is None:
            raise NotFoundError(f"patient {patient_identifier}: no such patient")
        clinician_id = orm.scalar(select(Clinician.id).where(Clinician.identifier == signer.clinician))
        if clinician_id is None:
            raise NotFoundError(f"clinician {signer.clinician}: no such clinician")
        orm.add(PatientReview(patient_id=patient.id, clinician_id=clinician_id, reviewed_at=now))
        log_event(orm, patient, "reviewed", {"reviewed_at": now.isoformat()})
        try:
            orm.commit()
        except DBAPIError as error:  # a busy or unreachable record: one line, nothing written
            raise translate_database_error(engine, error) from None
    return now


# -- this week and since the start -----------------------------------------------------------------


def _week_of(now: datetime, zone: ZoneInfo) -> tuple[datetime, datetime]:
    """[Monday 0:00, next Monday 0:00) of now's ISO week in the zone."""
    today = now.astimezone(zone).date()
    monday = today - timedelta(days=today.weekday())
    return _midnight(monday, zone), _midnight(monday + timedelta(days=7), zone)


def _midnight(day: date, zone: ZoneInfo) -> datetime:
    return datetime.combine(day, time(0), tzinfo=zone)


def _window(a, week: tuple[datetime, datetime], now: datetime) -> tuple[datetime, datetime] | None:
    """The span whose occurrences the row needs: this week, and for a prescription in force all
    of it since its start, LOOKBACK_WEEKS back at most (from a midnight in its zone); None when
    the assignment has no occurrence in it."""
    in_force = a.starts_at <= now and (a.ends_at is None or a.ends_at > now)
    zone = ZoneInfo(a.timezone)
    lookback = _midnight(now.astimezone(zone).date() - timedelta(weeks=LOOKBACK_WEEKS), zone)
    lower = max(a.starts_at, lookback if in_force else week[0])
    upper = min(week[1], a.ends_at) if a.ends_at else week[1]
    return (lower, upper) if lower < upper else None


def _completed_by_day(orm, earliest: datetime, by_patient: dict[int, list]) -> Counter[tuple[int, date]]:
    """Completed sessions per (assignment, local day in its zone) since `earliest` (a day before:
    a local day may start before it in UTC)."""
    zones = {a.id: ZoneInfo(a.timezone) for rows in by_patient.values() for a in rows}
    rows = orm.execute(
        select(TherapySession.assignment_id, TherapySession.started_at).where(
            TherapySession.status == _COMPLETED,
            TherapySession.assignment_id.is_not(None),
            TherapySession.started_at >= earliest - timedelta(days=1),
        )
    ).all()
    return Counter((aid, started.astimezone(zones[aid]).date()) for aid, started in rows if aid in zones)


def _occurrence_counts(a, window, week, now: datetime, done_by_day, in_force: bool) -> Counter[str]:
    """This week's done and missed occurrences of the assignment, and its missed ones since its start.

    Per local day, the day's completed sessions fulfil its occurrences in order (db/schedule.py),
    so a day's done count is the smaller of the two and the rest are missed once the day is over.
    """
    zone = ZoneInfo(a.timezone)
    lower, upper = window
    per_day = Counter(t.date() for t in occurrences_between(a.rrule, a.starts_at, a.ends_at, a.timezone, lower, upper))
    counts: Counter[str] = Counter()
    week_start, week_end = (w.astimezone(zone).date() for w in week)
    for day, scheduled in per_day.items():
        done = min(scheduled, done_by_day[(a.id, day)])
        over = now >= _midnight(day + timedelta(days=1), zone)
        missed = scheduled - done if over else 0
        if week_start <= day < week_end:
            counts["week_done"] += done
            counts["week_missed"] += missed
        if in_force:
            counts["missed_since_start"] += missed
    return counts


# -- sessions, devices, stops ---------------------------------------------------------------------


def _last_sessions(orm) -> dict[int, tuple[datetime, str | None]]:
    """Each patient's newest session: when it started and how it ended (None: still recording)."""
    rank = (
        func.row_number()
        .over(
            partition_by=TherapySession.patient_id,
            order_by=(TherapySession.started_at.desc(), TherapySession.id.desc()),
        )
        .label("rank")
    )
    ranked = select(TherapySession.patient_id, TherapySession.started_at, TherapySession.status, rank).subquery()
    rows = orm.execute(select(ranked.c.patient_id, ranked.c.started_at, ranked.c.status).where(ranked.c.rank == 1))
    return {pid: (started, status) for pid, started, status in rows}


def _device_syncs(orm) -> dict[int, tuple[bool, datetime | None, datetime | None]]:
    """Per patient: enrolled (a device not revoked), since when (the oldest such), the newest push of any."""
    result: dict[int, tuple[bool, datetime | None, datetime | None]] = {}
    for pid, enrolled_at, revoked_at, pushed in orm.execute(
        select(Device.patient_id, Device.enrolled_at, Device.revoked_at, Device.last_push_at)
    ):
        enrolled, since, last = result.get(pid, (False, None, None))
        if revoked_at is None:
            enrolled, since = True, enrolled_at if since is None else min(since, enrolled_at)
        if pushed is not None:
            last = pushed if last is None else max(last, pushed)
        result[pid] = (enrolled, since, last)
    return result


def _stops_since_review(orm, reviews: dict[int, datetime], now: datetime) -> dict[int, list[SafetyStop]]:
    """The safety stops each patient's clinic saw after their last review (all, if never reviewed).

    The query leaves out sessions that ended (or arrived) before the review; the exact time of
    each stop is then compared here."""
    review = (
        select(PatientReview.patient_id, func.max(PatientReview.reviewed_at).label("last"))
        .group_by(PatientReview.patient_id)
        .subquery()
    )
    maybe_after = or_(
        review.c.last.is_(None),
        TherapySession.ended_at.is_(None),
        func.coalesce(TherapySession.received_at, TherapySession.ended_at) > review.c.last,
    )
    stop = SafetyEventRow.action.in_(STOP_ACTIONS)
    events = orm.execute(
        select(
            TherapySession.patient_id,
            TherapySession.started_at,
            TherapySession.received_at,
            SafetyEventRow.t_s,
            SafetyEventRow.reason,
            SafetyEventRow.action,
        )
        .join(TherapySession, SafetyEventRow.session_id == TherapySession.id)
        .outerjoin(review, review.c.patient_id == TherapySession.patient_id)
        .where(stop, maybe_after)
    ).all()
    trips = orm.execute(
        select(
            TherapySession.patient_id, TherapySession.started_at, TherapySession.ended_at, TherapySession.received_at
        )
        .outerjoin(review, review.c.patient_id == TherapySession.patient_id)
        .where(
            TherapySession.status == _TRIPPED,
            ~exists().where(SafetyEventRow.session_id == TherapySession.id, stop),
            maybe_after,
        )
    ).all()
    result: dict[int, list[SafetyStop]] = defaultdict(list)
    seen = [
        (pid, received or started + timedelta(seconds=t_s), reason, action)
        for pid, started, received, t_s, reason, action in events
    ] + [(pid, received or ended or started, _TRIPPED, _TRIPPED) for pid, started, ended, received in trips]
    for pid, at, reason, action in seen:
        if pid not in reviews or at > reviews[pid]:
            result[pid].append(SafetyStop(at, reason, action))
    return result


# -- trends ---------------------------------------------------------------------------------------


def _ranked_recent(columns, order, where, limit: int):
    """Each patient's newest `limit` rows of `columns` (row_number over the patient's rows, newest first)."""
    rank = func.row_number().over(partition_by=TherapySession.patient_id, order_by=order).label("rank")
    ranked = select(*columns, TherapySession.patient_id.label("patient_id"), rank).where(*where).subquery()
    return select(ranked).where(ranked.c.rank <= limit)


def _recent_pain(orm) -> dict[int, list[int]]:
    """Each patient's last 2 × PAIN_REPORTS pain ratings, oldest first."""
    query = _ranked_recent(
        [ComfortReport.pain, ComfortReport.reported_at],
        (ComfortReport.reported_at.desc(), ComfortReport.id.desc()),
        [ComfortReport.session_id == TherapySession.id],
        2 * PAIN_REPORTS,
    )
    result: dict[int, list[tuple[datetime, int]]] = defaultdict(list)
    for row in orm.execute(query):
        result[row.patient_id].append((row.reported_at, row.pain))
    return {pid: [pain for _, pain in sorted(items)] for pid, items in result.items()}


def _pain_trend(pains: list[int]) -> tuple[str, tuple[float, float] | None]:
    n = min(PAIN_REPORTS, len(pains) // 2)
    if n == 0:
        return NO_TREND, None
    before, recent = sum(pains[-2 * n : -n]) / n, sum(pains[-n:]) / n
    if recent - before >= PAIN_CHANGE:
        return RISING, (before, recent)
    if before - recent >= PAIN_CHANGE:
        return FALLING, (before, recent)
    return STEADY, (before, recent)


def _recent_rom(orm) -> dict[int, list[SessionProgress]]:
    """Each patient's last ROM_SESSIONS completed sessions' figures, oldest first."""
    query = _ranked_recent(
        PROGRESS_COLUMNS,
        (TherapySession.started_at.desc(), TherapySession.id.desc()),
        [TherapySession.status == _COMPLETED],
        ROM_SESSIONS,
    )
    result: dict[int, list[SessionProgress]] = defaultdict(list)
    for row in orm.execute(query):
        result[row.patient_id].append(session_progress(row))
    return {pid: sorted(items, key=lambda s: (s.started_at, s.session_id)) for pid, items in result.items()}


def _rom_trend(sessions: list[SessionProgress]) -> tuple[str, dict[str, float]]:
    changes: dict[str, float] = {}
    for joint in JOINTS:
        measured = [s for s in sessions if s.flexion_max_deg[joint] is not None]
        if len(measured) >= 2:
            change = period_change(measured, lambda s, joint=joint: s.flexion_max_deg[joint]).change
            if change is not None:
                changes[joint] = change
    if not changes:
        return NO_TREND, changes
    if any(c <= -ROM_CHANGE_DEG for c in changes.values()):
        return WORSE, changes
    if any(c >= ROM_CHANGE_DEG for c in changes.values()):
        return BETTER, changes
    return STEADY, changes


def _flags(row: CaseloadRow, enrolled_since: datetime | None, now: datetime) -> tuple[str, ...]:
    """Why a therapist should look at this patient first, most urgent first."""
    flags = []
    if row.stops:
        flags.append(f"{len(row.stops)} safety stop{'s' if len(row.stops) > 1 else ''} since the last review")
    if row.pain == RISING:
        flags.append("pain rising")
    if row.missed_this_week >= MISSED_IN_A_WEEK:
        flags.append(f"{row.missed_this_week} missed this week")
    heard_from = row.last_sync_at or enrolled_since
    if row.enrolled and heard_from is not None and now - heard_from >= SYNC_LATE:
        days = (now - heard_from).days
        flags.append(f"no sync for {days} days" if row.last_sync_at else f"never synced ({days} days enrolled)")
    if row.rom == WORSE:
        flags.append("range of motion worse")
    return tuple(flags)
