"""Hostile text in the record and in the forms, on every screen of both apps that shows it.

A name, a note, a device's label, an event's message or what a therapist types may look like
markup ("Ann [/]", "[@click=app.quit]z[/]") or hold a terminal escape or a bidi override. Each
screen must show it as typed, markup and all, with control and format characters escaped as the
command line escapes them (`\\x1b`, `\\u202e`): never a crash, never a link, never a character
that rewrites the terminal or reorders the line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from datetime import timedelta

import pytest
from sqlalchemy import select, text

from app.tui.components.caseload import CaseloadScreen
from app.tui.components.confirm import Confirm
from app.tui.components.devices import EnrolmentCodeScreen
from app.tui.components.history import HistoryScreen
from app.tui.components.home import HomeScreen
from app.tui.patient_app import make_patient_app
from app.tui.settings import AppSettings
from app.tui.therapist_app import make_therapist_app
from db import record_comfort, store_protocol_version, update_patient
from db.accounts import add_account, authenticate
from db.audit import record_session
from db.devices import new_enrolment_code, redeem_code
from db.models import SafetyEventRow, TherapySession
from protocols import load_builtin_protocol
from tests.app.apps_support import CLINICIAN, NOW, PASSPHRASE, PacedClock, Rigs, click, log_in, running, terminal_lines

SIZE = (160, 50)


@dataclass(frozen=True)
class Hostile:
    """Texts for the record and the forms, each with what a screen must show of it."""

    name: str  # the patient's, its first word first (the patient's greeting shows that)
    notes: str
    clinician_name: str
    device_label: str
    comfort_note: str
    event_message: str
    description: str  # a stored protocol version's
    typed: str  # what a therapist or patient types into a field

    def shown(self, field: str) -> str:
        raw = getattr(self, field)
        return raw.translate(ESCAPES)


#: The characters of the texts below that the screens show escaped, and how.
ESCAPES = {0x1B: "\\x1b", 0x202E: "\\u202e", 0x200B: "\\u200b", 0x2066: "\\u2066", 0x0A: "\\n", 0x07: "\\x07"}

MARKUP = Hostile(
    name="[bold]x Ann [/]",
    notes="[link=file:///etc]y[/link]",
    clinician_name="[@click=app.quit]z[/] Lee",
    device_label="[bold]x laptop [/]",
    comfort_note="[@click=app.quit]z[/]",
    event_message="Ann [/] [link=file:///etc]y[/link]",
    description="[bold]x [@click=app.quit]z[/]",
    typed="[@click=app.quit]z[/]",
)
CONTROLS = Hostile(
    name="Bo\u202eb Ann\x1b[2J",
    notes="see\x1b[31m\u200bhere\nnow",
    clinician_name="Lee\u2066\x1b[7m",
    device_label="lap\u202etop\x1b[2J",
    comfort_note="sore\x1b[2J\u202e",
    event_message="stop\x07\x1b[31m\u202ered",
    description="first\u202e\x1b[31m",
    typed="x\x1b[2J\u202e",
)


@pytest.fixture(params=[MARKUP, CONTROLS], ids=["markup", "controls"])
def hostile(request) -> Hostile:
    return request.param


def make_hostile(engine, hostile: Hostile) -> int:
    """The demo patient renamed and noted, a clinician, a device, a stored protocol version, an
    event's message and a comfort note, all hostile; the ID of the session with both."""
    signer = authenticate(engine, CLINICIAN, PASSPHRASE)
    update_patient(engine, "demo-001", hostile.name, notes=hostile.notes, actor=CLINICIAN)
    add_account(engine, signer, "ot-lee", hostile.clinician_name, "lee's passphrase")
    code = new_enrolment_code(engine, signer, "demo-001", now=NOW)
    redeem_code(engine, code.code, "kitchen laptop", now=NOW)
    content = load_builtin_protocol("tendon-glide-standard").model_dump(mode="json")
    store_protocol_version(engine, "hostile-glide", 1, content | {"name": "hostile-glide"}, signer=signer)
    with record_session(engine) as orm:
        session_id = orm.scalar(
            select(SafetyEventRow.session_id).join(TherapySession).order_by(TherapySession.started_at.desc())
        )
    with engine.begin() as connection:  # what a record written elsewhere (a home's, synced) may hold
        connection.execute(text("UPDATE devices SET label = :label"), {"label": hostile.device_label})
        connection.execute(
            text("UPDATE safety_events SET message = :m WHERE session_id = :s"),
            {"m": hostile.event_message, "s": session_id},
        )
        connection.execute(text("DELETE FROM comfort_reports WHERE session_id = :s"), {"s": session_id})
        connection.execute(
            text("UPDATE protocol_versions SET content = json_set(content, '$.description', :d) WHERE name = :n"),
            {"d": hostile.description, "n": "hostile-glide"},
        )
    record_comfort(engine, session_id, 2, hostile.comfort_note, actor="patient demo-001")
    return session_id


async def drawn(pilot) -> str:
    """The terminal as the person sees it now, row after row."""
    await pilot.pause()
    return "\n".join(terminal_lines(pilot.app))


async def seen(pilot, selector: str) -> str:
    """What the widget shows on the terminal, scrolled into view, its rows joined as one line (a long
    message wraps)."""
    widget = pilot.app.screen.query_one(selector)
    widget.scroll_visible(animate=False)
    await pilot.pause()
    region = widget.region
    rows = terminal_lines(pilot.app)[region.y : region.bottom]
    return " ".join(row[region.x : region.right].strip() for row in rows).strip()


def field(pilot, selector: str) -> str:
    return pilot.app.screen.query_one(selector).value


async def typed_into(pilot, selector: str, value: str) -> None:
    widget = pilot.app.screen.query_one(selector)
    widget.focus()
    widget.value = value
    await pilot.pause()


async def test_the_therapist_app_shows_hostile_record_text_as_typed(clinic_engine, tmp_path, hostile):
    session_id = make_hostile(clinic_engine, hostile)
    name = hostile.shown("name")
    app = make_therapist_app(
        AppSettings(timezone="Europe/Berlin"), engine=clinic_engine, now=lambda: NOW, export_dir=tmp_path
    )
    async with running(app, size=SIZE) as pilot:
        await log_in(pilot)
        await app.workers.wait_for_complete()
        assert isinstance(app.screen, CaseloadScreen)
        screen = await drawn(pilot)
        assert f"{name} (demo-001)" in screen  # the detail line, whole
        assert re.search(rf"demo-001 +{re.escape(name[:17])}", screen)  # the table's cell, cut to its width
        await pilot.press("f1")
        screen = await drawn(pilot)
        assert f"{name}: prescriptions in force" in screen
        assert field(pilot, "#p-name") == name and field(pilot, "#p-notes") == hostile.shown("notes")
        assert hostile.shown("device_label") in screen

        await click(pilot, "#d-revoke")
        assert isinstance(app.screen, Confirm)
        assert f"Revoke {hostile.shown('device_label')} (device 1) of demo-001?" in await seen(
            pilot, "#confirm-question"
        )
        await pilot.press("escape")
        assert f"{hostile.shown('device_label')} (device 1) stays enrolled." in await seen(pilot, "#d-status")
        await click(pilot, "#d-enrol")
        assert isinstance(app.screen, EnrolmentCodeScreen)
        assert f"Enrolment code for {name} (demo-001)" in await drawn(pilot)
        await click(pilot, "#ec-done")

        await typed_into(pilot, "#p-birth", hostile.typed)
        await click(pilot, "#p-save")
        assert f"Birth date: {hostile.typed!r} is not a day" in await seen(pilot, "#p-status")

        await pilot.press("f2")
        app.screen.query_one("#e-source").value = "hostile-glide"
        await pilot.pause()
        assert field(pilot, "#f-description") == hostile.shown("description")
        await typed_into(pilot, "#f-name", hostile.typed)
        assert hostile.typed.translate(ESCAPES) in await seen(pilot, "#err-name")  # the name's message quotes it

        await pilot.press("f3")
        screen = await drawn(pilot)
        assert f"Prescriptions of {name} (demo-001)" in screen
        await typed_into(pilot, "#a-timezone", hostile.typed)
        assert f"time zone {hostile.typed!r}: not an IANA zone name" in await seen(pilot, "#a-words")

        await pilot.press("f4")
        assert f"{name} (demo-001): " in await drawn(pilot)
        table = app.screen.query_one("#r-sessions")
        table.focus()
        table.move_cursor(row=table.get_row_index(str(session_id)))
        events = await seen(pilot, "#r-events")
        assert hostile.shown("event_message") in events
        assert f"pain 2/10, “{hostile.shown('comfort_note')}”" in events
        await typed_into(pilot, "#r-path", f"{tmp_path}/{hostile.typed}/out.pdf")
        await click(pilot, "#r-export")
        assert f"Folder {tmp_path}/{hostile.typed.translate(ESCAPES)} does not exist." in await seen(pilot, "#r-status")

        await pilot.press("f5")
        assert hostile.shown("clinician_name") in await drawn(pilot)
        await typed_into(pilot, "#c-id", hostile.typed)
        await click(pilot, "#c-unlock")
        assert hostile.typed.translate(ESCAPES) in await seen(pilot, "#c-status")  # the record's refusal quotes it
        assert app.is_running and app.return_code is None


def patient_app(engine):
    clock = PacedClock()
    app = make_patient_app(
        AppSettings(patient="demo-001"), engine=engine, rig_factory=Rigs(), clock_factory=lambda: clock, now=lambda: NOW
    )
    return app, clock


async def test_the_patient_app_shows_hostile_record_text_as_typed(clinic_engine, hostile):
    make_hostile(clinic_engine, hostile)
    app, clock = patient_app(clinic_engine)
    async with running(app, clock, size=SIZE) as pilot:
        assert isinstance(app.screen, HomeScreen)
        first_word = hostile.name.split()[0]
        assert f"Good morning, {first_word.translate(ESCAPES)}" in await drawn(pilot)
        await pilot.press("h")
        assert isinstance(app.screen, HistoryScreen)
        assert "Your sessions" in await drawn(pilot)
        await pilot.press("b")
        assert isinstance(app.screen, HomeScreen) and app.is_running


async def test_the_enrolment_screen_quotes_a_hostile_certificate_path_as_typed(empty_record, tmp_path, hostile):
    from db.database import open_database

    engine = open_database(empty_record)
    app = make_patient_app(AppSettings(db=empty_record), engine=engine, now=lambda: NOW)
    path = f"{tmp_path}/{hostile.typed}"
    async with running(app, size=SIZE) as pilot:
        await typed_into(pilot, "#enrol-server", "https://clinic.example:8443")
        await typed_into(pilot, "#enrol-code", "K7QM-2XDA-9TRH-CP4W")
        await typed_into(pilot, "#enrol-ca", path)
        await pilot.press("enter")
        assert f"The certificate file {path.translate(ESCAPES)}" in await seen(pilot, "#enrol-problem")
        assert app.is_running
    engine.dispose()


async def test_a_session_summary_shows_a_hostile_note_as_typed(demo_engine, hostile):
    from tests.app.apps_support import stop_and_end

    clock = PacedClock()
    app = make_patient_app(
        AppSettings(patient="demo-001"),
        engine=demo_engine,
        rig_factory=Rigs(),
        clock_factory=lambda: clock,
        now=lambda: NOW + timedelta(hours=2),
    )
    async with running(app, clock, size=SIZE) as pilot:
        await pilot.press("s")
        await stop_and_end(pilot, clock, 3.0)
        await pilot.press("3")
        await pilot.press("n")
        await typed_into(pilot, "#note", hostile.typed)
        await pilot.press("enter")
        assert f"Your note       {hostile.typed.translate(ESCAPES)}" in await drawn(pilot)
        assert app.is_running


@pytest.mark.parametrize("which", ["therapist", "patient"])
def test_an_app_that_crashed_exits_1_not_0(clinic_engine, monkeypatch, which):
    """Textual shows the traceback and sets its return code 1; the command said 0, as if all was well."""
    from app.cli import main
    from app.tui.patient_app import PatientApp
    from app.tui.therapist_app import TherapistApp

    def crashed(self, *args, **kwargs):  # as Textual ends an app whose handler raised
        self._return_code = 1

    monkeypatch.setattr(TherapistApp if which == "therapist" else PatientApp, "run", crashed)
    argv = ["therapist"] if which == "therapist" else ["--patient", "demo-001"]
    assert main([*argv, "--db", str(clinic_engine.url)]) == 1


async def test_a_10000_character_value_pasted_in_a_form_is_refused_in_one_short_message(clinic_engine, tmp_path):
    """A zone that long made ZoneInfo raise OSError (file name too long), which closed the app; a name
    that long was quoted back whole, a message as tall as the screen."""
    app = make_therapist_app(
        AppSettings(timezone="Europe/Berlin"), engine=clinic_engine, now=lambda: NOW, export_dir=tmp_path
    )
    async with running(app, size=SIZE) as pilot:
        await log_in(pilot)
        await app.workers.wait_for_complete()
        await pilot.press("f1")
        await typed_into(pilot, "#p-name", "x" * 10_000)
        await click(pilot, "#p-save")
        said = await seen(pilot, "#p-status")
        assert "(10,000 characters): give 1 to 200 characters" in said and len(said) < 200
        await pilot.press("f3")
        await typed_into(pilot, "#a-timezone", "x" * 10_000)
        said = await seen(pilot, "#a-words")
        assert "(10,000 characters): not an IANA zone name" in said and len(said) < 200
        assert app.is_running and app.return_code is None


async def test_a_form_saved_without_touching_an_escaped_value_keeps_the_records_own(clinic_engine, tmp_path):
    """The form shows the name, notes and description escaped; saving it unchanged stores what the
    record held, not the escapes as text."""
    from db import get_patient, protocol_versions

    make_hostile(clinic_engine, CONTROLS)
    app = make_therapist_app(
        AppSettings(timezone="Europe/Berlin"), engine=clinic_engine, now=lambda: NOW, export_dir=tmp_path
    )
    async with running(app, size=SIZE) as pilot:
        await log_in(pilot)
        await app.workers.wait_for_complete()
        await pilot.press("f1")
        await typed_into(pilot, "#p-birth", "1961-05-06")
        await click(pilot, "#p-save")
        assert await seen(pilot, "#p-status") == "Saved patient demo-001."
        await pilot.press("f2")
        app.screen.query_one("#e-source").value = "hostile-glide"
        await pilot.pause()
        await pilot.press("ctrl+s")
        assert await seen(pilot, "#e-status") == "Saved hostile-glide version 2."
    patient = get_patient(clinic_engine, "demo-001")
    assert (patient.name, patient.notes, str(patient.birth_date)) == (CONTROLS.name, CONTROLS.notes, "1961-05-06")
    saved = protocol_versions(clinic_engine, "hostile-glide")[-1]
    assert (saved.version, saved.content["description"]) == (2, CONTROLS.description)
