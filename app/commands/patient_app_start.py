"""`exo-session` with no subcommand: the patient app.

Kept light on purpose: the patient app's start goes through here without importing the other
command modules (scipy, matplotlib), so its first screen comes up fast (bench/patient_app_start.py).
"""

from __future__ import annotations

import argparse

from app import exit_codes
from app.arguments import UsageError

#: AppSettings field: the parser's dest of the option that sets it (app/parser.py APP_OPTIONS).
OPTION_DESTS = {"db": "db", "rig": "app_rig", "patient": "app_patient", "speed": "app_speed", "faults": "app_faults"}


def settings_from(args: argparse.Namespace):
    """AppSettings from EXO_SESSION_* variables, with the options given on top."""
    from pydantic import ValidationError
    from pydantic_settings import SettingsError

    from app.tui.settings import AppSettings

    given = {field: getattr(args, dest, None) for field, dest in OPTION_DESTS.items()}
    given = {field: value for field, value in given.items() if value is not None}
    if getattr(args, "app_demo", False):
        given["demo"] = True
    try:
        return AppSettings(**given)
    except (SettingsError, RecursionError):  # of the variables only EXO_SESSION_FAULTS, a list, is read as JSON
        raise UsageError(
            'exo-session: EXO_SESSION_FAULTS: expected a JSON list of KIND@SECONDS[:CHANNEL], e.g. ["dropout@5:distal"]'
        ) from None
    except ValidationError as error:
        first = error.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else "settings"
        given_as = f"--{field.removesuffix('s')}" if field in given else f"EXO_SESSION_{field.upper()}"
        raise UsageError(f"exo-session: {given_as}: {first['msg'].removeprefix('Value error, ')}") from None


def run_patient_app(args: argparse.Namespace) -> int:
    from app.tui.patient_app import make_patient_app

    app = make_patient_app(settings_from(args))
    try:
        app.run()
    finally:  # the record's connections closed: SQLite folds its -wal back in and removes it
        app.engine.dispose()
    return exit_codes.RUNTIME_FAILURE if app.return_code else exit_codes.OK  # Textual's 1: it crashed
