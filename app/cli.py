"""The `exo-session` entry point: one parser, subcommands in app/commands, one-line errors."""

from __future__ import annotations

import os
import sys

from app import exit_codes
from app.arguments import Parser, UsageError
from app.commands import db as db_command
from app.commands import assign, compare, export, history, patient, protocol, rig, run, safety, sim
from db.errors import RecordError


def build_parser() -> Parser:
    parser = Parser(prog="exo-session", description="Tendon-glide rehabilitation on a soft hand exoskeleton.")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND")
    sim.register(commands)
    protocol.register(commands)
    run.register(commands)
    safety.register(commands)
    patient.register(commands)
    assign.register(commands)
    history.register(commands)
    export.register(commands)
    db_command.register(commands)
    compare.register(commands)
    rig.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        handler = getattr(args, "handler", None)
        if handler is None:
            parser.print_help()
            return exit_codes.OK
        return handler(args)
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
