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


#: How many of the sessions that went a line names (by the start of their global id) before "and N more".
NAMED_SESSIONS = 5


def _sessions_part(report: SyncReport) -> str:
    """What went and what did not: "synced 2 sessions", "no new sessions to sync" only when nothing is
    waiting, "synced 1 session (5f3c0a1e) before the server became unreachable, 2 left for the next sync"."""
    went = report.pushed + report.already
    if report.unreachable:
        if not went:
            return f"no session synced, {_counted(report.left, 'session')} left for the next sync"
        named = [g[:8] for g in report.went[:NAMED_SESSIONS]]
        more = went - len(named)
        names = ", ".join(named) + (f" and {more} more" if more > 0 else "")
        return (
            f"synced {_counted(went, 'session')} ({names}) before the server became unreachable, "
            f"{report.left} left for the next sync"
        )
    done = f"synced {_counted(went, 'session')}" if went else ""
    if report.refused:
        refused = f"{_counted(report.refused, 'session')} refused by the clinic"
        return f"{done}, {refused}" if done else f"no session synced, {refused}"
    return done or "no new sessions to sync"


def describe(report: SyncReport) -> str:
    """The outcome in one line, as the patient reads it: what went, what did not, and why."""
    if report.revoked or report.busy:
        return report.error or "this device was revoked by the clinic: ask your therapist"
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
    line = f"{_sessions_part(report)}, {pulled}"
    if report.unreachable:
        return f"{line}; {report.error} (will retry at the next sync)"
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
