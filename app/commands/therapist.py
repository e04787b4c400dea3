"""`exo-session therapist`: the therapist's app, behind a clinician's passphrase."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError


def run(args: argparse.Namespace) -> int:
    from app.commands.patient_app_start import settings_from
    from app.tui.therapist_app import NoClinicianError, make_therapist_app

    settings = settings_from(args)
    if args.clinician:
        settings = settings.model_copy(update={"clinician": args.clinician})
    try:
        app = make_therapist_app(settings)
    except NoClinicianError as error:
        raise UsageError(f"exo-session therapist: {error}") from None
    try:
        app.run()
    finally:  # the record's connections closed: SQLite folds its -wal back in and removes it
        app.engine.dispose()
    return exit_codes.RUNTIME_FAILURE if app.return_code else exit_codes.OK  # Textual's 1: it crashed
