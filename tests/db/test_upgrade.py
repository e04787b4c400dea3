"""A record made before prescriptions were signed (tests/db/fixtures/README.md) upgrades, and its first
admin's set-up signs what it holds: refused before, verified after, its history untouched.

The old record is a SQLite file, so those tests are SQLite only (the suite's PostgreSQL fixtures
give records at the current schema; a record at revision 0002 there would need a row-by-row copy
across the two databases' types). The sync schema's backfill (0004) is shown on both backends, on
a record migrated to 0003 and given rows by SQL.
"""

from __future__ import annotations

import shutil
import uuid
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import func, select, text

from app.tui.patient_data import seed_demo
from db.accounts import RESIGNED_WHY, LoginRefused, accounts, is_set_up, set_up_first_admin
from db.audit import record_session
from db.database import HEAD_REVISION, open_database
from db.demo import DEMO_CLINICIAN
from db.errors import InvalidRecordError
from db.models import Assignment, AuditEntry, ProtocolVersion, SampleChunk, TherapySession
from db.prescriptions import PrescriptionRefused, verified_prescription

OLD_RECORD = Path(__file__).with_name("fixtures") / "demo-record-0002.db"
PATIENT = "demo-001"
JANE_PASSPHRASE = "jane passphrase"  # set in the old therapist app's first start


@pytest.fixture
def engine(tmp_path):
    """The old record, copied (never opened in place) and opened: migrated to the current schema."""
    shutil.copyfile(OLD_RECORD, tmp_path / "record.db")
    engine = open_database(f"sqlite:///{tmp_path / 'record.db'}")
    yield engine
    engine.dispose()


def _prescription(engine):
    """The old prescription as the patient app starts it: its protocol and a time it is in force."""
    with record_session(engine) as orm:
        (row,) = orm.scalars(select(Assignment))
        version = orm.get(ProtocolVersion, row.protocol_version_id)
        return version.name, version.version, version.content, row.starts_at + timedelta(days=1)


def _verify(engine):
    name, version, content, at = _prescription(engine)
    return verified_prescription(engine, PATIENT, name, version, content, at)


def _assignment_id(engine) -> int:
    with engine.connect() as connection:
        return connection.execute(select(Assignment.id)).scalar_one()


def _history(engine) -> dict:
    with engine.connect() as connection:
        sessions = connection.execute(
            select(TherapySession.id, TherapySession.status, TherapySession.sample_count).order_by(TherapySession.id)
        ).all()
        counts = {
            model.__tablename__: connection.execute(select(func.count()).select_from(model)).scalar()
            for model in (Assignment, ProtocolVersion, SampleChunk)
        }
    return {"sessions": sessions, **counts}


def _audit(engine, action: str) -> list[tuple[str, str, dict]]:
    with record_session(engine) as orm:
        entries = orm.scalars(select(AuditEntry).where(AuditEntry.action == action).order_by(AuditEntry.id))
        return [(e.actor, e.table_name, e.changes) for e in entries]


def test_the_old_record_migrates_and_its_unsigned_prescription_is_refused_until_set_up(engine):
    with engine.connect() as connection:
        assert connection.execute(text("SELECT version_num FROM alembic_version")).scalar() == HEAD_REVISION
    assert not is_set_up(engine)
    with pytest.raises(PrescriptionRefused) as refused:
        _verify(engine)
    assert "the record has 0 root keys" in refused.value.reason
    ((actor, table, changes),) = _audit(engine, "refused")
    assert (actor, table) == (f"patient {PATIENT}", "assignments") and changes["why"] == refused.value.reason


@pytest.mark.parametrize(
    "identifier, name, passphrase",
    [("ot-jane", None, JANE_PASSPHRASE), ("ot-new", "New Admin, OT", "a new admin passphrase")],
    ids=["adopting ot-jane", "a new ID"],
)
def test_the_first_admins_set_up_re_signs_the_old_prescription_and_says_so(engine, identifier, name, passphrase):
    history = _history(engine)
    admin, count = set_up_first_admin(engine, identifier, name, passphrase)
    assert count == 2 and admin.is_admin
    resigned = _audit(engine, "re-sign")
    assert sorted(table for _, table, _ in resigned) == ["assignments", "protocol_versions"]
    for actor, _, changes in resigned:
        assert (actor, changes) == (identifier, {"signed_by": identifier, "why": RESIGNED_WHY})
    assert _verify(engine).id == _assignment_id(engine)
    assert _history(engine) == history and len(history["sessions"]) == 4
    assert {a.identifier: (a.state, a.is_admin) for a in accounts(engine)}[identifier] == ("active", True)


def test_adopting_the_old_clinician_takes_her_passphrase_not_a_new_one(engine):
    """Whoever runs the set-up first on an upgraded record must not become Jane with a passphrase of their own."""
    with pytest.raises(LoginRefused, match="ot-jane"):
        set_up_first_admin(engine, "ot-jane", None, "the patient's own passphrase")
    assert not is_set_up(engine)


def test_the_patient_apps_demo_path_gives_an_old_demo_record_its_demo_clinician_who_re_signs(engine):
    history = _history(engine)
    assert seed_demo(engine, PATIENT, datetime.now(UTC)) is False  # the demo patient is there: no new data
    assert is_set_up(engine)
    assert {a.identifier: a.is_admin for a in accounts(engine)}[DEMO_CLINICIAN] is True
    assert {(actor, table) for actor, table, _ in _audit(engine, "re-sign")} == {
        (DEMO_CLINICIAN, "assignments"),
        (DEMO_CLINICIAN, "protocol_versions"),
    }
    assert _verify(engine).id == _assignment_id(engine)
    assert _history(engine) == history


def test_demo_data_never_makes_the_demo_clinician_the_root_of_an_upgraded_record_of_a_real_patient(engine):
    """`--demo` on an old record whose patient is real: demo-ot's passphrase is public."""
    with engine.begin() as connection:
        connection.execute(text("UPDATE patients SET identifier = 'p-real', name = 'Real Patient'"))
    with pytest.raises(InvalidRecordError):
        seed_demo(engine, PATIENT, datetime.now(UTC))
    assert not is_set_up(engine)


def test_the_old_records_sessions_and_prescription_get_global_ids_of_their_own(engine):
    """Schema 0004 (sync): every row made before it has its own uuid4, and a second row cannot take one."""
    with engine.connect() as connection:
        ids = [
            *connection.execute(select(TherapySession.global_id)).scalars(),
            *connection.execute(select(Assignment.global_id)).scalars(),
        ]
    assert len(ids) == 5 and len(set(ids)) == 5
    assert all(str(uuid.UUID(i)) == i for i in ids)


def test_a_record_at_0003_with_data_upgrades_to_global_ids_on_both_backends(database_url):
    from alembic import command
    from sqlalchemy.exc import IntegrityError

    from db.database import alembic_config
    from db.engine import create_record_engine

    old = create_record_engine(database_url)
    at = "'2026-01-05 09:00:00+00:00'"
    with old.begin() as connection:
        command.upgrade(alembic_config(connection), "0003")
        connection.execute(text(f"INSERT INTO patients (identifier, name, created_at) VALUES ('p-1', 'Ann', {at})"))
        connection.execute(
            text(
                "INSERT INTO protocol_versions (name, version, content, content_sha256, created_at) "
                f"VALUES ('drill', 1, '{{}}', 'abc', {at})"
            )
        )
        connection.execute(
            text(
                "INSERT INTO assignments (patient_id, protocol_version_id, rrule, timezone, starts_at, created_at) "
                f"VALUES (1, 1, 'FREQ=DAILY', 'UTC', {at}, {at})"
            )
        )
        for _ in range(3):
            connection.execute(
                text(
                    "INSERT INTO sessions (patient_id, protocol_version_id, started_at, ended_at, status, rig, "
                    "controller, controller_params, controlled_joints, software_version, sample_count) "
                    f"VALUES (1, 1, {at}, {at}, 'completed', 'sim', 'pi', '{{}}', '[]', 'old', 0)"
                )
            )
    old.dispose()
    engine = open_database(database_url)
    try:
        with engine.connect() as connection:
            sessions = connection.execute(select(TherapySession.global_id, TherapySession.synced_at)).all()
            assignment = connection.execute(select(Assignment.global_id)).scalar_one()
        assert len({gid for gid, _ in sessions} | {assignment}) == 4 and {s for _, s in sessions} == {None}
        with pytest.raises(IntegrityError), engine.begin() as connection:
            connection.execute(
                text("UPDATE sessions SET global_id = :gid WHERE id = 2"), {"gid": sessions[0].global_id}
            )
    finally:
        engine.dispose()
