"""Enrolment at the clinic: one-time codes, device tokens, revocation (db/devices.py), on both backends."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import func, select

from db.database import open_database
from db.devices import (
    CODE_LIFETIME,
    REFUSED_MESSAGE,
    EnrolmentRefused,
    device_scope,
    list_devices,
    new_enrolment_code,
    redeem_code,
    revoke_device,
    sha256_text,
)
from db.errors import InvalidRecordError, NotFoundError
from db.models import AuditEntry, Device, EnrolmentCode
from db.store import add_patient

NOW = datetime(2026, 3, 2, 9, 0, tzinfo=UTC)


@pytest.fixture
def code(engine, signer):
    add_patient(engine, "p-1", "Ann Example")
    return new_enrolment_code(engine, signer, "p-1", now=NOW)


def _count(engine, model) -> int:
    with engine.connect() as connection:
        return connection.execute(select(func.count()).select_from(model)).scalar()


def _refusals(engine) -> list[str]:
    with engine.connect() as connection:
        rows = connection.execute(
            select(AuditEntry.changes).where(AuditEntry.action == "refused").order_by(AuditEntry.id)
        ).scalars()
        return [changes["why"] for changes in rows]


def test_a_code_is_crockford_base32_shown_once_and_stored_only_as_its_digest(engine, code):
    groups = code.code.split("-")
    assert [len(g) for g in groups] == [4, 4, 4, 4]
    assert set("".join(groups)) <= set("0123456789ABCDEFGHJKMNPQRSTVWXYZ")
    assert code.expires_at == NOW + CODE_LIFETIME == NOW + timedelta(hours=24)
    with engine.connect() as connection:
        stored = connection.execute(select(EnrolmentCode.code_sha256)).scalar_one()
        audit = connection.execute(select(AuditEntry.actor).where(AuditEntry.table_name == "enrolment_codes")).all()
    assert stored == sha256_text(code.code.replace("-", "")) and code.code not in str(stored)
    assert audit == [("ot-test",)]


def test_a_code_gives_one_device_a_token_bound_to_its_patient(engine, code, signer):
    typed = code.code.lower().replace("-", " ").replace("0", "o")  # as a person might type it
    enrolled = redeem_code(engine, typed, "  home laptop ", now=NOW + timedelta(hours=1))
    assert enrolled.patient_identifier == "p-1" and len(enrolled.token) >= 43
    scope = device_scope(engine, enrolled.token, now=NOW + timedelta(hours=1))
    assert (scope.device_id, scope.patient_identifier) == (enrolled.device_id, "p-1")
    with engine.connect() as connection:
        assert connection.execute(select(Device.token_sha256)).scalar_one() == sha256_text(enrolled.token)
    (info,) = list_devices(engine, "p-1")
    assert (info.label, info.enrolled_by, info.state) == ("home laptop", "ot-test", "active")
    with engine.connect() as connection:
        actors = connection.execute(select(AuditEntry.actor).where(AuditEntry.action == "enrol")).scalars().all()
    assert actors == [f"device {enrolled.device_id}"]


@pytest.mark.parametrize(
    "typed, after, why",
    [
        ("the code", CODE_LIFETIME + timedelta(seconds=1), "expired"),
        ("K7QM-2XDA-9TRH-CP4W", timedelta(0), "wrong code"),
        ("not a code", timedelta(0), "wrong code"),
    ],
    ids=["expired", "wrong", "malformed"],
)
def test_expired_and_wrong_codes_are_refused_with_one_message_and_the_reason_in_the_audit(
    engine, code, typed, after, why
):
    with pytest.raises(EnrolmentRefused) as refused:
        redeem_code(engine, code.code if typed == "the code" else typed, "home laptop", now=NOW + after)
    assert str(refused.value) == REFUSED_MESSAGE
    assert _count(engine, Device) == 0
    assert [r.split(" at ")[0] for r in _refusals(engine)] == [why]


def test_a_used_code_is_refused_the_second_time(engine, code):
    redeem_code(engine, code.code, "home laptop", now=NOW)
    with pytest.raises(EnrolmentRefused, match="ask your therapist for a new one"):
        redeem_code(engine, code.code, "a second laptop", now=NOW + timedelta(minutes=1))
    assert _count(engine, Device) == 1
    assert _refusals(engine)[0].startswith("used already")


def test_a_bad_label_is_refused_before_the_code_is_spent(engine, code):
    with pytest.raises(InvalidRecordError, match="device label: give 1 to 200 printable characters"):
        redeem_code(engine, code.code, " ", now=NOW)
    assert redeem_code(engine, code.code, "home laptop", now=NOW).patient_identifier == "p-1"


def test_two_programs_redeeming_one_code_at_once_make_exactly_one_device(engine, code):
    """Two engines (two server processes on one database), released together by a barrier."""
    url = engine.url.render_as_string(hide_password=False)
    engines = [open_database(url, sweep=False) for _ in range(2)]
    barrier = threading.Barrier(2)
    results: list[object] = []

    def redeem(own) -> None:
        barrier.wait()
        try:
            results.append(redeem_code(own, code.code, "laptop", now=NOW))
        except EnrolmentRefused as error:
            results.append(error)

    threads = [threading.Thread(target=redeem, args=(own,)) for own in engines]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for own in engines:
        own.dispose()
    assert sorted(type(r).__name__ for r in results) == ["Enrolled", "EnrolmentRefused"]
    assert _count(engine, Device) == 1


def test_a_revoked_token_has_no_scope_and_an_unknown_one_never_had(engine, code, signer):
    enrolled = redeem_code(engine, code.code, "home laptop", now=NOW)
    assert device_scope(engine, "an unknown token") is None and device_scope(engine, "") is None
    revoke_device(engine, signer, enrolled.device_id, now=NOW + timedelta(days=1))
    assert device_scope(engine, enrolled.token) is None
    (info,) = list_devices(engine)
    assert (info.state, info.revoked_by) == ("revoked", "ot-test")
    with pytest.raises(InvalidRecordError, match="revoked already"):
        revoke_device(engine, signer, enrolled.device_id)
    with pytest.raises(NotFoundError, match="device 999"):
        revoke_device(engine, signer, 999)


def test_last_seen_is_written_at_most_once_a_minute(engine, code):
    enrolled = redeem_code(engine, code.code, "home laptop", now=NOW)

    def seen():
        with engine.connect() as connection:
            return connection.execute(select(Device.last_seen_at)).scalar_one()

    for seconds in (0, 10, 59):
        device_scope(engine, enrolled.token, now=NOW + timedelta(seconds=seconds))
    assert seen() == NOW
    device_scope(engine, enrolled.token, now=NOW + timedelta(seconds=61))
    assert seen() == NOW + timedelta(seconds=61)


def test_a_code_for_an_unknown_patient_is_refused(engine, signer):
    with pytest.raises(NotFoundError, match="patient p-9"):
        new_enrolment_code(engine, signer, "p-9")
    assert _count(engine, EnrolmentCode) == 0
