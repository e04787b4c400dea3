"""Tendon-glide protocols as pure data: poses, validated models, TOML files, trajectories.

Imports no other project package (an import-linter contract enforces it), so the driver,
the record and the apps all share one definition.
"""

from protocols.builtins import list_builtin_protocols, load_builtin_protocol, resolve_protocol
from protocols.errors import ProtocolError
from protocols.files import load_protocol_file, parse_protocol_toml, protocol_to_toml, validate_protocol
from protocols.models import (
    RATE_HZ,
    JointTargets,
    Protocol,
    RangeLimits,
    Step,
    planned_duration_s,
    protocol_json_schema,
)
from protocols.poses import PHYSIOLOGICAL_LIMITS_DEG, POSE_DEFAULTS_DEG, POSES, STRAIGHT_HAND
from protocols.trajectory import Segment, Trajectory, build_trajectory

__all__ = [
    "PHYSIOLOGICAL_LIMITS_DEG",
    "POSES",
    "POSE_DEFAULTS_DEG",
    "RATE_HZ",
    "STRAIGHT_HAND",
    "JointTargets",
    "Protocol",
    "ProtocolError",
    "RangeLimits",
    "Segment",
    "Step",
    "Trajectory",
    "build_trajectory",
    "list_builtin_protocols",
    "load_builtin_protocol",
    "load_protocol_file",
    "parse_protocol_toml",
    "planned_duration_s",
    "protocol_json_schema",
    "protocol_to_toml",
    "resolve_protocol",
    "validate_protocol",
]
