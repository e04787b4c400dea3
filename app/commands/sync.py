"""`exo-session sync`: push this home record's finished sessions, pull the prescriptions (docs/server.md)."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError
from app.cli import say
from app.record_options import open_record
from app.sync_client import NotEnrolled, SyncReport, sync

PROG = "exo-session sync"


def _counted(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def describe(report: SyncReport) -> str:
    """The outcome in one line, as the patient reads it."""
    if report.revoked:
        return report.error or "this device was revoked by the clinic: ask your therapist"
    if report.error and report.error.startswith("server unreachable"):
        return f"{report.error} (will retry at the next sync)"
    sessions = report.pushed + report.already
    done = f"synced {sessions} session{'' if sessions == 1 else 's'}" if sessions else "no new sessions to sync"
    counts = report.prescriptions
    if counts is None:
        pulled = "prescriptions not updated"
    else:
        changed = [
            _counted(n, noun)
            for n, noun in ((counts.assignments, "prescription"), (counts.protocol_versions, "protocol version"))
            if n
        ] + (["the profile"] if counts.patient else [])
        if not changed and counts.clinicians + counts.keys:
            changed = ["the clinicians' keys"]
        pulled = f"prescriptions updated ({', '.join(changed)})" if changed else "prescriptions up to date"
    line = f"{done}, {pulled}"
    return f"{line}; {report.error}" if report.error else line


def run(args: argparse.Namespace) -> int:
    engine = open_record(args)
    try:
        report = sync(engine)
    except NotEnrolled as error:
        raise UsageError(f"{PROG}: {error}") from None
    finally:
        engine.dispose()
    if report.error is None and not report.revoked:
        print(describe(report))
        return exit_codes.OK
    say(f"{PROG}: {describe(report)}")
    return exit_codes.RUNTIME_FAILURE
