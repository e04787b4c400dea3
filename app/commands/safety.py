"""`exo-session safety campaign`: the fault campaign behind docs/safety.md, rerunnable by anyone."""

from __future__ import annotations

import argparse
import json
import sys

from app import exit_codes
from app.arguments import UsageError
from app.output import check_output_path, write_output
from app.progress import progress_bar
from exo_driver.runtime.session_builder import build_executor, safety_limits
from exo_driver.sim.fault_campaign import (
    MAX_TICKS_TO_TRIP,
    OVERSHOOT_MARGIN_DEG,
    UNSAFE_READING_DEG,
    campaign_passed,
    plan_cases,
    run_case,
    summarise,
)
from exo_driver.sim.faults import FAULT_KINDS
from exo_driver.sim.random_protocols import random_protocol
from protocols import Protocol, ProtocolError, resolve_protocol

#: `--protocol random`: each session runs a random valid protocol drawn from its seed.
RANDOM = "random"


def campaign(args: argparse.Namespace) -> int:
    fixed: Protocol | None = None
    if args.protocol != RANDOM:
        try:
            fixed = resolve_protocol(args.protocol)
        except ProtocolError as error:
            raise UsageError(str(error)) from None
    if args.markdown:  # refused now rather than after the campaign
        check_output_path(args.markdown, "--markdown")
    results = []
    with progress_bar(unit="sessions", shown=not args.json) as show:
        for case in plan_cases(args.sessions, args.seed):
            protocol = fixed or random_protocol(case.seed)
            results.append(
                run_case(
                    case,
                    lambda rig, clock, sinks, protocol=protocol: build_executor(protocol, rig, clock, sinks=sinks),
                    safety_limits(protocol).max_deg,
                )
            )
            show(len(results), args.sessions)
    table = format_markdown(results, args)
    if args.markdown:
        write_output(args.markdown, lambda out: out.write(f"{table}\n".encode()), "--markdown")
    if args.json:
        json.dump([_case_json(r) for r in results], sys.stdout)
        sys.stdout.write("\n")
    else:
        print(table)
    return exit_codes.OK if campaign_passed(results) else exit_codes.RUNTIME_FAILURE


def format_markdown(results, args) -> str:
    summary = summarise(results)
    lines = [
        f"Command: `exo-session safety campaign --sessions {args.sessions} --seed {args.seed} --protocol {args.protocol}`",
        "",
        "| fault | sessions | tripped | unsafe readings | tripped within "
        f"{MAX_TICKS_TO_TRIP} ticks | worst ticks | true angle past a limit | ended unsafe | closest to a limit (°) "
        f"| joint past target + tolerance + {OVERSHOOT_MARGIN_DEG:g}° | furthest past target + tolerance (°) | trip reasons |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in FAULT_KINDS:
        s = summary[kind]
        reasons = ", ".join(f"{r} {n}" for r, n in sorted(s.reasons.items(), key=lambda kv: -kv[1])) or "—"
        worst = "—" if s.worst_ticks is None else str(s.worst_ticks)
        in_time = f"{s.in_time} of {s.unsafe}" if s.unsafe else "—"
        lines.append(
            f"| {kind} | {s.sessions} | {s.tripped} | {s.unsafe} | {in_time} | {worst} | "
            f"{s.limit_violations} | {s.unsafe_ends} | {s.worst_margin_deg:.1f} | {s.overshoot_violations} "
            f"| {s.worst_past_tolerance_deg:.1f} | {reasons} |"
        )
    verdict = "PASSED" if campaign_passed(results) else "FAILED"
    lines += [
        "",
        f"Campaign {verdict}: {len(results)} sessions on "
        + ("random valid protocols (one per session, from its seed)" if args.protocol == RANDOM else args.protocol)
        + f"; a reading is unsafe when missing or more than {UNSAFE_READING_DEG:g}° from the true angle; "
        f"overshoot is each joint's true angle past a step's target it was flexed to, beyond the "
        f"protocol's tolerance, until a trip (negative: it stayed inside).",
    ]
    return "\n".join(lines)


def _case_json(r) -> dict:
    return {
        "index": r.case.index,
        "fault": str(r.case.fault),
        "patient": r.case.patient,
        "seed": r.case.seed,
        "status": r.status,
        "trip_reason": r.trip_reason,
        "trip_t_s": r.trip_t,
        "unsafe_reading_t_s": r.unsafe_reading_t,
        "ticks_to_trip": r.ticks_to_trip,
        "worst_margin_deg": round(r.worst_margin_deg, 3),
        "worst_past_tolerance_deg": round(r.worst_past_tolerance_deg, 3),
        "ended_safe": r.ended_safe,
        "event_recorded": r.event_recorded,
    }
