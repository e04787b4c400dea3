"""A patient's schedule: RRULE occurrences, which of them were done, adherence per ISO week, .ics,
and each schedule in words (`schedule_in_words`, `sessions_in_words`).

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
from db.deidentify import date_shift, protocol_pseudonyms, shifted_rule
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


def patient_zone(engine: Engine, patient_identifier: str) -> ZoneInfo:
    """The zone a person reads the patient's times and days in: their newest assignment's, else UTC."""
    patient = get_patient(engine, patient_identifier)
    with record_session(engine) as orm:
        name = orm.scalar(select(Assignment.timezone).where(Assignment.patient_id == patient.id)
                          .order_by(Assignment.id.desc()).limit(1))
    return ZoneInfo(name or "UTC")


def local_days(first: date | None, last: date | None, zone: ZoneInfo) -> tuple[datetime | None, datetime | None]:
    """[start, end) of the inclusive days first..last in the zone: its midnights (None where a day is not given)."""
    start = datetime.combine(first, time(0), tzinfo=zone) if first else None
    end = datetime.combine(last + timedelta(days=1), time(0), tzinfo=zone) if last else None
    return start, end


def parse_rule(rule: str, starts_at: datetime, timezone_name: str) -> rrule:
    """The RRULE anchored at `starts_at` in the zone; InvalidRecordError naming what is wrong."""
    if starts_at.tzinfo is None:
        raise InvalidRecordError(f"assignment start {starts_at.isoformat()} needs a time zone")
    text = rule.strip()
    if text.upper().startswith("RRULE:"):
        text = text[6:]
    _check_rule_text(rule, text)
    dtstart = starts_at.astimezone(ZoneInfo(timezone_name))
    try:
        parsed = rrulestr(text, dtstart=dtstart)
    except (ValueError, TypeError, KeyError) as error:
        raise InvalidRecordError(f"rrule {rule!r}: {error}") from None
    if not isinstance(parsed, rrule):
        raise InvalidRecordError(f"rrule {rule!r}: give one RRULE, not a set")
    return parsed


#: Frequencies no prescription has: a session every minute or second is not an exercise plan.
_TOO_OFTEN = ("MINUTELY", "SECONDLY")
#: Bounds of a rule's numbers: with INTERVAL=0 the rule never advances, and a COUNT in the
#: billions is walked to its end wherever the schedule's last session is said.
_RULE_NUMBERS = {"INTERVAL": (1, 1000), "COUNT": (1, 10_000)}


def _check_rule_text(rule: str, text: str) -> None:
    """Refuse what dateutil would take and the schedule cannot keep: other iCalendar lines (a
    DTSTART of its own), too frequent a rule, an INTERVAL or COUNT out of bounds."""
    if not text.isprintable() or ":" in text:
        raise InvalidRecordError(f"rrule {rule!r}: give one RRULE such as FREQ=DAILY;BYHOUR=9, without DTSTART "
                                 "or other iCalendar lines")
    parts = _rule_parts(text)
    if parts.get("FREQ") in _TOO_OFTEN:
        raise InvalidRecordError(f"rrule {rule!r}: FREQ={parts['FREQ']} is too often for sessions; allowed: "
                                 "YEARLY, MONTHLY, WEEKLY, DAILY or HOURLY")
    for name, (low, high) in _RULE_NUMBERS.items():
        value = parts.get(name)
        if value is not None and not (value.isascii() and value.isdigit() and len(value) <= 9
                                      and low <= int(value) <= high):
            raise InvalidRecordError(f"rrule {rule!r}: {name}={value}: allowed: a whole number from {low} to {high}")


def _occurrence_times(assignment: Assignment, start: datetime, end: datetime) -> list[datetime]:
    rule = parse_rule(assignment.rrule, assignment.starts_at, assignment.timezone)
    lower = max(start, assignment.starts_at)
    upper = min(end, assignment.ends_at) if assignment.ends_at else end
    if lower >= upper:
        return []
    times = rule.between(lower, upper, inc=True)
    return [t.astimezone(timezone.utc) for t in times if t < upper]


#: RRULE parts the words below can say; a rule with any other is shown as written.
_SAYABLE = frozenset({"FREQ", "INTERVAL", "BYHOUR", "BYMINUTE", "BYSECOND", "BYDAY", "COUNT", "UNTIL", "WKST"})
_WEEKDAYS = ("MO", "TU", "WE", "TH", "FR", "SA", "SU")
#: Day and month names in English (strftime's %a and %b follow the locale).
_DAY_NAMES = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
_MONTH_NAMES = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def schedule_in_words(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str) -> str:
    """An assignment's schedule as a person reads it, in its zone, e.g. "3 times a day at 9:00,
    14:00 and 19:00, from Thu 8 Jan 2026, Europe/Berlin" (a rule with no plain words: as written)."""
    start = starts_at.astimezone(ZoneInfo(timezone_name))
    parts = _rule_parts(rule)
    how = _how_often(parts, start) or f"on the rule {rule.strip()}"
    span = f"from {day_in_words(start)}"
    if ends_at is not None or "UNTIL" in parts or "COUNT" in parts:
        last = _last_session(rule, starts_at, ends_at, timezone_name)
        if last is None:
            return f"{how}, withdrawn before its first session, {timezone_name}"
        span += f" to {day_in_words(last)}"
    if parts.get("COUNT", "").isdigit():
        span += f", {parts['COUNT']} sessions in all"
    return f"{how}, {span}, {timezone_name}"


def next_sessions(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime,
                  count: int = 3) -> list[datetime]:
    """The next `count` occurrences at or after `after` and before the end, in the assignment's zone."""
    upcoming = parse_rule(rule, starts_at, timezone_name).xafter(after.astimezone(ZoneInfo(timezone_name)),
                                                                 count=count, inc=True)
    return [t for t in upcoming if ends_at is None or t < ends_at]


def sessions_in_words(times: list[datetime]) -> str:
    """Local times grouped by day: "Thu 8 Jan at 19:00; Fri 9 Jan at 9:00 and 14:00"."""
    days: dict[date, list[str]] = defaultdict(list)
    for t in times:
        days[t.date()].append(_clock(t.hour, t.minute))
    said = "; ".join(f"{day_in_words(day, year=False)} at {_listed(clocks)}" for day, clocks in days.items())
    return said or "none: it has ended"


def _rule_parts(rule: str) -> dict[str, str]:
    text = rule.strip().upper().removeprefix("RRULE:")
    return dict(part.partition("=")[::2] for part in text.split(";") if part)


def _how_often(parts: dict[str, str], start: datetime) -> str | None:
    """ "twice a day at 9:00 and 18:00", "on Mon and Thu at 7:00"; None for a rule with no plain words."""
    numbers = [parts.get(key, "0").replace(",", "") for key in ("INTERVAL", "BYHOUR", "BYMINUTE", "BYSECOND")]
    if set(parts) - _SAYABLE or parts.get("FREQ") not in ("DAILY", "WEEKLY") or not all(n.isdigit() for n in numbers):
        return None
    if any(int(s) for s in parts.get("BYSECOND", "0").split(",")):
        return None
    hours = [int(h) for h in parts["BYHOUR"].split(",")] if "BYHOUR" in parts else [start.hour]
    minutes = [int(m) for m in parts["BYMINUTE"].split(",")] if "BYMINUTE" in parts else [start.minute]
    clocks = [_clock(h, m) for h, m in sorted((h, m) for h in hours for m in minutes)]
    days = _days(parts, start)
    if days is None:
        return None
    times = {1: "once", 2: "twice"}.get(len(clocks), f"{len(clocks)} times")
    if days == "a day":
        return f"{times} a day at {_listed(clocks)}"
    return f"{days} at {clocks[0]}" if len(clocks) == 1 else f"{days}, {times} a day at {_listed(clocks)}"


def _days(parts: dict[str, str], start: datetime) -> str | None:
    """ "a day" (every day), "every other day", "on weekdays", "every other week on Mon"; None if unsayable."""
    interval = int(parts.get("INTERVAL") or 1)
    weekly = parts["FREQ"] == "WEEKLY"
    by_day = parts["BYDAY"].split(",") if "BYDAY" in parts else ([_WEEKDAYS[start.weekday()]] if weekly else None)
    if by_day is None:
        return {1: "a day", 2: "every other day"}.get(interval, f"every {interval} days")
    if set(by_day) - set(_WEEKDAYS) or (interval > 1 and not weekly):
        return None
    chosen = [d for d in _WEEKDAYS if d in by_day]
    every = {1: "", 2: "every other week "}.get(interval, f"every {interval} weeks ")
    if len(chosen) == 7 and not every:
        return "a day"
    names = "weekdays" if chosen == list(_WEEKDAYS[:5]) else _listed([_DAY_NAMES[_WEEKDAYS.index(d)] for d in chosen])
    return f"{every}on {names}"


def _last_session(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str) -> datetime | None:
    """The last occurrence of a schedule that ends (an end, UNTIL or COUNT), in its zone; None if it has none."""
    parsed = parse_rule(rule, starts_at, timezone_name)
    if ends_at is not None:
        return parsed.before(ends_at)
    last = None
    for last in parsed:
        pass
    return last


def day_in_words(day: date | datetime, year: bool = True) -> str:
    """ "Thu 8 Jan 2026" ("Thu 8 Jan" without the year), in English whatever the locale."""
    named = f"{_DAY_NAMES[day.weekday()]} {day.day} {_MONTH_NAMES[day.month - 1]}"
    return f"{named} {day.year}" if year else named


def _clock(hour: int, minute: int) -> str:
    return f"{hour}:{minute:02d}"


def _listed(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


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


def first_occurrence(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str,
                     after: datetime | None = None) -> datetime | None:
    """The assignment's first occurrence at or after `after` (default: its start) and before its end."""
    found = parse_rule(rule, starts_at, timezone_name).after(max(after or starts_at, starts_at), inc=True)
    return None if found is None or (ends_at is not None and found >= ends_at) else found


def _ics_rule(assignment: Assignment, shift: timedelta):
    """The RRULE for the calendar, its dates moved back by `shift`: its end, if any, is the last
    occurrence before `ends_at` (UNTIL, in UTC)."""
    from icalendar import vRecur

    rule = vRecur.from_ical(shifted_rule(assignment.rrule.strip().removeprefix("RRULE:"), shift))
    if assignment.ends_at:
        last = parse_rule(assignment.rrule, assignment.starts_at, assignment.timezone).before(assignment.ends_at)
        rule.pop("COUNT", None)
        rule["UNTIL"] = (last - shift).astimezone(timezone.utc)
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
    """
    from icalendar import Calendar, Event

    patient = get_patient(engine, patient_identifier)
    shift = date_shift(patient_identifier) if deidentify else timedelta(0)
    calendar = Calendar()
    calendar.add("prodid", "-//exo-session//schedule//EN")
    calendar.add("version", "2.0")
    calendar.add("calscale", "GREGORIAN")
    with record_session(engine) as orm:
        assignments = list(orm.scalars(select(Assignment).where(Assignment.patient_id == patient.id).order_by(Assignment.id)))
        names = protocol_pseudonyms(orm, patient.id) if deidentify else {}
        for assignment in assignments:
            first = first_occurrence(assignment.rrule, assignment.starts_at, assignment.ends_at, assignment.timezone)
            if first is None:
                continue
            protocol = assignment.protocol_version
            event = Event()
            event.add("uid", f"assignment-{assignment.id}@exo-session")
            event.add("dtstamp", (assignment.created_at - shift).astimezone(timezone.utc))
            event.add("dtstart", first.astimezone(ZoneInfo(assignment.timezone)) - shift)
            event.add("duration", timedelta(minutes=ICS_EVENT_MINUTES))
            event.add("rrule", _ics_rule(assignment, shift))
            event.add("summary", f"Tendon-glide exercise: {names.get(protocol.name, protocol.name)} v{protocol.version}")
            event.add("description", "Put on the exoskeleton glove and start the session in exo-session.")
            calendar.add_component(event)
    calendar.add_missing_timezones()
    return calendar.to_ical()
