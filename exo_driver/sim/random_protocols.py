"""Seeded random valid protocols, for the fault campaign's held-out check of the overshoot rule.

Every one passes the same validation a therapist's file does (on the finger's path, inside the
standard limits), and stays short: a campaign runs hundreds.
"""

from __future__ import annotations

import numpy as np

from protocols import POSES, Protocol, load_builtin_protocol, validate_protocol
from protocols.finger_path import along_path, off_path
from protocols.poses import POSE_DEFAULTS_DEG


def random_protocol(seed: int) -> Protocol:
    """A valid protocol of 2 to 5 steps drawn from `seed`: random poses, each a random share of
    the way along the finger's path to its default (or the default itself), random tolerance,
    speed, holds, repetitions and warm-up, inside the standard protocol's range limits."""
    rng = np.random.default_rng(seed)
    standard = load_builtin_protocol("tendon-glide-standard")
    tolerance = round(float(rng.uniform(2.0, 10.0)), 1)
    steps = []
    for _ in range(int(rng.integers(2, 6))):
        pose = str(rng.choice(POSES))
        mcp, pip, dip = POSE_DEFAULTS_DEG[pose]
        if off_path((mcp, pip, dip), tolerance):
            pip = 95.0  # the hook fist's default PIP sits off the path; the standard protocol's does not
        target = along_path((mcp, pip, dip), float(rng.choice([1.0, rng.uniform(0.2, 1.0)])))
        step: dict = {"pose": pose, "hold_s": round(float(rng.uniform(0.0, 4.0)), 1)}
        step["targets"] = {f"{j}_deg": round(v, 1) for j, v in zip(("mcp", "pip", "dip"), target, strict=True)}
        steps.append(step)
    repetitions = int(rng.integers(1, 3))
    data = {
        "name": f"random-{seed}",
        "version": 1,
        "repetitions": repetitions,
        "rest_s": round(float(rng.uniform(0.0, 3.0)), 1),
        "warmup_cycles": int(rng.integers(0, repetitions + 1)),
        "overshoot_tolerance_deg": tolerance,
        "max_session_s": 3600,
        "max_joint_speed_deg_s": round(float(rng.uniform(10.0, 40.0)), 1),
        "range_limits": standard.range_limits.model_dump(mode="json"),
        "steps": steps,
    }
    return validate_protocol(data, f"random protocol {seed}")
