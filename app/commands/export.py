"""`exo-session export`: a patient's record for the clinic (CSV, JSON, FHIR, PDF report, iCalendar)."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError
from app.output import naming
from app.progress import progress_bar
from app.record_options import check_date_range, open_record
from db.export import export_patient


def run(args: argparse.Namespace) -> int:
    check_date_range(args, "exo-session export")
    if args.samples and args.format not in ("csv", "json"):
        raise UsageError(f"exo-session export: --samples goes with --format csv or json, not {args.format}")
    engine = open_record(args)
    with naming("-o/--output"), progress_bar(f"export {args.format}") as show:
        path = export_patient(
            engine,
            args.patient,
            args.format,
            args.output,
            first=args.first,
            last=args.last,
            deidentify=args.deidentify,
            with_samples=args.samples,
            progress=show,
        )
    print(f"wrote {path}")
    return exit_codes.OK
