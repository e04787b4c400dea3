"""`exo-session protocol`: list, show, validate and export tendon-glide protocols; print their schema."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from app import exit_codes
from app.arguments import UsageError
from app.output import write_output
from app.printable import printable
from protocols import (
    RATE_HZ,
    Protocol,
    ProtocolError,
    Step,
    build_trajectory,
    list_builtin_protocols,
    load_builtin_protocol,
    load_protocol_file,
    planned_duration_s,
    protocol_json_schema,
    protocol_to_toml,
    resolve_protocol,
)
from protocols.finger_path import predicted_deg
from protocols.records import JOINTS


def run_list(args: argparse.Namespace) -> int:
    rows = [("name", "version", "repetitions", "duration", "description")]
    for name in list_builtin_protocols():
        protocol = _protocol(load_builtin_protocol, name)
        rows.append(
            (
                name,
                str(protocol.version),
                str(protocol.repetitions),
                minutes_seconds(planned_duration_s(protocol)),
                protocol.description,
            )
        )
    print(format_rows(rows, right_aligned={1, 2, 3}))
    return exit_codes.OK


def run_show(args: argparse.Namespace) -> int:
    protocol = _protocol(resolve_protocol, args.protocol)
    if args.json:
        print(protocol.model_dump_json(indent=2, exclude_none=True))
    else:
        print(summary(protocol))
    return exit_codes.OK


def run_validate(args: argparse.Namespace) -> int:
    protocol = _protocol(load_protocol_file, args.file)
    from exo_driver.runtime.session_builder import plan_refusal

    if (refusal := plan_refusal(protocol)) is not None:
        raise UsageError(f"{args.file}: valid, but a session would not start: {refusal}")
    print(printable(f"{args.file}: ok (planned duration {minutes_seconds(planned_duration_s(protocol))})"))
    for index, step in enumerate(protocol.steps):
        print(
            f"  {index + 1} {step.pose}: target {_angles(step.target_deg)}, the finger holds {_angles(predicted_deg(step.target_deg))}"
        )
    print(f"  (mcp/pip/dip deg; what the finger holds is the nominal finger's path: {PATH_WORDS})")
    return exit_codes.OK


#: The finger's path in a sentence, for the therapist.
PATH_WORDS = "one tendon bends the PIP and DIP together, the PIP almost fully before the DIP moves"


def _angles(values: tuple[float, float, float]) -> str:
    return "/".join(str(round(v)) for v in values)


def run_export(args: argparse.Namespace) -> int:
    protocol = _protocol(resolve_protocol, args.protocol)
    return _write(args.output, protocol_to_toml(protocol), f"{protocol.name} version {protocol.version}")


def run_schema(args: argparse.Namespace) -> int:
    text = json.dumps(protocol_json_schema(), indent=2) + "\n"
    if args.output is None:
        sys.stdout.write(text)
        return exit_codes.OK
    return _write(args.output, text, "the protocol JSON Schema")


def summary(protocol: Protocol) -> str:
    """What a therapist checks before prescribing: the steps as they will run, the limits, the time."""
    trajectory = build_trajectory(protocol)
    last = protocol.repetitions - 1
    transitions = {s.step: s for s in trajectory.segments if s.kind == "transition" and s.repetition == last}
    warmup = ", ".join(f"{protocol.warmup_fraction(k):.0%}" for k in range(protocol.warmup_cycles))
    lines = [
        f"{protocol.name}, version {protocol.version}",
        *([printable(protocol.description)] if protocol.description else []),
        "",
        f"repetitions {protocol.repetitions}, rest {protocol.rest_s:g} s between them at straight-hand",
        f"warm-up {protocol.warmup_cycles} cycle{'s' if protocol.warmup_cycles != 1 else ''}"
        + (
            f" ({warmup} of each tendon's pull, then all of it; the PIP bends first, so a warm-up fist "
            "is a smaller fist with the DIP straighter)"
            if warmup
            else ""
        ),
        f"speed cap {protocol.max_joint_speed_deg_s:g} deg/s, overshoot tolerance {protocol.overshoot_tolerance_deg:g} deg",
        f"planned duration {minutes_seconds(trajectory.duration_s)} (limit {minutes_seconds(protocol.max_session_s)})",
        "",
    ]
    limits = [("range limits", "min deg", "max deg")]
    limits += [
        (f"  {j}", f"{protocol.range_limits.of(j).min_deg:g}", f"{protocol.range_limits.of(j).max_deg:g}")
        for j in JOINTS
    ]
    lines += [format_rows(limits, right_aligned={1, 2}), ""]
    rows = [("#", "pose", "mcp deg", "pip deg", "dip deg", "finger holds", "hold s", "transition")]
    for index, step in enumerate(protocol.steps):
        targets = [f"{v:g}{'*' if step.overrides(j) else ''}" for j, v in zip(JOINTS, step.target_deg, strict=True)]
        move = transitions[index]
        rows.append(
            (
                str(index + 1),
                step.pose,
                *targets,
                _angles(predicted_deg(step.target_deg)),
                f"{step.hold_s:g}",
                _transition(step, (move.stop_index - move.start_index) / RATE_HZ),
            )
        )
    lines.append(format_rows(rows, right_aligned={0, 2, 3, 4, 5, 6}))
    lines.append(
        "* set by the step; other targets are the pose's defaults. Transition times are a full-range repetition's."
    )
    lines.append(f"finger holds: mcp/pip/dip deg where the nominal finger holds the target ({PATH_WORDS}).")
    return "\n".join(lines)


def _transition(step: Step, seconds: float) -> str:
    if step.max_speed_deg_s is not None:
        return f"{seconds:.2f} s at {step.max_speed_deg_s:g} deg/s peak"
    if step.transition_s is not None and seconds > step.transition_s + 0.01:
        return f"{seconds:.2f} s (asked {step.transition_s:g} s; lengthened for the speed cap)"
    return f"{seconds:.2f} s"


def minutes_seconds(seconds: float) -> str:
    whole = round(seconds)
    return f"{whole // 60}:{whole % 60:02d}"


def format_rows(rows: list[tuple[str, ...]], right_aligned: set[int]) -> str:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(
            cell.rjust(w) if i in right_aligned else cell.ljust(w)
            for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        ).rstrip()
        for row in rows
    )


def _protocol(loader: Callable[[str], Protocol], name: str) -> Protocol:
    try:
        return loader(name)
    except ProtocolError as error:
        raise UsageError(str(error)) from None


def _write(path: Path, text: str, what: str) -> int:
    write_output(path, lambda out: out.write(text.encode("utf-8")), "-o/--output")
    print(printable(f"{path}: wrote {what}"))
    return exit_codes.OK


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return exit_codes.OK
