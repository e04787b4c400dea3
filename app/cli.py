"""The `exo-session` entry point: one parser, subcommands in app/commands, one-line errors.

With no subcommand it opens the patient app; that path builds only the small parser of the
app's options, so the other command modules (and scipy, matplotlib) are never imported.
"""

from __future__ import annotations

import importlib
import os
import sys

from app import exit_codes
from app.arguments import Parser, UsageError
from app.commands.patient_app import add_app_options, run_patient_app

COMMANDS = ("sim", "compare", "protocol", "run", "safety", "patient", "assign", "history", "export", "db", "rig",
            "therapist")
#: The order `exo-session --help` lists them in (each is the module app.commands.NAME).
HELP_ORDER = ("sim", "protocol", "run", "safety", "patient", "assign", "history", "export", "db", "compare", "rig",
              "therapist")
DESCRIPTION = ("Tendon-glide rehabilitation on a soft hand exoskeleton. With no COMMAND: the patient app "
               "(today's exercise, the session, history).")


def build_app_parser() -> Parser:
    """The parser of `exo-session [--db URL] [--rig sim] [--patient ID] [--demo] [--speed X]`."""
    parser = Parser(prog="exo-session", description=DESCRIPTION)
    add_app_options(parser)
    parser.set_defaults(handler=run_patient_app)
    return parser


def build_parser(command: str | None = None) -> Parser:
    """The whole parser, or (naming `command`) the parser with only that command: each command
    module imports what it needs (scipy, SQLAlchemy, Textual), and a start that loads them all
    costs seconds."""
    parser = Parser(prog="exo-session", description=DESCRIPTION)
    add_app_options(parser)
    parser.set_defaults(handler=run_patient_app)
    commands = parser.add_subparsers(title="commands", metavar="COMMAND")
    for name in HELP_ORDER if command is None else (command,):
        importlib.import_module(f"app.commands.{name}").register(commands)
    return parser


APP_ONLY_OPTIONS = ("--rig", "--patient", "--demo", "--speed", "--fault")


def _names_a_command(argv: list[str]) -> bool:
    return any(token in COMMANDS or token in ("-h", "--help") for token in argv)


def _command_in(argv: list[str]) -> str | None:
    return next((token for token in argv if token in COMMANDS), None)


def _check_no_app_option_before_the_command(argv: list[str], command: str | None) -> None:
    """`exo-session --patient P run …` would silently run unrecorded (argparse lets the command's
    own defaults win), so the patient app's options are refused before a command; --db is shared."""
    for token in argv[:argv.index(command)] if command else ():
        option = token.split("=", 1)[0]
        if option in APP_ONLY_OPTIONS:
            raise UsageError(f"exo-session: {option} before '{command}' would be ignored; give the command's "
                             f"own options after it (exo-session {command} --help)")


def main(argv: list[str] | None = None) -> int:
    from db.errors import RecordError

    argv = sys.argv[1:] if argv is None else argv
    try:
        if _names_a_command(argv):
            command = _command_in(argv)
            _check_no_app_option_before_the_command(argv, command)
            parser = build_parser(command)
        else:
            parser = build_app_parser()
        args = parser.parse_args(argv)
        return args.handler(args)
    except UsageError as error:
        print(error, file=sys.stderr)
        return exit_codes.BAD_INPUT
    except BrokenPipeError:  # the reader (`| head`) has gone: stop quietly, as other command-line tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return exit_codes.RUNTIME_FAILURE
    except RecordError as error:
        print(f"exo-session: {error}", file=sys.stderr)
        return exit_codes.BAD_INPUT if error.bad_input else exit_codes.RUNTIME_FAILURE
    except KeyboardInterrupt:
        print("exo-session: interrupted", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    except Exception as error:  # a traceback in front of a user is a bug: one line instead
        if os.environ.get("EXO_SESSION_DEBUG"):
            raise
        if type(error).__module__.startswith("sqlalchemy"):  # a driver failure after the database was opened
            first_line = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
            print(f"exo-session: database error: {first_line}", file=sys.stderr)
            return exit_codes.RUNTIME_FAILURE
        print(f"exo-session: unexpected {type(error).__name__}: {error} (EXO_SESSION_DEBUG=1 shows details)", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE


if __name__ == "__main__":
    sys.exit(main())
