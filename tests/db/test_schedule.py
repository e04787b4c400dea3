"""Schedules: occurrences in local time, done/overdue/due, adherence per ISO week, the .ics file."""

from datetime import UTC, date, datetime, timedelta
from zoneinfo import ZoneInfo

from dateutil.rrule import rrulestr
from icalendar import Calendar

from db.progress import patient_progress
from db.recorder import SessionRecorder
from db.schedule import DONE, DUE, OVERDUE, occurrences, schedule_ics, weekly_adherence
from db.store import assign_protocol, end_assignment
from protocols.records import SessionStatus
from tests.db.helpers import patient_and_protocol

BERLIN = ZoneInfo("Europe/Berlin")


def _session(engine, protocol_id, started_at, status=SessionStatus.COMPLETED):
    return SessionRecorder.open(engine, "p-1", protocol_id, started_at=started_at).finish(status)


def _assigned(
    engine, signer, rule="FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0", start=datetime(2026, 3, 23, tzinfo=BERLIN)
):
    protocol_id = patient_and_protocol(engine, signer)
    assign_protocol(
        engine, "p-1", protocol_id, rule, start.astimezone(UTC), timezone_name="Europe/Berlin", signer=signer
    )
    return protocol_id


def test_local_times_survive_the_change_to_summer_time(engine, signer):
    _assigned(engine, signer)
    items = occurrences(engine, "p-1", datetime(2026, 3, 28, tzinfo=UTC), datetime(2026, 3, 31, tzinfo=UTC))
    morning = [o.due_at for o in items if o.due_at.astimezone(BERLIN).hour == 9]
    assert [t.astimezone(BERLIN).hour for t in morning] == [9, 9, 9]
    assert [t.hour for t in morning] == [8, 7, 7]  # UTC: CET before 29 March, CEST after


def test_the_kth_completed_session_of_a_day_fulfils_the_kth_occurrence(engine, signer):
    protocol_id = _assigned(engine, signer)
    day = datetime(2026, 3, 24, tzinfo=BERLIN)
    late_morning = _session(engine, protocol_id, (day + timedelta(hours=11)).astimezone(UTC))
    _session(engine, protocol_id, (day + timedelta(hours=20)).astimezone(UTC), SessionStatus.STOPPED)
    next_day = _session(engine, protocol_id, (day + timedelta(days=1, hours=7)).astimezone(UTC))
    now = (day + timedelta(days=1, hours=12)).astimezone(UTC)
    items = occurrences(engine, "p-1", day.astimezone(UTC), (day + timedelta(days=2)).astimezone(UTC), now)
    assert [(o.due_at.astimezone(BERLIN).strftime("%d %H"), o.state, o.session_id) for o in items] == [
        ("24 09", DONE, late_morning),  # done later that day still counts
        ("24 18", OVERDUE, None),  # a stopped session is not a done one; the day is over
        ("25 09", DONE, next_day),  # done early (7:00) on the same day
        ("25 18", DUE, None),  # the day is not over yet
    ]


def test_adherence_is_done_over_scheduled_per_iso_week(engine, signer):
    protocol_id = _assigned(
        engine, signer, "FREQ=DAILY;BYHOUR=9;BYMINUTE=0;BYSECOND=0", datetime(2026, 3, 23, tzinfo=BERLIN)
    )
    for day in (23, 24, 30):  # Monday and Tuesday of week 13, Monday of week 14
        _session(engine, protocol_id, datetime(2026, 3, day, 10, tzinfo=BERLIN).astimezone(UTC))
    items = occurrences(
        engine,
        "p-1",
        datetime(2026, 3, 23, tzinfo=UTC),
        datetime(2026, 4, 6, tzinfo=UTC),
        now=datetime(2026, 5, 1, tzinfo=UTC),
    )
    weeks = weekly_adherence(items)
    assert [(w.label, w.scheduled, w.done, w.overdue) for w in weeks] == [("2026-W13", 7, 2, 5), ("2026-W14", 7, 1, 6)]
    assert weeks[0].ratio == 2 / 7


def test_a_week_in_progress_counts_only_the_sessions_due_so_far(engine, signer):
    """Wednesday noon: Monday and Tuesday done, Wednesday's 9:00 still doable today, the rest to come."""
    protocol_id = _assigned(
        engine, signer, "FREQ=DAILY;BYHOUR=9;BYMINUTE=0;BYSECOND=0", datetime(2026, 3, 23, tzinfo=BERLIN)
    )
    for day in (23, 24):
        _session(engine, protocol_id, datetime(2026, 3, day, 10, tzinfo=BERLIN).astimezone(UTC))
    wednesday_noon = datetime(2026, 3, 25, 12, tzinfo=BERLIN).astimezone(UTC)
    start, end = datetime(2026, 3, 23, tzinfo=BERLIN), datetime(2026, 3, 30, tzinfo=BERLIN)
    (week,) = weekly_adherence(occurrences(engine, "p-1", start, end, now=wednesday_noon))
    assert (week.scheduled, week.done, week.overdue, week.ratio) == (7, 2, 0, 1.0)
    progress = patient_progress(engine, "p-1", start, wednesday_noon + timedelta(days=1), now=wednesday_noon)
    assert progress.adherence == 1.0  # the therapist's review: tomorrow's session is not a missed one
    thursday_night = datetime(2026, 3, 27, 0, 30, tzinfo=BERLIN).astimezone(UTC)
    (week,) = weekly_adherence(occurrences(engine, "p-1", start, end, now=thursday_night))
    assert (week.done, week.overdue, week.ratio) == (2, 2, 0.5)  # Wednesday and Thursday have ended undone


def test_the_ics_file_carries_the_rule_and_repeats_itself(engine, signer):
    _assigned(engine, signer)
    data = schedule_ics(engine, "p-1")
    assert data == schedule_ics(engine, "p-1")
    calendar = Calendar.from_ical(data)
    events = list(calendar.walk("VEVENT"))
    assert len(events) == 1 and b"Ann" not in data
    assert b"DTSTART;TZID=Europe/Berlin:20260323T090000" in data  # the first session, not midnight
    rule = rrulestr(events[0]["rrule"].to_ical().decode(), dtstart=events[0].decoded("dtstart"))
    assert rule[0].astimezone(BERLIN).hour == 9 and rule[1].astimezone(BERLIN).hour == 18
    assert any(c.name == "VTIMEZONE" for c in calendar.walk())


def _calendar_sessions(data: bytes, until: datetime) -> list[datetime]:
    """The events a calendar that follows RFC 5545 shows: DTSTART is always the first instance."""
    times = []
    for event in Calendar.from_ical(data).walk("VEVENT"):
        dtstart = event.decoded("dtstart")
        rule = rrulestr(event["rrule"].to_ical().decode(), dtstart=dtstart)
        times += [dtstart, *(t for t in rule.between(dtstart, until, inc=True) if t != dtstart)]
    return sorted(t.astimezone(UTC) for t in times)


def test_a_calendar_shows_exactly_the_scheduled_sessions(engine, signer):
    """Midnight starts, an end, a rule with an end of its own, one with none before its end, summer time."""
    protocol_id = _assigned(engine, signer)  # from midnight 23 March: 9:00 and 18:00, no end
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=DAILY;BYHOUR=8,12,17;BYMINUTE=30;BYSECOND=0",
        datetime(2026, 3, 26, 10, tzinfo=BERLIN),
        datetime(2026, 3, 31, 23, 59, 59, tzinfo=BERLIN),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=WEEKLY;BYDAY=MO,TH;BYHOUR=7;UNTIL=20260415T000000Z",
        datetime(2026, 3, 24, 12, tzinfo=BERLIN),
        datetime(2026, 4, 20, tzinfo=BERLIN),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    withdrawn = assign_protocol(
        engine,
        "p-1",
        protocol_id,
        "FREQ=WEEKLY;BYDAY=SA;BYHOUR=10",
        datetime(2026, 3, 23, tzinfo=BERLIN),
        timezone_name="Europe/Berlin",
        signer=signer,
    )
    before = datetime(2026, 3, 20, tzinfo=UTC)  # ended Monday to Wednesday, before its first session: none
    end_assignment(engine, withdrawn.id, date(2026, 3, 25), signer=signer, now=before)
    start, until = datetime(2026, 3, 1, tzinfo=UTC), datetime(2026, 5, 1, tzinfo=UTC)
    expected = sorted(o.due_at for o in occurrences(engine, "p-1", start, until, now=start))
    assert expected[0] == datetime(2026, 3, 23, 9, tzinfo=BERLIN)
    assert _calendar_sessions(schedule_ics(engine, "p-1"), until) == expected


def test_the_calendars_time_zone_runs_from_the_first_session_to_the_last_day_a_schedule_may_have(engine, signer):
    """A calendar reads a session's offset from the file's VTIMEZONE: right in 1900 (no summer
    time yet) and in the summer of 2199 (the last year a command takes), not only to 2037."""
    _assigned(engine, signer, "FREQ=DAILY;BYHOUR=9;BYMINUTE=0;BYSECOND=0", datetime(1900, 1, 1, tzinfo=BERLIN))
    (vtimezone,) = Calendar.from_ical(schedule_ics(engine, "p-1")).walk("VTIMEZONE")
    zone = vtimezone.to_tz(lookup_tzid=False)  # the file's own offsets, not the reader's zoneinfo
    for day, offset in [
        (datetime(1900, 1, 1, 9), 1),
        (datetime(2026, 7, 1, 9), 2),
        (datetime(2150, 1, 1, 9), 1),
        (datetime(2199, 7, 1, 9), 2),
        (datetime(2199, 12, 31, 9), 1),
    ]:
        assert day.replace(tzinfo=zone).utcoffset() == timedelta(hours=offset), day
