"""A patient's schedule: RRULE occurrences, which of them were done, adherence per ISO week, .ics.

Definitions (docs/record.md, "Schedules and adherence"):
- Occurrences are the assignment's RRULE expanded from its start in its own time zone, so a
  9:00 session stays at 9:00 local time across daylight-saving changes; none after its end.
- An occurrence is **done** when a completed session counted against the assignment started
  on the same local calendar day: the k-th completed session of a day fulfils the k-th
  occurrence of that day, in time order (extra sessions fulfil nothing more).
- One that is not done is **overdue** once its local day has ended, and **due** until then.
- Adherence of an ISO week is done / scheduled over the occurrences of that week in the range.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta, timezone
from zoneinfo import ZoneInfo

from dateutil.rrule import rrule, rrulestr
from sqlalchemy import select
from sqlalchemy.engine import Engine

from db.audit import record_session
from db.errors import InvalidRecordError
from db.models import Assignment, TherapySession
from db.store import get_patient
from protocols.records import SessionStatus

DONE, OVERDUE, DUE = "done", "overdue", "due"
#: The reminder slot length in the .ics export (the calendar needs one; sessions are ~10 min).
ICS_EVENT_MINUTES = 15


@dataclass(frozen=True)
class Occurrence:
    assignment_id: int
    due_at: datetime  # UTC
    local_day: date  # the calendar day in the assignment's time zone
    state: str  # done | overdue | due
    session_id: int | None  # the completed session that fulfilled it


@dataclass(frozen=True)
class WeekAdherence:
    iso_year: int
    iso_week: int
    scheduled: int
    done: int
    overdue: int

    @property
    def decided(self) -> int:
        """Occurrences done or past their day: a session still due today (or later) is neither."""
        return self.done + self.overdue

    @property
    def ratio(self) -> float | None:
        """Done / decided: of the sessions due so far, how many were done (None before any was due)."""
        return self.done / self.decided if self.decided else None

    @property
    def label(self) -> str:
        return f"{self.iso_year}-W{self.iso_week:02d}"


def parse_rule(rule: str, starts_at: datetime, timezone_name: str) -> rrule:
    """The RRULE anchored at `starts_at` in the zone; InvalidRecordError naming what is wrong."""
    if starts_at.tzinfo is None:
        raise InvalidRecordError(f"assignment start {starts_at.isoformat()} needs a time zone")
    text = rule.strip()
    if text.upper().startswith("RRULE:"):
        text = text[6:]
    dtstart = starts_at.astimezone(ZoneInfo(timezone_name))
    try:
        parsed = rrulestr(text, dtstart=dtstart)
    except (ValueError, TypeError, KeyError) as error:
        raise InvalidRecordError(f"rrule {rule!r}: {error}") from None
    if not isinstance(parsed, rrule):
        raise InvalidRecordError(f"rrule {rule!r}: give one RRULE, not a set")
    return parsed


def _occurrence_times(assignment: Assignment, start: datetime, end: datetime) -> list[datetime]:
    rule = parse_rule(assignment.rrule, assignment.starts_at, assignment.timezone)
    lower = max(start, assignment.starts_at)
    upper = min(end, assignment.ends_at) if assignment.ends_at else end
    if lower >= upper:
        return []
    times = rule.between(lower, upper, inc=True)
    return [t.astimezone(timezone.utc) for t in times if t < upper]


def occurrences(engine: Engine, patient_identifier: str, start: datetime, end: datetime,
                now: datetime | None = None) -> list[Occurrence]:
    """Every occurrence of the patient's assignments in [start, end), with its state, in time order."""
    now = now or datetime.now(timezone.utc)
    patient = get_patient(engine, patient_identifier)
    result: list[Occurrence] = []
    with record_session(engine) as orm:
        assignments = list(orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id)))
        for assignment in assignments:
            zone = ZoneInfo(assignment.timezone)
            times = _occurrence_times(assignment, start, end)
            if not times:
                continue
            sessions = orm.execute(
                select(TherapySession.id, TherapySession.started_at).where(
                    TherapySession.assignment_id == assignment.id,
                    TherapySession.status == str(SessionStatus.COMPLETED),
                    TherapySession.started_at >= times[0] - timedelta(days=1),
                    TherapySession.started_at < times[-1] + timedelta(days=1),
                ).order_by(TherapySession.started_at, TherapySession.id)
            ).all()
            done_by_day: dict[date, list[int]] = defaultdict(list)
            for session_id, started_at in sessions:
                done_by_day[started_at.astimezone(zone).date()].append(session_id)
            used: dict[date, int] = defaultdict(int)
            for due_at in times:
                day = due_at.astimezone(zone).date()
                fulfilled = done_by_day[day][used[day]] if used[day] < len(done_by_day[day]) else None
                used[day] += 1
                if fulfilled is not None:
                    state = DONE
                else:
                    day_end = datetime.combine(day + timedelta(days=1), time(0), tzinfo=zone)
                    state = OVERDUE if now >= day_end else DUE
                result.append(Occurrence(assignment.id, due_at, day, state, fulfilled))
    result.sort(key=lambda o: (o.due_at, o.assignment_id))
    return result


def weekly_adherence(items: list[Occurrence]) -> list[WeekAdherence]:
    """Scheduled, done and overdue per ISO week (of the occurrences' local days), oldest week first."""
    weeks: dict[tuple[int, int], list[Occurrence]] = defaultdict(list)
    for item in items:
        iso = item.local_day.isocalendar()
        weeks[(iso.year, iso.week)].append(item)
    return [
        WeekAdherence(year, week, len(group), sum(o.state == DONE for o in group), sum(o.state == OVERDUE for o in group))
        for (year, week), group in sorted(weeks.items())
    ]


def schedule_ics(engine: Engine, patient_identifier: str) -> bytes:
    """The patient's assignments as an iCalendar file: one recurring event per assignment.

    Deterministic: UIDs come from the assignment ids and DTSTAMP is the assignment's creation
    time, so the same record always gives the same bytes. No name or note goes in.
    """
    from icalendar import Calendar, Event, vRecur

    patient = get_patient(engine, patient_identifier)
    calendar = Calendar()
    calendar.add("prodid", "-//exo-session//schedule//EN")
    calendar.add("version", "2.0")
    calendar.add("calscale", "GREGORIAN")
    with record_session(engine) as orm:
        assignments = list(orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id)))
        for assignment in assignments:
            protocol = assignment.protocol_version
            zone = ZoneInfo(assignment.timezone)
            rule = vRecur.from_ical(assignment.rrule.removeprefix("RRULE:"))
            if assignment.ends_at and "UNTIL" not in rule and "COUNT" not in rule:
                rule["UNTIL"] = assignment.ends_at.astimezone(timezone.utc)
            event = Event()
            event.add("uid", f"assignment-{assignment.id}@exo-session")
            event.add("dtstamp", assignment.created_at.astimezone(timezone.utc))
            event.add("dtstart", assignment.starts_at.astimezone(zone))
            event.add("duration", timedelta(minutes=ICS_EVENT_MINUTES))
            event.add("rrule", rule)
            event.add("summary", f"Tendon-glide exercise: {protocol.name} v{protocol.version}")
            event.add("description", "Put on the exoskeleton glove and start the session in exo-session.")
            calendar.add_component(event)
    calendar.add_missing_timezones()
    return calendar.to_ical()
