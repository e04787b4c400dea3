"""A drawing of the hand for each tendon-glide pose (side view, palm on the left, fingertip ○).

Seven lines each, the same width, so the session screen does not jump between poses.
"""

from __future__ import annotations

POSE_TITLES = {
    "straight-hand": "Straight hand",
    "hook-fist": "Hook fist",
    "tabletop": "Tabletop",
    "straight-fist": "Straight fist",
    "full-fist": "Full fist",
}

POSE_HINTS = {
    "straight-hand": "All joints straight.",
    "hook-fist": "Knuckles straight, top two joints bent.",
    "tabletop": "Knuckles bent, finger straight.",
    "straight-fist": "Knuckles and middle joint bent, fingertip straight.",
    "full-fist": "Every joint bent: a fist.",
}

_ART = {
    "straight-hand": [
        "                          ",
        " ╭─────────╮              ",
        " │         ╞════════════○ ",
        " │  palm   │              ",
        " ╰─────────╯              ",
        "                          ",
        "                          ",
    ],
    "hook-fist": [
        "                          ",
        " ╭─────────╮              ",
        " │         ╞══════╗       ",
        " │  palm   │      ║       ",
        " ╰─────────╯   ○══╝       ",
        "                          ",
        "                          ",
    ],
    "tabletop": [
        "                          ",
        " ╭─────────╮              ",
        " │         │              ",
        " │  palm   │              ",
        " ╰───────╥─╯              ",
        "         ║                ",
        "         ○                ",
    ],
    "straight-fist": [
        "                          ",
        " ╭─────────╮              ",
        " │         │              ",
        " │  palm   │              ",
        " ╰───────╥─╯              ",
        "  ○══════╝                ",
        "                          ",
    ],
    "full-fist": [
        "                          ",
        " ╭─────────╮              ",
        " │         │              ",
        " │  palm ○ │              ",
        " ╰─────║─╥─╯              ",
        "       ╚═╝                ",
        "                          ",
    ],
}

REST_ART = _ART["straight-hand"]


def pose_title(pose: str | None) -> str:
    return POSE_TITLES.get(pose or "", "Rest")


def pose_art(pose: str | None) -> str:
    """The drawing of `pose` (a rest shows the straight hand)."""
    return "\n".join(_ART.get(pose or "", REST_ART))
