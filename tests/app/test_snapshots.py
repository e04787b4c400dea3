"""Snapshots of the main screens at 100 × 32 (pytest-textual-snapshot; `--snapshot-update` to accept).

Stable by construction: a seeded demo record, a fixed "now", sessions on a paced clock
stopped at a fixed session time, no animations, no blinking cursor.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import text
from textual.widgets import Input

from app.tui.patient_app import make_patient_app
from app.tui.settings import AppSettings
from app.tui.therapist_app import make_therapist_app
from exo_driver.sim.faults import Fault
from tests.app.apps_support import NOW, SIZE, PacedClock, Rigs, log_in, stop_and_end


@pytest.fixture
def clock():
    paced = PacedClock()
    yield paced
    paced.release()  # the app has closed: let its session's thread finish


def patient(engine, clock, faults=()):
    return make_patient_app(
        AppSettings(patient="demo-001"),
        engine=engine,
        rig_factory=Rigs(faults),
        clock_factory=lambda: clock,
        now=lambda: NOW,
    )


def therapist(engine):
    return make_therapist_app(
        AppSettings(timezone="Europe/Berlin"), engine=engine, now=lambda: NOW, export_dir=Path("/srv/exports")
    )


async def still(pilot) -> None:
    for widget in pilot.app.screen.query(Input):
        widget.cursor_blink = False
    await pilot.pause()


def test_home(snap_compare, demo_engine, clock):
    assert snap_compare(patient(demo_engine, clock), terminal_size=SIZE)


def test_session(snap_compare, demo_engine, clock):
    async def mid_pose(pilot):
        await pilot.press("s")
        executor = pilot.app.screen.executor
        clock.free_when = lambda: executor.controls.stop is not None  # the app stops the session as it closes
        clock.run_to(12.0)
        await pilot.pause()
        pilot.app.screen.refresh_view()
        await pilot.pause()

    assert snap_compare(patient(demo_engine, clock), run_before=mid_pose, terminal_size=SIZE)


def test_trip_explained(snap_compare, demo_engine, clock):
    async def tripped(pilot):
        await pilot.press("s")
        executor = pilot.app.screen.executor
        clock.free_when = lambda: executor.controls.stop is not None
        clock.run_to(2.5)
        await pilot.pause()
        pilot.app.screen.refresh_view()
        await pilot.pause()

    app = patient(demo_engine, clock, faults=[Fault("dropout", 2.0, "distal")])
    assert snap_compare(app, run_before=tripped, terminal_size=SIZE)


async def _finish_early(pilot, clock):
    await pilot.press("s")
    await stop_and_end(pilot, clock, 9.0)


def test_comfort(snap_compare, demo_engine, clock):
    async def rated(pilot):
        await _finish_early(pilot, clock)
        await pilot.press("3")
        await still(pilot)

    assert snap_compare(patient(demo_engine, clock), run_before=rated, terminal_size=SIZE)


def test_summary(snap_compare, demo_engine, clock):
    async def summary(pilot):
        await _finish_early(pilot, clock)
        await pilot.press("3", "enter")
        await pilot.pause()

    assert snap_compare(patient(demo_engine, clock), run_before=summary, terminal_size=SIZE)


def test_history(snap_compare, demo_engine, clock):
    assert snap_compare(patient(demo_engine, clock), press=["h"], terminal_size=SIZE)


def test_prescription_refused(snap_compare, demo_engine, clock):
    with demo_engine.begin() as connection:  # a limit widened in the file, not in the therapist's app
        connection.execute(
            text("UPDATE protocol_versions SET content = json_set(content, '$.range_limits.pip.max_deg', 110)")
        )
    assert snap_compare(patient(demo_engine, clock), press=["s"], terminal_size=SIZE)


def test_enrol(snap_compare, empty_record, clock):
    """A fresh install's first screen: link this computer to the clinic (a code typed, not sent)."""
    from db.database import open_database

    app = make_patient_app(
        AppSettings(),
        engine=open_database(empty_record),
        rig_factory=Rigs(),
        clock_factory=lambda: clock,
        now=lambda: NOW,
    )

    async def typed(pilot):
        pilot.app.screen.query_one("#enrol-server").value = "https://clinic.example:8443"
        pilot.app.screen.query_one("#enrol-code").value = "K7QM-2XDA-9TRH-CP4W"
        pilot.app.screen.query_one("#enrol-ca").focus()
        await still(pilot)

    assert snap_compare(app, run_before=typed, terminal_size=SIZE)


def test_therapist_login_refused(snap_compare, clinic_engine):
    async def wrong(pilot):
        await log_in(pilot, "ot-jane", "not the passphrase")
        await still(pilot)

    assert snap_compare(therapist(clinic_engine), run_before=wrong, terminal_size=(100, 40))


async def _logged_in(pilot, tab=None):
    await log_in(pilot)
    await pilot.app.workers.wait_for_complete()  # the caseload, read on a worker
    await pilot.pause()
    if tab:
        await pilot.press(tab)
    await still(pilot)


def test_therapist_caseload(snap_compare, clinic_engine):
    """The first screen after the login: the demo patient (a safety stop), one with nothing yet, and one
    whose home device has never synced."""
    from datetime import timedelta

    from db import add_patient
    from db.audit import record_session
    from db.models import Device

    add_patient(clinic_engine, "P-0002", "Ben Example", actor="setup")
    cara = add_patient(clinic_engine, "P-0003", "Cara Example", actor="setup")
    with record_session(clinic_engine) as orm:
        orm.add(Device(patient_id=cara.id, label="laptop", token_sha256="c" * 64, enrolled_at=NOW - timedelta(days=5)))
        orm.commit()
    assert snap_compare(therapist(clinic_engine), run_before=_logged_in, terminal_size=(120, 40))


def test_therapist_patients(snap_compare, clinic_engine):
    async def patients(pilot):
        await _logged_in(pilot, "f1")

    assert snap_compare(therapist(clinic_engine), run_before=patients, terminal_size=(120, 40))


def test_therapist_protocol_editor(snap_compare, clinic_engine):
    async def editor(pilot):
        await _logged_in(pilot, "f2")
        pilot.app.screen.query_one("#e-source").value = "tendon-glide-standard"
        await still(pilot)

    assert snap_compare(therapist(clinic_engine), run_before=editor, terminal_size=(120, 60))


def test_therapist_review(snap_compare, clinic_engine):
    async def review(pilot):
        await _logged_in(pilot, "f4")

    assert snap_compare(therapist(clinic_engine), run_before=review, terminal_size=(120, 40))


def test_therapist_clinicians(snap_compare, clinic_engine):
    async def clinicians(pilot):
        await _logged_in(pilot, "f5")

    assert snap_compare(therapist(clinic_engine), run_before=clinicians, terminal_size=(120, 40))
