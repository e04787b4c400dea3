"""A patient's schedule from the record: their assignments' occurrences, which of them were done,
adherence per ISO week, the .ics calendar. The rule itself, parsed and in words, is db/schedule_rules.py's.

Definitions (docs/record.md, "Schedules and adherence"):
- Occurrences are the assignment's RRULE expanded from its start in its own time zone, so a
  9:00 session stays at 9:00 local time across daylight-saving changes; none after its end.
- An occurrence is **done** when a completed session counted against the assignment started
  on the same local calendar day: the k-th completed session of a day fulfils the k-th
  occurrence of that day, in time order (extra sessions fulfil nothing more).
- One that is not done is **overdue** once its local day has ended, and **due** until then.
- Adherence of an ISO week is done / (done + overdue) over the occurrences of that week in the range.
- A person reads the patient's times and days in the patient's zone: that of their newest
  assignment, UTC when they have none (`patient_zone`).

Each reader expands the window it shows (db.schedule_rules.occurrences_between): what it costs
grows with the window, never with the years since a schedule's start. A count "since the start"
(the caseload's missed sessions, the review's adherence) looks `LOOKBACK_WEEKS` back at most.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from zoneinfo import ZoneInfo

from sqlalchemy import select
from sqlalchemy.engine import Engine

from db.audit import record_session
from db.deidentify import date_shift, protocol_pseudonyms, shifted_rule
from db.models import Assignment, TherapySession
from db.schedule_rules import first_occurrence, last_session, occurrences_between
from db.store import get_patient
from protocols.records import SessionStatus

DONE, OVERDUE, DUE = "done", "overdue", "due"
#: How far back a count since a prescription's start looks at most: a count costs the occurrences
#: it counts, and a schedule may have been given from 1900.
LOOKBACK_WEEKS = 52
#: The reminder slot length in the .ics export (the calendar needs one; sessions are ~10 min).
ICS_EVENT_MINUTES = 15
#: The day after the last a session can be due on as the commands give days (to 2199-12-31,
#: app.arguments.LATEST_DAY): where the .ics file's zones end for a schedule without an end.
CALENDAR_END = date(2200, 1, 1)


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


def patient_zone(engine: Engine, patient_identifier: str) -> ZoneInfo:
    """The zone a person reads the patient's times and days in: their newest assignment's, else UTC."""
    patient = get_patient(engine, patient_identifier)
    with record_session(engine) as orm:
        name = orm.scalar(
            select(Assignment.timezone)
            .where(Assignment.patient_id == patient.id)
            .order_by(Assignment.id.desc())
            .limit(1)
        )
    return ZoneInfo(name or "UTC")


def local_days(first: date | None, last: date | None, zone: ZoneInfo) -> tuple[datetime | None, datetime | None]:
    """[start, end) of the inclusive days first..last in the zone: its midnights (None where a day is not given)."""
    start = datetime.combine(first, time(0), tzinfo=zone) if first else None
    end = datetime.combine(last + timedelta(days=1), time(0), tzinfo=zone) if last else None
    return start, end


def _occurrence_times(assignment: Assignment, start: datetime, end: datetime) -> list[datetime]:
    times = occurrences_between(
        assignment.rrule, assignment.starts_at, assignment.ends_at, assignment.timezone, start, end
    )
    return [t.astimezone(UTC) for t in times]


def occurrences(
    engine: Engine, patient_identifier: str, start: datetime, end: datetime, now: datetime | None = None
) -> list[Occurrence]:
    """Every occurrence of the patient's assignments in [start, end), with its state, in time order."""
    now = now or datetime.now(UTC)
    patient = get_patient(engine, patient_identifier)
    result: list[Occurrence] = []
    with record_session(engine) as orm:
        assignments = list(
            orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id))
        )
        for assignment in assignments:
            zone = ZoneInfo(assignment.timezone)
            times = _occurrence_times(assignment, start, end)
            if not times:
                continue
            sessions = orm.execute(
                select(TherapySession.id, TherapySession.started_at)
                .where(
                    TherapySession.assignment_id == assignment.id,
                    TherapySession.status == str(SessionStatus.COMPLETED),
                    TherapySession.started_at >= times[0] - timedelta(days=1),
                    TherapySession.started_at < times[-1] + timedelta(days=1),
                )
                .order_by(TherapySession.started_at, TherapySession.id)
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
        WeekAdherence(
            year, week, len(group), sum(o.state == DONE for o in group), sum(o.state == OVERDUE for o in group)
        )
        for (year, week), group in sorted(weeks.items())
    ]


def _ics_rule(assignment: Assignment, shift: timedelta, last: datetime | None):
    """The RRULE for the calendar, its dates moved back by `shift`: an assignment's end becomes
    UNTIL, in UTC, at `last`, its last occurrence."""
    from icalendar import vRecur

    rule = vRecur.from_ical(shifted_rule(assignment.rrule.strip().removeprefix("RRULE:"), shift))
    if assignment.ends_at and last is not None:
        rule.pop("COUNT", None)
        rule["UNTIL"] = (last - shift).astimezone(UTC)
    return rule


def schedule_ics(engine: Engine, patient_identifier: str, *, deidentify: bool = False) -> bytes:
    """The patient's assignments as an iCalendar file: one recurring event per assignment.

    RFC 5545 makes DTSTART the first instance whether or not the rule yields it, so DTSTART is
    the first real occurrence (an assignment that starts at midnight does not show a midnight
    session), in the assignment's zone; one with no occurrence before its end has no event.
    Deterministic: UIDs come from the assignment ids and DTSTAMP is the assignment's creation
    time, so the same record always gives the same bytes. No name or note goes in; de-identified,
    every date moves back by the patient's shift in the zone's local time (a 9:00 session stays
    at 9:00) and a protocol not built in is named by its pseudonym, as in the other exports.
    The VTIMEZONEs' offsets (icalendar's, one observance per change of the zone) run from the
    first event's day to the last one's last session, or to CALENDAR_END for one without end.
    """
    from icalendar import Calendar, Event

    patient = get_patient(engine, patient_identifier)
    shift = date_shift(patient_identifier) if deidentify else timedelta(0)
    calendar = Calendar()
    calendar.add("prodid", "-//exo-session//schedule//EN")
    calendar.add("version", "2.0")
    calendar.add("calscale", "GREGORIAN")
    with record_session(engine) as orm:
        assignments = list(
            orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id))
        )
        names = protocol_pseudonyms(orm, patient.id) if deidentify else {}
        days: list[date] = []  # each event's first day and the day after its last: the zones' span
        for assignment in assignments:
            first = first_occurrence(assignment.rrule, assignment.starts_at, assignment.ends_at, assignment.timezone)
            if first is None:
                continue
            last = last_session(assignment.rrule, assignment.starts_at, assignment.ends_at, assignment.timezone)
            days += [(first - shift).date(), (last - shift).date() + timedelta(days=1) if last else CALENDAR_END]
            protocol = assignment.protocol_version
            event = Event()
            event.add("uid", f"assignment-{assignment.id}@exo-session")
            event.add("dtstamp", (assignment.created_at - shift).astimezone(UTC))
            event.add("dtstart", first.astimezone(ZoneInfo(assignment.timezone)) - shift)
            event.add("duration", timedelta(minutes=ICS_EVENT_MINUTES))
            event.add("rrule", _ics_rule(assignment, shift, last))
            event.add(
                "summary", f"Tendon-glide exercise: {names.get(protocol.name, protocol.name)} v{protocol.version}"
            )
            event.add("description", "Put on the exoskeleton glove and start the session in exo-session.")
            calendar.add_component(event)
    if days:
        calendar.add_missing_timezones(first_date=min(days), last_date=max(days))
    return calendar.to_ical()
