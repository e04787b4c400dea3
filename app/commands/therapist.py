"""`exo-session therapist`: the therapist's app, behind the clinician's passphrase."""

from __future__ import annotations

import argparse

from app import exit_codes


def register(commands: argparse._SubParsersAction) -> None:
    from app.record import add_database_option

    p = commands.add_parser("therapist", help="the therapist's app: patients, protocols, schedules, review",
                            description="Open the therapist's app. The first run sets the clinician's passphrase.")
    p.add_argument("--clinician", metavar="ID", help="the clinician logging in (default: the only one)")
    add_database_option(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from app.commands.patient_app import settings_from
    from app.tui.therapist_app import make_therapist_app

    settings = settings_from(args)
    if args.clinician:
        settings = settings.model_copy(update={"clinician": args.clinician})
    make_therapist_app(settings).run()
    return exit_codes.OK
