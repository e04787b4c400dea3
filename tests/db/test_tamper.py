"""The tamper campaign: a prescription changed in the database, not in the therapist's app, never moves a finger.

Each tampering is made with SQL straight on the tables (as anyone who owns the file can), on
SQLite and on PostgreSQL. Then the patient's session is started the way `exo-session run
--patient` starts it, with the simulated finger behind a rig that logs every call: it must be
refused before the rig is started or commanded, with one plain line for the patient, exit 2,
and a "refused" row in the audit log saying why. The untouched record runs (the control).
"""

from __future__ import annotations

import base64
import json
import shutil
import tomllib
from datetime import UTC, datetime

import pytest
from sqlalchemy import select, text

import app.commands.run
from app.cli import main
from db.accounts import add_account, authenticate, set_up_first_admin
from db.audit import record_session
from db.database import open_database
from db.models import Assignment, AuditEntry, ClinicianKey, TherapySession
from db.prescriptions import PATIENT_MESSAGE, assignment_statement, content_sha256, key_statement
from db.store import add_patient, prescribe_protocol, store_protocol_version
from protocols import signing, validate_protocol
from protocols.files import protocol_to_toml
from tests.conftest import new_postgres_database
from tests.db.test_record_faults import DRILL

DRILL_CONTENT = json.loads(validate_protocol(tomllib.loads(DRILL), "drill").model_dump_json())
SINCE = datetime(2020, 1, 1, tzinfo=UTC)


def _version(content: dict, **changes) -> dict:
    return json.loads(json.dumps(content)) | changes


def _populate(engine) -> dict:
    """An admin; Bob, who prescribed the drill to p-1 and stored its version 2; patient p-2."""
    admin, _ = set_up_first_admin(engine, "ot-admin", "Ada Admin", "admin passphrase")
    add_account(engine, admin, "ot-bob", "Bob Example, OT", "bob passphrase")
    bob = authenticate(engine, "ot-bob", "bob passphrase")
    add_patient(engine, "p-1", "Ann Example")
    other = add_patient(engine, "p-2", "Ben Example")
    row = prescribe_protocol(engine, "p-1", "fault-drill", 1, DRILL_CONTENT, "FREQ=DAILY", SINCE, signer=bob)
    v2 = store_protocol_version(engine, "fault-drill", 2, _version(DRILL_CONTENT, version=2, rest_s=2.0), signer=bob)
    return {
        "assignment": row.id,
        "v1": row.protocol_version_id,
        "v2": v2.id,
        "p2": other.id,
        "bob_key": bob.key_id,
        "admin_key": admin.key_id,
    }


@pytest.fixture(scope="module")
def sqlite_prescribed(migrated_template, tmp_path_factory):
    path = tmp_path_factory.mktemp("tamper") / "record.db"
    shutil.copyfile(migrated_template, path)
    engine = open_database(f"sqlite:///{path}", sweep=False)
    ids = _populate(engine)
    engine.dispose()
    return path, ids


@pytest.fixture(scope="module")
def postgres_prescribed(postgres_server, migrated_postgres_template):
    engine = open_database(new_postgres_database(postgres_server, migrated_postgres_template), sweep=False)
    ids = _populate(engine)
    engine.dispose()  # a template must have no connection open
    return engine.url.database, ids


@pytest.fixture(params=["sqlite", "postgresql"])
def prescribed(request, tmp_path):
    """(an engine on a copy of the module's prescribed record on this backend, its row IDs)."""
    if request.param == "sqlite":
        path, ids = request.getfixturevalue("sqlite_prescribed")
        shutil.copyfile(path, tmp_path / "record.db")
        url = f"sqlite:///{tmp_path / 'record.db'}"
    else:
        template, ids = request.getfixturevalue("postgres_prescribed")
        url = new_postgres_database(request.getfixturevalue("postgres_server"), template)
    engine = open_database(url)
    yield engine, ids
    engine.dispose()


class LoggedRig:
    """The simulated finger, every call to it logged: a refused session must leave the log empty."""

    def __init__(self, rig) -> None:
        self.rig, self.calls = rig, []

    def start(self):
        self.calls.append("start")
        return self.rig.start()

    def write(self, command) -> None:
        self.calls.append("write")
        self.rig.write(command)

    def stop(self) -> None:
        self.calls.append("stop")
        self.rig.stop()

    def __getattr__(self, name):  # read, close, and what the executor asks of the finger
        return getattr(self.rig, name)


@pytest.fixture
def rig_log(monkeypatch) -> list[LoggedRig]:
    rigs = []
    real = app.commands.run._rig

    def logged(args, protocol):
        clock, rig = real(args, protocol)
        rigs.append(LoggedRig(rig))
        return clock, rigs[-1]

    monkeypatch.setattr(app.commands.run, "_rig", logged)
    return rigs


def _run_session(engine, patient: str, content: dict, folder, capsys) -> tuple[int, str]:
    path = folder / f"{content['name']}-{content['version']}.toml"
    path.write_text(protocol_to_toml(validate_protocol(content, "the protocol the patient runs")))
    url = engine.url.render_as_string(hide_password=False)
    code = main(["run", "--protocol", str(path), "--fast", "--patient", patient, "--json", "--db", url])
    return code, capsys.readouterr().err


def _sql(engine, statement: str, **values) -> None:
    with engine.begin() as connection:
        connection.execute(text(statement), values)


def _stored_content(engine, version_id: int) -> dict:
    with engine.connect() as connection:
        raw = connection.execute(text("SELECT content FROM protocol_versions WHERE id = :id"), {"id": version_id})
        value = raw.scalar_one()
    return json.loads(value) if isinstance(value, str) else value


def _set_content(engine, version_id: int, content: dict) -> None:
    cast = "CAST(:content AS json)" if engine.dialect.name == "postgresql" else ":content"
    _sql(
        engine,
        f"UPDATE protocol_versions SET content = {cast} WHERE id = :id",
        content=json.dumps(content),
        id=version_id,
    )


def _true(engine) -> str:
    return "1" if engine.dialect.name == "sqlite" else "true"


# --- the tamperings: each changes the record and says which session the patient then starts ------------


def wider_range_limits(engine, ids):
    content = _stored_content(engine, ids["v1"])
    content["range_limits"]["pip"]["max_deg"] = 110.0
    _set_content(engine, ids["v1"], content)
    return "p-1", content, "protocol fault-drill version 1: its signature does not verify"


def a_steps_targets(engine, ids):
    content = _stored_content(engine, ids["v1"])
    content["steps"][0]["targets"] = {"mcp_deg": 80.0, "pip_deg": 96.0, "dip_deg": None}
    _set_content(engine, ids["v1"], content)
    return "p-1", content, "protocol fault-drill version 1: its signature does not verify"


def the_assignments_protocol_version(engine, ids):
    _sql(engine, "UPDATE assignments SET protocol_version_id = :v2 WHERE id = :id", v2=ids["v2"], id=ids["assignment"])
    return "p-1", _stored_content(engine, ids["v2"]), f"assignment {ids['assignment']}: its signature does not verify"


def the_assignments_rule(engine, ids):
    _sql(engine, "UPDATE assignments SET rrule = 'FREQ=HOURLY' WHERE id = :id", id=ids["assignment"])
    return "p-1", DRILL_CONTENT, f"assignment {ids['assignment']}: its signature does not verify"


def the_assignments_start(engine, ids):
    _sql(
        engine,
        "UPDATE assignments SET starts_at = :at WHERE id = :id",
        at=datetime(2019, 6, 1, tzinfo=UTC),
        id=ids["assignment"],
    )
    return "p-1", DRILL_CONTENT, f"assignment {ids['assignment']}: its signature does not verify"


def the_assignments_end(engine, ids):
    _sql(
        engine,
        "UPDATE assignments SET ends_at = :at WHERE id = :id",
        at=datetime(2099, 1, 1, tzinfo=UTC),
        id=ids["assignment"],
    )
    return "p-1", DRILL_CONTENT, f"assignment {ids['assignment']}: its signature does not verify"


def the_assignments_patient(engine, ids):
    _sql(engine, "UPDATE assignments SET patient_id = :p2 WHERE id = :id", p2=ids["p2"], id=ids["assignment"])
    return "p-2", DRILL_CONTENT, f"assignment {ids['assignment']}: its signature does not verify"


def a_clinicians_public_key(engine, ids):
    forged = signing.public_key_text(signing.new_private_key())
    _sql(engine, "UPDATE clinician_keys SET public_key = :key WHERE id = :id", key=forged, id=ids["bob_key"])
    return "p-1", DRILL_CONTENT, f"key {ids['bob_key']} of ot-bob: its trust does not verify"


def a_keys_admin_flag(engine, ids):
    _sql(engine, f"UPDATE clinician_keys SET is_admin = {_true(engine)} WHERE id = :id", id=ids["bob_key"])
    return "p-1", DRILL_CONTENT, f"key {ids['bob_key']} of ot-bob: its trust does not verify"


def a_keys_trust_signature(engine, ids):
    other = base64.b64encode(bytes(64)).decode("ascii")
    _sql(engine, "UPDATE clinician_keys SET trust_signature = :s WHERE id = :id", s=other, id=ids["bob_key"])
    return "p-1", DRILL_CONTENT, f"key {ids['bob_key']} of ot-bob: its trust does not verify"


def the_assignments_signature_deleted(engine, ids):
    _sql(engine, "UPDATE assignments SET signature = NULL WHERE id = :id", id=ids["assignment"])
    return "p-1", DRILL_CONTENT, f"assignment {ids['assignment']}: its signature does not verify"


def the_assignment_made_unsigned(engine, ids):
    _sql(
        engine, "UPDATE assignments SET signature = NULL, signed_by_key_id = NULL WHERE id = :id", id=ids["assignment"]
    )
    return "p-1", DRILL_CONTENT, f"assignment {ids['assignment']}: not signed"


def the_versions_signature_deleted(engine, ids):
    _sql(engine, "UPDATE protocol_versions SET signature = NULL WHERE id = :id", id=ids["v1"])
    return "p-1", DRILL_CONTENT, "protocol fault-drill version 1: its signature does not verify"


def a_second_root_key_that_signs_a_changed_rule(engine, ids):
    """The attacker's own self-signed key, and the prescription re-signed with it after its change."""
    _sql(
        engine,
        "INSERT INTO clinicians (identifier, name, created_at, failed_logins) VALUES ('me', 'Me', :at, 0)",
        at=SINCE,
    )
    own = signing.new_private_key()
    statement = {"clinician": "me", "public_key": signing.public_key_text(own), "admin": True, "trusted_by": None}
    _sql(
        engine,
        "INSERT INTO clinician_keys (clinician_id, public_key, sealed_private_key, is_admin, trust_signature, created_at) "
        f"SELECT id, :key, '', {_true(engine)}, :trust, :at FROM clinicians WHERE identifier = 'me'",
        key=statement["public_key"],
        trust=signing.sign(own, "key-trust", statement),
        at=SINCE,
    )
    _sql(engine, "UPDATE assignments SET rrule = 'FREQ=HOURLY' WHERE id = :id", id=ids["assignment"])
    with record_session(engine) as orm:
        key = orm.scalar(select(ClinicianKey).where(ClinicianKey.public_key == statement["public_key"]))
        signature = signing.sign(own, "assignment", assignment_statement(orm, orm.get(Assignment, ids["assignment"])))
        key_id = key.id
        assert signing.verify(key.public_key, "key-trust", key_statement(orm, key), key.trust_signature)
    _sql(
        engine,
        "UPDATE assignments SET signature = :s, signed_by_key_id = :k WHERE id = :id",
        s=signature,
        k=key_id,
        id=ids["assignment"],
    )
    return "p-1", DRILL_CONTENT, "the record has 2 root keys, not one"


def the_digest_column_set_to_a_stronger_protocols(engine, ids):
    """The stored content is left as signed; only its digest column is made that of a stronger
    protocol of the same name and version, which the patient then runs from a file."""
    stronger = _version(DRILL_CONTENT, max_joint_speed_deg_s=60.0)
    digest = content_sha256("fault-drill", 1, stronger)
    _sql(engine, "UPDATE protocol_versions SET content_sha256 = :d WHERE id = :id", d=digest, id=ids["v1"])
    return "p-1", stronger, "protocol fault-drill version 1: not the content prescribed"


TAMPERINGS = [
    wider_range_limits,
    a_steps_targets,
    the_assignments_protocol_version,
    the_assignments_rule,
    the_assignments_start,
    the_assignments_end,
    the_assignments_patient,
    a_clinicians_public_key,
    a_keys_admin_flag,
    a_keys_trust_signature,
    the_assignments_signature_deleted,
    the_assignment_made_unsigned,
    the_versions_signature_deleted,
    a_second_root_key_that_signs_a_changed_rule,
    the_digest_column_set_to_a_stronger_protocols,
]


def _refusals(engine) -> list[dict]:
    with record_session(engine) as orm:
        return [e.changes for e in orm.scalars(select(AuditEntry).where(AuditEntry.action == "refused"))]


def _sessions(engine) -> int:
    with engine.connect() as connection:
        return len(connection.execute(select(TherapySession.id)).all())


@pytest.mark.parametrize("tamper", TAMPERINGS, ids=lambda t: t.__name__)
def test_a_prescription_changed_in_the_database_is_refused_before_the_rig_is_commanded(
    prescribed, tamper, rig_log, tmp_path, capsys
):
    engine, ids = prescribed
    patient, content, why = tamper(engine, ids)
    code, err = _run_session(engine, patient, content, tmp_path, capsys)
    assert (code, err.strip()) == (2, f"exo-session run: {PATIENT_MESSAGE}")
    assert [rig.calls for rig in rig_log] == [[]]
    (refused,) = _refusals(engine)
    assert why in refused["why"]
    assert _sessions(engine) == 0


def test_the_untouched_prescription_runs_and_the_log_sees_the_rig_commanded(prescribed, rig_log, tmp_path, capsys):
    engine, _ = prescribed
    code, err = _run_session(engine, "p-1", DRILL_CONTENT, tmp_path, capsys)
    assert (code, err) == (0, "")
    (rig,) = rig_log
    assert rig.calls[0] == "start" and rig.calls.count("write") > 1000
    assert _refusals(engine) == [] and _sessions(engine) == 1
