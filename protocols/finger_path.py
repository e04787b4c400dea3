"""The nominal finger's path: where one distal tendon puts the PIP and the DIP.

The device has two tendons: one over the MCP, one over the PIP and DIP together. The distal
tendon sets only their combined excursion, r_PIP·θ_PIP + r_DIP·θ_DIP; how it splits between
the two is the finger's. A typical finger bends its middle joint (PIP) almost to its end range
before the end joint (DIP) moves, so a target off that path is not what the finger will hold:
PIP 80° with DIP 65° is held as PIP ≈ 94°, DIP ≈ 39°. Protocols are validated against this
path, their warm-up widens along it, and the apps show it beside every target
(docs/models.md, "The finger's path").

Here rather than in exo_driver because a protocol's validity and its plan depend on it, and
protocols imports no other project package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocols.records import Triple

#: The device's tendon moment arms at the MCP, PIP and DIP (m): the routing of its two tendons.
MOMENT_ARMS_M: Triple = (0.008, 0.0055, 0.003)
#: How far the DIP's excursion counts as the PIP's: a degree of DIP moves the tendon this
#: many degrees of PIP.
DIP_AS_PIP = MOMENT_ARMS_M[2] / MOMENT_ARMS_M[1]

#: The typical finger's path as (distal excursion in PIP-equivalent degrees, PIP angle) knots,
#: linear between them: the PIP takes the excursion up to its 92° end range, then the DIP takes
#: most of it until the DIP nears its own end range, then the PIP again. Read from the typical
#: simulated finger's equilibrium (tests/protocols/test_finger_path.py holds the two within
#: 0.5° of PIP and 1° of DIP).
_PATH_EXCURSION_DEG = (0.0, 88.0, 92.0, 96.0, 100.0, 106.0, 114.0, 124.0, 134.0, 140.0, 146.0, 152.0, 160.0)
_PATH_PIP_DEG = (0.0, 88.0, 91.4, 92.9, 93.4, 94.0, 94.6, 95.2, 95.7, 96.1, 99.7, 103.9, 109.5)
#: Past the last knot the nominal finger says nothing: a target there is refused as off the path.
LONGEST_EXCURSION_DEG = _PATH_EXCURSION_DEG[-1]


def distal_excursion_deg(pip_deg: float, dip_deg: float) -> float:
    """The distal tendon's excursion for PIP and DIP angles, as the PIP angle alone would make it."""
    return pip_deg + DIP_AS_PIP * dip_deg


def on_path(excursion_deg: float) -> tuple[float, float]:
    """(PIP, DIP) the nominal finger holds at this distal excursion (PIP-equivalent degrees)."""
    e = min(max(excursion_deg, 0.0), LONGEST_EXCURSION_DEG)
    pip = float(np.interp(e, _PATH_EXCURSION_DEG, _PATH_PIP_DEG))
    return pip, (e - pip) / DIP_AS_PIP


def predicted_deg(target_deg: Triple) -> Triple:
    """Where the nominal finger's joints end up when the device reaches `target_deg`: the MCP as
    asked (its own tendon), the PIP and DIP where the distal excursion puts them."""
    mcp, pip, dip = target_deg
    return (mcp, *on_path(distal_excursion_deg(pip, dip)))


def predicted_path_deg(targets_deg: np.ndarray) -> np.ndarray:
    """`predicted_deg` for every row of an (N, 3) array of targets."""
    t = np.asarray(targets_deg, dtype=float)
    e = np.clip(t[:, 1] + DIP_AS_PIP * t[:, 2], 0.0, LONGEST_EXCURSION_DEG)
    pip = np.interp(e, _PATH_EXCURSION_DEG, _PATH_PIP_DEG)
    return np.stack([t[:, 0], pip, (e - pip) / DIP_AS_PIP], axis=1)


def along_path(target_deg: Triple, fraction: float) -> Triple:
    """The warm-up's target: `fraction` of each tendon's excursion towards `target_deg`, where
    the nominal finger holds it (the MCP a fraction of its angle; the PIP and DIP on the path).

    Scaling each joint alone would ask for a partial hook fist the finger cannot hold (PIP 60°
    with DIP 43° is held as PIP 84°, DIP 0°); the whole way, the target is the one asked, and
    no joint is asked more than there.
    """
    if fraction >= 1.0:
        return target_deg
    mcp, pip, dip = target_deg
    path_pip, path_dip = on_path(fraction * distal_excursion_deg(pip, dip))
    # The path may hold a joint a little past the full target (within the tolerance it was
    # validated to); a warm-up never asks more of a joint than the full repetition does.
    return fraction * mcp, min(path_pip, pip), min(path_dip, dip)


@dataclass(frozen=True)
class OffPath:
    """A target the nominal finger would pass: which joint, how far, and targets on the path."""

    joint: str  # "pip" or "dip", the one furthest past its target
    past_deg: float
    predicted: Triple
    nearest: tuple[float, float]  # (PIP, DIP) on the path nearest the asked, whole degrees
    #: The nearest on the path that bends neither joint further than asked (None: `nearest` is, or none does).
    gentler: tuple[float, float] | None


def off_path(
    target_deg: Triple, tolerance_deg: float, highest_deg: tuple[float, float] = (np.inf, np.inf)
) -> OffPath | None:
    """None when the nominal finger holds no joint past its target by more than `tolerance_deg`
    (flexion: the device only pulls); else the worst such joint and targets on the path with
    PIP and DIP at most `highest_deg` (the range limits)."""
    predicted = predicted_deg(target_deg)
    past = {"pip": predicted[1] - target_deg[1], "dip": predicted[2] - target_deg[2]}
    joint = max(past, key=lambda j: past[j])
    if past[joint] <= tolerance_deg:
        return None
    asked = (target_deg[1], target_deg[2])
    nearest = nearest_on_path(asked, tolerance_deg, highest_deg) or (0.0, 0.0)
    gentler = nearest_on_path(asked, tolerance_deg, (min(highest_deg[0], asked[0]), min(highest_deg[1], asked[1])))
    return OffPath(joint, past[joint], predicted, nearest, None if gentler == nearest else gentler)


def nearest_on_path(
    asked_deg: tuple[float, float], tolerance_deg: float, highest_deg: tuple[float, float] = (np.inf, np.inf)
) -> tuple[float, float] | None:
    """The (PIP, DIP) target in whole degrees, at most `highest_deg`, nearest `asked_deg` that
    the nominal finger holds within `tolerance_deg` of each joint (None if none is)."""
    e = np.linspace(0.0, LONGEST_EXCURSION_DEG, int(LONGEST_EXCURSION_DEG * 20) + 1)
    pip = np.interp(e, _PATH_EXCURSION_DEG, _PATH_PIP_DEG)
    dip = (e - pip) / DIP_AS_PIP
    for i in np.argsort(np.hypot(pip - asked_deg[0], dip - asked_deg[1]), kind="stable"):
        candidate = (float(round(pip[i])), float(round(dip[i])))
        if candidate[0] > highest_deg[0] or candidate[1] > highest_deg[1]:
            continue
        held = on_path(distal_excursion_deg(*candidate))
        if all(abs(h - c) <= tolerance_deg for h, c in zip(held, candidate, strict=True)):
            return candidate
    return None
