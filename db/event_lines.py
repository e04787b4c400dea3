"""Safety events as a clinician reads them: each check and action in words, late ticks one line a session.

A computer busy with something else makes the control loop's ticks late, and the supervisor
warns for each (`deadline_overrun`, action warn): hundreds in one session, which listed one by
one bury the stops that matter. For a person they are one line per session, with the count and
the worst lateness. The CSV and JSON exports keep every row: they are data, not this. Used by
the PDF report and the therapist's review.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

LATE_TICK = "deadline_overrun"

#: What each of the supervisor's checks (docs/safety.md) found, for a clinician.
CHECKS = {
    "target_outside_limits": "target outside the protocol's limits",
    "hard_limit": "joint at its safe limit",
    "overshoot": "finger went past the pose",
    "joint_speed": "joint moved too fast",
    "missing_sensor": "sensor gave no reading",
    "implausible_sensor": "implausible sensor reading",
    "frozen_sensor": "sensor reading froze",
    "stale_sensor": "no new sensor reading",
    "reverse_on_load": "finger pushed back (high pressure)",
    "pressure_high": "pressure above the safe level",
    "model_residual": "sensors and pump disagreed",
    "blocked_actuator": "pump blocked",
    LATE_TICK: "control tick late (computer busy)",
    "link_lost": "link to the device lost",
    "release_timeout": "release did not finish in time",
    "user_stop": "patient pressed STOP",
    "app_closed": "patient app closed during the session",
    "terminal_lost": "patient app's window closed",
    "session_time_limit": "session time limit reached",
    "start_refused": "session refused at its start",
}

#: What the exoskeleton did, for a clinician.
ACTIONS = {
    "warn": "warning only",
    "hold": "motors held",
    "release": "released the finger",
    "disable": "switched off",
}


def check_words(reason: str) -> str:
    return CHECKS.get(reason, reason.replace("_", " "))


def action_words(action: str) -> str:
    return ACTIONS.get(action, action)


def plural(count: int, one: str, many: str | None = None) -> str:
    """'1 session', '2 sessions': the count with its noun agreeing."""
    return f"{count} {one if count == 1 else (many or one + 's')}"


@dataclass(frozen=True)
class EventLine:
    """One line of a session's events: one event, or all its late-tick warnings together."""

    session_id: int
    t_s: float  # the (first) event's time in the session
    reason: str
    action: str
    text: str  # what happened, in a sentence
    count: int = 1

    @property
    def stopped(self) -> bool:
        """The exoskeleton held, released or switched off: more than a warning."""
        return self.action != "warn"


def event_lines(events: Iterable[Mapping[str, Any]]) -> list[EventLine]:
    """Events (the export's rows: session_id, t_s, reason, action, message, values) as lines, session
    by session in the order given and in time order within one, a session's late-tick warnings
    folded into one line at the first of them."""
    lines: list[EventLine] = []
    late: dict[int, list[Mapping[str, Any]]] = {}
    order: dict[int, int] = {}  # the sessions in the order given
    for e in events:
        order.setdefault(e["session_id"], len(order))
        if e["reason"] == LATE_TICK and e["action"] == "warn":
            late.setdefault(e["session_id"], []).append(e)
        else:
            lines.append(EventLine(e["session_id"], e["t_s"], e["reason"], e["action"], e["message"]))
    for session_id, ticks in late.items():
        worst = max((t["values"] or {}).get("late_ms") or 0.0 for t in ticks)
        text = f"{plural(len(ticks), 'control tick')} ran late, the worst by {worst:.1f} ms: the computer was busy"
        lines.append(EventLine(session_id, min(t["t_s"] for t in ticks), LATE_TICK, "warn", text, len(ticks)))
    return sorted(lines, key=lambda line: (order[line.session_id], line.t_s))
