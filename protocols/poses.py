"""The five tendon-glide poses and the joint bounds no protocol may pass.

Angles in degrees, flexion positive, 0 = straight, in the order of `records.JOINTS`
(mcp, pip, dip). The numbers and their sources are explained in docs/protocols.md.
"""

from __future__ import annotations

from typing import Literal, get_args

from protocols.records import Triple

PoseName = Literal["straight-hand", "hook-fist", "tabletop", "straight-fist", "full-fist"]
POSES: tuple[str, ...] = get_args(PoseName)

#: Where every session starts, rests between repetitions and ends.
STRAIGHT_HAND: PoseName = "straight-hand"
STRAIGHT_HAND_DEG: Triple = (0.0, 0.0, 0.0)

#: Default (mcp, pip, dip) target of each pose; a step's `targets` overrides it per joint.
POSE_DEFAULTS_DEG: dict[str, Triple] = {
    "straight-hand": STRAIGHT_HAND_DEG,
    "hook-fist": (0.0, 90.0, 65.0),
    "tabletop": (85.0, 0.0, 0.0),
    "straight-fist": (85.0, 90.0, 5.0),
    "full-fist": (85.0, 95.0, 70.0),
}

#: The outer envelope of normal active motion (AAOS / ASSH reference values), with little
#: hyperextension allowed: a device must not lever a joint backwards. Range limits and
#: targets must lie inside it.
PHYSIOLOGICAL_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "mcp": (-20.0, 90.0),
    "pip": (0.0, 110.0),
    "dip": (-10.0, 90.0),
}
