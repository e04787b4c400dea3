"""The therapist app through Pilot: it opens only on a record with a clinician and only with their
passphrase (wrong ones slow down and lock, every login audited), logs out on a key and when idle,
an admin's Clinicians tab; patients added and edited, a protocol edited and saved as a new version,
an assignment, review and export; every change audited under the clinician, every prescription signed."""

from __future__ import annotations

import json
import time
from datetime import UTC, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select, text

from app.cli import main
from app.tui.components.caseload import CaseloadScreen
from app.tui.components.clinic import ClinicScreen
from app.tui.components.login import LoginScreen
from app.tui.settings import AppSettings
from app.tui.therapist_app import NO_CLINICIAN, NoClinicianError, make_therapist_app
from db import get_clinician, get_patient, patient_assignments, protocol_versions
from db.accounts import is_set_up
from db.audit import record_session
from db.database import open_database
from db.models import Assignment, AuditEntry
from db.prescriptions import prescription_problem
from tests.app.apps_support import (
    CLINICIAN,
    COLLEAGUE,
    COLLEAGUE_PASSPHRASE,
    HANG_S,
    NOW,
    PASSPHRASE,
    SettableNow,
    click,
    copy_database,
    export_finished,
    log_in,
    running,
    text_of,
)

FIXTURES = Path(__file__).resolve().parents[1] / "db" / "fixtures"
LOGIN_ACTIONS = ("login", "failed", "locked", "logout", "unlock", "reset")


def therapist_app(engine, tmp_path, now=None, **settings):
    return make_therapist_app(
        AppSettings(timezone="Europe/Berlin", **settings), engine=engine, now=now or (lambda: NOW), export_dir=tmp_path
    )


def audited(engine, table):
    with record_session(engine) as orm:
        return orm.execute(
            select(AuditEntry.actor, AuditEntry.action, AuditEntry.changes)
            .where(AuditEntry.table_name == table)
            .order_by(AuditEntry.id)
        ).all()


def logins(engine, clinician=CLINICIAN):
    """The clinician's login rows in the audit log: (action, why), oldest first."""
    return [
        (action, (changes or {}).get("why"))
        for actor, action, changes in audited(engine, "clinicians")
        if actor == clinician and action in LOGIN_ACTIONS
    ]


async def open_workspace(pilot, key: str = "f1") -> None:
    """From the caseload, the first screen after the login: the workspace on its highlighted patient."""
    await pilot.app.workers.wait_for_complete()
    await pilot.pause()
    await pilot.press(key)
    await pilot.pause()
    assert isinstance(pilot.app.screen, ClinicScreen)


def shown_row(table, key: str) -> list[str]:
    """A table's row as the screen shows it (a cell of record text is a rich Text)."""
    return [str(cell) for cell in table.get_row(key)]


def unverified(engine):
    """Each assignment whose signatures do not verify, with why (none, in a record written by the app)."""
    with record_session(engine) as orm:
        rows = orm.scalars(select(Assignment)).all()
        return {row.id: prescription_problem(orm, row) for row in rows if prescription_problem(orm, row)}


# -- the door --------------------------------------------------------------------------------------


def test_a_record_with_no_clinician_does_not_open_and_says_how_to_make_one(migrated_template, tmp_path, capsys):
    url = copy_database(migrated_template, tmp_path)
    with pytest.raises(NoClinicianError):
        make_therapist_app(AppSettings(db=url))
    assert main(["therapist", "--db", url]) == 2
    assert capsys.readouterr().err.strip() == f"exo-session therapist: {NO_CLINICIAN}"


def test_a_record_from_before_accounts_does_not_open_its_old_clinician_to_whoever_comes(tmp_path, capsys):
    """ot-jane of the old demo record had only a passphrase hash, no key: there is no first start to take over."""
    url = copy_database(FIXTURES / "demo-record-0002.db", tmp_path)
    assert main(["therapist", "--db", url]) == 2
    assert capsys.readouterr().err.strip() == f"exo-session therapist: {NO_CLINICIAN}"
    engine = open_database(url)
    assert not is_set_up(engine) and logins(engine, "ot-jane") == []
    engine.dispose()


async def test_a_clinician_whose_passphrase_hash_was_removed_in_the_file_is_locked_not_opened(clinic_engine, tmp_path):
    with clinic_engine.begin() as connection:  # the patient owns the file: every hash gone
        connection.execute(text("UPDATE clinicians SET passphrase_hash = NULL"))
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        assert isinstance(app.screen, LoginScreen)
        assert not app.screen.query("#repeat") and not app.screen.query("#name")  # no first start
        await log_in(pilot, CLINICIAN, "a new passphrase of mine")
        assert isinstance(app.screen, LoginScreen) and app.signer is None
        assert text_of(app, "#login-error") == (
            f"Clinician {CLINICIAN} has no passphrase or key yet: an admin sets one (exo-session clinician reset)."
        )
    assert get_clinician(clinic_engine, CLINICIAN).passphrase_hash is None
    assert ("login", None) not in logins(clinic_engine)


async def test_a_wrong_passphrase_is_refused_and_logins_are_audited(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot, CLINICIAN, "correct horse battery staple")
        assert isinstance(app.screen, LoginScreen)
        assert text_of(app, "#login-error") == "Wrong clinician ID or passphrase."
        assert app.screen.query_one("#passphrase").value == ""
        await log_in(pilot, "nobody", PASSPHRASE)
        assert text_of(app, "#login-error") == "Wrong clinician ID or passphrase."
        await log_in(pilot)
        assert isinstance(app.screen, CaseloadScreen) and app.clinician == CLINICIAN
        assert app.signer.clinician == CLINICIAN and app.sub_title == f"clinician {CLINICIAN}"
        await pilot.press("ctrl+l")
        await pilot.pause()
        assert isinstance(app.screen, LoginScreen) and app.signer is None
        assert text_of(app, "#login-notice") == "Logged out."
        assert app.screen.query_one("#clinician").value == CLINICIAN
        await log_in(pilot)
        await pilot.press("ctrl+q")
        await pilot.pause()
    assert logins(clinic_engine) == [
        ("failed", None),
        ("login", None),
        ("logout", "logged out"),
        ("login", None),
        ("logout", "quit"),
    ]


async def test_enter_or_open_before_a_passphrase_is_typed_asks_for_it_and_uses_no_try(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        app.screen.query_one("#clinician").value = CLINICIAN
        app.screen.query_one("#passphrase").focus()
        await pilot.press("enter")
        await pilot.pause()
        assert text_of(app, "#login-error") == "Type your passphrase."
        await click(pilot, "#open")
        assert text_of(app, "#login-error") == "Type your passphrase." and app.screen.focused.id == "passphrase"
        await log_in(pilot, "", PASSPHRASE)
        assert text_of(app, "#login-error") == "Type your clinician ID." and app.screen.focused.id == "clinician"
        await log_in(pilot)
        assert isinstance(app.screen, CaseloadScreen)
    assert logins(clinic_engine)[0] == ("login", None)  # no failed try before it


async def test_after_three_wrong_passphrases_the_next_try_must_wait(clinic_engine, tmp_path):
    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now)
    async with running(app, size=(120, 40)) as pilot:
        for _ in range(3):
            await log_in(pilot, CLINICIAN, "not the passphrase")
        await log_in(pilot)  # the right one, too soon
        assert isinstance(app.screen, LoginScreen)
        assert text_of(app, "#login-error") == f"Too many wrong passphrases for {CLINICIAN}: try again in 1 s."
        now.at += timedelta(seconds=1)
        await log_in(pilot)
        assert isinstance(app.screen, CaseloadScreen)
    assert logins(clinic_engine) == [("failed", None)] * 3 + [("login", None)]


async def test_an_account_locks_after_the_limit_across_restarts_until_an_admin_unlocks_it(
    clinic_engine, tmp_path, monkeypatch
):
    import db.accounts

    monkeypatch.setattr(db.accounts, "LOCK_AFTER", 4)  # 10 in use: 4 keeps the test short
    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now)
    async with running(app, size=(120, 40)) as pilot:
        for _ in range(4):
            now.at += timedelta(minutes=1)  # past each wait
            await log_in(pilot, COLLEAGUE, "not the passphrase")
        assert text_of(app, "#login-error") == (
            f"Wrong passphrase 4 times in a row: clinician {COLLEAGUE} is locked until an admin unlocks it."
        )
    now.at += timedelta(hours=1)
    app = therapist_app(clinic_engine, tmp_path, now)  # a restart does not unlock it
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot, COLLEAGUE, COLLEAGUE_PASSPHRASE)
        assert isinstance(app.screen, LoginScreen)
        assert text_of(app, "#login-error") == (
            f"Clinician {COLLEAGUE} is locked: an admin unlocks it (exo-session clinician unlock)."
        )
        await log_in(pilot)
        await pilot.press("f5")
        pane = app.screen.query_one("CliniciansPane")
        table = pane.query_one("#clinicians-table")
        assert table.get_row(COLLEAGUE)[2] == "locked"
        table.move_cursor(row=table.get_row_index(COLLEAGUE))
        await pilot.pause()
        await click(pilot, "#c-unlock")
        assert text_of(app, "#c-status") == f"Unlocked {COLLEAGUE}."
        assert table.get_row(COLLEAGUE)[2] == "active"
        await pilot.press("ctrl+l")
        await pilot.pause()
        await log_in(pilot, COLLEAGUE, COLLEAGUE_PASSPHRASE)
        assert isinstance(app.screen, CaseloadScreen) and app.clinician == COLLEAGUE
    assert [action for action, _ in logins(clinic_engine, COLLEAGUE)] == ["failed"] * 4 + ["locked", "login"]
    assert (CLINICIAN, "unlock") in [(actor, action) for actor, action, _ in audited(clinic_engine, "clinicians")]


async def test_the_app_logs_out_after_its_idle_time_without_a_key_or_the_mouse(clinic_engine, tmp_path):
    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now, idle_lock_min=10)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        now.at += timedelta(minutes=9)
        await pilot.press("f2")  # a key: the idle time starts again
        now.at += timedelta(minutes=9)
        await pilot.hover("#e-source")  # the mouse too
        now.at += timedelta(minutes=9)
        app.lock_if_idle()
        assert isinstance(app.screen, ClinicScreen) and app.signer is not None
        now.at += timedelta(minutes=1)
        app.lock_if_idle()
        await pilot.pause()
        assert isinstance(app.screen, LoginScreen) and app.signer is None and app.sub_title == ""
        assert text_of(app, "#login-notice") == "Logged out after 10 minutes without use: log in again."
    assert logins(clinic_engine)[-2:] == [("login", None), ("logout", "idle")]


def test_the_idle_time_comes_from_the_settings_or_exo_session_idle_lock_min(monkeypatch):
    assert AppSettings().idle_lock_min == 10
    monkeypatch.setenv("EXO_SESSION_IDLE_LOCK_MIN", "2.5")
    assert AppSettings().idle_lock_min == 2.5


async def test_an_idle_log_out_closes_a_question_asked_over_the_clinic(clinic_engine, tmp_path):
    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now)
    target = tmp_path / "demo-001.json"
    target.write_text("the therapist's own notes")
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        app.screen.query_one("#r-format").value = "json"
        await pilot.pause()
        await click(pilot, "#r-export")
        await pilot.pause()
        assert "Replace it?" in text_of(app, "#confirm-question")
        now.at += timedelta(minutes=10)
        app.lock_if_idle()
        await pilot.pause()
        assert isinstance(app.screen, LoginScreen) and len(app.screen_stack) == 2
        await pilot.press("enter")  # what "Replace it" would have been is not done
        await pilot.pause()
    assert target.read_text() == "the therapist's own notes"


# -- the Clinicians tab -------------------------------------------------------------------------------


async def test_an_admin_adds_a_clinician_who_can_then_log_in_and_sees_no_clinicians_tab(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f5")
        pane = app.screen.query_one("CliniciansPane")
        table = pane.query_one("#clinicians-table")
        assert shown_row(table, CLINICIAN) == [CLINICIAN, "Jane Example", "active", "admin"]
        assert shown_row(table, COLLEAGUE) == [COLLEAGUE, "Sam Example", "active", "—"]
        pane.query_one("#c-id").value = "ot-lee"
        pane.query_one("#c-name").value = "Lee Example, OT"
        pane.query_one("#c-passphrase").value = "lee's passphrase"
        pane.query_one("#c-repeat").value = "lee's passphrase!"
        await click(pilot, "#c-add")
        assert text_of(app, "#c-status") == "Passphrase: the two passphrases differ."
        pane.query_one("#c-repeat").value = "lee's passphrase"
        await click(pilot, "#c-add")
        assert text_of(app, "#c-status") == "Added clinician ot-lee: they log in with the passphrase set here."
        assert shown_row(table, "ot-lee") == ["ot-lee", "Lee Example, OT", "active", "—"]
        assert pane.query_one("#c-passphrase").value == pane.query_one("#c-repeat").value == ""
        pane.query_one("#c-id").value = COLLEAGUE
        pane.query_one("#c-passphrase").value = pane.query_one("#c-repeat").value = "another passphrase"
        await click(pilot, "#c-add")
        assert text_of(app, "#c-status") == f"Clinician {COLLEAGUE} exists already."
        await pilot.press("ctrl+l")
        await pilot.pause()
        await log_in(pilot, "ot-lee", "lee's passphrase")
        assert isinstance(app.screen, CaseloadScreen) and app.clinician == "ot-lee"
        await pilot.press("f5")  # the caseload does not open a Clinicians tab either
        assert isinstance(app.screen, CaseloadScreen)
        await open_workspace(pilot)
        assert not app.screen.query("CliniciansPane")
        shown = {b.binding.key for b in app.screen.active_bindings.values() if b.binding.show and b.enabled}
        assert "f5" not in shown and {"f1", "ctrl+l"} <= shown
        await pilot.press("f5")
        assert app.screen.query_one("TabbedContent").active == "patients"
    assert ("ot-lee", "login") in [(actor, action) for actor, action, _ in audited(clinic_engine, "clinicians")]


async def test_an_admin_disables_enables_and_resets_a_clinician(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f5")
        pane = app.screen.query_one("CliniciansPane")
        table = pane.query_one("#clinicians-table")
        table.move_cursor(row=table.get_row_index(COLLEAGUE))
        await pilot.pause()
        assert pane.query_one("#c-id").value == COLLEAGUE
        await click(pilot, "#c-disable")
        assert text_of(app, "#c-status") == f"Disabled {COLLEAGUE}."
        assert table.get_row(COLLEAGUE)[2] == "disabled"
        pane.query_one("#c-id").value = CLINICIAN
        await click(pilot, "#c-disable")
        assert text_of(app, "#c-status") == f"Clinician {CLINICIAN}: an admin cannot disable themselves."
        pane.query_one("#c-id").value = COLLEAGUE
        pane.query_one("#c-passphrase").value = pane.query_one("#c-repeat").value = "sam's new passphrase"
        await click(pilot, "#c-reset")
        assert text_of(app, "#c-status") == f"New passphrase set for {COLLEAGUE}; the account is unlocked."
        await pilot.press("ctrl+l")
        await pilot.pause()
        await log_in(pilot, COLLEAGUE, "sam's new passphrase")
        assert text_of(app, "#login-error") == f"Clinician {COLLEAGUE} is disabled: ask an admin."
        await log_in(pilot)
        await pilot.press("f5")
        pane = app.screen.query_one("CliniciansPane")
        pane.query_one("#c-id").value = COLLEAGUE
        await click(pilot, "#c-enable")
        assert text_of(app, "#c-status") == f"Enabled {COLLEAGUE}."
        await pilot.press("ctrl+l")
        await pilot.pause()
        await log_in(pilot, COLLEAGUE, COLLEAGUE_PASSPHRASE)
        assert text_of(app, "#login-error") == "Wrong clinician ID or passphrase."
        await log_in(pilot, COLLEAGUE, "sam's new passphrase")
        assert isinstance(app.screen, CaseloadScreen) and app.clinician == COLLEAGUE


async def test_patients_are_added_and_edited_under_the_clinician(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        screen = app.screen
        screen.query_one("#p-new").press()
        await pilot.pause()
        for field, value in (("#p-id", "P-0002"), ("#p-name", "Ben Example"), ("#p-birth", "1950-02-03")):
            screen.query_one(field).value = value
        screen.query_one("#p-add").press()
        await pilot.pause()
        assert "Added patient P-0002" in text_of(app, "#p-status")
        screen.query_one("#p-name").value = "Benjamin Example"
        screen.query_one("#p-save").press()
        await pilot.pause()
        assert "Saved patient P-0002" in text_of(app, "#p-status")
        screen.query_one("#p-birth").value = "03/02/1950"
        screen.query_one("#p-save").press()
        await pilot.pause()
        assert "YYYY-MM-DD" in text_of(app, "#p-status")
        screen.query_one("#p-birth").value = "1950-02-30"
        screen.query_one("#p-save").press()
        await pilot.pause()
        assert (
            text_of(app, "#p-status")
            == "Birth date: '1950-02-30' is not a day; give it as YYYY-MM-DD, e.g. 1961-05-06."
        )
    rows = audited(clinic_engine, "patients")
    mine = [(actor, action) for actor, action, _ in rows if actor == CLINICIAN]
    assert mine == [(CLINICIAN, "insert"), (CLINICIAN, "update")]


async def test_a_protocol_edited_with_messages_beside_the_fields_is_saved_as_a_new_version(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        assert "saves as version 3" in text_of(app, "#e-version")
        editor.query_one("#f-repetitions").value = "0"
        await pilot.pause()
        assert "Repetitions" in text_of(app, "#err-repetitions") and "allowed" in text_of(app, "#err-repetitions")
        editor.query_one("#f-repetitions").value = "5"
        editor.query_one("#f-warmup").value = "1"
        editor.query_one("#f-pip-max").value = "60"  # below the hook fist's 90°: refused beside the steps
        await pilot.pause()
        assert "PIP" in text_of(app, "#err-steps")
        editor.query_one("#f-pip-max").value = "100"
        await pilot.pause()
        editor.query_one("#e-steps").move_cursor(row=5)
        editor.action_remove_step()  # the last straight-hand
        editor.action_move_step(-1)  # full fist before straight fist
        await pilot.pause()
        assert "M" in text_of(app, "#e-plot") and "P" in text_of(app, "#e-plot")
        editor.query_one("#f-repetitions").focus()
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert "Saved tendon-glide-standard version 3" in text_of(app, "#e-status")
        assert editor.query_one("#e-source").value == "tendon-glide-standard"  # still shown as where it started
    stored = protocol_versions(clinic_engine, "tendon-glide-standard")
    assert [v.version for v in stored] == [2, 3]
    content = stored[-1].content
    assert content["repetitions"] == 5 and content["warmup_cycles"] == 1
    assert [s["pose"] for s in content["steps"]] == [
        "hook-fist",
        "straight-hand",
        "tabletop",
        "full-fist",
        "straight-fist",
    ]
    assert stored[0].content["repetitions"] == 10  # version 2 untouched
    assert (CLINICIAN, "insert") in [
        (actor, action) for actor, action, _ in audited(clinic_engine, "protocol_versions")
    ]


async def test_a_plan_the_finger_cannot_make_is_shown_and_not_saved(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        assert "Plan:" in text_of(app, "#e-plot")
        editor.query_one("#f-dip-max").value = "71"  # the full fist's 70° DIP target is then too near the limit
        await pilot.pause()
        assert text_of(app, "#e-plot") == ""  # no plan is drawn that cannot be run
        assert "This finger cannot make this plan: DIP" in text_of(app, "#err-steps")
        editor.query_one("#f-dip-max").value = "66"  # the full fist's 70° DIP default is then out of range
        await pilot.pause()
        assert "DIP" in text_of(app, "#err-steps")
        editor.action_save()
        assert "Not saved" in text_of(app, "#e-status")
    assert [v.version for v in protocol_versions(clinic_engine, "tendon-glide-standard")] == [2]


async def test_an_assignment_with_a_preset_schedule_is_stored_under_the_clinician(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.pause()  # the patients table highlights demo-001: the patient of the other tabs
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        version = protocol_versions(clinic_engine, "tendon-glide-standard")[0]
        pane.query_one("#a-version").value = version.id
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        await pilot.pause()
        assert pane.query_one("#a-rrule").value == "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        pane.query_one("#a-rrule").value = "FREQ=SOMETIMES"
        pane.assign()
        assert "rrule" in text_of(app, "#a-status")
        pane.query_one("#a-rrule").value = "FREQ=YEARLY;BYMONTH=2;BYMONTHDAY=30"  # no session, ever
        await pilot.pause()
        assert "gives no session: no day of any year fits BYMONTH=2;BYMONTHDAY=30" in text_of(app, "#a-words")
        pane.assign()
        assert "gives no session" in text_of(app, "#a-status")
        pane.query_one("#a-rrule").value = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        pane.assign()
        assert "Assigned" in text_of(app, "#a-status")
    assignments = patient_assignments(clinic_engine, "demo-001")
    assert assignments[-1].rrule == "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
    assert assignments[-1].timezone == "Europe/Berlin"
    assert (CLINICIAN, "insert") in [(actor, action) for actor, action, _ in audited(clinic_engine, "assignments")]
    assert (
        assignments[-1].clinician_id == get_clinician(clinic_engine, CLINICIAN).id and unverified(clinic_engine) == {}
    )


async def test_review_shows_range_of_motion_and_events_and_exports_with_progress(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.pause()
        await pilot.press("f4")
        pane = app.screen.query_one("ReviewPane")
        charts = text_of(app, "#r-charts")
        assert "MCP" in charts and "PIP" in charts and "DIP" in charts and "error" in charts and "pain" in charts
        table = pane.query_one("#r-sessions")
        assert table.row_count >= 10
        table.focus()
        await pilot.pause()
        assert "Safety events:" in text_of(app, "#r-events") and "Comfort" in text_of(app, "#r-events")
        pane.query_one("#r-format").value = "json"
        await pilot.pause()
        target = tmp_path / "demo-001.json"
        assert pane.query_one("#r-path").value == str(target)
        await click(pilot, "#r-export")
        status = await export_finished(pilot)
        bar = pane.query_one("#r-progress")
        assert bar.progress == bar.total
        assert f"Written: {target}" in status
    assert json.loads(target.read_text())["patient"][0]["identifier"] == "demo-001"


async def test_escape_cancels_an_export_and_leaves_no_file(clinic_engine, tmp_path, monkeypatch):
    import threading

    import db.export

    real_export = db.export.export_patient
    first_progress, escape_pressed = threading.Event(), threading.Event()

    def export_held_at_its_first_progress(*args, progress, **kwargs):
        def held(done, total):
            progress(done, total)
            if not first_progress.is_set():
                first_progress.set()
                escape_pressed.wait(10)

        return real_export(*args, progress=held, **kwargs)

    monkeypatch.setattr(db.export, "export_patient", export_held_at_its_first_progress)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        await pilot.pause()
        pane = app.screen.query_one("ReviewPane")
        (tmp_path / "exports").mkdir()
        pane.query_one("#r-path").value = str(tmp_path / "exports" / "demo-001.pdf")
        await click(pilot, "#r-export")
        assert first_progress.wait(10)
        assert "Escape cancels" in text_of(app, "#r-status")
        await pilot.press("escape")
        escape_pressed.set()
        assert "Export cancelled; nothing was written." in await export_finished(pilot)
    assert list((tmp_path / "exports").iterdir()) == []


# -- as a therapist walks it ---------------------------------------------------------------------


def seen(app, selector: str) -> str:
    """The text of a widget as it is on the screen: its rows, cropped to the part not clipped."""
    widget = app.screen.query_one(selector)
    geometry = app.screen.find_widget(widget)
    visible = geometry.region.intersection(geometry.clip)
    rows = app.screen._compositor.render_strips()[visible.y : visible.bottom]
    return "\n".join(row.crop(visible.x, visible.right).text.rstrip() for row in rows)


def words(text: str) -> str:
    return " ".join(text.split())


async def choose_patient(pilot, identifier):
    await pilot.press("f1")
    table = pilot.app.screen.query_one("#patients-table")
    table.move_cursor(row=table.get_row_index(identifier))
    await pilot.pause()


async def test_choosing_another_patient_clears_what_the_review_showed_of_the_previous_one(clinic_engine, tmp_path):
    from db import add_patient

    add_patient(clinic_engine, "P-0002", "Ben Example", actor="setup")
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await choose_patient(pilot, "demo-001")
        await pilot.press("f4")
        pane = app.screen.query_one("ReviewPane")
        table = pane.query_one("#r-sessions")
        tripped = next(i for i in range(table.row_count) if str(table.get_row_at(i)[1]) == "tripped")
        table.move_cursor(row=tripped)
        await pilot.pause()
        assert "Session" in text_of(app, "#r-events") and "Comfort: pain" in text_of(app, "#r-events")
        pane.query_one("#r-format").value = "json"
        await click(pilot, "#r-export")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "Written" in text_of(app, "#r-status")
        await choose_patient(pilot, "P-0002")
        await pilot.press("f4")
        assert "Ben Example (P-0002): 0 sessions" in text_of(app, "#r-patient")
        assert table.row_count == 0
        assert text_of(app, "#r-events") == "No sessions recorded yet."
        assert text_of(app, "#r-status") == "" and pane.query_one("#r-progress").progress == 0


async def test_the_keys_shown_work_wherever_the_focus_is(clinic_engine, tmp_path):
    from textual.widgets import TabbedContent
    from textual.widgets._tabbed_content import ContentTabs

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        tabs = app.screen.query_one(TabbedContent)
        for start, key, tab in (
            ("#p-name", "f2", "protocols"),
            ("#p-new", "f2", "protocols"),
            ("#p-hand", "f3", "assign"),
            ("#f-repetitions", "f3", "assign"),
            ("#b-save", "f4", "review"),
            ("#a-rrule", "f1", "patients"),
            ("#a-assign", "f4", "review"),
            ("#r-path", "f1", "patients"),
            ("#r-export", "f2", "protocols"),
        ):
            widget = app.screen.query_one(start)
            tabs.active = widget.ancestors[[type(a).__name__ for a in widget.ancestors].index("TabPane")].id
            await pilot.pause()
            widget.focus()
            await pilot.pause()
            await pilot.press(key)
            await pilot.pause()
            assert tabs.active == tab, (start, key)
            assert app.focused is not None and app.screen.query_one(f"TabPane#{tab}") in app.focused.ancestors
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        steps = len(editor.steps)
        for where in ("#f-description", "#s-hold", "#e-steps", "#b-save"):
            editor.query_one(where).focus()
            await pilot.pause()
            await pilot.press("ctrl+n")
            await pilot.pause()
        assert len(editor.steps) == steps + 4
        editor.query_one("#f-description").focus()
        await pilot.press("ctrl+r", "ctrl+r", "ctrl+r", "ctrl+r")
        await pilot.pause()
        assert len(editor.steps) == steps
        app.screen.query_one(ContentTabs).focus()
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert "Saved tendon-glide-standard version 3" in text_of(app, "#e-status")
        shown = {b.binding.key for b in app.screen.active_bindings.values() if b.binding.show and b.enabled}
        assert {"f1", "f2", "f3", "f4", "ctrl+s", "ctrl+q"} <= shown
        editor.query_one("#f-name").focus()
        await pilot.press("ctrl+q")
        await pilot.pause()
    assert app.return_code == 0


async def test_the_footer_shows_each_tabs_keys_and_keeps_them_while_the_focus_moves_within_a_tab(
    clinic_engine, tmp_path
):
    from textual.widgets._footer import FooterKey

    def footer_keys():
        return list(app.screen.query(FooterKey))

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        assert "Save" not in [key.description for key in footer_keys()]
        await pilot.press("f2")
        await pilot.pause()
        shown = footer_keys()
        assert {"Patients", "Save", "Log out"} <= {key.description for key in shown}
        for where in ("#f-description", "#s-hold", "#b-save"):
            app.screen.query_one(where).focus()
            await pilot.pause()
            assert footer_keys() == shown  # the same keys: not rebuilt on every move of the focus
        await pilot.press("f1")
        await pilot.pause()
        assert "Save" not in [key.description for key in footer_keys()]
        await pilot.press("f2")
        await pilot.pause()
        assert "Save" in [key.description for key in footer_keys()]


async def test_every_validation_message_is_shown_whole_at_120_by_40(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        for field, value, message in (
            ("#f-mcp-min", "7", "#err-range_limits"),
            ("#f-max-session", "100", "#err-max_session_s"),
            ("#f-pip-max", "60", "#err-steps"),
            ("#f-name", "Standard Glide", "#err-name"),
            ("#f-description", "x" * 501, "#err-description"),
            ("#f-overshoot", "0.1", "#err-overshoot_tolerance_deg"),
        ):
            loaded = editor.query_one(field).value
            editor.query_one(field).value = value
            await pilot.pause()
            full = text_of(app, message)
            assert full, field
            editor.scroll_to_widget(editor.query_one(message), animate=False)
            await pilot.pause()
            assert words(seen(app, message)) == words(full), field
            editor.query_one(field).value = loaded
            await pilot.pause()
        assert "reason" not in text_of(app, "#err-range_limits")


async def test_validation_speaks_the_forms_labels_and_steps_from_1(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#f-overshoot").value = "0.1"
        await pilot.pause()
        assert (
            text_of(app, "#err-overshoot_tolerance_deg")
            == "Overshoot tolerance: 0.1 is out of range; allowed: a number from 0.5 to 20°"
        )
        editor.query_one("#f-overshoot").value = "5"
        editor.query_one("#s-hold").focus()
        editor.query_one("#s-hold").value = "200"
        await pilot.pause()
        assert text_of(app, "#err-steps") == "Step 1, hold: 200 is out of range; allowed: a number from 0 to 120 s"
        editor.query_one("#s-hold").value = "5"
        editor.query_one("#f-pip-max").value = "60"
        await pilot.pause()
        assert (
            text_of(app, "#err-steps") == "Step 1, PIP target: 95° is outside the PIP range limits; allowed: 0 to 60°"
        )
        for message in (text_of(app, e) for e in ("#err-steps", "#err-range_limits")):
            assert "_" not in message and "[" not in message and " deg" not in message
        editor.query_one("#f-pip-max").value = "100"
        editor.query_one("#s-pip").focus()
        editor.query_one("#s-pip").value = "80"  # a hook fist off the finger's path
        await pilot.pause()
        said = text_of(app, "#err-steps")
        assert said.startswith("Step 1, targets: hook-fist asks PIP 80° with DIP 65°") and "PIP 96°, DIP 65°" in said
        assert "_" not in said and " deg" not in said


async def test_per_step_targets_are_shown_and_edited(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-gentle"
        await pilot.pause()
        steps = editor.query_one("#e-steps")
        # tabletop: its MCP set to 55, PIP and DIP the pose's; the finger holds it so
        assert [str(cell) for cell in steps.get_row_at(0)[4:]] == ["55*", "0", "0", "55/0/0"]
        assert (editor.query_one("#s-mcp").value, editor.query_one("#s-pip").value) == ("55", "")
        assert editor.query_one("#s-pip").placeholder == "0"
        steps.move_cursor(row=2)
        await pilot.pause()
        assert [editor.query_one(f"#s-{j}").value for j in ("mcp", "pip", "dip")] == ["55", "60", "0"]
        editor.query_one("#s-pip").focus()
        editor.query_one("#s-pip").value = "75"  # above the PIP range limit of 70
        await pilot.pause()
        assert text_of(app, "#err-steps") == (
            "Step 3, PIP target: 75° is outside the PIP range limits; allowed: 0 to 70°"
        )
        editor.query_one("#s-pip").value = "65"
        await pilot.pause()
        assert [str(cell) for cell in steps.get_row_at(2)[4:]] == ["55*", "65*", "0*", "55/65/0"]
        editor.action_save()
        await pilot.pause()
        assert "Saved tendon-glide-gentle version 2" in text_of(app, "#e-status")
    (saved,) = protocol_versions(clinic_engine, "tendon-glide-gentle")
    assert saved.content["steps"][2]["targets"] == {"mcp_deg": 55.0, "pip_deg": 65.0, "dip_deg": 0.0}
    assert saved.content["steps"][0]["targets"] == {"mcp_deg": 55.0, "pip_deg": None, "dip_deg": None}


async def test_the_patient_id_of_a_patient_added_cannot_be_edited(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        screen = app.screen
        assert screen.query_one("#p-id").value == "demo-001" and screen.query_one("#p-id").disabled
        await click(pilot, "#p-id")
        await pilot.press("x")
        screen.query_one("#p-name").value = "Alex Demo-Example"
        await click(pilot, "#p-save")
        await pilot.pause()
        assert text_of(app, "#p-status") == "Saved patient demo-001."
    assert get_patient(clinic_engine, "demo-001").name == "Alex Demo-Example"


async def test_a_new_patient_starts_from_an_empty_form(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        screen = app.screen
        assert screen.query_one("#p-notes").value  # the demo patient's notes, being edited
        await click(pilot, "#p-new")
        await pilot.pause()
        assert [screen.query_one(f).value for f in ("#p-id", "#p-name", "#p-birth", "#p-notes")] == ["", "", "", ""]
        assert screen.query_one("#p-hand").is_blank() and not screen.query_one("#p-id").disabled
        assert text_of(app, "#p-title") == "New patient" and app.focused is screen.query_one("#p-id")
        screen.query_one("#patients-table").focus()
        await pilot.press("enter")  # the patient still selected in the list: edit it again
        assert text_of(app, "#p-title") == "Edit patient demo-001" and screen.query_one("#p-notes").value
        await click(pilot, "#p-new")
        await pilot.pause()
        await pilot.press(*"P-0002", "tab", *"Ben Example")
        await click(pilot, "#p-add")
        await pilot.pause()
        assert text_of(app, "#p-status") == "Added patient P-0002."
        assert text_of(app, "#p-title") == "Edit patient P-0002" and screen.query_one("#p-id").disabled
        assert "Ben Example: prescriptions in force" in text_of(app, "#patient-detail")
    ben = get_patient(clinic_engine, "P-0002")
    assert (ben.name, ben.notes, ben.birth_date, ben.affected_hand) == ("Ben Example", None, None, None)


async def test_prescriptions_are_said_in_words_with_the_next_sessions_and_zone(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        await pilot.pause()
        detail = text_of(app, "#patient-detail")
        assert (
            "tendon-glide-standard v2: 3 times a day at 9:00, 14:00 and 19:00, from Sun 4 Jan 2026, "
            "Europe/Berlin" in detail
        )
        assert "next: Thu 8 Jan at 9:00, 14:00 and 19:00" in detail  # NOW is 8:30 in Berlin
        assert "FREQ=" not in detail
        await pilot.press("f3")
        option = app.screen.query_one("#a-prescriptions").get_option_at_index(0)
        assert "3 times a day at 9:00, 14:00 and 19:00" in str(option.prompt)
        app.screen.query_one("#a-preset").value = "FREQ=WEEKLY;BYDAY=MO,TU,WE,TH,FR;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        await pilot.pause()
        assert text_of(app, "#a-words") == (
            "on weekdays, twice a day at 9:00 and 18:00, from Thu 8 Jan 2026, "
            "Europe/Berlin\nfirst: Thu 8 Jan at 9:00 and 18:00; Fri 9 Jan at 9:00"
        )


async def test_assign_pressed_twice_makes_one_prescription(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        (demo,) = patient_assignments(clinic_engine, "demo-001")
        pane.query_one("#a-version").value = demo.protocol_version_id
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert text_of(app, "#a-status") == (
            f"patient demo-001 has this prescription already: assignment {demo.id}, tendon-glide-standard v2 3 times "
            "a day at 9:00, 14:00 and 19:00, from Sun 4 Jan 2026, Europe/Berlin; end or change that one instead"
        )
        pane.query_one("#a-preset").value = "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "Assigned" in text_of(app, "#a-status")
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "has this prescription already" in text_of(app, "#a-status")
    assert len(patient_assignments(clinic_engine, "demo-001")) == 2


async def test_the_patients_prescriptions_follow_an_assignment_made_on_the_assign_tab(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        await pilot.pause()
        assert "every other day" not in text_of(app, "#patient-detail")
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        pane.query_one("#a-version").value = patient_assignments(clinic_engine, "demo-001")[0].protocol_version_id
        pane.query_one("#a-preset").value = "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        await pilot.press("f1")
        assert "every other day at 10:00" in text_of(app, "#patient-detail")


async def test_a_prescription_is_ended_from_a_day_and_changed_keeping_its_history(clinic_engine, tmp_path):
    from datetime import datetime

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        prescriptions = pane.query_one("#a-prescriptions")
        await click(pilot, "#a-change")
        assert text_of(app, "#a-status") == "Choose the prescription in the list first."
        prescriptions.focus()
        prescriptions.highlighted = 0
        await pilot.pause()
        (demo,) = patient_assignments(clinic_engine, "demo-001")
        assert pane.query_one("#a-version").value == demo.protocol_version_id
        assert pane.query_one("#a-start").value == "2026-01-09"  # a change starts tomorrow at the earliest
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        pane.query_one("#a-start").value = "2026-01-08"
        await click(pilot, "#a-change")
        await pilot.pause()
        assert "2026-01-09 or later" in text_of(app, "#a-status")
        pane.query_one("#a-start").value = "2026-01-12"
        await click(pilot, "#a-change")
        await pilot.pause()
        assert "Changed" in text_of(app, "#a-status")
        old, new = patient_assignments(clinic_engine, "demo-001")
        assert old.ends_at == new.starts_at == datetime(2026, 1, 11, 23, tzinfo=UTC)
        assert (old.rrule, new.rrule) == (demo.rrule, "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0")
        assert prescriptions.option_count == 2
        prescriptions.highlighted = 1
        pane.query_one("#a-end-day").value = "2026-01-07"
        await click(pilot, "#a-end")
        await pilot.pause()
        assert "2026-01-07 is in the past" in text_of(app, "#a-status")
        pane.query_one("#a-end-day").value = "2026-01-20"
        await click(pilot, "#a-end")
        await pilot.pause()
        assert text_of(app, "#a-status") == f"Ended assignment {new.id}: no session from Tue 20 Jan 2026 on."
        await pilot.press("f1")
        assert "twice a day at 9:00 and 18:00, from Mon 12 Jan 2026 to Mon 19 Jan 2026" in text_of(
            app, "#patient-detail"
        )
    rows = [
        (actor, action)
        for actor, action, changes in audited(clinic_engine, "assignments")
        if actor == CLINICIAN and set(changes) != {"signature"}  # a signature's own row follows each write
    ]
    assert rows == [(CLINICIAN, "update"), (CLINICIAN, "insert"), (CLINICIAN, "update")]
    assert unverified(clinic_engine) == {}  # the ended and the new prescription, each signed by the clinician


async def test_a_built_in_protocol_is_assigned_without_saving_it_first(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        choices = {str(label): value for label, value in pane.query_one("#a-version")._options}
        assert "tendon-glide-gentle v1 (built in)" in choices and "tendon-glide-standard v2" in choices
        assert "tendon-glide-standard v2 (built in)" not in choices  # the demo stored that one already
        pane.query_one("#a-version").value = choices["tendon-glide-gentle v1 (built in)"]
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "Assigned" in text_of(app, "#a-status")
    (gentle,) = protocol_versions(clinic_engine, "tendon-glide-gentle")
    assert patient_assignments(clinic_engine, "demo-001")[-1].protocol_version_id == gentle.id
    assert gentle.content["max_joint_speed_deg_s"] == 10
    assert (CLINICIAN, "insert") in [(a, act) for a, act, _ in audited(clinic_engine, "protocol_versions")]
    assert unverified(clinic_engine) == {}


async def test_a_protocol_saved_in_the_editor_and_assigned_is_a_prescription_the_patients_app_accepts(
    clinic_engine, tmp_path
):
    from datetime import datetime

    from db.prescriptions import verified_prescription

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        editor.query_one("#f-repetitions").value = "6"
        await pilot.pause()
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert "Saved tendon-glide-standard version 3" in text_of(app, "#e-status")
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        saved = protocol_versions(clinic_engine, "tendon-glide-standard")[-1]
        pane.query_one("#a-version").value = saved.id
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "Assigned" in text_of(app, "#a-status")
    assigned = verified_prescription(
        clinic_engine, "demo-001", saved.name, 3, saved.content, datetime(2026, 1, 9, 12, tzinfo=UTC)
    )
    assert assigned.clinician_id == get_clinician(clinic_engine, CLINICIAN).id and unverified(clinic_engine) == {}


async def test_start_from_asks_before_it_discards_unsaved_edits(clinic_engine, tmp_path):
    from app.tui.components.confirm import Confirm

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-gentle"  # nothing edited: no question
        await pilot.pause()
        assert editor.query_one("#f-name").value == "tendon-glide-gentle"
        editor.query_one("#f-repetitions").value = "7"
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        assert isinstance(app.screen, Confirm) and "not saved" in text_of(app, "#confirm-question")
        await pilot.press("escape")
        await pilot.pause()
        assert editor.query_one("#f-repetitions").value == "7"
        assert editor.query_one("#e-source").value == "tendon-glide-gentle"
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        await click(pilot, "#confirm-yes")
        await pilot.pause()
        assert editor.query_one("#f-name").value == "tendon-glide-standard"
        assert editor.query_one("#f-repetitions").value == "10"


async def test_an_export_asks_before_it_replaces_a_file(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    target = tmp_path / "demo-001.json"
    target.write_text("the therapist's own notes")
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        app.screen.query_one("#r-format").value = "json"
        await pilot.pause()
        await click(pilot, "#r-export")
        await pilot.pause()
        assert "exists already. Replace it?" in text_of(app, "#confirm-question")
        await click(pilot, "#confirm-no")
        await pilot.pause()
        assert target.read_text() == "the therapist's own notes"
        assert text_of(app, "#r-status") == "Not exported; the file is as it was."
        await click(pilot, "#r-export")
        await pilot.pause()
        await click(pilot, "#confirm-yes")
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert f"Written: {target}" in text_of(app, "#r-status")
    assert json.loads(target.read_text())["patient"][0]["identifier"] == "demo-001"


async def test_the_review_shows_times_in_the_patients_zone(clinic_engine, tmp_path):
    from zoneinfo import ZoneInfo

    from db import patient_sessions

    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        table = app.screen.query_one("#r-sessions")
        assert str(table.ordered_columns[0].label) == "Started (Europe/Berlin)"
        newest = patient_sessions(clinic_engine, "demo-001")[-1]
        assert table.get_row_at(0)[0] == newest.started_at.astimezone(ZoneInfo("Europe/Berlin")).strftime(
            "%Y-%m-%d %H:%M"
        )
        assert newest.started_at.strftime("%H:%M") != table.get_row_at(0)[0][-5:]


async def test_a_first_prescription_is_in_the_clinics_zone_not_the_previous_patients(clinic_engine, tmp_path):
    from db import add_patient

    add_patient(clinic_engine, "P-0002", "Ben Example", actor="setup")
    app = therapist_app(clinic_engine, tmp_path)
    app.settings = AppSettings(timezone="Europe/Lisbon")
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await choose_patient(pilot, "demo-001")
        await pilot.press("f3")
        assert app.screen.query_one("#a-timezone").value == "Europe/Berlin"  # the demo patient's
        await choose_patient(pilot, "P-0002")
        await pilot.press("f3")
        assert app.screen.query_one("#a-timezone").value == "Europe/Lisbon"


# -- the caseload ---------------------------------------------------------------------------------


def _caseload_record(engine) -> None:
    """Besides the demo patient (a safety stop, never reviewed): Ben, with nothing yet, and Cara,
    whose home device was enrolled five days ago and has never synced."""
    from db import add_patient
    from db.models import Device

    add_patient(engine, "P-0002", "Ben Example", actor="setup")
    cara = add_patient(engine, "P-0003", "Cara Example", actor="setup")
    with record_session(engine) as orm:
        orm.add(
            Device(
                patient_id=cara.id, label="Cara's laptop", token_sha256="c" * 64, enrolled_at=NOW - timedelta(days=5)
            )
        )
        orm.commit()


async def caseload_read(pilot) -> None:
    await pilot.app.workers.wait_for_complete()
    await pilot.pause()


def caseload_rows(app) -> list[list[str]]:
    table = app.screen.query_one("#cl-table")
    return [[str(cell) for cell in table.get_row_at(i)] for i in range(table.row_count)]


async def test_the_caseload_is_the_first_screen_flagged_patients_first(clinic_engine, tmp_path):
    _caseload_record(clinic_engine)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        assert isinstance(app.screen, CaseloadScreen)
        await caseload_read(pilot)
        table = app.screen.query_one("#cl-table")
        assert [str(c.label) for c in table.ordered_columns] == [
            "! ▼", "ID", "Name", "Last session", "Last sync", "Week", "Missed wk", "since Rx", "Stops", "Pain", "ROM"
        ]  # fmt: skip
        assert caseload_rows(app) == [
            ["!", "demo-001", "Alex Demo", "Wed 19:41 done", "not enrolled", "8/9 89%", "1", "2", "1", "steady", "↑ better"],
            ["!", "P-0003", "Cara Example", "—", "never", "—", "0", "0", "0", "—", "—"],
            ["", "P-0002", "Ben Example", "—", "not enrolled", "—", "0", "0", "0", "—", "—"],
        ]  # fmt: skip
        assert text_of(app, "#cl-summary").startswith("3 patients, 2 flagged. Read at 08:30 (Europe/Berlin)")
        detail = text_of(app, "#cl-detail")
        assert detail.startswith("Alex Demo (demo-001): 1 safety stop since the last review\n")
        assert "Safety stops since the last review (never reviewed): pressure too high (released) Sun 08:49." in detail
        assert "Missed 1 this week, 2 since the prescription began (Sun 4 Jan)." in detail
        await pilot.press("down")
        assert text_of(app, "#cl-detail").startswith("Cara Example (P-0003): never synced (5 days enrolled)")


async def test_the_caseload_and_the_patients_tab_give_a_prescriptions_first_day_in_its_own_zone(
    clinic_engine, tmp_path
):
    """The demo's prescription starts at midnight in Berlin, Sat 3 Jan 23:00 in UTC: a clinic in
    UTC showed "began (Sat 3 Jan)" in the caseload against "from Sun 4 Jan 2026" on the Patients tab."""
    app = make_therapist_app(AppSettings(timezone="UTC"), engine=clinic_engine, now=lambda: NOW, export_dir=tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await caseload_read(pilot)
        assert "since the prescription began (Sun 4 Jan)." in text_of(app, "#cl-detail")
        assert "pressure_high" not in text_of(app, "#cl-detail")
        await open_workspace(pilot)
        assert "from Sun 4 Jan 2026, Europe/Berlin" in text_of(app, "#patient-detail")


async def test_a_schedule_rule_that_is_not_one_is_said_in_a_sentence_naming_the_field(clinic_engine, tmp_path):
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot, "f3")
        app.screen.query_one("#a-rrule").value = "hello world;"
        await pilot.pause()
        assert text_of(app, "#a-words") == (
            "rrule 'hello world;': 'hello world' is not NAME=VALUE; a rule is such parts joined by ';' "
            "without spaces, e.g. FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0"
        )
        app.screen.query_one("AssignPane").assign()
        assert text_of(app, "#a-status") == text_of(app, "#a-words")
    assert len(patient_assignments(clinic_engine, "demo-001")) == 1


async def test_a_one_minute_idle_lock_says_minute(clinic_engine, tmp_path):
    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now, idle_lock_min=1)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        now.at += timedelta(minutes=1)
        app.lock_if_idle()
        await pilot.pause()
        assert text_of(app, "#login-notice") == "Logged out after 1 minute without use: log in again."


async def test_the_caseload_sorts_by_a_key_or_a_click_and_filters(clinic_engine, tmp_path):
    _caseload_record(clinic_engine)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await caseload_read(pilot)
        ids = lambda: [row[1] for row in caseload_rows(app)]  # noqa: E731
        await pilot.press("s")  # the next column: ID, A to Z
        assert ids() == ["demo-001", "P-0002", "P-0003"]
        assert str(app.screen.query_one("#cl-table").ordered_columns[1].label) == "ID ▲"
        await pilot.press("d")
        assert ids() == ["P-0003", "P-0002", "demo-001"]
        table = app.screen.query_one("#cl-table")
        x = sum(c.get_render_width(table) for c in table.ordered_columns[:2]) + 2
        await pilot.click("#cl-table", offset=(x, 0))  # the Name header
        await pilot.pause()
        assert ids() == ["demo-001", "P-0002", "P-0003"]  # Alex, Ben, Cara
        await pilot.click("#cl-table", offset=(x, 0))
        await pilot.pause()
        assert ids() == ["P-0003", "P-0002", "demo-001"]
        await pilot.press("f")  # flagged only
        assert app.screen.query_one("#cl-flagged").value and ids() == ["P-0003", "demo-001"]
        assert text_of(app, "#cl-summary").startswith("3 patients, 2 flagged; 2 shown.")
        await pilot.press("f", "slash", *"ben")  # all again; find Ben (typed, not keys of the table)
        assert ids() == ["P-0002"] and text_of(app, "#cl-detail").startswith("Ben Example (P-0002)")
        app.screen.query_one("#cl-find").value = "nobody"
        await pilot.pause()
        assert ids() == [] and text_of(app, "#cl-detail") == "No patient matches."
        app.screen.query_one("#cl-find").value = "p-000"
        await pilot.press("enter")  # from the field: to the table
        assert app.focused is table and ids() == ["P-0003", "P-0002"]


def record_a_session(engine, patient: str, minutes_before_now: int) -> None:
    """A completed session, recorded as `run --patient` or the patient app records one (another process's, in life)."""
    from db import SessionRecorder
    from protocols.records import SessionStatus

    version = protocol_versions(engine, "tendon-glide-standard")[0]
    started = NOW - timedelta(minutes=minutes_before_now)
    SessionRecorder.open(engine, patient, version.id, started_at=started).finish(SessionStatus.COMPLETED)


async def shown(pilot, what: str, check) -> None:
    """Wait until `check()` holds on the screen: the app's look at the record comes on its own timer."""
    deadline = time.monotonic() + HANG_S
    while not check():
        assert time.monotonic() < deadline, f"never shown: {what}"
        await pilot.pause(0.05)


async def test_sessions_recorded_while_the_app_is_open_show_where_the_therapist_is(clinic_engine, tmp_path):
    """Issue 26: F4 said "No sessions recorded yet" after two sessions recorded with the app open."""
    _caseload_record(clinic_engine)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await caseload_read(pilot)
        await pilot.press("down", "down")  # Ben, the last row: the therapist's place
        assert app.screen.highlighted() == "P-0002"
        record_a_session(clinic_engine, "P-0002", 10)  # 07:20 UTC, 08:20 in Berlin
        ben = lambda: next(row for row in caseload_rows(app) if row[1] == "P-0002")  # noqa: E731
        await shown(pilot, "Ben's session in the caseload", lambda: ben()[3] == "today 08:20 done")
        assert app.screen.highlighted() == "P-0002" and isinstance(app.screen, CaseloadScreen)

        await pilot.press("enter")  # Ben in the workspace; a name typed, not saved
        await pilot.pause()
        app.screen.query_one("#p-name").value = "Ben Example-Unsaved"
        await pilot.press("f4")
        await pilot.pause()
        assert text_of(app, "#r-patient") == "Ben Example (P-0002): 1 session"
        sessions = app.screen.query_one("#r-sessions")
        highlighted = lambda: sessions.coordinate_to_cell_key(sessions.cursor_coordinate).row_key.value  # noqa: E731
        first = highlighted()
        # in UTC: Ben has no prescription, so no zone of his own
        assert text_of(app, "#r-events").startswith(f"Session {first}, 2026-01-08 07:20")
        record_a_session(clinic_engine, "P-0002", 5)
        await shown(pilot, "the second session in the review", lambda: "2 sessions" in text_of(app, "#r-patient"))
        assert sessions.row_count == 2 and highlighted() == first  # the new one above it, the place kept
        assert text_of(app, "#r-events").startswith(f"Session {first},")
        sessions.move_cursor(row=0)  # the newer one, chosen
        await pilot.pause()
        chosen = highlighted()
        assert chosen != first and text_of(app, "#r-events").startswith(f"Session {chosen}, 2026-01-08 07:25")
        app.screen.query_one("#r-path").value = str(tmp_path / "ben-typed.pdf")
        record_a_session(clinic_engine, "P-0002", 1)
        await shown(pilot, "the third session in the review", lambda: "3 sessions" in text_of(app, "#r-patient"))
        assert highlighted() == chosen and text_of(app, "#r-events").startswith(f"Session {chosen},")
        assert app.screen.query_one("#r-path").value == str(tmp_path / "ben-typed.pdf")
        patients = app.screen.query_one("#patients-table")
        assert patients.get_cell("P-0002", patients.ordered_columns[4].key) == "3"
        assert patients.coordinate_to_cell_key(patients.cursor_coordinate).row_key.value == "P-0002"
        assert app.screen.query_one("#p-name").value == "Ben Example-Unsaved"  # the edit is not clobbered
        assert app.signer is not None  # all without logging out
    assert get_patient(clinic_engine, "P-0002").name == "Ben Example"


async def test_enter_opens_the_patient_in_the_workspace_and_escape_comes_back_to_a_fresh_caseload(
    clinic_engine, tmp_path
):
    from db import add_patient

    _caseload_record(clinic_engine)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await caseload_read(pilot)
        await pilot.press("down", "down", "enter")  # Ben
        assert isinstance(app.screen, ClinicScreen)
        await pilot.pause()
        assert app.screen.query_one("TabbedContent").active == "patients"
        assert app.screen.query_one("#p-id").value == "P-0002"
        assert text_of(app, "#r-patient") == "Ben Example (P-0002): 0 sessions"  # the other tabs work on Ben
        await pilot.press("f2")
        app.screen.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        app.screen.query_one("#f-repetitions").value = "7"  # not saved
        add_patient(clinic_engine, "P-0004", "Dan Example", actor="a colleague")  # at another workstation
        await pilot.press("escape")
        await caseload_read(pilot)
        assert isinstance(app.screen, CaseloadScreen)
        assert [row[1] for row in caseload_rows(app)] == ["demo-001", "P-0003", "P-0002", "P-0004"]
        assert text_of(app, "#cl-detail").startswith("Ben Example (P-0002)")  # still the one opened
        await pilot.press("up", "up", "f4")  # the demo patient, on the Review tab
        await pilot.pause()
        assert app.screen.query_one("TabbedContent").active == "review"
        assert text_of(app, "#r-patient").startswith("Alex Demo (demo-001)")
        assert app.screen.query_one("#p-id").value == "demo-001"
        await pilot.press("f2")
        assert app.screen.query_one("#f-repetitions").value == "7"  # the workspace kept its edit
        await pilot.press("ctrl+l")
        await pilot.pause()
        await log_in(pilot)
        await caseload_read(pilot)
        await pilot.press("f2")
        await pilot.pause()
        assert app.screen.query_one("#f-repetitions").value != "7"  # a new sitting keeps nothing of the last


async def test_m_marks_the_patient_reviewed_under_the_clinician_and_r_reads_again(clinic_engine, tmp_path):
    from db.models import PatientReview

    now = SettableNow()
    app = therapist_app(clinic_engine, tmp_path, now)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await caseload_read(pilot)
        assert caseload_rows(app)[0][8] == "1"  # the demo patient's stop
        now.at += timedelta(minutes=5)
        await pilot.press("m")
        await caseload_read(pilot)
        assert text_of(app, "#cl-status") == "Marked demo-001 reviewed at 08:35: safety stops count from now."
        row = caseload_rows(app)[0]
        assert (row[0], row[8]) == ("", "0")
        assert "Safety stops since the last review (reviewed today 08:35): none." in text_of(app, "#cl-detail")
        with clinic_engine.begin() as connection:  # a colleague's patient, added meanwhile
            connection.execute(
                text("INSERT INTO patients (identifier, name, created_at) VALUES ('P-0009', 'Eve Example', :at)"),
                {"at": NOW.replace(tzinfo=None)},
            )
        assert len(caseload_rows(app)) == 1
        await pilot.press("r")
        await caseload_read(pilot)
        assert [row[1] for row in caseload_rows(app)] == ["demo-001", "P-0009"]
        assert text_of(app, "#cl-status") == ""
    with record_session(clinic_engine) as orm:
        (review,) = orm.scalars(select(PatientReview)).all()
    assert review.clinician_id == get_clinician(clinic_engine, CLINICIAN).id and review.reviewed_at == now.at
    assert (CLINICIAN, "reviewed") in [(actor, action) for actor, action, _ in audited(clinic_engine, "patients")]


# -- a patient's home devices ------------------------------------------------------------------------


def devices_rows(app) -> list[list[str]]:
    table = app.screen.query_one("#devices-table")
    return [[str(cell) for cell in table.get_row_at(i)] for i in range(table.row_count)]


async def test_enrol_a_device_shows_a_one_time_code_once_and_it_redeems_for_the_patient(clinic_engine, tmp_path):
    from app.tui.components.devices import EnrolmentCodeScreen
    from db.devices import EnrolmentRefused, redeem_code

    app = therapist_app(clinic_engine, tmp_path, server_url="https://clinic.example:8443/")
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)  # the demo patient, highlighted first on the caseload
        assert "No home device yet" in text_of(app, "#d-none") and not app.screen.query_one("#devices-table").display
        await click(pilot, "#d-enrol")
        assert isinstance(app.screen, EnrolmentCodeScreen)
        code = "-".join(text_of(app, "#ec-code").split("   ")).replace(" ", "")  # as read out: K 7 Q M   2 X …
        assert len(code) == 19 and code.count("-") == 3
        assert text_of(app, "#ec-title") == "Enrolment code for Alex Demo (demo-001)"
        # Made at 07:30 UTC on Thursday, for 24 hours, said in the patient's zone.
        assert "valid until Fri 9 Jan 2026 at 08:30 (Europe/Berlin)" in text_of(app, "#ec-expiry")
        assert f"exo-session enrol --server https://clinic.example:8443 --code {code}" in text_of(app, "#ec-home")
        await click(pilot, "#ec-copy")
        assert app.clipboard == code
        await click(pilot, "#ec-done")
        assert isinstance(app.screen, ClinicScreen) and code not in " ".join(
            str(w.content) for w in app.screen.query("Static")
        )  # shown once: gone with its window
        assert text_of(app, "#d-status").startswith("Made a code for demo-001.")
        enrolled = redeem_code(clinic_engine, code, "kitchen laptop", now=NOW + timedelta(hours=1))
        assert enrolled.patient_identifier == "demo-001"
        with pytest.raises(EnrolmentRefused):  # single use
            redeem_code(clinic_engine, code, "another laptop", now=NOW + timedelta(hours=1))
        await pilot.press("escape")  # the caseload, and the patient again: the device enrolled meanwhile is listed
        await open_workspace(pilot)
        assert devices_rows(app) == [[str(enrolled.device_id), "kitchen laptop", "active", "today 09:30", "—", "—"]]
    made, reused = audited(clinic_engine, "enrolment_codes")  # made under the clinician; the second try refused
    assert made[:2] == (CLINICIAN, "insert")
    assert reused[1] == "refused" and reused[2]["why"].startswith("used already")


async def test_revoke_asks_first_then_the_devices_token_is_refused(clinic_engine, tmp_path):
    from db.accounts import authenticate
    from db.devices import device_scope, new_enrolment_code, redeem_code

    code = new_enrolment_code(clinic_engine, authenticate(clinic_engine, CLINICIAN, PASSPHRASE), "demo-001", now=NOW)
    enrolled = redeem_code(clinic_engine, code.code, "kitchen laptop", now=NOW)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await open_workspace(pilot)
        assert devices_rows(app)[0][1:3] == ["kitchen laptop", "active"]
        await click(pilot, "#d-revoke")
        assert "Revoke kitchen laptop" in text_of(app, "#confirm-question")
        await pilot.press("escape")
        await pilot.pause()
        assert text_of(app, "#d-status") == f"kitchen laptop (device {enrolled.device_id}) stays enrolled."
        assert device_scope(clinic_engine, enrolled.token, now=NOW) is not None
        await click(pilot, "#d-revoke")
        await click(pilot, "#confirm-yes")
        assert device_scope(clinic_engine, enrolled.token, now=NOW) is None
        assert devices_rows(app)[0][1:3] == ["kitchen laptop", "revoked"]
        assert text_of(app, "#d-status") == (
            f"Revoked kitchen laptop (device {enrolled.device_id}): its token is refused from now on."
        )
        assert app.screen.query_one("#d-revoke").disabled  # nothing left to revoke
    assert (CLINICIAN, "revoke") in [(actor, action) for actor, action, _ in audited(clinic_engine, "devices")]


def test_a_server_address_that_homes_could_not_use_is_one_line_before_the_app_opens(clinic_engine, monkeypatch, capsys):
    monkeypatch.setenv("EXO_SESSION_SERVER_URL", "http://clinic.example:8443")
    assert main(["therapist", "--db", str(clinic_engine.url)]) == 2
    assert capsys.readouterr().err.strip() == (
        "exo-session: EXO_SESSION_SERVER_URL: plain http only to this machine (loopback); a clinic's server is https"
    )
