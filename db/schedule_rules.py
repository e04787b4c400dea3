"""A schedule's RRULE on its own, without the record: checked and parsed in its zone, its first
and next occurrences, and said in words (`schedule_in_words`, `sessions_in_words`).

Below both the store, which checks a rule and names a clashing prescription in words, and the
schedule (db/schedule.py), which expands the record's assignments into occurrences.
"""

from __future__ import annotations

import re
from collections import defaultdict, deque
from datetime import date, datetime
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
        last = _last_session(rule, starts_at, ends_at, timezone_name)
        if last is None:
            return f"{how}, withdrawn before its first session, {timezone_name}"
        span += f" to {day_in_words(last)}"
    if parts.get("COUNT", "").isdigit():
        count = int(parts["COUNT"])
        span += f", {count} session{'' if count == 1 else 's'} in all"
    return f"{how}, {span}, {timezone_name}"


def next_sessions(
    rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime, count: int = 3
) -> list[datetime]:
    """The next `count` occurrences at or after `after` and before the end, in the assignment's zone."""
    upcoming = parse_rule(rule, starts_at, timezone_name).xafter(
        after.astimezone(ZoneInfo(timezone_name)), count=count, inc=True
    )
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
    tail = deque(parsed, maxlen=1)  # the rule's occurrences, consumed to the last
    return tail[0] if tail else None


def day_in_words(day: date | datetime, year: bool = True) -> str:
    """ "Thu 8 Jan 2026" ("Thu 8 Jan" without the year), in English whatever the locale."""
    named = f"{_DAY_NAMES[day.weekday()]} {day.day} {_MONTH_NAMES[day.month - 1]}"
    return f"{named} {day.year}" if year else named


def _clock(hour: int, minute: int) -> str:
    return f"{hour}:{minute:02d}"


def _listed(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def first_occurrence(
    rule: str, starts_at: datetime, ends_at: datetime | None, timezone_name: str, after: datetime | None = None
) -> datetime | None:
    """The assignment's first occurrence at or after `after` (default: its start) and before its end."""
    found = parse_rule(rule, starts_at, timezone_name).after(max(after or starts_at, starts_at), inc=True)
    return None if found is None or (ends_at is not None and found >= ends_at) else found
