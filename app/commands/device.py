"""`exo-session device enrol-code | list | revoke`: the patients' home devices, at the clinic (docs/server.md)."""

from __future__ import annotations

import argparse
import json
from datetime import datetime

from app import exit_codes
from app.clinician_login import signed_in
from app.printable import printable
from app.record_options import open_record
from db.devices import list_devices, new_enrolment_code, revoke_device
from db.errors import NotFoundError
from db.store import get_patient


def _local(at: datetime | None) -> str:
    """A time as the clinic's computer shows it, with its UTC offset."""
    return at.astimezone().strftime("%Y-%m-%d %H:%M %z") if at else "—"


def run_enrol_code(args: argparse.Namespace) -> int:
    engine = open_record(args)
    get_patient(engine, args.patient)  # an unknown patient is said before the passphrase is asked
    prog = "exo-session device enrol-code"
    with signed_in(engine, args, prog, f"enrolment code for patient {args.patient}") as signer:
        code = new_enrolment_code(engine, signer, args.patient)
    print(f"enrolment code for patient {code.patient_identifier}: {code.code}")
    print(
        f"  single use, expires {_local(code.expires_at)}; at home: exo-session enrol --server URL --code {code.code}"
    )
    return exit_codes.OK


def run_list(args: argparse.Namespace) -> int:
    devices = list_devices(open_record(args), args.patient)
    if args.json:
        print(
            json.dumps(
                {
                    "devices": [
                        {
                            "id": d.id,
                            "patient": d.patient_identifier,
                            "label": d.label,
                            "state": d.state,
                            "enrolled_at": d.enrolled_at.isoformat(),
                            "enrolled_by": d.enrolled_by,
                            "revoked_at": d.revoked_at.isoformat() if d.revoked_at else None,
                            "revoked_by": d.revoked_by,
                            "last_seen_at": d.last_seen_at.isoformat() if d.last_seen_at else None,
                            "last_push_at": d.last_push_at.isoformat() if d.last_push_at else None,
                        }
                        for d in devices
                    ]
                },
                sort_keys=True,
            )
        )
        return exit_codes.OK
    if not devices:
        print("no devices enrolled yet: make a code with `exo-session device enrol-code --patient ID`")
        return exit_codes.OK
    width = max(len("patient"), *(len(d.patient_identifier) for d in devices))
    print(f"{'ID':>4}  {'patient'.ljust(width)}  state    {'enrolled':22}  {'last seen':22}  {'last push':22}  label")
    for d in devices:
        print(
            f"{d.id:>4}  {d.patient_identifier.ljust(width)}  {d.state:7}  {_local(d.enrolled_at):22}  "
            f"{_local(d.last_seen_at):22}  {_local(d.last_push_at):22}  {printable(d.label)}"
        )
    return exit_codes.OK


def run_revoke(args: argparse.Namespace) -> int:
    engine = open_record(args)
    if all(d.id != args.device_id for d in list_devices(engine)):  # said before the passphrase is asked
        raise NotFoundError(f"device {args.device_id}: no such device (exo-session device list shows them)")
    with signed_in(engine, args, "exo-session device revoke", f"revoked device {args.device_id}") as signer:
        revoke_device(engine, signer, args.device_id)
    print(f"revoked device {args.device_id}: its token is refused from now on (a new code enrols it again)")
    return exit_codes.OK
