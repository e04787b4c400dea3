"""`exo-session export`: a patient's record for the clinic (CSV, JSON, FHIR, PDF report, iCalendar)."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError, output_file
from app.record import add_database_option, add_date_range_options, check_date_range, open_record, terminal_progress
from db.export import FORMATS, export_patient


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser("export", help="export a patient's record: csv, json, fhir, report (PDF) or ics",
                            description="Export a patient's record. The same record exports to the same bytes.")
    p.add_argument("--patient", required=True, metavar="ID", help="the patient's identifier")
    add_date_range_options(p)
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="csv: a zip of one CSV per table; json: one document; fhir: an R4 Bundle; "
                        "report: a PDF for the clinician; ics: the schedule as iCalendar")
    p.add_argument("-o", "--output", required=True, type=output_file, metavar="PATH", help="the file to write")
    p.add_argument("--deidentify", action="store_true",
                   help="drop name, birth date and free text, pseudonymise the ID, shift all dates by a fixed number of weeks")
    p.add_argument("--samples", action="store_true", help="csv and json: add every 100 Hz sample (large)")
    add_database_option(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    check_date_range(args, "exo-session export")
    if args.samples and args.format not in ("csv", "json"):
        raise UsageError(f"exo-session export: --samples goes with --format csv or json, not {args.format}")
    engine = open_record(args)
    try:
        path = export_patient(engine, args.patient, args.format, args.output, first=args.first, last=args.last,
                              deidentify=args.deidentify, with_samples=args.samples,
                              progress=terminal_progress(f"export {args.format}"))
    except OSError as error:
        raise UsageError(f"exo-session export: argument -o/--output: cannot write {args.output}: {error.strerror}") from None
    print(f"wrote {path}")
    return exit_codes.OK
