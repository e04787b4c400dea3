"""`exo-session server`: the clinic server on this record, over HTTPS (docs/server.md)."""

from __future__ import annotations

import argparse

from app import exit_codes
from app.output import check_output_path
from app.record_options import open_record
from app.server.serve import check_tls, serve

PROG = "exo-session server"


def run(args: argparse.Namespace) -> int:
    host, port = args.listen
    check_tls(host, args.tls_cert, args.tls_key, PROG)  # before the record is opened (and maybe migrated)
    if args.log:  # appended to, line by line: never the record, its -wal or any other database
        check_output_path(args.log, "--log", getattr(args, "db", None))
    engine = open_record(args)
    try:
        serve(
            engine, host, port, args.tls_cert, args.tls_key, args.log, prog=PROG, rate_per_minute=args.rate_per_minute
        )
    finally:
        engine.dispose()
    return exit_codes.OK
