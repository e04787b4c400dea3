"""A schedule's RRULE on its own, without the record: checked and parsed in its zone, its first
and next occurrences, and said in words (`schedule_in_words`, `sessions_in_words`).

dateutil walks a rule from its DTSTART, one period (a year, month, week, day or hour) at a time,
to reach any occurrence; a schedule that began in 1900 would be walked through every hour since
to find today's. So every reader here expands a window only (`occurrences_between`,
`next_sessions`), from the rule re-anchored at the period that holds the window's start
(`_expansion`): what that costs depends on the window, never on the years since the start.

Below both the store, which checks a rule and names a clashing prescription in words, and the
schedule (db/schedule.py), which expands the record's assignments into occurrences.
"""

from __future__ import annotations

import calendar
import math
import re
from collections import defaultdict
from collections.abc import Iterator
from datetime import MAXYEAR, UTC, date, datetime, time, timedelta
from functools import lru_cache
from zoneinfo import ZoneInfo

from dateutil.rrule import rrule, rrulestr

from db.errors import InvalidRecordError


def parse_rule(rule: str, starts_at: datetime, timezone_name: str) -> rrule:
    """The RRULE anchored at `starts_at` in the zone; InvalidRecordError naming what is wrong,
    in one sentence that says what is allowed (never dateutil's own words: "not enough values to unpack")."""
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
        parts = _rule_parts(text)
        if "empty set" in str(error) and "BYHOUR" in parts:  # dateutil's "Invalid rrule byxxx generates an empty set."
            raise InvalidRecordError(
                f"rrule {rule!r}: gives no session: {parts.get('INTERVAL', '1')} hours at a time from "
                f"{dtstart:%H}:00 never reach an hour of BYHOUR={parts['BYHOUR']}"
            ) from None
        invalid = re.fullmatch(r"invalid '(\w+)': .*", str(error))
        if invalid and invalid[1] in _VALUES:  # dateutil's "invalid 'BYDAY': XX"
            name = invalid[1]
            raise InvalidRecordError(
                f"rrule {rule!r}: {name}={_rule_parts(text).get(name, '')}: allowed: {_VALUES[name]}"
            ) from None
        raise InvalidRecordError(f"rrule {rule!r}: {error}; a rule reads like {EXAMPLE_RULE}") from None
    if not isinstance(parsed, rrule):
        raise InvalidRecordError(f"rrule {rule!r}: give one RRULE, not a set")
    return parsed


#: What an error shows as a rule that works.
EXAMPLE_RULE = "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0"
#: RFC 5545's parts of a RRULE, in its order.
_RULE_NAMES = (
    "FREQ",
    "UNTIL",
    "COUNT",
    "INTERVAL",
    "BYSECOND",
    "BYMINUTE",
    "BYHOUR",
    "BYDAY",
    "BYMONTHDAY",
    "BYYEARDAY",
    "BYWEEKNO",
    "BYMONTH",
    "BYSETPOS",
    "WKST",
)
#: The frequencies a prescription may have; a session every minute or second is not an exercise plan.
_FREQUENCIES = ("YEARLY", "MONTHLY", "WEEKLY", "DAILY", "HOURLY")
_TOO_OFTEN = ("MINUTELY", "SECONDLY")
#: Bounds of a rule's numbers: with INTERVAL=0 the rule never advances, and a COUNT in the
#: billions is walked to its end wherever the schedule's last session is said.
_RULE_NUMBERS = {"INTERVAL": (1, 1000), "COUNT": (1, 10_000)}
#: The lists of numbers, each item within its bounds (a negative one counts from the end).
_NUMBER_LISTS = {
    "BYSECOND": (0, 59),
    "BYMINUTE": (0, 59),
    "BYHOUR": (0, 23),
    "BYMONTH": (1, 12),
    "BYMONTHDAY": (-31, 31),
    "BYYEARDAY": (-366, 366),
    "BYWEEKNO": (-53, 53),
    "BYSETPOS": (-366, 366),
}
_DAYS = "MO, TU, WE, TH, FR, SA or SU"
#: What a part takes, where dateutil says only "invalid".
_VALUES = {
    "BYDAY": f"days {_DAYS}, comma-separated, e.g. BYDAY=MO,WE,FR",
    "WKST": f"one day: {_DAYS}",
    "UNTIL": "a day as YYYYMMDD, or a time in UTC as YYYYMMDDTHHMMSSZ",
}


def _check_rule_text(rule: str, text: str) -> None:
    """Refuse what is not a RRULE, and what dateutil would take and the schedule cannot keep: other
    iCalendar lines (a DTSTART of its own), too frequent a rule, a number out of its bounds."""
    if not text.isprintable() or ":" in text:
        raise InvalidRecordError(
            f"rrule {rule!r}: give one RRULE such as {EXAMPLE_RULE}, without DTSTART or other iCalendar lines"
        )
    if not text:
        raise InvalidRecordError(f"rrule {rule!r}: empty; give one such as {EXAMPLE_RULE}")
    for piece in text.split(";"):
        name, equals, value = piece.partition("=")
        if not (equals and name and value) or piece != piece.strip() or " " in piece:
            raise InvalidRecordError(
                f"rrule {rule!r}: {piece!r} is not NAME=VALUE; a rule is such parts joined by ';' "
                f"without spaces, e.g. {EXAMPLE_RULE}"
            )
        if name.upper() not in _RULE_NAMES:
            raise InvalidRecordError(
                f"rrule {rule!r}: {name} is not a part of a RRULE; allowed: {', '.join(_RULE_NAMES)}"
            )
    parts = _rule_parts(text)
    if parts.get("FREQ") in _TOO_OFTEN:
        raise InvalidRecordError(
            f"rrule {rule!r}: FREQ={parts['FREQ']} is too often for sessions; allowed: {', '.join(_FREQUENCIES)}"
        )
    if parts.get("FREQ") not in _FREQUENCIES:
        said = "FREQ is missing" if "FREQ" not in parts else f"FREQ={parts['FREQ']} is not a frequency"
        raise InvalidRecordError(f"rrule {rule!r}: {said}; allowed: {', '.join(_FREQUENCIES)}, e.g. {EXAMPLE_RULE}")
    for name, (low, high) in _RULE_NUMBERS.items():
        value = parts.get(name)
        if value is not None and not _whole(value, low, high):
            raise InvalidRecordError(f"rrule {rule!r}: {name}={value}: allowed: a whole number from {low} to {high}")
    for name, (low, high) in _NUMBER_LISTS.items():
        value = parts.get(name)
        if value is not None and not all(_signed(item, low, high) for item in value.split(",")):
            raise InvalidRecordError(
                f"rrule {rule!r}: {name}={value}: allowed: whole numbers from {low} to {high}, comma-separated"
            )


def _whole(value: str, low: int, high: int) -> bool:
    return value.isascii() and value.isdigit() and len(value) <= 9 and low <= int(value) <= high


def _signed(value: str, low: int, high: int) -> bool:
    """A whole number, perhaps negative (BYMONTHDAY=-1: the month's last day), within its bounds."""
    digits = value.removeprefix("-").removeprefix("+")
    return _whole(digits, 0, 10**9) and low <= int(value) <= high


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
        last = last_session(rule, starts_at, ends_at, timezone_name)
        if last is None:
            return f"{how}, withdrawn before its first session, {timezone_name}"
        span += f" to {day_in_words(last)}"
    if parts.get("COUNT", "").isdigit():
        count = int(parts["COUNT"])
        span += f", {count} session{'' if count == 1 else 's'} in all"
    return f"{how}, {span}, {timezone_name}"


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


def day_in_words(day: date | datetime, year: bool = True) -> str:
    """ "Thu 8 Jan 2026" ("Thu 8 Jan" without the year), in English whatever the locale."""
    named = f"{_DAY_NAMES[day.weekday()]} {day.day} {_MONTH_NAMES[day.month - 1]}"
    return f"{named} {day.year}" if year else named


def _clock(hour: int, minute: int) -> str:
    return f"{hour}:{minute:02d}"


def _listed(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


# -- what a rule may give, checked when it is prescribed -------------------------------------------

#: The most sessions a rule may give in one local day: one an hour. HOURLY is the most often a rule
#: may fire (`_FREQUENCIES`), but BYMINUTE and BYSECOND multiply it (every second of every hour is
#: 86 400 a day); a therapist's most generous plan, every waking hour, is 16.
MOST_SESSIONS_A_DAY = 24
#: A rule's first session is within this many years of its start (29 February comes at most 8
#: years apart): a later one is a mistake, and the search for it has to end somewhere.
FIRST_SESSION_YEARS = 10
#: The Gregorian calendar repeats itself, weekdays and leap years alike, every 400 years.
_CYCLE_YEARS, _CYCLE_DAYS = 400, 146_097
#: The parts that pick a rule's days (with FREQ, INTERVAL and BYSETPOS), as an error names them.
_DAY_PARTS = ("FREQ", "INTERVAL", "BYMONTH", "BYWEEKNO", "BYYEARDAY", "BYMONTHDAY", "BYDAY", "BYSETPOS")


def check_rule(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str) -> datetime:
    """parse_rule's checks, and what a patient must be able to keep: at most MOST_SESSIONS_A_DAY a
    day, and a first session within FIRST_SESSION_YEARS of the start, by its UNTIL and before the
    end (`ends_at`, if given). Returns that first session, in the zone. Judged in bounded time
    whatever the rule: the day's count from the parts' sizes, the first session by a search that
    ends (`_first_session`)."""
    parsed = parse_rule(rule, starts_at, timezone_name)
    parts = _rule_parts(rule)
    start = starts_at.astimezone(ZoneInfo(timezone_name))
    busiest = _most_in_a_day(parts, start)
    if busiest > MOST_SESSIONS_A_DAY:
        raise InvalidRecordError(
            f"rrule {rule!r}: gives up to {busiest} sessions a day; allowed: at most {MOST_SESSIONS_A_DAY} "
            f"a day (one an hour), e.g. {EXAMPLE_RULE}"
        )
    first = _first_session(rule, parsed, parts, start, timezone_name)
    if ends_at is not None and first >= ends_at:
        raise InvalidRecordError(
            f"rrule {rule!r}: gives no session before the assignment's end, "
            f"{ends_at.astimezone(start.tzinfo):%Y-%m-%d %H:%M}: its first is {first:%Y-%m-%d %H:%M} {timezone_name}"
        )
    return first


def _most_in_a_day(parts: dict[str, str], start: datetime) -> int:
    """The most occurrences the rule gives in one day, from its parts' sizes: a day it gives has
    every time of BYHOUR x BYMINUTE x BYSECOND (the start's own where one is missing), an HOURLY
    rule's the hours it steps on that day; BYSETPOS keeps at most its positions of each period
    (an hour for HOURLY, a day or more otherwise). An upper bound, reached by all but odd rules."""

    def size(name: str) -> int:
        return len({int(v) for v in parts[name].split(",")}) if name in parts else 1

    times = size("BYMINUTE") * size("BYSECOND")
    positions = size("BYSETPOS") if "BYSETPOS" in parts else None
    if parts["FREQ"] != "HOURLY":
        per_day = size("BYHOUR") * times
        return per_day if positions is None else min(per_day, positions)
    interval = int(parts.get("INTERVAL", "1"))
    hours = {int(v) for v in parts["BYHOUR"].split(",")} if "BYHOUR" in parts else set(range(24))
    # d days after the start, the steps fall on the hours h with 24 d + h = start hour (mod INTERVAL)
    stepped = max(sum((24 * d + h - start.hour) % interval == 0 for h in hours) for d in range(interval))
    return stepped * (times if positions is None else min(times, positions))


def _first_session(rule: str, parsed: rrule, parts: dict[str, str], start: datetime, timezone_name: str) -> datetime:
    """The rule's first occurrence; InvalidRecordError saying why there is none within FIRST_SESSION_YEARS.

    dateutil looks for an occurrence period by period until the year 9999 (February 30 would be
    looked for day by day through 8000 years), so the search runs on the rule moved on by whole
    400-year cycles (the same weekdays and leap years) to start a little more than
    FIRST_SESSION_YEARS before 9999, where dateutil gives up: at most ~410 years of periods.
    """
    zone_time = f"{start:%Y-%m-%d %H:%M} {timezone_name}"
    until = parsed._until  # the UNTIL dateutil read (it has no public way to give it)
    if until is not None and until < start:
        raise InvalidRecordError(
            f"rrule {rule!r}: gives no session: its UNTIL, {until.astimezone(UTC):%Y-%m-%d %H:%M} UTC, "
            f"is before its start, {zone_time}"
        )
    if not _any_day_fits(parts):
        picks = ";".join(f"{name}={parts[name]}" for name in _DAY_PARTS[2:7] if name in parts)
        raise InvalidRecordError(f"rrule {rule!r}: gives no session: no day of any year fits {picks}")
    _check_positions(rule, parts)
    naive = start.replace(tzinfo=None)
    cycles = max(0, (MAXYEAR - FIRST_SESSION_YEARS - 1 - naive.year) // _CYCLE_YEARS)
    moved = naive.replace(year=naive.year + cycles * _CYCLE_YEARS)
    endless = ";".join(f"{name}={value}" for name, value in parts.items() if name not in ("UNTIL", "COUNT"))
    found = rrulestr(endless, dtstart=moved).after(moved, inc=True)
    if found is None:
        picks = ";".join(f"{name}={parts[name]}" for name in _DAY_PARTS if name in parts)
        raise InvalidRecordError(
            f"rrule {rule!r}: gives no session: no day in the {FIRST_SESSION_YEARS} years from its start "
            f"({start:%Y-%m-%d}) fits {picks}"
        )
    if found - moved >= timedelta(days=round(FIRST_SESSION_YEARS * 365.25)):
        would_be = found - timedelta(days=cycles * _CYCLE_DAYS)
        raise InvalidRecordError(
            f"rrule {rule!r}: its first session would be on {would_be:%Y-%m-%d}, more than "
            f"{FIRST_SESSION_YEARS} years after its start ({start:%Y-%m-%d}); allowed: a first session "
            f"within {FIRST_SESSION_YEARS} years"
        )
    first = next(iter(parsed), None)  # the rule's own walk: it stops at the occurrence found, at the latest
    if first is None:
        raise InvalidRecordError(
            f"rrule {rule!r}: gives no session: its UNTIL, {until.astimezone(UTC):%Y-%m-%d %H:%M} UTC, is "
            f"before its first session, {found - timedelta(days=cycles * _CYCLE_DAYS):%Y-%m-%d %H:%M} {timezone_name}"
        )
    return first


#: Each FREQ's period, that BYSETPOS's positions count in, and the most days it has.
_PERIODS = {"YEARLY": ("year", 366), "MONTHLY": ("month", 31), "WEEKLY": ("week", 7), "DAILY": ("day", 1)}


def _check_positions(rule: str, parts: dict[str, str]) -> None:
    """Refuse a BYSETPOS whose every position is past the most sessions a period can hold: an
    HOURLY rule's would otherwise be looked for hour by hour through four centuries."""
    if "BYSETPOS" not in parts:
        return

    def size(name: str) -> int:
        return len({int(v) for v in parts[name].split(",")}) if name in parts else 1

    period, days = _PERIODS.get(parts["FREQ"], ("hour", 1))
    most = size("BYMINUTE") * size("BYSECOND") * (1 if period == "hour" else size("BYHOUR") * days)
    if all(abs(int(p)) > most for p in parts["BYSETPOS"].split(",")):
        raise InvalidRecordError(
            f"rrule {rule!r}: gives no session: BYSETPOS={parts['BYSETPOS']} counts past the {most} "
            f"session{'' if most == 1 else 's'} {'an' if period == 'hour' else 'a'} {period} can have at most"
        )


def _any_day_fits(parts: dict[str, str]) -> bool:
    """Whether any day of the calendar fits the rule's day parts (BYMONTH, BYWEEKNO, BYYEARDAY,
    BYMONTHDAY, BYDAY) at all, February 30 being none: one walk through a 400-year cycle a year
    (or a month) at a time, where the rule's own walk would go day by day, or hour by hour."""
    days = {name: parts[name] for name in _DAY_PARTS[2:7] if name in parts}
    if not days.keys() - {"BYMONTH"}:
        return True
    if "WKST" in parts:  # BYWEEKNO's weeks begin on it
        days["WKST"] = parts["WKST"]
    freq = "YEARLY"
    if "BYDAY" in days and any(not d.isalpha() for d in days["BYDAY"].split(",")):  # e.g. 1MO, -1FR
        if parts["FREQ"] == "MONTHLY":
            freq = "MONTHLY"  # the n-th weekday of the month (of the year for YEARLY, of the month with BYMONTH)
        elif parts["FREQ"] != "YEARLY":
            days["BYDAY"] = ",".join(d.lstrip("+-0123456789") for d in days["BYDAY"].split(","))  # n is ignored
    cycle = datetime(MAXYEAR + 1 - _CYCLE_YEARS, 1, 1)  # its last cycle: dateutil's walk ends with 9999
    text = ";".join([f"FREQ={freq}", *(f"{name}={value}" for name, value in days.items()), "BYHOUR=0;BYMINUTE=0"])
    return rrulestr(text, dtstart=cycle).after(cycle, inc=True) is not None


# -- reading a rule, a window at a time --------------------------------------------------------------


def occurrences_between(
    rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime, before: datetime
) -> list[datetime]:
    """The occurrences in [after, before), from the start and before the end, in the zone.

    At most MOST_SESSIONS_A_DAY for each day of the window: a rule stored before that limit was
    checked costs what a rule that keeps it does."""
    lower = max(after, starts_at)
    upper = before if ends_at is None else min(before, ends_at)
    if lower >= upper:
        return []
    most = (math.ceil((upper - lower) / timedelta(days=1)) + 1) * MOST_SESSIONS_A_DAY
    times: list[datetime] = []
    for t in _walk(rule, starts_at, timezone_name, lower):
        if t >= upper or len(times) == most:
            break
        times.append(t)
    return times


def next_sessions(
    rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime, count: int = 3
) -> list[datetime]:
    """The next `count` occurrences at or after `after` and before the end, in the assignment's zone."""
    upcoming: list[datetime] = []
    for t in _walk(rule, starts_at, timezone_name, max(after, starts_at)):
        if ends_at is not None and t >= ends_at:
            break
        upcoming.append(t)
        if len(upcoming) == count:
            break
    return upcoming


def first_occurrence(
    rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime | None = None
) -> datetime | None:
    """The assignment's first occurrence at or after `after` (default: its start) and before its end."""
    found = next_sessions(rule, starts_at, ends_at, timezone_name, after or starts_at, count=1)
    return found[0] if found else None


def last_session(rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str) -> datetime | None:
    """The last occurrence of a schedule that ends (an end, UNTIL or COUNT), in its zone; None if it
    has none, or no end. Looked for back from the end over ever longer spans (8 days, 512, 90
    years, all), so a schedule from 1900 to 2199 is not walked from 1900 to find its last day."""
    parsed = parse_rule(rule, starts_at, timezone_name)
    second = timedelta(seconds=1)  # UNTIL and the COUNT's last are the last allowed; `ends_at` is the first not
    inclusive = [t for t in (parsed._until, _count_end(rule, starts_at, timezone_name)) if t is not None]
    ends = [t + second for t in inclusive] + ([ends_at] if ends_at is not None else [])
    if not ends:
        return None
    upper, span = min(ends), timedelta(days=8)
    while True:
        lower = max(starts_at, upper - span)
        last = None
        for t in _walk(rule, starts_at, timezone_name, lower):
            if t >= upper:
                break
            last = t
        if last is not None or lower == starts_at:
            return last
        span *= 64


def _walk(rule: str, starts_at: datetime, timezone_name: str, after: datetime) -> Iterator[datetime]:
    """The occurrences at or after `after`, in order, without end: the caller stops."""
    for t in _expansion(rule, starts_at, timezone_name, after):
        if t >= after:
            yield t


def _expansion(rule: str, starts_at: datetime, timezone_name: str, at: datetime) -> rrule:
    """The rule re-anchored at the start of its period (of FREQ and INTERVAL) that holds the day
    before `at`: the same occurrences from `at` on, for the cost of that period, not of every
    period since the start.

    RFC 5545 takes what a rule leaves out from its DTSTART (the time of day; the weekday, day of
    the month or date of a WEEKLY, MONTHLY or YEARLY rule), so that is written out (`_explicit`);
    COUNT counts from the start, so a COUNT rule ends at its last occurrence instead (`_count_end`).
    """
    parsed = parse_rule(rule, starts_at, timezone_name)
    zone = ZoneInfo(timezone_name)
    start = starts_at.astimezone(zone)
    parts = _rule_parts(rule)
    day_before = at.astimezone(zone).replace(tzinfo=None) - timedelta(days=1)
    anchor = _period_start(parts, start.replace(tzinfo=None), day_before)
    if anchor is None:
        return parsed
    written = _explicit(parts, start)
    if "COUNT" in parts:
        written.pop("COUNT")
        written.pop("UNTIL", None)
    anchored = rrulestr(
        ";".join(f"{name}={value}" for name, value in written.items()), dtstart=anchor.replace(tzinfo=zone)
    )
    if "COUNT" not in parts:
        return anchored
    end = _count_end(rule, starts_at, timezone_name)
    return parsed if end is None else anchored.replace(until=end)


def _period_start(parts: dict[str, str], start: datetime, at: datetime) -> datetime | None:
    """The first moment (local, naive) of the rule's period that holds `at`, of those it steps on
    from `start` (every INTERVAL years, months, weeks from WKST, days or hours); None when that is
    the start's own period (or `at` is before it)."""
    freq, interval = parts["FREQ"], int(parts.get("INTERVAL", "1"))

    def stepped(periods: int) -> int:
        return periods // interval * interval

    if freq == "YEARLY":
        k = stepped(at.year - start.year)
        return datetime(start.year + k, 1, 1) if k > 0 else None
    if freq == "MONTHLY":
        k = stepped((at.year - start.year) * 12 + at.month - start.month)
        month = start.year * 12 + start.month - 1 + k
        return datetime(month // 12, month % 12 + 1, 1) if k > 0 else None
    if freq == "WEEKLY":
        wkst = _WEEKDAYS.index(parts["WKST"]) if "WKST" in parts else calendar.firstweekday()
        week = datetime.combine(start.date() - timedelta(days=(start.weekday() - wkst) % 7), time())
        k = stepped((at - week).days // 7)
        return week + timedelta(weeks=k) if k > 0 else None
    if freq == "DAILY":
        k = stepped((at.date() - start.date()).days)
        return datetime.combine(start.date() + timedelta(days=k), time()) if k > 0 else None
    hour = start.replace(minute=0, second=0, microsecond=0)
    k = stepped((at - hour) // timedelta(hours=1))
    return hour + timedelta(hours=k) if k > 0 else None


def _explicit(parts: dict[str, str], start: datetime) -> dict[str, str]:
    """The rule's parts with those RFC 5545 (and dateutil) take from DTSTART written out."""
    written = dict(parts)
    freq = parts["FREQ"]
    if not {"BYWEEKNO", "BYYEARDAY", "BYMONTHDAY", "BYDAY"} & parts.keys():
        if freq == "YEARLY":
            written.setdefault("BYMONTH", str(start.month))
            written["BYMONTHDAY"] = str(start.day)
        elif freq == "MONTHLY":
            written["BYMONTHDAY"] = str(start.day)
        elif freq == "WEEKLY":
            written["BYDAY"] = _WEEKDAYS[start.weekday()]
    if freq != "HOURLY":
        written.setdefault("BYHOUR", str(start.hour))
    written.setdefault("BYMINUTE", str(start.minute))
    written.setdefault("BYSECOND", str(start.second))
    return written


@lru_cache(maxsize=256)
def _count_end(rule: str, starts_at: datetime, timezone_name: str) -> datetime | None:
    """The last occurrence of a COUNT rule (None without COUNT, or with no occurrence): COUNT counts
    from the start, so the rule is walked from there, once (COUNT is at most 10 000)."""
    if "COUNT" not in _rule_parts(rule):
        return None
    last = None
    for last in parse_rule(rule, starts_at, timezone_name):  # noqa: B007 - the last one is what is kept
        pass
    return last
