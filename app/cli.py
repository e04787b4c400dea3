"""The `exo-session` entry point: one parser, subcommands in app/commands, one-line errors."""

from __future__ import annotations

import os
import sys

from app import exit_codes
from app.arguments import Parser, UsageError
from app.commands import rig, sim


def build_parser() -> Parser:
    parser = Parser(prog="exo-session", description="Tendon-glide rehabilitation on a soft hand exoskeleton.")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND")
    sim.register(commands)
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
    except KeyboardInterrupt:
        print("exo-session: interrupted", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    except Exception as error:  # a traceback in front of a user is a bug: one line instead
        if os.environ.get("EXO_SESSION_DEBUG"):
            raise
        print(f"exo-session: unexpected {type(error).__name__}: {error} (EXO_SESSION_DEBUG=1 shows details)", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE


if __name__ == "__main__":
    sys.exit(main())
