"""`exo-session therapist`: the therapist's app, behind the clinician's passphrase."""

from __future__ import annotations

import argparse

from app import exit_codes


def run(args: argparse.Namespace) -> int:
    from app.commands.patient_app_start import settings_from
    from app.tui.therapist_app import make_therapist_app

    settings = settings_from(args)
    if args.clinician:
        settings = settings.model_copy(update={"clinician": args.clinician})
    make_therapist_app(settings).run()
    return exit_codes.OK
