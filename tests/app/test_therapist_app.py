"""The therapist app through Pilot: first run sets the passphrase, a wrong one is refused, patients
added and edited, a protocol edited and saved as a new version, an assignment, review and export;
every change audited under the clinician."""

from __future__ import annotations

import json
from datetime import UTC

from sqlalchemy import select

from app.tui.components.clinic import ClinicScreen
from app.tui.components.login import LoginScreen
from app.tui.passphrase import hash_passphrase, verify_passphrase
from app.tui.settings import AppSettings
from app.tui.therapist_app import make_therapist_app
from db import (
    add_clinician,
    get_clinician,
    get_patient,
    patient_assignments,
    protocol_versions,
    set_clinician_passphrase_hash,
)
from db.audit import record_session
from db.models import AuditEntry
from tests.app.apps_support import NOW, click, running, text_of

PASSPHRASE = "correct horse battery"
CLINICIAN = "ot-jane"


def therapist_app(engine, tmp_path, with_clinician=True):
    if with_clinician:
        add_clinician(engine, CLINICIAN, "Jane Example", actor="setup")
        set_clinician_passphrase_hash(engine, CLINICIAN, hash_passphrase(PASSPHRASE), actor="setup")
    return make_therapist_app(
        AppSettings(timezone="Europe/Berlin"), engine=engine, now=lambda: NOW, export_dir=tmp_path
    )


async def log_in(pilot, passphrase=PASSPHRASE):
    pilot.app.screen.query_one("#passphrase").value = passphrase
    pilot.app.screen.query_one("#passphrase").focus()
    await pilot.press("enter")
    await pilot.pause()


def audited(engine, table):
    with record_session(engine) as orm:
        return orm.execute(
            select(AuditEntry.actor, AuditEntry.action, AuditEntry.changes).where(AuditEntry.table_name == table)
        ).all()


async def test_the_first_run_sets_a_passphrase_stored_only_as_a_salted_hash(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path, with_clinician=False)
    async with running(app, size=(120, 40)) as pilot:
        screen = app.screen
        assert isinstance(screen, LoginScreen) and screen.first_run
        for field, value in (
            ("#clinician", CLINICIAN),
            ("#name", "Jane Example"),
            ("#passphrase", "short"),
            ("#repeat", "short"),
        ):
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
        assert "Saved tendon-glide-standard version 2" in text_of(app, "#e-status")
        assert editor.query_one("#e-source").value == "tendon-glide-standard"  # still shown as where it started
    stored = protocol_versions(demo_engine, "tendon-glide-standard")
    assert [v.version for v in stored] == [1, 2]
    content = stored[-1].content
    assert content["repetitions"] == 5 and content["warmup_cycles"] == 1
    assert [s["pose"] for s in content["steps"]] == [
        "hook-fist",
        "straight-hand",
        "tabletop",
        "full-fist",
        "straight-fist",
    ]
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
        assert "Safety events:" in text_of(app, "#r-events") and "Comfort" in text_of(app, "#r-events")
        pane.query_one("#r-format").value = "json"
        await pilot.pause()
        target = tmp_path / "demo-001.json"
        assert pane.query_one("#r-path").value == str(target)
        await click(pilot, "#r-export")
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
        await click(pilot, "#r-export")
        assert first_progress.wait(10)
        assert "Escape cancels" in text_of(app, "#r-status")
        await pilot.press("escape")
        escape_pressed.set()
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert "Export cancelled; nothing was written." in text_of(app, "#r-status")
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


async def test_choosing_another_patient_clears_what_the_review_showed_of_the_previous_one(demo_engine, tmp_path):
    from db import add_patient

    add_patient(demo_engine, "P-0002", "Ben Example", actor="setup")
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await choose_patient(pilot, "demo-001")
        await pilot.press("f4")
        pane = app.screen.query_one("ReviewPane")
        table = pane.query_one("#r-sessions")
        tripped = next(i for i in range(table.row_count) if table.get_row_at(i)[1] == "tripped")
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


async def test_the_keys_shown_work_wherever_the_focus_is(demo_engine, tmp_path):
    from textual.widgets import TabbedContent
    from textual.widgets._tabbed_content import ContentTabs

    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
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
        assert "Saved tendon-glide-standard version 2" in text_of(app, "#e-status")
        shown = {b.binding.key for b in app.screen.active_bindings.values() if b.binding.show and b.enabled}
        assert {"f1", "f2", "f3", "f4", "ctrl+s", "ctrl+q"} <= shown
        editor.query_one("#f-name").focus()
        await pilot.press("ctrl+q")
        await pilot.pause()
    assert app.return_code == 0


async def test_every_validation_message_is_shown_whole_at_120_by_40(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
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


async def test_validation_speaks_the_forms_labels_and_steps_from_1(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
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
        assert text_of(app, "#err-steps") == (
            "Step 1, pose: hook-fist's default PIP target 90° is outside the PIP range limits; allowed: set step 1's "
            "PIP target within 0 to 60°, or widen the PIP range limits"
        )
        for message in (text_of(app, e) for e in ("#err-steps", "#err-range_limits")):
            assert "_" not in message and "[" not in message and " deg" not in message


async def test_per_step_targets_are_shown_and_edited(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 60)) as pilot:
        await log_in(pilot)
        await pilot.press("f2")
        editor = app.screen.query_one("ProtocolEditor")
        editor.query_one("#e-source").value = "tendon-glide-gentle"
        await pilot.pause()
        steps = editor.query_one("#e-steps")
        assert steps.get_row_at(0)[4:] == ["55*", "0", "0"]  # tabletop: its MCP set to 55, PIP and DIP the pose's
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
        assert steps.get_row_at(2)[4:] == ["55*", "65*", "0*"]
        editor.action_save()
        await pilot.pause()
        assert "Saved tendon-glide-gentle version 2" in text_of(app, "#e-status")
    (saved,) = protocol_versions(demo_engine, "tendon-glide-gentle")
    assert saved.content["steps"][2]["targets"] == {"mcp_deg": 55.0, "pip_deg": 65.0, "dip_deg": 0.0}
    assert saved.content["steps"][0]["targets"] == {"mcp_deg": 55.0, "pip_deg": None, "dip_deg": None}


async def test_the_patient_id_of_a_patient_added_cannot_be_edited(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        screen = app.screen
        assert screen.query_one("#p-id").value == "demo-001" and screen.query_one("#p-id").disabled
        await click(pilot, "#p-id")
        await pilot.press("x")
        screen.query_one("#p-name").value = "Alex Demo-Example"
        await click(pilot, "#p-save")
        await pilot.pause()
        assert text_of(app, "#p-status") == "Saved patient demo-001."
    assert get_patient(demo_engine, "demo-001").name == "Alex Demo-Example"


async def test_a_new_patient_starts_from_an_empty_form(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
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
    ben = get_patient(demo_engine, "P-0002")
    assert (ben.name, ben.notes, ben.birth_date, ben.affected_hand) == ("Ben Example", None, None, None)


async def test_prescriptions_are_said_in_words_with_the_next_sessions_and_zone(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.pause()
        detail = text_of(app, "#patient-detail")
        assert (
            "tendon-glide-standard v1: 3 times a day at 9:00, 14:00 and 19:00, from Sun 4 Jan 2026, "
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


async def test_assign_pressed_twice_makes_one_prescription(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        (demo,) = patient_assignments(demo_engine, "demo-001")
        pane.query_one("#a-version").value = demo.protocol_version_id
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert text_of(app, "#a-status") == (
            f"patient demo-001 has this prescription already: assignment {demo.id}, tendon-glide-standard v1 3 times "
            "a day at 9:00, 14:00 and 19:00, from Sun 4 Jan 2026, Europe/Berlin; end or change that one instead"
        )
        pane.query_one("#a-preset").value = "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "Assigned" in text_of(app, "#a-status")
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "has this prescription already" in text_of(app, "#a-status")
    assert len(patient_assignments(demo_engine, "demo-001")) == 2


async def test_the_patients_prescriptions_follow_an_assignment_made_on_the_assign_tab(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.pause()
        assert "every other day" not in text_of(app, "#patient-detail")
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        pane.query_one("#a-version").value = patient_assignments(demo_engine, "demo-001")[0].protocol_version_id
        pane.query_one("#a-preset").value = "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        await pilot.press("f1")
        assert "every other day at 10:00" in text_of(app, "#patient-detail")


async def test_a_prescription_is_ended_from_a_day_and_changed_keeping_its_history(demo_engine, tmp_path):
    from datetime import datetime

    app = therapist_app(demo_engine, tmp_path)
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
        (demo,) = patient_assignments(demo_engine, "demo-001")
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
        old, new = patient_assignments(demo_engine, "demo-001")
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
    rows = [(actor, action) for actor, action, _ in audited(demo_engine, "assignments") if actor == CLINICIAN]
    assert rows == [(CLINICIAN, "update"), (CLINICIAN, "insert"), (CLINICIAN, "update")]


async def test_a_built_in_protocol_is_assigned_without_saving_it_first(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f3")
        pane = app.screen.query_one("AssignPane")
        choices = {str(label): value for label, value in pane.query_one("#a-version")._options}
        assert "tendon-glide-gentle v1 (built in)" in choices and "tendon-glide-standard v1" in choices
        assert "tendon-glide-standard v1 (built in)" not in choices  # the demo stored that one already
        pane.query_one("#a-version").value = choices["tendon-glide-gentle v1 (built in)"]
        pane.query_one("#a-preset").value = "FREQ=DAILY;BYHOUR=10;BYMINUTE=0;BYSECOND=0"
        await click(pilot, "#a-assign")
        await pilot.pause()
        assert "Assigned" in text_of(app, "#a-status")
    (gentle,) = protocol_versions(demo_engine, "tendon-glide-gentle")
    assert patient_assignments(demo_engine, "demo-001")[-1].protocol_version_id == gentle.id
    assert gentle.content["max_joint_speed_deg_s"] == 10
    assert (CLINICIAN, "insert") in [(a, act) for a, act, _ in audited(demo_engine, "protocol_versions")]


async def test_start_from_asks_before_it_discards_unsaved_edits(demo_engine, tmp_path):
    from app.tui.components.confirm import Confirm

    app = therapist_app(demo_engine, tmp_path)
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


async def test_an_export_asks_before_it_replaces_a_file(demo_engine, tmp_path):
    app = therapist_app(demo_engine, tmp_path)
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


async def test_the_review_shows_times_in_the_patients_zone(demo_engine, tmp_path):
    from zoneinfo import ZoneInfo

    from db import patient_sessions

    app = therapist_app(demo_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await pilot.press("f4")
        table = app.screen.query_one("#r-sessions")
        assert str(table.ordered_columns[0].label) == "Started (Europe/Berlin)"
        newest = patient_sessions(demo_engine, "demo-001")[-1]
        assert table.get_row_at(0)[0] == newest.started_at.astimezone(ZoneInfo("Europe/Berlin")).strftime(
            "%Y-%m-%d %H:%M"
        )
        assert newest.started_at.strftime("%H:%M") != table.get_row_at(0)[0][-5:]


async def test_a_first_prescription_is_in_the_clinics_zone_not_the_previous_patients(demo_engine, tmp_path):
    from db import add_patient

    add_patient(demo_engine, "P-0002", "Ben Example", actor="setup")
    app = therapist_app(demo_engine, tmp_path)
    app.settings = AppSettings(timezone="Europe/Lisbon")
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        await choose_patient(pilot, "demo-001")
        await pilot.press("f3")
        assert app.screen.query_one("#a-timezone").value == "Europe/Berlin"  # the demo patient's
        await choose_patient(pilot, "P-0002")
        await pilot.press("f3")
        assert app.screen.query_one("#a-timezone").value == "Europe/Lisbon"
