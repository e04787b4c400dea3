"""`exo-session assign`: prescribe a protocol version to a patient on a recurring schedule, signed
by the prescribing clinician, who logs in for it."""

from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime, time, timedelta
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from app import exit_codes
from app.arguments import UsageError
from app.clinician_login import signed_in
from app.printable import printable
from app.record_options import open_record
from db.errors import InvalidRecordError
from db.schedule import occurrences
from db.schedule_rules import check_rule
from db.store import prescribe_protocol
from protocols import ProtocolError, resolve_protocol


def run(args: argparse.Namespace) -> int:
    try:
        protocol = resolve_protocol(args.protocol)
    except ProtocolError as error:
        raise UsageError(str(error)) from None
    try:
        zone = ZoneInfo(args.timezone)
    except (ZoneInfoNotFoundError, ValueError, OSError):  # OSError: a name too long to be a file's
        raise UsageError(
            f"exo-session assign: argument --timezone: {args.timezone!r} is not an IANA zone name "
            f"such as Europe/Paris or UTC"
        ) from None
    starts = (args.start or datetime.combine(datetime.now(zone).date(), time())).replace(tzinfo=zone)
    ends = args.end.replace(tzinfo=zone) if args.end else None
    try:  # before the record and the login: a rule that can never be stored is bad input, said at once
        check_rule(args.rrule, starts, None, args.timezone)  # against the end: the record's check, after the login
    except InvalidRecordError as error:
        raise UsageError(f"exo-session assign: argument --rrule: {str(error).removeprefix('rrule ')}") from None
    engine = open_record(args)
    with signed_in(engine, args, "exo-session assign", f"prescribed {protocol.name} to {args.patient}") as signer:
        assignment = prescribe_protocol(
            engine,
            args.patient,
            protocol.name,
            protocol.version,
            json.loads(protocol.model_dump_json()),
            args.rrule,
            starts,
            ends,
            args.timezone,
            signer=signer,
        )
    now = datetime.now(UTC)
    upcoming = [
        o
        for o in occurrences(engine, args.patient, max(now, starts), max(now, starts) + timedelta(days=7))
        if o.assignment_id == assignment.id
    ][:3]
    if args.json:
        print(
            json.dumps(
                {
                    "assignment_id": assignment.id,
                    "patient": args.patient,
                    "protocol": protocol.name,
                    "version": protocol.version,
                    "rrule": args.rrule,
                    "starts_at": starts.isoformat(),
                    "ends_at": ends.isoformat() if ends else None,
                    "timezone": args.timezone,
                    "next": [o.due_at.isoformat() for o in upcoming],
                },
                sort_keys=True,
            )
        )
        return exit_codes.OK
    print(
        f"assigned {protocol.name} v{protocol.version} to {args.patient}: {printable(args.rrule)} from "
        f"{starts:%Y-%m-%d %H:%M} {args.timezone}" + (f" until {ends:%Y-%m-%d %H:%M}" if ends else "")
    )
    if upcoming:
        print("next: " + ", ".join(f"{o.due_at.astimezone(zone):%a %d %b %H:%M}" for o in upcoming))
    return exit_codes.OK
