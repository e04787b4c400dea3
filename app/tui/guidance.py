"""What a patient should do after each kind of safety trip, in plain words.

The supervisor's `SafetyEvent.message` says what happened (one sentence); this says what to do
next. Written for a person with a weak hand at home, not for an engineer: no joint names
beyond "finger", no numbers, one action each.
"""

from __future__ import annotations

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
    "The glove could not feel your finger properly. Check that the glove is on properly "
    "and sits snugly. If it happens again, end the session and call " + THERAPIST + "."
)
_MOVED_TOO_FAR = (
    "Relax your hand. The device has let go. You can continue when you are ready; "
    "if it keeps happening, end the session and tell " + THERAPIST + "."
)
_STOPPED_FOR_GOOD = (
    "The device has stopped for this session. Take the glove off gently and call "
    + THERAPIST
    + " before using it again."
)

_BY_REASON: dict[str, tuple[str, str]] = {
    "user_stop": ("You pressed STOP", "Continue when you are ready, or end the session."),
    "reverse_on_load": (
        "Your finger pushed back",
        "That is all right. Relax your hand; the device has let go. You can continue when ready.",
    ),
    "overshoot": ("Your finger went further than planned", _MOVED_TOO_FAR),
    "hard_limit": ("Your finger reached its safe limit", _MOVED_TOO_FAR),
    "joint_speed": ("Your finger moved too fast", _MOVED_TOO_FAR),
    "target_outside_limits": ("The exercise asked for too much", _MOVED_TOO_FAR),
    "missing_sensor": ("The glove lost touch with your finger", _SENSOR),
    "stale_sensor": ("The glove lost touch with your finger", _SENSOR),
    "frozen_sensor": ("A glove sensor stopped changing", _SENSOR),
    "implausible_sensor": ("A glove sensor gave a strange reading", _SENSOR),
    "model_residual": ("The glove and the pump disagree", _SENSOR),
    "blocked_actuator": ("The pump is blocked", _STOPPED_FOR_GOOD),
    "link_lost": ("The connection to the device was lost", _STOPPED_FOR_GOOD),
    "release_timeout": ("The device could not let go in time", _STOPPED_FOR_GOOD),
    "deadline_overrun": (
        "The computer fell behind",
        "The motors were stopped to be safe. You can continue "
        "when ready; if it happens again, close other programs or call " + THERAPIST + ".",
    ),
    "session_time_limit": ("The session ran too long", "It was ended to be safe. Start a new session later."),
    "app_closed": (
        "The app closed during the session",
        "The motors were stopped and the device let go. Start a new session when you are ready.",
    ),
    "terminal_lost": (
        "The app's window was closed during the session",
        "The motors were stopped and the device let go. Start a new session when you are ready.",
    ),
    "start_refused": (
        "The session could not start",
        "Check that the glove is on and your hand is relaxed "
        "and straight, then try again. If it still will not start, call " + THERAPIST + ".",
    ),
}


_PLAIN_JOINTS = {"MCP": "knuckle", "PIP": "middle-joint", "DIP": "fingertip"}


def plain_words(message: str) -> str:
    """A supervisor message with the joints' clinical abbreviations in everyday words."""
    for abbreviation, words in _PLAIN_JOINTS.items():
        message = message.replace(abbreviation, words)
    return message


def guidance_for(event: SafetyEvent) -> Guidance:
    """The title and next step for the trip that `event` records."""
    title, next_step = _BY_REASON.get(
        event.reason, ("The device paused", "Relax your hand. If this happens again, call " + THERAPIST + ".")
    )
    can_continue = event.action is not SafetyAction.DISABLE and next_step is not _STOPPED_FOR_GOOD
    return Guidance(title, next_step, can_continue)
