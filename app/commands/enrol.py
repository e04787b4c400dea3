"""`exo-session enrol`: link this home record to the clinic's server with a one-time code (docs/server.md)."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.cli import say
from app.commands.sync import describe
from app.printable import printable
from app.record_options import open_record
from app.sync_client import EnrolError, enrol, sync

PROG = "exo-session enrol"


def run(args: argparse.Namespace) -> int:
    engine = open_record(args)
    try:
        try:
            patient = enrol(engine, args.server, args.code, args.ca_file, args.label)
        except EnrolError as error:
            say(f"{PROG}: {error}")
            return exit_codes.BAD_INPUT if error.bad_input else exit_codes.RUNTIME_FAILURE
        print(f"enrolled this device with {args.server} for patient {printable(patient)}")
        report = sync(engine, program="exo-session enrol")
    finally:
        engine.dispose()
    if report.error is None and not report.revoked:
        print(describe(report))
    else:  # enrolled all the same: the next sync retries
        say(f"{PROG}: the first sync did not complete: {describe(report)}")
    return exit_codes.OK
