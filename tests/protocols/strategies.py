"""Hypothesis strategies: random protocols that are valid by construction, as plain data."""

from __future__ import annotations

from hypothesis import assume
from hypothesis import strategies as st

from protocols import PHYSIOLOGICAL_LIMITS_DEG, POSE_DEFAULTS_DEG, POSES, Protocol, RangeLimits, Step
from protocols.finger_path import LONGEST_EXCURSION_DEG, off_path, on_path
from protocols.models import planned_duration_s
from protocols.records import JOINTS

LONGEST_S = 3600.0


def numbers(low: float, high: float, **kwargs) -> st.SearchStrategy[float]:
    return st.floats(low, high, allow_nan=False, allow_infinity=False, **kwargs)


@st.composite
def range_limits(draw) -> dict:
    limits = {}
    for joint in JOINTS:
        low, high = PHYSIOLOGICAL_LIMITS_DEG[joint]
        limits[joint] = {"min_deg": draw(numbers(low, 0.0)), "max_deg": draw(numbers(0.0, high, exclude_min=True))}
    return limits


#: The path's PIP and DIP at every tenth of a degree of excursion, worked out once: a drawn step
#: looked them up afresh, some 1,500 interpolations each (a third of the protocol tests' time).
_PATH_BY_TENTHS = [(tenth / 10, *on_path(tenth / 10)) for tenth in range(int(LONGEST_EXCURSION_DEG * 10) + 1)]


def _highest_excursion(limits: dict) -> float:
    """The furthest along the path (it only rises) that stays inside the PIP and DIP maxima."""
    highest = 0.0
    for excursion, pip, dip in _PATH_BY_TENTHS:
        if pip > limits["pip"]["max_deg"] or dip > limits["dip"]["max_deg"]:
            break
        highest = excursion
    return highest


@st.composite
def steps(draw, limits: dict, speed_cap_deg_s: float, tolerance_deg: float) -> dict:
    """A step whose targets lie inside the limits and, for the PIP and DIP, on the finger's path
    within the tolerance (protocols/finger_path.py): a pose's default where it is, else a point
    of the path moved by up to half the tolerance per joint."""
    pose = draw(st.sampled_from(POSES))
    step: dict = {"pose": pose, "hold_s": draw(numbers(0.0, 120.0))}
    targets = {}
    low, high = limits["mcp"]["min_deg"], limits["mcp"]["max_deg"]
    default_mcp, default_pip, default_dip = POSE_DEFAULTS_DEG[pose]
    if not low <= default_mcp <= high or draw(st.booleans()):
        targets["mcp_deg"] = draw(numbers(low, high))
    inside = all(
        limits[j]["min_deg"] <= v <= limits[j]["max_deg"] for j, v in (("pip", default_pip), ("dip", default_dip))
    )
    if not inside or off_path((0.0, default_pip, default_dip), tolerance_deg) or draw(st.booleans()):
        pip, dip = on_path(draw(numbers(0.0, _highest_excursion(limits))))
        pip += draw(numbers(-tolerance_deg / 2, tolerance_deg / 2))
        dip += draw(numbers(-tolerance_deg / 2, tolerance_deg / 2))
        assume(limits["pip"]["min_deg"] <= pip <= limits["pip"]["max_deg"])
        assume(limits["dip"]["min_deg"] <= dip <= limits["dip"]["max_deg"])
        assume(off_path((0.0, pip, dip), tolerance_deg) is None)
        targets["pip_deg"], targets["dip_deg"] = pip, dip
    if targets:
        step["targets"] = targets
    timing = draw(st.sampled_from(("transition_s", "max_speed_deg_s", None)))
    if timing == "transition_s":
        step["transition_s"] = draw(numbers(0.5, 60.0))
    elif timing == "max_speed_deg_s":
        step["max_speed_deg_s"] = draw(numbers(5.0, speed_cap_deg_s))
    return step


@st.composite
def protocol_data(draw, max_steps: int = 20, max_repetitions: int = 50) -> dict:
    """A valid protocol's table, as a TOML file or JSON object would give it."""
    limits = draw(range_limits())
    cap = draw(numbers(5.0, 90.0))
    tolerance = draw(numbers(0.5, 20.0))
    data = {
        "name": draw(st.from_regex(r"[a-z0-9]{1,20}(-[a-z0-9]{1,10}){0,3}", fullmatch=True)),
        "version": draw(st.integers(1, 10**6)),
        "repetitions": draw(st.integers(1, max_repetitions)),
        "rest_s": draw(numbers(0.0, 300.0)),
        "overshoot_tolerance_deg": tolerance,
        "max_joint_speed_deg_s": cap,
        "range_limits": limits,
        "steps": draw(st.lists(steps(limits, cap, tolerance), min_size=1, max_size=max_steps)),
    }
    if draw(st.booleans()):
        data["description"] = draw(st.text(max_size=80))
    warmup_share = draw(st.floats(0.0, 1.0))
    data["repetitions"] = _fit_repetitions(data, warmup_share)
    data["warmup_cycles"] = round(warmup_share * data["repetitions"])
    planned_s = _planned_s(data)
    data["max_session_s"] = draw(numbers(max(60.0, planned_s), LONGEST_S))
    return data


def _planned_s(data: dict) -> float:
    constructed = Protocol.model_construct(
        **{
            **data,
            "range_limits": RangeLimits.model_validate(data["range_limits"]),
            "steps": tuple(Step.model_validate(s) for s in data["steps"]),
            "max_session_s": LONGEST_S,
        }
    )
    return planned_duration_s(constructed)


def _fit_repetitions(data: dict, warmup_share: float) -> int:
    """Fewer repetitions until the session fits in an hour (many long steps would not)."""
    repetitions = data["repetitions"]
    while True:
        planned_s = _planned_s({**data, "repetitions": repetitions, "warmup_cycles": round(warmup_share * repetitions)})
        if planned_s <= LONGEST_S:
            return repetitions
        assume(repetitions > 1)
        repetitions = max(1, min(repetitions - 1, int(repetitions * LONGEST_S / planned_s)))
