"""The protocol editor's fields, and validation messages said in its own words.

`protocols.validate_protocol` names fields by their paths in the file ("steps[0].hold_s",
"range_limits.mcp.min_deg"); the therapist sees labels and steps numbered from 1 ("Step 1,
hold"), so a message here is the same rule in the words of the form it is shown beside.
"""

from __future__ import annotations

import re

from protocols.records import JOINTS

#: (input id, protocol field, whole number?, label) of the editor's number fields.
FIELDS = [
    ("f-repetitions", "repetitions", True, "Repetitions"),
    ("f-warmup", "warmup_cycles", True, "Warm-up cycles"),
    ("f-rest", "rest_s", False, "Rest between repetitions, s"),
    ("f-overshoot", "overshoot_tolerance_deg", False, "Overshoot tolerance, °"),
    ("f-speed", "max_joint_speed_deg_s", False, "Joint speed cap, °/s"),
    ("f-max-session", "max_session_s", False, "Longest session, s"),
]
FIELD_LABELS = {
    "name": "Name",
    "description": "Description",
    "steps": "Poses",
    **{field: label.split(",")[0] for _, field, _, label in FIELDS},
}
STEP_LABELS = {
    "pose": "pose",
    "hold_s": "hold",
    "transition_s": "transition",
    "max_speed_deg_s": "peak speed",
    "targets": "targets",
}
_JOINT = "|".join(JOINTS)


def message_in_words(where: str, problem: str) -> str:
    """ "Step 1, hold: 200 is out of range; allowed: a number from 0 to 120 s"."""
    said = problem_in_words(problem)
    return f"{where_in_words(where)}: {said}" if where else said


def where_in_words(where: str) -> str:
    """A field path as the form labels it: "steps[0].targets.pip_deg" -> "Step 1, PIP target"."""
    step = re.fullmatch(r"steps\[(\d+)\](?:\.(.+))?", where)
    if step:
        number, rest = int(step[1]) + 1, step[2]
        return f"Step {number}" + (f", {_step_field(rest)}" if rest else "")
    limit = re.fullmatch(rf"range_limits(?:\.({_JOINT}))?(?:\.(min|max)_deg)?", where)
    if limit:
        joint, end = limit[1], limit[2]
        if joint is None:
            return "Range limits"
        return f"{joint.upper()} {end}" if end else f"{joint.upper()} range limits"
    return FIELD_LABELS.get(where, where)


def problem_in_words(problem: str) -> str:
    """The paths, field names and units inside a message, in the form's words."""
    text = re.sub(r"steps\[(\d+)\]\.([\w.]+)", lambda m: f"step {int(m[1]) + 1}'s {_step_field(m[2])}", problem)
    text = re.sub(rf"range_limits\.({_JOINT})\.(min|max)_deg", lambda m: f"the {m[1].upper()} {m[2]}", text)
    text = re.sub(rf"range_limits\.({_JOINT})", lambda m: f"the {m[1].upper()} range limits", text)
    text = re.sub(r"\b(min|max)_deg\b", r"\1", text)
    text = re.sub(rf"\b({_JOINT})_deg = (-?[\d.]+)", lambda m: f"{m[1].upper()} {m[2]} deg", text)
    for field, label in FIELD_LABELS.items():
        text = re.sub(rf"\b{field}\b", label, text) if "_" in field else text
    text = re.sub(r"\b(transition_s|max_speed_deg_s)\b", lambda m: STEP_LABELS[m[1]], text)
    text = re.sub(rf"\b({_JOINT})\b", lambda m: m[1].upper(), text)
    text = text.replace(" deg", "°").replace("<=", "≤").replace(">=", "≥").replace("got text ''", "empty")
    return re.sub(r"has (\d+) items", r"has \1 steps", text)


def _step_field(path: str) -> str:
    target = re.fullmatch(rf"targets\.({_JOINT})_deg", path)
    return f"{target[1].upper()} target" if target else STEP_LABELS.get(path, path)
