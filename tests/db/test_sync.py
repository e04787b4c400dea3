"""Home and clinic records (db/sync/): prescriptions down, verified against the pinned root; sessions
up in resumable chunk batches, stored once and byte for byte; nothing outside a device's patient.

The clinic runs on both backends (`engine`); the home is always a SQLite file of its own. What
crosses between them goes through JSON, as it does over HTTP (app/server/).
"""

from __future__ import annotations

import json
import math
import re
import shutil
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import func, insert, select, update

from db.accounts import LoginRefused, accounts, authenticate, set_up_first_admin
from db.audit import record_session
from db.database import open_database
from db.devices import device_scope, new_enrolment_code, redeem_code
from db.errors import InvalidRecordError, NotFoundError
from db.models import (
    TABLES_IN_ORDER,
    Assignment,
    AuditEntry,
    ComfortReport,
    ProtocolVersion,
    SafetyEventRow,
    SampleChunk,
    StepResult,
    TherapySession,
)
from db.models import ClinicLink as ClinicLinkRow
from db.prescriptions import NotPrescribedError, PrescriptionRefused, content_sha256, verified_prescription
from db.recorder import SessionRecorder
from db.store import (
    add_patient,
    end_assignment,
    list_patients,
    prescribe_protocol,
    protocol_versions,
    record_comfort,
)
from db.sync import (
    BundleRefused,
    ChunkRecord,
    OutOfScope,
    PrescriptionBundleRefused,
    SessionBound,
    SyncConflict,
    apply_prescription_bundle,
    clinic_link,
    complete_upload,
    link_clinic,
    mark_synced,
    note_sync,
    prescription_bundle,
    session_bundle,
    session_chunks,
    stage_chunks,
    unsynced_sessions,
    upload_state,
)
from protocols import signing
from protocols.records import SafetyAction, SafetyEvent, SessionStatus
from protocols.records import StepResult as StepRecord
from tests.cli import run_cli
from tests.db.conftest import ADMIN, ADMIN_PASSPHRASE
from tests.db.helpers import PROTOCOL, sample

RRULE = "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0"
OTHER_PROTOCOL = {"name": "other-drill", "version": 1, "steps": [{"pose": "fist", "hold_s": 2.0}]}
SAMPLES = 2345  # 24 chunks, the last one part full
BATCH_BYTES = 1200  # about four of these chunks (~270 bytes each): six batches a session


def wire(value):
    """What the other side reads: the value through JSON, as over HTTP."""
    return json.loads(json.dumps(value, allow_nan=False))


def counts(engine) -> dict[str, int]:
    with engine.connect() as connection:
        return {t.name: connection.execute(select(func.count()).select_from(t)).scalar() for t in TABLES_IN_ORDER}


class HomeDevice:
    """A home record enrolled at the clinic for one patient, syncing with it through JSON."""

    def __init__(self, clinic, signer, patient: str, home):
        code = new_enrolment_code(clinic, signer, patient)
        enrolled = redeem_code(clinic, code.code, f"{patient}'s laptop")
        self.clinic, self.home, self.patient = clinic, home, patient
        self.scope = device_scope(clinic, enrolled.token)
        self.link = link_clinic(home, "https://clinic.test", enrolled.token, None, patient, enrolled.root_public_key)

    def pull(self):
        bundle = wire(prescription_bundle(self.clinic, self.scope))
        return apply_prescription_bundle(self.home, bundle, self.link.root_public_key)

    def push(self, global_id: str, batches: int | None = None) -> int:
        """Stage the chunks the clinic lacks, `batches` batches of them at most; the number of batches sent."""
        sent = 0
        while batches is None or sent < batches:
            state = upload_state(self.clinic, self.scope, global_id)
            if state.complete:
                break
            chunks = session_chunks(self.home, global_id, set(state.staged_seqs), BATCH_BYTES)
            if not chunks:
                break
            stage_chunks(self.clinic, self.scope, global_id, [ChunkRecord.from_json(wire(c.to_json())) for c in chunks])
            sent += 1
        return sent

    def complete(self, global_id: str) -> bool:
        return complete_upload(self.clinic, self.scope, wire(session_bundle(self.home, global_id)))


@pytest.fixture
def home(tmp_path, migrated_template):
    shutil.copyfile(migrated_template, tmp_path / "home.db")
    engine = open_database(f"sqlite:///{tmp_path / 'home.db'}")
    yield engine
    engine.dispose()


@pytest.fixture
def clinic(engine, signer):
    """The clinic's record: patients p-1 and p-2, each prescribed a protocol from yesterday on."""
    start = datetime.now(UTC) - timedelta(days=1)
    for patient, protocol in (("p-1", PROTOCOL), ("p-2", OTHER_PROTOCOL)):
        add_patient(engine, patient, f"Patient {patient}", affected_hand="right")
        prescribe_protocol(
            engine, patient, protocol["name"], protocol["version"], protocol, RRULE, start, signer=signer
        )
    return engine


@pytest.fixture
def device(clinic, signer, home):
    return HomeDevice(clinic, signer, "p-1", home)


def _verify_at_home(home, protocol=PROTOCOL):
    return verified_prescription(home, "p-1", protocol["name"], protocol["version"], protocol, datetime.now(UTC))


def test_a_pulled_prescription_verifies_at_home_and_a_second_pull_changes_nothing(device, clinic, signer):
    applied = device.pull()
    assert (applied.clinicians, applied.keys, applied.protocol_versions, applied.assignments) == (1, 1, 1, 1)
    row = _verify_at_home(device.home)
    with clinic.connect() as connection:
        at_clinic = connection.execute(
            select(Assignment.global_id).join(ProtocolVersion).where(ProtocolVersion.name == PROTOCOL["name"])
        ).scalar_one()
    assert row.global_id == at_clinic
    assert device.pull().total == 0
    # nobody logs in at home: the clinician came without a passphrase or a private key
    assert [(a.identifier, a.state) for a in accounts(device.home)] == [(ADMIN, "not set up")]
    with pytest.raises(LoginRefused):
        authenticate(device.home, ADMIN, ADMIN_PASSPHRASE)
    # the other patient's prescription never came
    with pytest.raises(NotPrescribedError, match="no prescription of other-drill"):
        _verify_at_home(device.home, OTHER_PROTOCOL)


def test_a_prescription_ended_at_the_clinic_ends_at_home_after_the_next_pull(device, clinic, signer):
    device.pull()
    row = _verify_at_home(device.home)
    tomorrow = (datetime.now(UTC) + timedelta(days=2)).date()
    end_assignment(clinic, _clinic_assignment_id(clinic), tomorrow, signer=signer)
    assert device.pull().assignments == 1
    assert _verify_at_home(device.home).ends_at is not None and row.ends_at is None


def _prescription_rows(clinic) -> dict[str, list[dict]]:
    """The clinic's prescription tables as a backup holds them (the assignments and their signed sequences)."""
    with clinic.connect() as connection:
        return {
            t.name: [dict(r) for r in connection.execute(select(t)).mappings()]
            for t in TABLES_IN_ORDER
            if t.name in ("assignments", "prescription_sequences")
        }


def _restore(clinic, backup: dict[str, list[dict]], tables: tuple[str, ...]) -> None:
    """Put these tables' rows back as the backup holds them, as a database restore would."""
    with clinic.begin() as connection:
        for table in TABLES_IN_ORDER:
            if table.name in tables:
                for row in backup[table.name]:
                    connection.execute(table.update().where(table.c.id == row["id"]).values(**row))


def _end_tomorrow_and_pull(device, clinic, signer) -> dict[str, list[dict]]:
    """The clinic's prescriptions backed up, then the assignment ended there and at home: the backup."""
    device.pull()
    backup = _prescription_rows(clinic)
    end_assignment(clinic, _clinic_assignment_id(clinic), (datetime.now(UTC) + timedelta(days=2)).date(), signer=signer)
    assert device.pull().assignments == 1
    assert _verify_at_home(device.home).ends_at is not None
    return backup


def test_an_older_signed_assignment_restored_at_the_clinic_is_not_served(device, clinic, signer):
    """Only the row restored: the clinic's latest signed sequence no longer matches it, so it serves nothing."""
    backup = _end_tomorrow_and_pull(device, clinic, signer)
    _restore(clinic, backup, ("assignments",))
    before = counts(device.home)
    with pytest.raises(SyncConflict, match=r"no longer match what a clinician last signed \(sequence 2\)"):
        device.pull()
    assert counts(device.home) == before
    assert _verify_at_home(device.home).ends_at is not None  # still ended at home


def test_a_clinic_restored_to_an_older_signed_state_does_not_un_end_a_prescription_at_home(device, clinic, signer):
    """The whole record restored (rows and their sequence): the home refuses the older sequence, writing nothing."""
    backup = _end_tomorrow_and_pull(device, clinic, signer)
    _restore(clinic, backup, ("assignments", "prescription_sequences"))
    before = counts(device.home)
    with pytest.raises(
        PrescriptionBundleRefused, match="sequence 1 is older than sequence 2, which this record applied"
    ):
        device.pull()
    assert counts(device.home) == before
    assert _verify_at_home(device.home).ends_at is not None
    # a clinician signing again there after the restore reaches sequence 2 with other rows: refused too
    prescribe_protocol(
        clinic, "p-1", OTHER_PROTOCOL["name"], 1, OTHER_PROTOCOL, RRULE, datetime.now(UTC), signer=signer
    )
    with pytest.raises(PrescriptionBundleRefused, match="sequence 2 comes with other prescriptions"):
        device.pull()
    assert counts(device.home) == before
    # the next signed change passes what the home holds: it is taken
    end_assignment(clinic, _clinic_assignment_id(clinic), (datetime.now(UTC) + timedelta(days=3)).date(), signer=signer)
    assert device.pull().assignments == 2
    assert _verify_at_home(device.home).ends_at is not None


def test_a_linked_home_record_cannot_make_clinicians_of_its_own(device, capsys):
    """A root key of the home's own would sign prescriptions, and sessions, the clinic never signed
    (and `--demo`'s demo clinician is made by the same set-up)."""
    with pytest.raises(LoginRefused, match="linked to a clinic: its clinicians and prescriptions come from the clinic"):
        set_up_first_admin(device.home, "home-admin", "Home Admin", "a long passphrase here")
    passphrase = "a long passphrase here\n" * 2
    db = device.home.url.render_as_string(hide_password=False)
    added = run_cli(capsys, "clinician", "add", "home-ot", "--name", "Home OT", "--admin", "--passphrase-stdin", "--db", db, stdin=passphrase)  # fmt: skip
    assert added == (
        2,
        "",
        "exo-session: this record is linked to a clinic: its clinicians and prescriptions come from the clinic "
        "only (exo-session sync); set clinicians up at the clinic\n",
    )
    assert accounts(device.home) == []


def test_a_linked_record_whose_prescriptions_are_its_own_records_no_session_of_them(clinic, home):
    """A home record given clinicians of its own and then a clinic link by hand (linking refuses it):
    a session of its own prescriptions could never be taken by the clinic, so none starts."""
    own, _ = set_up_first_admin(home, "home-admin", "Home Admin", "a long passphrase here")
    add_patient(home, "p-1", "Patient p-1")
    prescribe_protocol(
        home, "p-1", PROTOCOL["name"], 1, PROTOCOL, RRULE, datetime.now(UTC) - timedelta(days=1), signer=own
    )
    _verify_at_home(home)  # unlinked, the record's own prescription is the one it runs
    root = signing.public_key_text(signing.new_private_key())
    with home.begin() as connection:
        connection.execute(
            insert(ClinicLinkRow).values(
                id=1,
                server_url="https://clinic.test",
                device_token="token",
                patient_identifier="p-1",
                root_public_key=root,
                enrolled_at=datetime.now(UTC),
            )
        )
    with pytest.raises(PrescriptionRefused) as refused:
        _verify_at_home(home)
    assert (
        "linked to a clinic, but its prescriptions are not signed under the clinic's root key" in refused.value.reason
    )


def _clinic_assignment_id(clinic) -> int:
    with clinic.connect() as connection:
        return connection.execute(
            select(Assignment.id).join(ProtocolVersion).where(ProtocolVersion.name == PROTOCOL["name"])
        ).scalar_one()


def _resigned_by_another_root(bundle: dict) -> dict:
    """The bundle as a server with its own root key would make it: every signature good, under the wrong root."""
    key = signing.new_private_key()
    public = signing.public_key_text(key)
    (real,) = bundle["keys"]
    trust = {"clinician": real["clinician"], "public_key": public, "admin": True, "trusted_by": None}
    bundle["keys"] = [{**real, "public_key": public, "trust_signature": signing.sign(key, "key-trust", trust)}]
    versions = {}
    for v in bundle["protocol_versions"]:
        statement = {"name": v["name"], "version": v["version"], "content_sha256": v["content_sha256"]}
        v.update(signature=signing.sign(key, "protocol-version", statement), signer_public_key=public)
        versions[v["content_sha256"]] = statement
    for a in bundle["assignments"]:
        statement = {
            "patient": bundle["patient"]["identifier"],
            "protocol": versions[a["protocol_content_sha256"]],
            "rrule": a["rrule"],
            "timezone": a["timezone"],
            "starts_at": datetime.fromisoformat(a["starts_at"]).isoformat(timespec="microseconds"),
            "ends_at": None,
            "prescriber": a["prescriber"],
        }
        a.update(signature=signing.sign(key, "assignment", statement), signer_public_key=public)
    return bundle


def _changed_rrule(bundle: dict) -> dict:
    bundle["assignments"][0]["rrule"] = "FREQ=DAILY;BYHOUR=6;BYMINUTE=0"
    return bundle


def _raised_sequence(bundle: dict) -> dict:
    """A sequence number set past any the home holds, without a clinician's signature over it."""
    bundle["sequence"]["sequence"] += 5
    return bundle


def _dropped_assignment(bundle: dict) -> dict:
    bundle["assignments"] = []
    return bundle


def _swapped_content(bundle: dict) -> dict:
    """Another protocol's steps under the prescribed name and version, its digest recomputed to match."""
    version = bundle["protocol_versions"][0]
    content = {**version["content"], "steps": OTHER_PROTOCOL["steps"]}
    digest = content_sha256(version["name"], version["version"], content)
    version.update(content=content, content_sha256=digest)
    bundle["assignments"][0]["protocol_content_sha256"] = digest
    return bundle


@pytest.mark.parametrize(
    "tamper, reason",
    [
        (_changed_rrule, "signature does not verify"),
        (_resigned_by_another_root, "not the clinic's pinned root"),
        (_swapped_content, "signature does not verify"),
        (_raised_sequence, "prescription sequence 6: its signature does not verify"),
        (_dropped_assignment, "the assignments sent are not those a clinician signed at that sequence"),
    ],
    ids=["changed rrule", "another root", "swapped content", "raised sequence", "dropped assignment"],
)
def test_a_tampered_prescription_bundle_writes_nothing_at_home(device, tamper, reason):
    before = counts(device.home)
    bundle = tamper(wire(prescription_bundle(device.clinic, device.scope)))
    with pytest.raises(PrescriptionBundleRefused, match=reason):
        apply_prescription_bundle(device.home, bundle, device.link.root_public_key)
    assert counts(device.home) == before
    with pytest.raises(NotFoundError, match="no such patient"):
        _verify_at_home(device.home)


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda b: b["protocol_versions"][0].update(version="1"),
            r"protocol_versions\[0\]\.version: give a whole number",
        ),
        (lambda b: b["assignments"][0].update(starts_at="0001-01-01T00:00:00+01:00"), r"assignments\[0\]\.starts_at: "),
        (lambda b: b["patient"].update(name="Ann\x00"), r"patient\.name: give text of 1 to 200 characters"),
    ],
    ids=["version as text", "a time that overflows", "NUL in the name"],
)
def test_a_malformed_prescription_bundle_is_refused_at_home_naming_the_field(device, change, message):
    before = counts(device.home)
    bundle = wire(prescription_bundle(device.clinic, device.scope))
    change(bundle)
    with pytest.raises(PrescriptionBundleRefused, match=message):
        apply_prescription_bundle(device.home, bundle, device.link.root_public_key)
    assert counts(device.home) == before


def test_a_bundle_checked_against_another_pinned_root_writes_nothing(device):
    before = counts(device.home)
    bundle = wire(prescription_bundle(device.clinic, device.scope))
    other_root = signing.public_key_text(signing.new_private_key())
    with pytest.raises(PrescriptionBundleRefused, match="pinned root"):
        apply_prescription_bundle(device.home, bundle, other_root)
    assert counts(device.home) == before


def _record_at_home(home, comfort: bool = True, protocol: str = PROTOCOL["name"]) -> str:
    with home.connect() as connection:
        version_id = connection.execute(select(ProtocolVersion.id).where(ProtocolVersion.name == protocol)).scalar_one()
    recorder = SessionRecorder.open(home, "p-1", version_id, controller_params={"kp": 2.35}, controlled_joints=("pip",))
    for k in range(SAMPLES):
        recorder.sample(sample(k))
    recorder.event(SafetyEvent(3.2, "stale_sensor", SafetyAction.HOLD, "The DIP sensor stopped.", {"age_s": math.nan}))
    steps = [StepRecord(0, 0, "hook", (0.0, 90.0, 70.0), True, 1.5, 2.25, 1.1)]
    session_id = recorder.finish(SessionStatus.COMPLETED, steps)
    if comfort:
        record_comfort(home, session_id, 3, "a little stiff")
    with home.connect() as connection:
        return connection.execute(select(TherapySession.global_id).where(TherapySession.id == session_id)).scalar_one()


def _session_rows(engine, global_id: str) -> dict:
    """What a reviewer sees of the session: its chunks byte for byte, its steps, events and comfort, no row ids."""
    with engine.connect() as connection:
        session_id = connection.execute(
            select(TherapySession.id).where(TherapySession.global_id == global_id)
        ).scalar_one()

        def rows(model, order):
            columns = [c for c in model.__table__.columns if c.name not in ("id", "session_id")]
            return [
                tuple(r)
                for r in connection.execute(select(*columns).where(model.session_id == session_id).order_by(*order))
            ]

        return {
            "chunks": rows(SampleChunk, [SampleChunk.seq]),
            "steps": rows(StepResult, [StepResult.repetition, StepResult.step]),
            "events": rows(SafetyEventRow, [SafetyEventRow.t_s]),
            "comfort": rows(ComfortReport, [ComfortReport.id]),
            "session": connection.execute(
                select(TherapySession.status, TherapySession.started_at, TherapySession.sample_count).where(
                    TherapySession.id == session_id
                )
            ).one(),
        }


def test_a_session_pushed_half_then_resumed_arrives_once_and_byte_for_byte(device, clinic):
    device.pull()
    global_id = _record_at_home(device.home)
    assert unsynced_sessions(device.home) == [global_id]
    before = counts(clinic)

    assert device.push(global_id, batches=3) == 3  # the connection is cut here
    half = upload_state(clinic, device.scope, global_id)
    assert not half.complete and 0 < len(half.staged_seqs) < 24
    with pytest.raises(SyncConflict, match=f"has {len(half.staged_seqs)} of its 24 chunks"):
        device.complete(global_id)
    # a batch the clinic had already, sent again (the reply was lost): nothing twice
    again = session_chunks(device.home, global_id, set(), BATCH_BYTES)
    assert stage_chunks(clinic, device.scope, global_id, again) == 0
    device.push(global_id)  # the next sync resumes where it stood
    assert upload_state(clinic, device.scope, global_id).staged_seqs == list(range(24))

    assert device.complete(global_id) is True
    mark_synced(device.home, global_id, datetime.now(UTC))
    assert unsynced_sessions(device.home) == []
    assert _session_rows(clinic, global_id) == _session_rows(device.home, global_id)
    after = counts(clinic)
    changed = {t: after[t] - before[t] for t in after if after[t] != before[t]}
    assert changed.pop("audit_log") >= 2  # the session and its comfort report, written as the device
    assert changed == {"sessions": 1, "sample_chunks": 24, "step_results": 1, "safety_events": 1, "comfort_reports": 1}
    with clinic.connect() as connection:
        device_id, received = connection.execute(
            select(TherapySession.device_id, TherapySession.received_at).where(TherapySession.global_id == global_id)
        ).one()
        actors = connection.execute(
            select(AuditEntry.actor).where(AuditEntry.table_name.in_(["sessions", "comfort_reports"]))
        ).scalars()
        assert set(actors) == {f"device {device.scope.device_id}"}
    assert device_id == device.scope.device_id and received is not None
    assert upload_state(clinic, device.scope, global_id).complete


def test_the_chunks_the_clinic_lacks_go_in_order_whatever_it_already_holds(device):
    """Staged seqs with holes (batches that arrived out of order): exactly the missing chunks are
    sent, in seq order, each batch within its size, and one chunk larger than the size still goes."""
    device.pull()
    global_id = _record_at_home(device.home)
    held = {1, 2, 3, 9, 10, 17, 23}
    staged, sent = set(held), []
    while batch := session_chunks(device.home, global_id, staged, BATCH_BYTES):
        assert len(batch) == 1 or sum(len(c.data) for c in batch) <= BATCH_BYTES
        sent += [c.seq for c in batch]
        staged |= {c.seq for c in batch}
    assert sent == [seq for seq in range(24) if seq not in held]
    assert [c.seq for c in session_chunks(device.home, global_id, set(range(5)), 1)] == [5]
    assert session_chunks(device.home, global_id, set(range(24)), BATCH_BYTES) == []


def test_the_same_session_completed_twice_is_stored_once(device, clinic):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id)
    assert device.complete(global_id) is True
    before = counts(clinic)
    assert device.complete(global_id) is False
    assert device.push(global_id) == 0
    assert counts(clinic) == before


def test_a_comfort_report_given_after_the_sync_goes_up_at_the_next(device, clinic):
    device.pull()
    global_id = _record_at_home(device.home, comfort=False)
    device.push(global_id)
    assert device.complete(global_id) is True
    mark_synced(device.home, global_id, datetime.now(UTC) - timedelta(seconds=1))
    assert unsynced_sessions(device.home) == []
    with device.home.connect() as connection:
        session_id = connection.execute(select(TherapySession.id)).scalar_one()
    record_comfort(device.home, session_id, 2, "better")
    assert unsynced_sessions(device.home) == [global_id]
    assert device.push(global_id) == 0
    assert device.complete(global_id) is False  # the clinic had the session: it gains the report only
    mark_synced(device.home, global_id, datetime.now(UTC))
    assert unsynced_sessions(device.home) == []
    assert _session_rows(clinic, global_id) == _session_rows(device.home, global_id)


def test_a_chunk_staged_with_other_bytes_is_a_conflict(device, clinic):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id, batches=1)
    (_, second, *_) = session_chunks(device.home, global_id, set(), BATCH_BYTES)
    before = counts(clinic)
    with pytest.raises(SyncConflict, match="chunk 0: the clinic has other bytes"):  # a valid chunk, but not seq 0's
        stage_chunks(clinic, device.scope, global_id, [ChunkRecord(0, second.meta, second.data)])
    assert counts(clinic) == before


def test_another_patients_device_can_neither_read_nor_touch_the_session(device, clinic, signer, tmp_path):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id)
    bundle = wire(session_bundle(device.home, global_id))
    chunks = session_chunks(device.home, global_id, set(), BATCH_BYTES)
    assert device.complete(global_id) is True
    other_home = open_database(f"sqlite:///{tmp_path / 'other-home.db'}")
    try:
        other = HomeDevice(clinic, signer, "p-2", other_home)
        before = counts(clinic)
        with pytest.raises(SessionBound, match="another device completed a session under this id"):
            upload_state(clinic, other.scope, global_id)
        with pytest.raises(SessionBound, match="another device completed a session under this id"):
            stage_chunks(clinic, other.scope, global_id, chunks)
        with pytest.raises(OutOfScope):
            complete_upload(clinic, other.scope, bundle)
        assert counts(clinic) == before
        theirs = prescription_bundle(clinic, other.scope)
        assert theirs["patient"]["identifier"] == "p-2"
        assert [v["name"] for v in theirs["protocol_versions"]] == [OTHER_PROTOCOL["name"]]
    finally:
        other_home.dispose()


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("status", "flying", "session.status: give 'completed', 'stopped', 'tripped' or 'interrupted'"),
        ("started_at", "yesterday", "session.started_at: give an ISO 8601 time with its UTC offset"),
        ("rig", None, "session.rig: give text of 0 to 200 characters"),
        ("sample_count", "many", "session.sample_count: give a whole number from 0 to 2147483647"),
    ],
)
def test_a_malformed_session_bundle_is_refused_naming_the_field(device, clinic, field, value, message):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id)
    bundle = wire(session_bundle(device.home, global_id))
    bundle["session"][field] = value
    before = counts(clinic)
    with pytest.raises(BundleRefused, match=message):
        complete_upload(clinic, device.scope, bundle)
    assert counts(clinic) == before


def _clinic_versions(clinic) -> list[tuple[str, int]]:
    """The protocol versions a clinician can assign at the clinic (the therapist app's list)."""
    return [(v.name, v.version) for v in protocol_versions(clinic)]


def test_a_session_of_a_version_the_home_made_is_refused_and_the_clinic_gains_no_version(device, clinic):
    """Only the clinic signs: a version made at home never enters the clinic's protocol list."""
    device.pull()
    gentle = {"name": "tendon-glide-gentle", "version": 2, "steps": [{"pose": "hook", "hold_s": 1.0}]}
    with record_session(device.home, "test") as orm:  # as a home with a hand-edited record would hold it
        orm.add(
            ProtocolVersion(
                name=gentle["name"],
                version=2,
                content=gentle,
                content_sha256=content_sha256(gentle["name"], 2, gentle),
                created_at=datetime.now(UTC),
            )
        )
        orm.commit()
    global_id = _record_at_home(device.home, protocol=gentle["name"])
    device.push(global_id)
    before, listed = counts(clinic), _clinic_versions(clinic)
    with pytest.raises(BundleRefused, match=r"protocol_version content_sha256 .* the clinic holds no such version"):
        device.complete(global_id)
    assert counts(clinic) == before and _clinic_versions(clinic) == listed == [
        (OTHER_PROTOCOL["name"], 1),
        (PROTOCOL["name"], 1),
    ]


def test_a_session_of_a_version_the_clinic_holds_unsigned_is_refused(device, clinic):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id)
    with clinic.begin() as connection:  # a version no clinician signed (as a device-made one was stored before)
        connection.execute(
            update(ProtocolVersion)
            .where(ProtocolVersion.name == PROTOCOL["name"])
            .values(signature=None, signed_by_key_id=None)
        )
    before = counts(clinic)
    with pytest.raises(BundleRefused, match="not signed by the clinic"):
        device.complete(global_id)
    assert counts(clinic) == before


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("content_sha256", "z" * 64, "protocol_version.content_sha256: give a SHA-256 as 64 hex digits"),
        ("name", "n" * 101, "protocol_version.name: give text of 1 to 100 characters"),
        ("version", 2**40, "protocol_version.version: give a whole number from 1 to 2147483647"),
        ("content", {"steps": []}, "protocol_version.content: unknown field"),
    ],
)
def test_a_malformed_protocol_version_of_a_session_is_refused_naming_the_field(device, clinic, field, value, message):
    device.pull()
    global_id = _record_at_home(device.home)
    device.push(global_id)
    bundle = wire(session_bundle(device.home, global_id))
    bundle["protocol_version"][field] = value
    before = counts(clinic)
    with pytest.raises(BundleRefused, match=re.escape(message)):
        complete_upload(clinic, device.scope, bundle)
    assert counts(clinic) == before


def test_linking_refuses_a_record_with_its_own_clinicians_or_another_patients_sessions(
    device, clinic, signer, tmp_path
):
    link = clinic_link(device.home)
    assert link.patient_identifier == "p-1" and link.last_sync_at is None
    with pytest.raises(InvalidRecordError, match="linked to the clinic for patient p-1"):
        link_clinic(device.home, link.server_url, "token", None, "p-2", link.root_public_key)
    other_root = signing.public_key_text(signing.new_private_key())
    device.pull()
    with pytest.raises(InvalidRecordError, match="clinicians of its own"):
        link_clinic(device.home, link.server_url, "token", None, "p-1", other_root)
    at = datetime.now(UTC)
    note_sync(device.home, at, error="server unreachable")
    assert (clinic_link(device.home).last_error, clinic_link(device.home).last_sync_at) == ("server unreachable", None)
    note_sync(device.home, at)
    assert (clinic_link(device.home).last_error, clinic_link(device.home).last_sync_at) == (None, at)
    note_sync(device.home, at, error="device revoked", revoked=True)
    assert clinic_link(device.home).revoked_at == at


def test_a_home_patient_spelt_in_another_case_is_the_clinics_patient_and_takes_its_spelling(clinic, signer, home):
    """IDs are case-blind (db/identifiers.py): the home's P-1, added before enrolment, is the clinic's p-1."""
    add_patient(home, "P-1", "Patient p-1")
    device = HomeDevice(clinic, signer, "p-1", home)
    device.pull()
    assert [p.identifier for p in list_patients(home)] == ["p-1"]
    assert _verify_at_home(home).patient_id == list_patients(home)[0].id
