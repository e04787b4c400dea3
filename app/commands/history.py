"""`exo-session history --patient ID`: a patient's sessions, newest last.

The table's days and times are the patient's (db.schedule.patient_zone), as are --from and
--to; the JSON's timestamps are ISO 8601 in UTC, with their offset.
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime

from app import exit_codes
from app.printable import printable
from app.record_options import check_date_range, open_record
from db.progress import session_progress
from db.schedule import local_days, patient_zone
from db.store import patient_sessions


def session_json(row) -> dict:
    progress = session_progress(row)
    return {
        "id": row.id,
        "status": row.status or "recording",
        "scheduled_at": _iso(row.scheduled_at),
        "started_at": _iso(row.started_at),
        "ended_at": _iso(row.ended_at),
        "sample_count": row.sample_count,
        "recorded_s": row.recorded_s,
        "protocol": row.protocol_version.name,
        "protocol_version": row.protocol_version.version,
        "rig": row.rig,
        "controller": row.controller,
        "total_passive_motion_deg": progress.total_passive_motion_deg,
        "tracking_error_deg": row.tracking_error_deg,
        "pain": progress.pain,
    }


def _iso(value: datetime | None) -> str | None:
    return value.isoformat() if value else None


def run(args: argparse.Namespace) -> int:
    check_date_range(args, "exo-session history")
    engine = open_record(args)
    zone = patient_zone(engine, args.patient)
    sessions = patient_sessions(engine, args.patient, *local_days(args.first, args.last, zone))
    if args.json:
        print(json.dumps({"patient": args.patient, "sessions": [session_json(s) for s in sessions]}, sort_keys=True))
        return exit_codes.OK
    if not sessions:
        print(f"patient {args.patient} has no sessions in this period")
        return exit_codes.OK
    started = f"started ({zone.key})"
    width = max(16, len(started))
    print(f"{'id':>6}  {started:{width}}  {'minutes':>7}  {'status':11}  {'samples':>8}  {'total passive':>13}  pain")
    for s in sessions:
        item = session_json(s)
        minutes = f"{s.recorded_s / 60:.1f}" if s.recorded_s else "—"
        motion = item["total_passive_motion_deg"]
        total = "—" if motion is None else f"{motion:.0f}°"
        pain = "—" if item["pain"] is None else str(item["pain"])
        when = s.started_at.astimezone(zone).strftime("%Y-%m-%d %H:%M")
        print(
            f"{s.id:>6}  {when:{width}}  {minutes:>7}  {printable(item['status']):11}  {s.sample_count:>8}  {total:>13}  {pain}"
        )
    return exit_codes.OK
