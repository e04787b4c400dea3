"""The protocol models: what they accept, what they refuse and how they say it."""

from __future__ import annotations

import copy

import pydantic
import pytest

from protocols import (
    PHYSIOLOGICAL_LIMITS_DEG,
    POSE_DEFAULTS_DEG,
    POSES,
    ProtocolError,
    protocol_json_schema,
    validate_protocol,
)
from protocols.records import JOINTS

EXAMPLE = {
    "name": "tendon-glide-standard",
    "version": 1,
    "repetitions": 10,
    "rest_s": 10,
    "warmup_cycles": 2,
    "overshoot_tolerance_deg": 5,
    "max_session_s": 1200,
    "range_limits": {
        "mcp": {"min_deg": 0, "max_deg": 90},
        "pip": {"min_deg": 0, "max_deg": 100},
        "dip": {"min_deg": 0, "max_deg": 80},
    },
    "steps": [
        {"pose": "hook-fist", "hold_s": 5, "transition_s": 3, "targets": {"pip_deg": 95}},
        {"pose": "straight-hand", "hold_s": 5},
    ],
}


def changed(path: str, value) -> dict:
    """EXAMPLE with the value at a dotted path ('steps.0.targets.pip_deg') replaced or added."""
    data = copy.deepcopy(EXAMPLE)
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if key.isdigit() else node.setdefault(key, {})
    node[last] = value
    return data


def error_for(data) -> ProtocolError:
    with pytest.raises(ProtocolError) as caught:
        validate_protocol(data, "p.toml")
    return caught.value


def test_the_example_protocol_validates_with_defaults_filled_in():
    protocol = validate_protocol(EXAMPLE, "p.toml")
    assert protocol.description == "" and protocol.max_joint_speed_deg_s == 30
    assert protocol.steps[0].target_deg == (0.0, 95.0, 65.0)  # pip overridden, mcp and dip the pose's defaults
    assert protocol.steps[1].target_deg == (0.0, 0.0, 0.0)


def test_pose_defaults_are_inside_the_physiological_bounds_and_the_fists_are_ordered():
    assert set(POSE_DEFAULTS_DEG) == set(POSES) and tuple(PHYSIOLOGICAL_LIMITS_DEG) == JOINTS
    for pose, target in POSE_DEFAULTS_DEG.items():
        for joint, angle in zip(JOINTS, target, strict=True):
            low, high = PHYSIOLOGICAL_LIMITS_DEG[joint]
            assert low <= angle <= high, (pose, joint)
    hook, table, straight_fist, full = (
        POSE_DEFAULTS_DEG[p] for p in ("hook-fist", "tabletop", "straight-fist", "full-fist")
    )
    assert hook[0] == 0 and min(hook[1:]) > 45  # MCP straight, both IP joints bent
    assert table[0] > 45 and table[1:] == (0, 0)  # MCP bent, IP joints straight
    assert straight_fist[0] > 45 and straight_fist[1] > 45 and straight_fist[2] <= 10  # DIP (nearly) straight
    assert all(f >= s for f, s in zip(full, straight_fist, strict=True)) and full[2] > 45  # full fist adds the DIP


def test_a_protocol_is_immutable():
    protocol = validate_protocol(EXAMPLE, "p.toml")
    with pytest.raises(pydantic.ValidationError):
        protocol.repetitions = 3
    with pytest.raises(AttributeError):
        protocol.steps.append(protocol.steps[0])


@pytest.mark.parametrize(
    "path, value, where, words",
    [
        ("rest_s", float("nan"), "rest_s", "not a finite number; allowed: a number from 0 to 300 s"),
        ("rest_s", float("inf"), "rest_s", "not a finite number"),
        ("steps.0.hold_s", -1, "steps[0].hold_s", "-1 is out of range; allowed: a number from 0 to 120 s"),
        ("steps.1.hold_s", "five", "steps[1].hold_s", "got text 'five'"),
        ("repetitions", "10", "repetitions", "got text '10'; allowed: a whole number from 1 to 50"),
        ("repetitions", 10_000, "repetitions", "10000 is out of range; allowed: a whole number from 1 to 50"),
        ("repetitions", 2.5, "repetitions", "a whole number"),
        ("repetitions", True, "repetitions", "true/false"),
        ("version", 0, "version", "a whole number from 1 to 1000000"),
        ("name", "Tendon Glide", "name", "lowercase letters, digits and single hyphens"),
        ("name", "a" * 65, "name", "1 to 64 characters"),
        ("overshoot_tolerance_deg", 0.1, "overshoot_tolerance_deg", "from 0.5 to 20 deg"),
        ("max_joint_speed_deg_s", 200, "max_joint_speed_deg_s", "from 5 to 90 deg/s"),
        ("max_session_s", 30, "max_session_s", "from 60 to 3600 s"),
        ("steps.1.pose", "fist", "steps[1].pose", "unknown value 'fist'; allowed: straight-hand, hook-fist, tabletop"),
        ("steps.0.transition_s", 0.1, "steps[0].transition_s", "from 0.5 to 60 s"),
        ("steps.1.max_speed_deg_s", 1, "steps[1].max_speed_deg_s", "from 5 to 90 deg/s"),
        ("steps.0.targets.pip_deg", 130, "steps[0].targets.pip_deg", "from 0 to 110 deg"),
        ("range_limits.mcp.min_deg", -45, "range_limits.mcp.min_deg", "from -20 to 90 deg"),
        ("range_limits.dip.max_deg", "80", "range_limits.dip.max_deg", "got text '80'"),
        ("colour", "red", "colour", "unknown field; allowed fields here: name, version"),
        ("steps.0.speed", 3, "steps[0].speed", "unknown field; allowed fields here: pose, hold_s"),
        (
            "range_limits.wrist",
            {"min_deg": 0, "max_deg": 10},
            "range_limits.wrist",
            "allowed fields here: mcp, pip, dip",
        ),
        ("steps.0.targets.wrist_deg", 3, "steps[0].targets.wrist_deg", "mcp_deg, pip_deg, dip_deg"),
        ("range_limits.mcp", 90, "range_limits.mcp", "got the number 90; allowed: a table of min_deg, max_deg"),
        ("steps", [], "steps", "has 0 items; allowed: from 1 to 20 steps"),
        ("steps", [EXAMPLE["steps"][1]] * 21, "steps", "has 21 items; allowed: from 1 to 20 steps"),
        ("steps", [1], "steps[0]", "got the number 1; allowed: a table of pose, hold_s"),
    ],
)
def test_a_field_error_names_the_field_and_what_is_allowed(path, value, where, words):
    error = error_for(changed(path, value))
    assert error.where == where
    assert words in error.problem, str(error)
    assert str(error).startswith(f"p.toml: {where}: ") and "\n" not in str(error)


@pytest.mark.parametrize(
    "path, value, where, words",
    [
        ("range_limits.pip.max_deg", 0, "range_limits.pip.max_deg", "0 deg is not above min_deg 0 deg"),
        ("range_limits.mcp.min_deg", 10, "range_limits.mcp.min_deg", "leaves out straight-hand"),
        ("range_limits.mcp.max_deg", -5, "range_limits.mcp.max_deg", "-5 deg is not above min_deg"),
        (
            "steps.0.targets.pip_deg",
            105,
            "steps[0].targets.pip_deg",
            "105 deg is outside range_limits.pip; allowed: 0 to 100 deg",
        ),
        (
            "range_limits.dip.max_deg",
            60,
            "steps[0].pose",
            "hook-fist's default dip target 65 deg is outside range_limits.dip; allowed: set steps[0].targets.dip_deg",
        ),
        ("warmup_cycles", 11, "warmup_cycles", "11 is more than repetitions (10); allowed: 0 to 10"),
        (
            "steps.1.max_speed_deg_s",
            45,
            "steps[1].max_speed_deg_s",
            "45 deg/s is above the protocol's max_joint_speed_deg_s 30 deg/s",
        ),
        ("steps.0.max_speed_deg_s", 20, "steps[0].max_speed_deg_s", "give transition_s or max_speed_deg_s, not both"),
        ("max_session_s", 200, "max_session_s", "the planned session takes"),
    ],
)
def test_a_broken_cross_field_rule_names_the_field(path, value, where, words):
    error = error_for(changed(path, value))
    assert error.where == where
    assert words in error.problem, str(error)


def test_a_target_outside_the_range_limits_is_refused_not_clamped():
    error = error_for(changed("steps.0.targets.pip_deg", 100.5))
    assert "outside range_limits.pip" in str(error)
    assert validate_protocol(changed("steps.0.targets.mcp_deg", 90), "p.toml").steps[0].target_deg[0] == 90


def test_a_session_too_long_names_both_durations():
    error = error_for(changed("max_session_s", 200))
    planned = float(error.problem.split("takes ")[1].split(" s")[0])
    assert planned > 200 and "max_session_s 200 s" in error.problem
    assert validate_protocol(changed("max_session_s", planned), "p.toml").max_session_s == planned


def test_one_line_counts_the_other_problems():
    data = changed("rest_s", -1)
    data["repetitions"] = 0
    message = str(error_for(data))
    assert message.startswith("p.toml: repetitions: ") and message.endswith("(and 1 more problem)")


def test_json_schema_describes_the_file_and_its_bounds():
    schema = protocol_json_schema()
    assert set(schema["required"]) >= {"name", "version", "repetitions", "range_limits", "steps"}
    assert schema["additionalProperties"] is False
    step = schema["$defs"]["Step"]
    assert step["properties"]["pose"]["enum"] == list(POSES)
    assert step["properties"]["hold_s"]["maximum"] == 120
    assert schema["$defs"]["PipRange"]["properties"]["max_deg"]["maximum"] == PHYSIOLOGICAL_LIMITS_DEG["pip"][1]
    assert schema["properties"]["steps"]["maxItems"] == 20
