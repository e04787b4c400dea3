"""The `exo-session` entry point: parse with the one tree of app/parser.py, dispatch, one-line errors.

With no command it opens the patient app. A handler is imported only when its command runs,
so a start imports what that command needs and nothing else.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from app import exit_codes
from app.arguments import UsageError
from app.parser import APP_OPTIONS, build_parser
from app.printable import printable


def refuse_app_options_with_a_command(args: argparse.Namespace) -> None:
    """The patient app's options go with no command: given before one, they would be ignored
    (`exo-session --patient P run ...` would run unrecorded), so they are refused instead."""
    if args.command is None:
        return
    for flag, dest in APP_OPTIONS:
        if getattr(args, dest) not in (None, False):
            raise UsageError(
                f"exo-session: {flag} before '{args.command}' would be ignored; give the "
                f"command's own options after it (exo-session {args.command} --help)"
            )


def handler_of(args: argparse.Namespace):
    """The function that runs the parsed command: "module:function", imported now."""
    if args.handler is None:  # a command whose action was not given (`exo-session rig`)
        raise UsageError(
            f"{args.action_prog}: choose one of {', '.join(args.action_choices)} "
            f"({args.action_prog} --help says what each does)"
        )
    module, function = args.handler.split(":")
    return getattr(importlib.import_module(module), function)


#: The longest error line said whole (the longest the program writes, a protocol's step off the
#: finger's path in a deep folder, is about half). Past it, its middle is left out (the 10,000
#: characters of a value typed); its start (the command, the option) and its end (what is allowed) stay.
SAID_CHARS = 1000


def say(message: object) -> None:
    """An error as one line on stderr: whatever a user or the record put in it stays on that line."""
    line = printable(message)
    if len(line) > SAID_CHARS:
        half = SAID_CHARS // 2
        line = f"{line[:half]} … ({len(line) - 2 * half:,} characters left out) … {line[-half:]}"
    print(line, file=sys.stderr)


def output_error() -> type[OSError]:
    """protocols.atomic_write.OutputError, imported only when an exception is being matched
    (importing protocols loads pydantic: too slow for every start)."""
    from protocols.atomic_write import OutputError

    return OutputError


def main(argv: list[str] | None = None) -> int:
    from db.errors import RecordError

    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        refuse_app_options_with_a_command(args)
        return handler_of(args)(args)
    except SystemExit as done:  # --help printed: argparse's own exit
        return done.code if isinstance(done.code, int) else exit_codes.OK
    except UsageError as error:
        say(error)
        return exit_codes.BAD_INPUT
    except BrokenPipeError:  # the reader (`| head`) has gone: stop quietly, as other command-line tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return exit_codes.RUNTIME_FAILURE
    except RecordError as error:
        say(f"exo-session: {error}")
        return exit_codes.BAD_INPUT if error.bad_input else exit_codes.RUNTIME_FAILURE
    except KeyboardInterrupt:
        print("exo-session: interrupted", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    except output_error() as error:  # a path refused before writing: 2; a failure while writing: 1
        say(f"exo-session: {error}")
        return exit_codes.BAD_INPUT if error.bad_input else exit_codes.RUNTIME_FAILURE
    except Exception as error:  # a traceback in front of a user is a bug: one line instead
        if os.environ.get("EXO_SESSION_DEBUG"):
            raise
        if type(error).__module__.startswith("sqlalchemy"):  # a driver failure after the database was opened
            first_line = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
            say(f"exo-session: database error: {first_line}")
            return exit_codes.RUNTIME_FAILURE
        say(f"exo-session: unexpected {type(error).__name__}: {error} (EXO_SESSION_DEBUG=1 shows details)")
        return exit_codes.RUNTIME_FAILURE


if __name__ == "__main__":
    sys.exit(main())
