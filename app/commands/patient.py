"""`exo-session patient add | list | show`: the people whose sessions are recorded (a clinician adds them)."""

from __future__ import annotations

import argparse
import json
from zoneinfo import ZoneInfo

from app import exit_codes
from app.clinician_login import signed_in
from app.printable import printable
from app.record_options import open_record
from db.progress import session_progress
from db.store import add_patient, get_patient, list_patients, patient_assignments, patient_sessions


def run_add(args: argparse.Namespace) -> int:
    engine = open_record(args)
    with signed_in(engine, args, "exo-session patient add", f"added patient {args.identifier}") as signer:
        patient = add_patient(
            engine, args.identifier, args.name, args.birth_date, args.hand, args.notes, actor=signer.clinician
        )
    print(f"added patient {patient.identifier} ({printable(patient.name)})")
    return exit_codes.OK


def _patient_json(patient) -> dict:
    return {
        "id": patient.identifier,
        "name": patient.name,
        "birth_date": patient.birth_date.isoformat() if patient.birth_date else None,
        "hand": patient.affected_hand,
        "notes": patient.notes,
        "created_at": patient.created_at.isoformat(),
    }


def run_list(args: argparse.Namespace) -> int:
    patients = list_patients(open_record(args))
    if args.json:
        print(json.dumps({"patients": [_patient_json(p) for p in patients]}, sort_keys=True))
        return exit_codes.OK
    if not patients:
        print("no patients yet: add one with `exo-session patient add ID --name NAME`")
        return exit_codes.OK
    width = max(len(p.identifier) for p in patients)
    print(f"{'ID'.ljust(width)}  hand   birth date  name")
    for p in patients:
        born = p.birth_date.isoformat() if p.birth_date else "—"
        print(f"{p.identifier.ljust(width)}  {(p.affected_hand or '—').ljust(5)}  {born:10}  {printable(p.name)}")
    return exit_codes.OK


def run_show(args: argparse.Namespace) -> int:
    engine = open_record(args)
    patient = get_patient(engine, args.identifier)
    sessions = patient_sessions(engine, args.identifier)
    assignments = [(a, a.protocol_version) for a in patient_assignments(engine, args.identifier)]
    latest = session_progress(sessions[-1]) if sessions else None
    if args.json:
        out = _patient_json(patient) | {
            "assignments": [
                {
                    "id": a.id,
                    "protocol": p.name,
                    "version": p.version,
                    "rrule": a.rrule,
                    "timezone": a.timezone,
                    "starts_at": a.starts_at.isoformat(),
                    "ends_at": a.ends_at.isoformat() if a.ends_at else None,
                }
                for a, p in assignments
            ],
            "session_count": len(sessions),
            "latest_session": latest.as_dict() if latest else None,
        }
        print(json.dumps(out, sort_keys=True))
        return exit_codes.OK
    print(f"{patient.identifier}: {printable(patient.name)}")
    print(
        f"  birth date {patient.birth_date.isoformat() if patient.birth_date else '—'}, affected hand {patient.affected_hand or '—'}"
    )
    if patient.notes:
        print(f"  notes: {printable(patient.notes)}")
    for a, p in assignments:
        zone = ZoneInfo(a.timezone)
        until = f" until {a.ends_at.astimezone(zone).date().isoformat()}" if a.ends_at else ""
        print(
            f"  assignment {a.id}: {printable(p.name)} v{p.version}, {printable(a.rrule)} ({printable(a.timezone)}) "
            f"from {a.starts_at.astimezone(zone).date().isoformat()}{until}"
        )
    if not assignments:
        print("  no assignment yet")
    print(f"  {len(sessions)} sessions")
    if latest:
        motion = latest.total_passive_motion_deg
        total = "—" if motion is None else f"{motion:.0f}°"
        print(
            f"  latest: {latest.started_at.isoformat(timespec='minutes')} {printable(latest.status or 'recording')}, "
            f"total passive motion {total}, "
            f"pain {latest.pain if latest.pain is not None else '—'}"
        )
    return exit_codes.OK
