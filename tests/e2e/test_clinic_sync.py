"""Home and clinic end to end, on real parts: the clinic's record on the suite's PostgreSQL behind
`exo-session server` (its own process, uvicorn, TLS from a throwaway CA), two homes with their own
SQLite records enrolled for pat-a and pat-b with codes made at the clinic, and every step as the
people involved take it: `device enrol-code`, `enrol`, `assign`, `sync`, `run`, `export`.

A home's export and the clinic's of the same patient must agree on everything, samples included,
but what belongs to one record:
- row ids (`id` and the `*_id` columns that point at them): each record numbers its own rows; the
  rows come in the same order, and the sessions' and assignments' `global_id` shows they are the
  same rows (a protocol version is the same by its `content_sha256`);
- the patient's `notes` (clinic only: never sent home) and `created_at` (each record's own: the
  clinic's when the patient was added, the home's when its first sync brought the profile);
- the audit log: each record audits its own writes (at home the session's recorder and the sync's
  marks, at the clinic the pushing device).
At home nobody can sign in for an identifying export (the clinicians come without a passphrase),
so the home's is written by db.export.export_patient, the function the command calls; the
de-identified ones are the command's on both sides.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import re
import shutil
import signal
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.engine import Engine

from app.tui.patient_app import make_patient_app
from app.tui.settings import AppSettings
from db.accounts import set_up_first_admin
from db.audit import record_session
from db.database import open_database
from db.devices import list_devices
from db.export import export_patient
from db.models import AuditEntry, Patient, TherapySession
from db.progress import patient_progress
from db.store import add_patient, record_comfort
from db.sync import SYNC_ACTOR
from protocols import protocol_to_toml, resolve_protocol, validate_protocol
from tests.app import clinic_world
from tests.app.apps_support import PacedClock, Rigs, running, text_of
from tests.app.clinic_world import HANG_S, PATIENT_A, PATIENT_B, run_session, start_server_process
from tests.app.clinician_records import JANE, JANE_NAME, JANE_PASSPHRASE
from tests.cli import run_cli, run_signed
from tests.conftest import new_postgres_database
from tests.e2e.test_clinic_sync_faults import chunks_by_session
from tests.throwaway_tls import free_port

tls, short_protocol_file = clinic_world.tls, clinic_world.short_protocol_file

NOTES = {PATIENT_A: "Flexor tendon repair, zone II; watch the PIP.", PATIENT_B: "Stiff after a distal radius fracture."}
#: Each patient's prescription: another protocol and another schedule, so a mix-up shows.
PRESCRIBED = {
    PATIENT_A: ("glide-short-a", "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0", "Europe/Paris"),
    PATIENT_B: ("glide-short-b", "FREQ=DAILY;BYHOUR=10;BYMINUTE=30", "America/New_York"),
}
SESSIONS = {PATIENT_A: 2, PATIENT_B: 1}


def protocol_file(folder: Path, base: Path, name: str, rest_s: float) -> Path:
    data = resolve_protocol(str(base)).model_dump(mode="json")
    data.update(name=name, rest_s=rest_s)
    path = folder / f"{name}.toml"
    path.write_text(protocol_to_toml(validate_protocol(data, "test")))
    return path


def global_ids(engine: Engine, patient: str) -> list[str]:
    with record_session(engine) as orm:
        return list(
            orm.scalars(
                select(TherapySession.global_id)
                .join(Patient, Patient.id == TherapySession.patient_id)
                .where(Patient.identifier == patient)
                .order_by(TherapySession.started_at)
            )
        )


def review(engine: Engine, patient: str) -> list[dict[str, Any]]:
    """What the therapist's review shows of each session (db.progress, as app/tui/components/review.py
    reads it), the session named by its global id."""
    progress = patient_progress(engine, patient, datetime(1970, 1, 1, tzinfo=UTC), datetime.now(UTC) + timedelta(1))
    with record_session(engine) as orm:
        named = dict(orm.execute(select(TherapySession.id, TherapySession.global_id)).all())
    return [dataclasses.asdict(s) | {"session_id": named[s.session_id]} for s in progress.sessions]


def audit_actors(engine: Engine, table: str, row_ids: list[int]) -> set[str]:
    with record_session(engine) as orm:
        rows = orm.scalars(
            select(AuditEntry.actor).where(AuditEntry.table_name == table, AuditEntry.row_id.in_(map(str, row_ids)))
        )
        return set(rows)


def session_ids(engine: Engine, patient: str) -> list[int]:
    with record_session(engine) as orm:
        return list(
            orm.scalars(
                select(TherapySession.id)
                .join(Patient, Patient.id == TherapySession.patient_id)
                .where(Patient.identifier == patient)
            )
        )


def comparable(document: dict[str, Any]) -> dict[str, Any]:
    """The export without what is one record's own (the module's docstring), each row id replaced by
    the row's place in its table: the rows come in the same order from every record, so the sessions'
    and assignments' `global_id`, compared as any column, shows they are the same rows."""
    place = {
        t: {r["id"]: n for n, r in enumerate(document[t])} for t in ("protocol_versions", "assignments", "sessions")
    }
    refers = {"protocol_version_id": "protocol_versions", "assignment_id": "assignments", "session_id": "sessions"}

    def mapped(row: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in row.items() if k != "id"}
        for column, table in refers.items():
            if out.get(column) is not None:
                out[column] = place[table][out[column]]
        return out

    tables = {
        name: [mapped(r) for r in rows]
        for name, rows in document.items()
        if isinstance(rows, list) and name not in ("audit_log", "patient")
    }
    (patient,) = document["patient"]
    tables["patient"] = [{k: v for k, v in patient.items() if k not in ("notes", "created_at")}]
    return {k: v for k, v in document.items() if not isinstance(v, list)} | tables


def export_command(capsys, db: str, patient: str, path: Path, *options: str) -> dict[str, Any]:
    """`exo-session export --format json --samples`, ot-jane signed in unless --deidentify."""
    argv = ("export", "--patient", patient, "--format", "json", "--samples", *options, "-o", path, "--db", db)
    ran = run_cli(capsys, *argv) if "--deidentify" in options else run_signed(capsys, JANE_PASSPHRASE, *argv)
    assert ran.returncode == 0, ran.stderr
    return json.loads(path.read_text())


def test_two_homes_enrol_sync_their_prescriptions_run_push_and_the_clinic_holds_exactly_their_sessions(
    postgres_server, migrated_postgres_template, migrated_template, tls, short_protocol_file, tmp_path, capsys
):
    clinic_url = new_postgres_database(postgres_server, migrated_postgres_template)
    clinic = open_database(clinic_url)
    set_up_first_admin(clinic, JANE, JANE_NAME, JANE_PASSPHRASE)
    add_patient(clinic, PATIENT_A, "Ann Able", affected_hand="right", notes=NOTES[PATIENT_A], actor=JANE)
    add_patient(clinic, PATIENT_B, "Ben Baker", affected_hand="left", notes=NOTES[PATIENT_B], actor=JANE)
    protocols = {
        p: protocol_file(tmp_path, short_protocol_file, name, rest_s)
        for (p, (name, _, _)), rest_s in zip(PRESCRIBED.items(), (2, 3), strict=True)
    }
    homes = {p: f"sqlite:///{tmp_path / f'home-{p}.db'}" for p in PRESCRIBED}
    for url in homes.values():
        shutil.copyfile(migrated_template, url.removeprefix("sqlite:///"))
    port, log = free_port(), tmp_path / "server.log"
    server = start_server_process(clinic_url, port, tls, log)
    url = f"https://127.0.0.1:{port}"
    try:
        for patient, home in homes.items():  # the clinician makes a code; the patient enrols with it
            made = run_signed(capsys, JANE_PASSPHRASE, "device", "enrol-code", "--patient", patient, "--db", clinic_url)
            assert made.returncode == 0, made.stderr
            (code,) = re.findall(rf"enrolment code for patient {patient}: (\S+)", made.stdout)
            enrolled = run_cli(
                capsys, "enrol", "--server", url, "--code", code, "--ca-file", tls.ca_file,
                "--label", f"{patient}'s laptop", "--db", home,
            )  # fmt: skip
            assert (enrolled.returncode, enrolled.stderr) == (0, "")
            assert f"for patient {patient}" in enrolled.stdout
        devices = {d.patient_identifier: d.id for d in list_devices(clinic)}
        assert sorted(devices) == [PATIENT_A, PATIENT_B]

        for patient, (_, rrule, zone) in PRESCRIBED.items():  # prescribed after enrolment, at the clinic
            assigned = run_signed(
                capsys, JANE_PASSPHRASE, "assign", "--patient", patient, "--protocol", protocols[patient],
                "--rrule", rrule, "--timezone", zone, "--db", clinic_url,
            )  # fmt: skip
            assert assigned.returncode == 0, assigned.stderr
        for home in homes.values():
            pulled = run_cli(capsys, "sync", "--db", home)
            assert pulled == (
                0,
                "no new sessions to sync, prescriptions updated (1 prescription, 1 protocol version)\n",
                "",
            )

        for patient, home in homes.items():  # each patient app shows its own prescription today
            other = next(p for p in PRESCRIBED if p != patient)
            today = asyncio.run(home_screen_today(open_database(home), patient))
            assert PRESCRIBED[patient][0] in today and PRESCRIBED[other][0] not in today

        for patient, home in homes.items():  # the sessions, on the simulated finger; a pain rating
            for _ in range(SESSIONS[patient]):
                run_session(home, patient, protocols[patient])
            engine = open_database(home)
            (last, *_) = sorted(session_ids(engine, patient), reverse=True)
            assert record_comfort(engine, last, 3, "a little stiff", actor=f"patient {patient}")
            engine.dispose()
            pushed = run_cli(capsys, "sync", "--db", home)
            assert pushed == (
                0,
                f"synced {SESSIONS[patient]} session{'s' * (SESSIONS[patient] > 1)}, prescriptions up to date\n",
                "",
            )

        for patient, home in homes.items():
            engine = open_database(home)
            # the review at the clinic: this patient's sessions, each as at home, none of the other's
            assert len(review(engine, patient)) == SESSIONS[patient]
            assert review(clinic, patient) == review(engine, patient)
            assert [s["pain"] for s in review(clinic, patient)][-1] == 3  # the comfort report came too
            assert global_ids(clinic, patient) == global_ids(engine, patient)
            # their sample chunks, byte for byte, every seq
            at_home = chunks_by_session(engine)
            assert set(at_home) == set(global_ids(engine, patient))
            assert {g: c for g, c in chunks_by_session(clinic).items() if g in at_home} == at_home
            # each record audits its own writes: at home the recorder's and the sync's, at the clinic the device's
            home_actors = audit_actors(engine, "sessions", session_ids(engine, patient))
            assert home_actors == {os.environ["EXO_SESSION_ACTOR"], SYNC_ACTOR}
            assert audit_actors(clinic, "sessions", session_ids(clinic, patient)) == {f"device {devices[patient]}"}
            engine.dispose()
        assert len(chunks_by_session(clinic)) == sum(SESSIONS.values())

        for patient, home in homes.items():  # the same export at home and at the clinic
            at_clinic = export_command(capsys, clinic_url, patient, tmp_path / f"clinic-{patient}.json")
            # at home nobody can sign in for it: what the command would write (the module's docstring)
            engine = open_database(home)
            path = export_patient(engine, patient, "json", tmp_path / f"home-{patient}.json", with_samples=True)
            engine.dispose()
            at_home = json.loads(path.read_text())
            assert len(at_home["sessions"]) == SESSIONS[patient] and len(at_home["samples"]) > 1000
            assert [r["global_id"] for r in at_home["sessions"]] == global_ids(clinic, patient)
            assert [r["notes"] for r in at_clinic["patient"]] == [NOTES[patient]]
            assert [r["notes"] for r in at_home["patient"]] == [None]  # clinic only: never sent home
            assert at_home["audit_log"] and at_clinic["audit_log"]
            assert comparable(at_home) == comparable(at_clinic)
            anonymous = [
                export_command(capsys, db, patient, tmp_path / f"{where}-{patient}-anon.json", "--deidentify")
                for where, db in (("home", home), ("clinic", clinic_url))
            ]
            assert anonymous[0]["sessions"] and comparable(anonymous[0]) == comparable(anonymous[1])
    finally:
        clinic.dispose()
        server.send_signal(signal.SIGTERM)
        server.communicate(timeout=HANG_S)
    assert server.returncode == 0
    assert "Traceback" not in log.read_text()


async def home_screen_today(engine: Engine, patient: str) -> str:
    """The patient app's own factory on the home record, its start's sync with the clinic let end:
    the home screen's "Today's exercise"."""
    clock = PacedClock()
    app = make_patient_app(AppSettings(patient=patient), engine=engine, rig_factory=Rigs(), clock_factory=lambda: clock)
    try:
        async with running(app, clock) as pilot:
            await app.workers.wait_for_complete()
            await pilot.pause()
            assert text_of(app, "#sync").startswith("Last synced with your clinic today at ")
            assert text_of(app, "#greeting").endswith(f", {'Ann' if patient == PATIENT_A else 'Ben'}")
            return text_of(app, "#today")
    finally:
        engine.dispose()
