"""Properties of validation: valid protocols always validate and round-trip; a field pushed out of
its range is always refused, and the message names that field."""

from __future__ import annotations

import copy
import json

from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import (
    PHYSIOLOGICAL_LIMITS_DEG,
    Protocol,
    ProtocolError,
    parse_protocol_toml,
    protocol_to_toml,
    validate_protocol,
)
from protocols.records import JOINTS
from tests.protocols.strategies import protocol_data

#: field -> values outside its range (or of the wrong kind), for the top-level fields
TOP_LEVEL_BAD = {
    "name": ["", "Upper", "-leading", "trailing-", "two--hyphens", "a" * 65, 7],
    "version": [0, -1, 1.5, "1", True],
    "repetitions": [0, 51, 10_000, -3, 2.0, "10", False],
    "rest_s": [-0.01, 300.01, float("nan"), float("inf"), "10"],
    "warmup_cycles": [-1, 51, 1.0],
    "overshoot_tolerance_deg": [0.49, 20.01, float("-inf"), None],
    "max_session_s": [59.99, 3600.01, float("nan"), "1200"],
    "max_joint_speed_deg_s": [4.99, 90.01, float("nan")],
    "description": ["x" * 501, 3],
}
STEP_BAD = {
    "hold_s": [-0.01, 120.01, float("nan"), "5"],
    "transition_s": [0.49, 60.01, float("inf"), "3"],
    "max_speed_deg_s": [4.99, 90.01, float("nan")],
    "pose": ["fist", "Hook-Fist", "", 3],
}


@st.composite
def mutations(draw) -> tuple[dict, str]:
    """A valid protocol with one field pushed out of range, and that field's path."""
    data = copy.deepcopy(draw(protocol_data(max_repetitions=10)))
    kind = draw(st.sampled_from(("top", "step", "target", "limit", "unknown")))
    if kind == "top":
        field = draw(st.sampled_from(sorted(TOP_LEVEL_BAD)))
        data[field] = draw(st.sampled_from(TOP_LEVEL_BAD[field]))
        return data, field
    if kind == "unknown":
        data["colour"] = "red"
        return data, "colour"
    index = draw(st.integers(0, len(data["steps"]) - 1))
    step = data["steps"][index]
    if kind == "step":
        field = draw(st.sampled_from(sorted(STEP_BAD)))
        step[field] = draw(st.sampled_from(STEP_BAD[field]))
        return data, f"steps[{index}].{field}"
    joint = draw(st.sampled_from(JOINTS))
    low, high = PHYSIOLOGICAL_LIMITS_DEG[joint]
    limits = data["range_limits"][joint]
    if kind == "target":  # beyond the protocol's own limit, or beyond anatomy
        beyond = [limits["max_deg"] + 0.5, limits["min_deg"] - 0.5, high + 1, low - 1, float("nan")]
        step.setdefault("targets", {})[f"{joint}_deg"] = draw(st.sampled_from(beyond))
        return data, f"steps[{index}].targets.{joint}_deg"
    end = draw(st.sampled_from(("min_deg", "max_deg")))
    limits[end] = draw(st.sampled_from([low - 0.5, high + 0.5, float("nan"), "0"]))
    return data, f"range_limits.{joint}.{end}"


@settings(max_examples=150, deadline=None)
@given(protocol_data())
def test_a_valid_protocol_validates_and_round_trips_through_toml_and_json(data):
    protocol = validate_protocol(data, "random")
    text = protocol_to_toml(protocol)
    assert parse_protocol_toml(text, "random.toml") == protocol
    assert protocol_to_toml(parse_protocol_toml(text, "random.toml")) == text
    assert Protocol.model_validate_json(protocol.model_dump_json(exclude_none=True)) == protocol
    assert validate_protocol(json.loads(protocol.model_dump_json()), "random.json") == protocol


@settings(max_examples=300, deadline=None)
@given(mutations())
def test_a_field_out_of_range_is_refused_naming_that_field(mutation):
    data, path = mutation
    try:
        validate_protocol(data, "random.toml")
    except ProtocolError as error:
        assert error.where == path, str(error)
        assert str(error).startswith(f"random.toml: {path}: ") and "\n" not in str(error)
        assert "allowed" in error.problem, str(error)
    else:
        raise AssertionError(f"{path} = out of range was accepted")
