"""`exo-session db upgrade | backup | check`: looking after the database itself."""

from __future__ import annotations

import argparse
import json

from app import exit_codes
from app.clinician_login import signed_in
from app.output import naming
from app.printable import printable
from app.progress import progress_bar
from app.record_options import open_record
from app.session_lock import session_recording_into
from db.database import current_revisions, describe, upgrade
from db.maintenance import backup, check, check_backup_target
from protocols.atomic_write import OutputError


def run_upgrade(args: argparse.Namespace) -> int:
    engine = open_record(args, migrate=False, sweep=False)
    before = current_revisions(engine)
    after = upgrade(engine)
    was = before[0] if before else "empty"
    print(f"{describe(engine)}: schema at revision {after}" + ("" if was == after else f" (was {was})"))
    return exit_codes.OK


def run_backup(args: argparse.Namespace) -> int:
    """A copy of everything identifying: a clinician logs in for it."""
    engine = open_record(args)
    with naming("-o/--output"):  # refused before the passphrase is asked
        recording = session_recording_into(args.output)
        if recording:
            raise OutputError(
                args.output, f"a session is recording into it: {recording}; choose a new file name", bad_input=True
            )
        check_backup_target(engine, args.output, force=args.force)
    doing = f"copied the record to {args.output}"
    with signed_in(engine, args, "exo-session db backup", doing), naming("-o/--output"), progress_bar("backup") as show:
        backup(engine, args.output, show, force=args.force)
    print(f"wrote {printable(args.output)}")
    return exit_codes.OK


def run_check(args: argparse.Namespace) -> int:
    report = check(open_record(args, migrate=False, sweep=False))
    if args.json:
        print(json.dumps(report.as_dict(), sort_keys=True))
    else:
        print(f"database   {report.database} ({report.backend})")
        if report.record_id:
            print(f"record     {report.record_id} (its backups show the same)")
        print(f"integrity  {'; '.join(report.integrity)}")
        state = (
            "current"
            if report.revision == report.head
            else f"behind: this version writes {report.head} (run `exo-session db upgrade`)"
        )
        print(f"schema     {report.revision or 'empty'} ({state})")
        for table, count in report.counts.items():
            print(f"  {table:18} {count:>10}")
        if report.unfinished_sessions:
            print(f"{report.unfinished_sessions} session(s) still recording or waiting for the start-up sweep")
    return exit_codes.OK if report.ok else exit_codes.RUNTIME_FAILURE
