"""`exo-session export`: a patient's record for the clinic (CSV, JSON, FHIR, PDF report, iCalendar).

An identifying export is a clinician's, who logs in for it; a de-identified one is not gated.
"""

from __future__ import annotations

import argparse
from contextlib import nullcontext

from app import exit_codes
from app.arguments import UsageError
from app.clinician_login import signed_in
from app.output import naming
from app.printable import printable
from app.progress import progress_bar
from app.record_options import check_date_range, open_record
from db.export import export_patient
from db.record_files import protected_files
from protocols.atomic_write import check_output


def run(args: argparse.Namespace) -> int:
    check_date_range(args, "exo-session export")
    if args.samples and args.format not in ("csv", "json"):
        raise UsageError(f"exo-session export: --samples goes with --format csv or json, not {args.format}")
    engine = open_record(args)
    with naming("-o/--output"):  # refused before the passphrase is asked
        check_output(args.output, protected=protected_files(engine.url))
    with _who_may_see(engine, args), naming("-o/--output"), progress_bar(f"export {args.format}") as show:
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
    print(f"wrote {printable(path)}")
    return exit_codes.OK


def _who_may_see(engine, args: argparse.Namespace):
    """A clinician logs in for an export that names the patient; a de-identified one names no one."""
    if args.deidentify:
        return nullcontext()
    return signed_in(engine, args, "exo-session export", f"{args.format} of patient {args.patient} to {args.output}")
