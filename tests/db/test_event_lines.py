"""Safety events as a clinician reads them: every check in words, a busy computer's late ticks one line a session."""

import re
from pathlib import Path

import pytest

from app.tui.live_session import APP_CLOSED, TERMINAL_LOST
from db.event_lines import CHECKS, LATE_TICK, check_words, event_lines, plural

ROOT = Path(__file__).resolve().parents[2]


def _event(session_id, t_s, reason, action="warn", message="x", **values):
    return {
        "session_id": session_id,
        "t_s": t_s,
        "reason": reason,
        "action": action,
        "message": message,
        "values": values,
    }


def _late_ticks(session_id: int, count: int, worst_ms: float) -> list[dict]:
    return [
        _event(session_id, 1.0 + k, LATE_TICK, message="A control tick ran late.", late_ms=worst_ms - k % 7)
        for k in range(count)
    ]


def _recorded_reasons() -> set[str]:
    """Every reason the supervisor, the executor and the apps record (the string literals they pass)."""
    source = "\n".join(p.read_text() for folder in ("exo_driver", "app") for p in (ROOT / folder).rglob("*.py"))
    found = set(re.findall(r'(?:_trip|_record|escalate|request_stop)\(\s*[a-z_.]+,\s*"([a-z_]+)"', source))
    return found | {"user_stop", APP_CLOSED, TERMINAL_LOST}


def test_every_check_the_supervisor_records_has_words_for_a_clinician():
    reasons = _recorded_reasons()
    assert {"deadline_overrun", "hard_limit", "link_lost", "blocked_actuator"} <= reasons  # the scan finds them
    assert reasons <= set(CHECKS), reasons - set(CHECKS)
    assert all("_" not in words for words in CHECKS.values())
    assert check_words("some_new_check") == "some new check"


def test_a_sessions_322_late_ticks_are_one_line_with_the_count_and_the_worst():
    events = [_event(7, 0.2, "missing_sensor", message="The PIP sensor gave no reading.")]
    events += _late_ticks(7, 322, 20.5) + _late_ticks(8, 1, 6.0)
    events.append(_event(7, 400.0, "user_stop", "hold", "The patient stopped the session."))
    lines = event_lines(events)
    assert [(line.session_id, line.reason, line.count) for line in lines] == [
        (7, "missing_sensor", 1),
        (7, LATE_TICK, 322),
        (7, "user_stop", 1),
        (8, LATE_TICK, 1),
    ]
    assert lines[1].text == "322 control ticks ran late, the worst by 20.5 ms: the computer was busy"
    assert lines[1].t_s == pytest.approx(1.0, abs=1e-9) and not lines[1].stopped and lines[2].stopped
    assert lines[3].text.startswith("1 control tick ran late,")


def test_a_late_tick_that_held_the_motors_is_a_line_of_its_own():
    held = _event(3, 9.0, LATE_TICK, "hold", "The control loop fell behind; the motors were stopped.", late_ms=80.0)
    lines = event_lines([*_late_ticks(3, 4, 9.0), held])
    assert [(line.action, line.count) for line in lines] == [("warn", 4), ("hold", 1)]


def test_plurals_agree_with_their_counts():
    assert [plural(n, "session") for n in (0, 1, 2)] == ["0 sessions", "1 session", "2 sessions"]
    assert plural(1, "safety stop") == "1 safety stop" and plural(3, "report") == "3 reports"
