"""`exo-session clinician add | list | disable | enable | unlock | reset`: who may change the record.

The record's first clinician is added with --admin and no other passphrase (the root of its
trust, db/accounts.py); every later change is an admin's, who logs in for it
(app/clinician_login.py). New passphrases are asked twice and checked before anything is written.
"""

from __future__ import annotations

import argparse
import json

from app import exit_codes
from app.arguments import UsageError
from app.clinician_login import CommandLogin, PassphraseReader, signed_in
from app.printable import printable
from app.record_options import open_record
from db.accounts import accounts, add_account, is_set_up, reset_passphrase, set_disabled, set_up_first_admin, unlock

ADD = "exo-session clinician add"


def run_add(args: argparse.Namespace) -> int:
    engine = open_record(args)
    if not is_set_up(engine):
        return _set_up_first_admin(engine, args)
    login = CommandLogin(engine, args, ADD)
    passphrase = login.reader.new_passphrase(args.identifier)
    with login.signed_in(f"added {args.identifier}") as admin:
        account = add_account(engine, admin, args.identifier, args.name, passphrase, args.admin)
    print(f"clinician {account.identifier} added" + (" (admin)" if account.is_admin else ""))
    return exit_codes.OK


def _set_up_first_admin(engine, args: argparse.Namespace) -> int:
    if not args.admin:
        raise UsageError(f"{ADD}: the first clinician must be an admin: add --admin")
    if args.clinician:
        raise UsageError(f"{ADD}: --clinician: this record has no clinician yet to act; the first needs none")
    passphrase = PassphraseReader(args, ADD).new_passphrase(args.identifier)
    admin, resigned = set_up_first_admin(engine, args.identifier, args.name, passphrase)
    signed = f"; {resigned} prescriptions made before signing are now signed by {admin.clinician}" if resigned else ""
    print(f"clinician {admin.clinician} added (admin){signed}")
    return exit_codes.OK


def run_list(args: argparse.Namespace) -> int:
    listed = accounts(open_record(args))
    if args.json:
        rows = [{"id": a.identifier, "name": a.name, "state": a.state, "admin": a.is_admin} for a in listed]
        print(json.dumps({"clinicians": rows}, sort_keys=True))
        return exit_codes.OK
    if not listed:
        print(f"no clinicians yet: add the first with `{ADD} ID --name NAME --admin`")
        return exit_codes.OK
    width = max(len(a.identifier) for a in listed)
    print(f"{'ID'.ljust(width)}  state       admin  name")
    for a in listed:
        print(f"{a.identifier.ljust(width)}  {a.state:10}  {'yes' if a.is_admin else 'no':5}  {printable(a.name)}")
    return exit_codes.OK


def run_disable(args: argparse.Namespace) -> int:
    return _admin_change(
        args, "disable", "disabled", lambda engine, admin: set_disabled(engine, admin, args.identifier, True)
    )


def run_enable(args: argparse.Namespace) -> int:
    return _admin_change(
        args, "enable", "enabled", lambda engine, admin: set_disabled(engine, admin, args.identifier, False)
    )


def run_unlock(args: argparse.Namespace) -> int:
    return _admin_change(args, "unlock", "unlocked", lambda engine, admin: unlock(engine, admin, args.identifier))


def run_reset(args: argparse.Namespace) -> int:
    prog = "exo-session clinician reset"
    engine = open_record(args)
    login = CommandLogin(engine, args, prog)
    passphrase = login.reader.new_passphrase(args.identifier)
    with login.signed_in(f"reset {args.identifier}") as admin:
        reset_passphrase(engine, admin, args.identifier, passphrase)
    print(f"clinician {args.identifier}: new passphrase set (and unlocked)")
    return exit_codes.OK


def _admin_change(args: argparse.Namespace, action: str, done: str, change) -> int:
    engine = open_record(args)
    with signed_in(engine, args, f"exo-session clinician {action}", f"{done} {args.identifier}") as admin:
        change(engine, admin)
    print(f"clinician {args.identifier}: {done}")
    return exit_codes.OK
