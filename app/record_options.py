"""What the record's subcommands share: the --db option, the clinician's login options, opening the database, dates."""

from __future__ import annotations

import argparse

from app.arguments import UsageError, calendar_date

DB_HELP = "database URL: sqlite:///FILE or postgresql+psycopg://USER@HOST/NAME (default: EXO_SESSION_DB, else SQLite in the user data folder)"


def add_database_option(parser: argparse.ArgumentParser) -> None:
    # SUPPRESS: an unset --db after the command must not overwrite one given before it
    # (`exo-session --db URL therapist`); argparse copies a subparser's defaults over the parent's.
    parser.add_argument("--db", metavar="URL", default=argparse.SUPPRESS, help=DB_HELP)


def add_login_options(parser: argparse.ArgumentParser, who: str = "the clinician doing this") -> None:
    """--clinician and --passphrase-stdin of a command that asks a clinician's passphrase (app/clinician_login.py)."""
    parser.add_argument(
        "--clinician", metavar="ID", help=f"{who}, who gives their passphrase (default: the record's only active one)"
    )
    parser.add_argument(
        "--passphrase-stdin",
        action="store_true",
        help="read the passphrase from standard input, one line each (for scripts), instead of asking at the terminal",
    )


def open_record(args: argparse.Namespace, *, migrate: bool = True, sweep: bool = True):
    from db.database import open_database  # SQLAlchemy: when a command opens the record, not at every start

    return open_database(getattr(args, "db", None), migrate=migrate, sweep=sweep)


DAY_HELP = "day, inclusive, in the patient's time zone (their newest assignment's; UTC if none)"


def add_date_range_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from", dest="first", type=calendar_date, metavar="YYYY-MM-DD", help=f"first {DAY_HELP}")
    parser.add_argument(
        "--to", dest="last", type=calendar_date, metavar="YYYY-MM-DD", help=f"last {DAY_HELP}; default: today"
    )


def check_date_range(args: argparse.Namespace, prog: str) -> None:
    if args.first and args.last and args.first > args.last:
        raise UsageError(f"{prog}: --from {args.first} is after --to {args.last}")
