"""What a patient should do after each kind of safety trip, in plain words.

The supervisor's `SafetyEvent.message` says what happened for the therapist; this says it again
for the patient, and what to do next. Written for a person with a weak hand at home, not for an
engineer: no part of the device by name, joints in everyday words, no numbers, one action each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from protocols.records import SafetyAction, SafetyEvent

THERAPIST = "your therapist"
#: Warnings about the computer, not the hand: the therapist sees them in the record; the patient can do nothing.
UNTOLD_WARNINGS = frozenset({"deadline_overrun"})


@dataclass(frozen=True)
class Guidance:
    title: str
    next_step: str
    can_continue: bool  # False: the device is off for this session; only ending is offered


_SENSOR = (
    "Check that the device is on your hand properly and sits snugly. If it happens again, "
    "end the session and call " + THERAPIST + "."
)
_MOVED_TOO_FAR = (
    "Relax your hand. The device has let go. You can continue when you are ready; "
    "if it keeps happening, end the session and tell " + THERAPIST + "."
)
_STOPPED_FOR_GOOD = (
    "The device has stopped for this session. Take it off your hand gently and call "
    + THERAPIST
    + " before using it again."
)
_CLOSED = "The motors were stopped and the device let go. Start a new session when you are ready."

#: Per reason: the title, what happened (a sentence for the patient, "{joint}" the joints the trip
#: names, else "finger"), and what to do next. The supervisor's own message is for the therapist:
#: it names parts and checks ("a sensor or a leak") that mean nothing to a person at home.
_BY_REASON: dict[str, tuple[str, str, str]] = {
    "user_stop": ("You pressed STOP", "You pressed STOP.", "Continue when you are ready, or end the session."),
    "reverse_on_load": (
        "Your finger pushed back",
        "Your finger pushed back hard, so the device let go.",
        "That is all right. Relax your hand; the device has let go. You can continue when ready.",
    ),
    "overshoot": ("Your finger went further than planned", "Your {joint} bent further than planned.", _MOVED_TOO_FAR),
    "hard_limit": (
        "Your finger reached its safe limit",
        "Your {joint} reached the limit your therapist set.",
        _MOVED_TOO_FAR,
    ),
    "joint_speed": ("Your finger moved too fast", "Your {joint} moved faster than is safe.", _MOVED_TOO_FAR),
    "target_outside_limits": (
        "The exercise asked for too much",
        "The exercise would bend your finger past the limits your therapist set.",
        _MOVED_TOO_FAR,
    ),
    "missing_sensor": ("The device lost touch with your finger", "The device could not feel your {joint}.", _SENSOR),
    "stale_sensor": (
        "The device lost touch with your finger",
        "The device stopped telling the computer where your finger is.",
        _SENSOR,
    ),
    "frozen_sensor": (
        "The device stopped feeling your finger",
        "The device stopped feeling your {joint} move.",
        _SENSOR,
    ),
    "implausible_sensor": (
        "The device gave a strange reading",
        "The device said something about your {joint} that cannot be right.",
        _SENSOR,
    ),
    "model_residual": (
        "The device was not sure where your finger is",
        "The device could not tell for sure how far your finger is bent.",
        _SENSOR,
    ),
    "blocked_actuator": ("The device is stuck", "The device is pushing but not moving.", _STOPPED_FOR_GOOD),
    "link_lost": (
        "The connection to the device was lost",
        "The computer lost its connection to the device.",
        _STOPPED_FOR_GOOD,
    ),
    "release_timeout": (
        "The device could not let go in time",
        "The device could not let go in time, so the motors are off.",
        _STOPPED_FOR_GOOD,
    ),
    "deadline_overrun": (
        "The computer fell behind",
        "The computer fell behind, so the motors were stopped to be safe.",
        "You can continue when ready; if it happens again, close other programs or call " + THERAPIST + ".",
    ),
    "session_time_limit": (
        "The session ran too long",
        "The session ran far longer than planned.",
        "It was ended to be safe. Start a new session later.",
    ),
    "app_closed": ("The app closed during the session", "The app closed during the session.", _CLOSED),
    "terminal_lost": (
        "The app's window was closed during the session",
        "The app's window was closed during the session.",
        _CLOSED,
    ),
    "start_refused": (
        "The session could not start",
        "The session could not start.",
        "Check that the device is on your hand and your hand is relaxed "
        "and straight, then try again. If it still will not start, call " + THERAPIST + ".",
    ),
}
_UNKNOWN = (
    "The device paused",
    "The device stopped to be safe.",
    "Relax your hand. If this happens again, call " + THERAPIST + ".",
)

_JOINT_WORDS = {"mcp": "knuckle", "pip": "middle joint", "dip": "fingertip"}


def one_per_trip(events: Sequence[SafetyEvent]) -> list[list[SafetyEvent]]:
    """The stops among `events` (warnings left out), one group per trip: the supervisor records a
    trip that two joints tripped at one tick as two events, and a person saw one stop."""
    trips: list[list[SafetyEvent]] = []
    for event in events:
        if event.action is SafetyAction.WARN:
            continue
        if trips and trips[-1][0].t_s == event.t_s:
            trips[-1].append(event)
        else:
            trips.append([event])
    return trips


_SEVERITY = (SafetyAction.WARN, SafetyAction.HOLD, SafetyAction.RELEASE, SafetyAction.DISABLE)


def lead(trip: Sequence[SafetyEvent]) -> SafetyEvent:
    """The event a trip is told by: its most severe (the first of those)."""
    return max(trip, key=lambda e: _SEVERITY.index(e.action))


def what_happened(trip: Sequence[SafetyEvent]) -> str:
    """One sentence for the patient on a trip (its events at one tick), naming its joints in everyday words."""
    first = lead(trip)
    said = _BY_REASON.get(first.reason, _UNKNOWN)[1]
    joints = [_JOINT_WORDS[e.joint] for e in trip if e.reason == first.reason and e.joint in _JOINT_WORDS]
    joints = list(dict.fromkeys(joints))
    return said.format(joint=" and ".join(joints) if joints else "finger")


def guidance_for(event: SafetyEvent) -> Guidance:
    """The title and next step for the trip that `event` records."""
    title, _, next_step = _BY_REASON.get(event.reason, _UNKNOWN)
    can_continue = event.action is not SafetyAction.DISABLE and next_step is not _STOPPED_FOR_GOOD
    return Guidance(title, next_step, can_continue)
