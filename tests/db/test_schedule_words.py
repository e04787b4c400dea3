"""Schedules in words, as a therapist and a patient read them: how often, at what local times, from
and until which day, in which zone; and the next sessions due."""

from datetime import UTC, datetime
from zoneinfo import ZoneInfo

import pytest

from db.schedule_rules import next_sessions, schedule_in_words, sessions_in_words

BERLIN = ZoneInfo("Europe/Berlin")
THURSDAY = datetime(2026, 1, 8, tzinfo=BERLIN)


@pytest.mark.parametrize(
    "rule, words",
    [
        ("FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0;BYSECOND=0", "3 times a day at 9:00, 14:00 and 19:00"),
        ("FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0", "twice a day at 9:00 and 18:00"),
        ("RRULE:FREQ=DAILY;BYHOUR=10;BYMINUTE=0", "once a day at 10:00"),
        ("FREQ=DAILY;BYHOUR=8,12,17;BYMINUTE=30", "3 times a day at 8:30, 12:30 and 17:30"),
        (
            "FREQ=WEEKLY;BYDAY=MO,TU,WE,TH,FR;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0",
            "on weekdays, twice a day at 9:00 and 18:00",
        ),
        ("FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0", "every other day at 10:00"),
        ("FREQ=DAILY;INTERVAL=3;BYHOUR=10;BYMINUTE=0", "every 3 days at 10:00"),
        ("FREQ=WEEKLY;BYDAY=MO,TH;BYHOUR=7", "on Mon and Thu at 7:00"),
        ("FREQ=WEEKLY;BYDAY=SA,SU;BYHOUR=11;BYMINUTE=15", "on Sat and Sun at 11:15"),
        ("FREQ=WEEKLY;BYDAY=MO,TU,WE,TH,FR,SA,SU;BYHOUR=10", "once a day at 10:00"),
        ("FREQ=WEEKLY;INTERVAL=2;BYHOUR=16;BYMINUTE=0", "every other week on Thu at 16:00"),
        ("FREQ=DAILY", "once a day at 0:00"),
    ],
)
def test_a_rule_is_said_in_words_with_its_first_day_and_zone(rule, words):
    assert schedule_in_words(rule, THURSDAY, None, "Europe/Berlin") == f"{words}, from Thu 8 Jan 2026, Europe/Berlin"


def test_the_last_day_is_the_day_of_the_last_session_in_the_zone():
    last_second = datetime(2026, 1, 30, 23, 59, 59, tzinfo=BERLIN)
    assert (
        schedule_in_words("FREQ=DAILY;BYHOUR=10", THURSDAY, last_second, "Europe/Berlin")
        == "once a day at 10:00, from Thu 8 Jan 2026 to Fri 30 Jan 2026, Europe/Berlin"
    )
    ended_at_midnight = datetime(2026, 1, 31, tzinfo=BERLIN).astimezone(UTC)
    assert "to Fri 30 Jan 2026" in schedule_in_words(
        "FREQ=DAILY;BYHOUR=10", THURSDAY, ended_at_midnight, "Europe/Berlin"
    )
    assert "to Fri 30 Jan 2026, Europe" in schedule_in_words(
        "FREQ=DAILY;BYHOUR=10;UNTIL=20260130T230000Z", THURSDAY, None, "Europe/Berlin"
    )
    assert (
        schedule_in_words("FREQ=DAILY;BYHOUR=10;COUNT=20", THURSDAY, None, "Europe/Berlin")
        == "once a day at 10:00, from Thu 8 Jan 2026 to Tue 27 Jan 2026, 20 sessions in all, Europe/Berlin"
    )
    assert (
        schedule_in_words("FREQ=DAILY;BYHOUR=10;COUNT=1", THURSDAY, None, "Europe/Berlin")
        == "once a day at 10:00, from Thu 8 Jan 2026 to Thu 8 Jan 2026, 1 session in all, Europe/Berlin"
    )


def test_a_prescription_withdrawn_before_its_first_session_says_so():
    assert (
        schedule_in_words("FREQ=DAILY;BYHOUR=10", THURSDAY, THURSDAY, "Europe/Berlin")
        == "once a day at 10:00, withdrawn before its first session, Europe/Berlin"
    )


def test_a_rule_with_no_plain_words_is_shown_as_written():
    rule = "FREQ=MONTHLY;BYMONTHDAY=1;BYHOUR=9"
    assert (
        schedule_in_words(rule, THURSDAY, None, "Europe/Berlin")
        == f"on the rule {rule}, from Thu 8 Jan 2026, Europe/Berlin"
    )


def test_the_next_sessions_are_local_times_after_now_and_before_the_end():
    rule = "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0;BYSECOND=0"
    now = datetime(2026, 1, 8, 13, 30, tzinfo=UTC)  # 14:30 in Berlin
    upcoming = next_sessions(rule, THURSDAY, None, "Europe/Berlin", now)
    assert [t.strftime("%d %H:%M") for t in upcoming] == ["08 19:00", "09 09:00", "09 14:00"]
    assert sessions_in_words(upcoming) == "Thu 8 Jan at 19:00; Fri 9 Jan at 9:00 and 14:00"
    ends = datetime(2026, 1, 9, 12, tzinfo=BERLIN)
    assert (
        sessions_in_words(next_sessions(rule, THURSDAY, ends, "Europe/Berlin", now))
        == "Thu 8 Jan at 19:00; Fri 9 Jan at 9:00"
    )
    assert sessions_in_words(next_sessions(rule, THURSDAY, ends, "Europe/Berlin", ends)) == "none: it has ended"
