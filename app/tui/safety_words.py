"""A safety stop in the therapist's words: the supervisor's check names (docs/safety.md) and its
actions, said as a clinician scans a list for them, "pressure too high (released)".

The record keeps the codes (exports and the CLI show them); the screens a therapist reads say
them in words. No textual here. The patient's words, with what to do next, are guidance.py's.
"""

from __future__ import annotations

CHECKS = {
    "hard_limit": "joint at its range limit",
    "overshoot": "went past the pose",
    "joint_speed": "joint moved too fast",
    "target_outside_limits": "target outside the range limits",
    "missing_sensor": "sensor reading missing",
    "stale_sensor": "sensor readings stopped",
    "frozen_sensor": "sensor reading frozen",
    "implausible_sensor": "implausible sensor reading",
    "model_residual": "sensors and pump disagree",
    "reverse_on_load": "pressure too high",
    "pressure_high": "pressure too high",
    "blocked_actuator": "pump blocked",
    "deadline_overrun": "computer fell behind",
    "link_lost": "link to the device lost",
    "release_timeout": "release took too long",
    "session_time_limit": "session ran too long",
    "user_stop": "patient pressed STOP",
    "app_closed": "app closed during the session",
    "terminal_lost": "app's window closed during the session",
    "start_refused": "start refused",
    "tripped": "session ended by a trip",
}
ACTIONS = {"warn": "warned", "hold": "held", "release": "released", "disable": "device off"}


def check_in_words(reason: str) -> str:
    """The check's words; one this list does not know, its code with spaces (never hidden)."""
    return CHECKS.get(reason, reason.replace("_", " "))


def stop_in_words(reason: str, action: str) -> str:
    """ "pressure too high (released)"; a trip with no event of its own has no action to say."""
    said = ACTIONS.get(action)
    return check_in_words(reason) if said is None else f"{check_in_words(reason)} ({said})"
