"""The therapist app through Pilot: first run sets the passphrase, a wrong one is refused, patients
added and edited, a protocol edited and saved as a new version, an assignment, review and export;
every change audited under the clinician."""

from __future__ import annotations

import json

from sqlalchemy import select

from app.tui.components.clinic import ClinicScreen
from app.tui.components.login import LoginScreen
from app.tui.passphrase import hash_passphrase, verify_passphrase
from app.tui.settings import AppSettings
from app.tui.therapist_app import make_therapist_app
from db import add_clinician, get_clinician, patient_assignments, protocol_versions, set_clinician_passphrase_hash
from db.audit import record_session
from db.models import AuditEntry
from tests.app.apps_support import NOW, running, text_of

PASSPHRASE = "correct horse battery"
CLINICIAN = "ot-jane"


def therapist_app(engine, tmp_path, with_clinician=True):
    if with_clinician:
        add_clinician(engine, CLINICIAN, "Jane Example", actor="setup")
        set_clinician_passphrase_hash(engine, CLINICIAN, hash_passphrase(PASSPHRASE), actor="setup")
    return make_therapist_app(AppSettings(timezone="Europe/Berlin"), engine=engine, now=lambda: NOW,
                              export_dir=tmp_path)


async def log_in(pilot, passphrase=PASSPHRASE):
    pilot.app.screen.query_one("#passphrase").value = passphrase
    pilot.app.screen.query_one("#passphrase").focus()
    await pilot.press("enter")
    await pilot.pause()


def audited(engine, table):
    with record_session(engine) as orm:
        return orm.execute(select(AuditEntry.actor, AuditEntry.action, AuditEntry.changes)
                           .where(AuditEntry.table_name == table)).all()


async def test_the_first_run_sets_a_passphrase_stored_only_as_a_salted_hash(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path, with_clinician=False)
    async with running(app, size=(120, 40)) as pilot:
        screen = app.screen
        assert isinstance(screen, LoginScreen) and screen.first_run
        for field, value in (("#clinician", CLINICIAN), ("#name", "Jane Example"), ("#passphrase", "short"),
                             ("#repeat", "short")):
            screen.query_one(field).value = value
        screen.query_one("#repeat").focus()
        await pilot.press("enter")
        assert "at least 8 characters" in text_of(app, "#login-error")
        screen.query_one("#passphrase").value = PASSPHRASE
        screen.query_one("#repeat").value = PASSPHRASE
        await pilot.press("enter")
        await pilot.pause()
        assert isinstance(app.screen, ClinicScreen)
    stored = get_clinician(demo_engine, CLINICIAN).passphrase_hash
    assert stored.startswith("scrypt$32768$8$1$") and PASSPHRASE not in stored and verify_passphrase(PASSPHRASE, stored)
    assert hash_passphrase(PASSPHRASE) != stored  # a fresh salt every time
    changes = json.dumps([row.changes for row in audited(demo_engine, "clinicians")])
    assert stored not in changes and "(redacted)" in changes


async def test_a_wrong_passphrase_is_refused(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot, "correct horse battery staple")
        assert isinstance(app.screen, LoginScreen)
        assert "Wrong clinician ID or passphrase" in text_of(app, "#login-error")
        assert app.screen.query_one("#passphrase").value == ""
        app.screen.query_one("#clinician").value = "nobody"
        await log_in(pilot)
        assert isinstance(app.screen, LoginScreen)
        app.screen.query_one("#clinician").value = CLINICIAN
        await log_in(pilot)
        assert isinstance(app.screen, ClinicScreen) and app.clinician == CLINICIAN


async def test_patients_are_added_and_edited_under_the_clinician(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        screen = app.screen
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
    rows = audited(demo_engine, "patients")
    mine = [(actor, action) for actor, action, _ in rows if actor == CLINICIAN]
    assert mine == [(CLINICIAN, "insert"), (CLINICIAN, "update")]


async def test_a_protocol_edited_with_messages_beside_the_fields_is_saved_as_a_new_version(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        assert "saves as version 2" in text_of(app, "#e-version")
        editor.query_one("#f-repetitions").value = "0"
        await pilot.pause()
        assert "repetitions" in text_of(app, "#err-repetitions") and "allowed" in text_of(app, "#err-repetitions")
        editor.query_one("#f-repetitions").value = "5"
        editor.query_one("#f-warmup").value = "1"
        editor.query_one("#f-pip-max").value = "60"  # below the hook fist's 90°: refused beside the steps
        await pilot.pause()
        assert "pip" in text_of(app, "#err-steps")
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
        assert "Saved tendon-glide-standard version 2" in text_of(app, "#e-status")
    stored = protocol_versions(demo_engine, "tendon-glide-standard")
    assert [v.version for v in stored] == [1, 2]
    content = stored[-1].content
    assert content["repetitions"] == 5 and content["warmup_cycles"] == 1
    assert [s["pose"] for s in content["steps"]] == ["hook-fist", "straight-hand", "tabletop", "full-fist", "straight-fist"]
    assert stored[0].content["repetitions"] == 10  # version 1 untouched
    assert (CLINICIAN, "insert") in [(actor, action) for actor, action, _ in audited(demo_engine, "protocol_versions")]


async def test_a_plan_the_finger_cannot_make_is_shown_and_not_saved(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-standard"
        await pilot.pause()
        editor.query_one("#f-dip-max").value = "66"  # the full fist's 70° DIP default is then out of range
        await pilot.pause()
        assert "dip" in text_of(app, "#err-steps")
        editor.action_save()
        assert "Not saved" in text_of(app, "#e-status")
    assert [v.version for v in protocol_versions(demo_engine, "tendon-glide-standard")] == [1]


async def test_an_assignment_with_a_preset_schedule_is_stored_under_the_clinician(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.pause()  # the patients table highlights demo-001: the patient of the other tabs
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        version = protocol_versions(demo_engine, "tendon-glide-standard")[0]
        pane.query_one("#a-version").value = version.id
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        await pilot.pause()
        assert pane.query_one("#a-rrule").value == "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        pane.query_one("#a-rrule").value = "FREQ=SOMETIMES"
        pane.assign()
        assert "rrule" in text_of(app, "#a-status")
        pane.query_one("#a-rrule").value = "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
        pane.assign()
        assert "Assigned" in text_of(app, "#a-status")
    assignments = patient_assignments(demo_engine, "demo-001")
    assert assignments[-1].rrule == "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"
    assert assignments[-1].timezone == "Europe/Berlin"
    assert (CLINICIAN, "insert") in [(actor, action) for actor, action, _ in audited(demo_engine, "assignments")]


async def test_review_shows_range_of_motion_and_events_and_exports_with_progress(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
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
        assert "safety events" in text_of(app, "#r-events") and "Comfort" in text_of(app, "#r-events")
        pane.query_one("#r-format").value = "json"
        await pilot.pause()
        target = tmp_path / "demo-001.json"
        assert pane.query_one("#r-path").value == str(target)
        await pilot.click("#r-export")
        await app.workers.wait_for_complete()
        await pilot.pause()
        bar = pane.query_one("#r-progress")
        assert bar.progress == bar.total
        assert f"Written: {target}" in text_of(app, "#r-status")
    assert json.loads(target.read_text())["patient"][0]["identifier"] == "demo-001"


async def test_escape_cancels_an_export_and_leaves_no_file(demo_engine, tmp_path, monkeypatch):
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
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        await pilot.pause()
        pane = app.screen.query_one("ReviewPane")
        (tmp_path / "exports").mkdir()
        pane.query_one("#r-path").value = str(tmp_path / "exports" / "demo-001.pdf")
        await pilot.click("#r-export")
        assert first_progress.wait(10)
        assert "Escape cancels" in text_of(app, "#r-status")
        await pilot.press("escape")
        escape_pressed.set()
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "Export cancelled; nothing was written." in text_of(app, "#r-status")
    assert list((tmp_path / "exports").iterdir()) == []
