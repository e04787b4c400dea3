"""`exo-session` with no subcommand: the patient app, and the options it takes.

Kept light on purpose: the patient app's start goes through here without importing the other
command modules (scipy, matplotlib), so its first screen comes up fast (bench/patient_app_start.py).
"""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError, finite_number

SPEED_HELP = "simulation only: how many times faster than real time the simulated session runs (default 1)"


def add_app_options(parser: argparse.ArgumentParser) -> None:
    from app.record import add_database_option

    group = parser.add_argument_group("patient app (no COMMAND)")
    group.add_argument("--rig", choices=["sim"], help="the rig: sim, the simulated finger (the default)")
    group.add_argument("--patient", metavar="ID", help="the patient (default: the only patient, or the demo patient with --demo)")
    group.add_argument("--demo", action="store_true", help="seed demo data (patient demo-001) if it is not there yet")
    group.add_argument("--speed", type=finite_number(0.1, 100.0), metavar="X", help=SPEED_HELP)
    group.add_argument("--fault", action="append", metavar="KIND@SECONDS[:CHANNEL]",
                       help="simulation only, repeatable: a fault in the simulated finger, to see a safety stop "
                            "(as in `exo-session run --fault`)")
    add_database_option(group)


def settings_from(args: argparse.Namespace):
    """AppSettings from EXO_SESSION_* variables, with the options given on top."""
    from pydantic import ValidationError

    from app.tui.settings import AppSettings

    given = {key: getattr(args, key, None) for key in ("db", "rig", "patient", "speed")}
    if getattr(args, "fault", None):
        given["faults"] = args.fault
    given = {key: value for key, value in given.items() if value is not None}
    if getattr(args, "demo", False):
        given["demo"] = True
    try:
        return AppSettings(**given)
    except ValidationError as error:
        first = error.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else "settings"
        given_as = f"--{field.removesuffix('s')}" if field in given else f"EXO_SESSION_{field.upper()}"
        raise UsageError(f"exo-session: {given_as}: {first['msg'].removeprefix('Value error, ')}") from None


def run_patient_app(args: argparse.Namespace) -> int:
    from app.tui.patient_app import make_patient_app

    app = make_patient_app(settings_from(args))
    app.run()
    return exit_codes.OK
