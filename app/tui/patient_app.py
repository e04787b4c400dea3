"""The patient's app (`exo-session` with no subcommand): today's exercise, the session, comfort, history.

Keyboard only, one key per action, each key shown on screen. STOP (Space or Escape) is on
the session screen at all times and stops the motors at the next control tick. Nothing here
can change a protocol or a limit: the app reads prescriptions and writes only sessions and
comfort reports (tests/app/test_patient_app.py checks that).
"""

from __future__ import annotations

import os
import time
from datetime import UTC, datetime

from textual.app import App

from app import exit_codes
from app.loop_tuning import tune_for_the_control_loop
from app.tui.components.home import HomeScreen
from app.tui.handles import Now, PatientHandle
from app.tui.live_session import (
    UNATTENDED_FINISH_S,
    ClockFactory,
    LiveSession,
    RigFactory,
    clock_factory_for,
    simulated_rig_factory,
)
from app.tui.settings import AppSettings
from app.tui.terminal_watch import TerminalWatch


class PatientApp(App):
    CSS_PATH = "components/patient.tcss"
    TITLE = "exo-session"
    ENABLE_COMMAND_PALETTE = False

    def __init__(
        self,
        settings: AppSettings,
        engine,
        patient_id: str,
        rig_factory: RigFactory,
        clock_factory: ClockFactory,
        now: Now,
    ) -> None:
        super().__init__()
        self.settings = settings
        self.handle = PatientHandle(
            engine, patient_id, now, rig_factory, clock_factory, settings.rig, self._keep_session
        )
        self.animation_level = "none"
        self.ready_at: float | None = None
        self.live_session: LiveSession | None = None  # the session screen's, once one starts

    def on_mount(self) -> None:
        if not self.is_headless:  # a test's app has no terminal to lose
            TerminalWatch(self._terminal_lost).start()
        self.push_screen(HomeScreen(self.handle))

    def _keep_session(self, live: LiveSession) -> None:
        """The session screen's session, before it moves: stopped here if the terminal goes away."""
        self.live_session = live

    def _terminal_lost(self, why: str) -> None:
        """From the terminal watch's thread (the UI's may be stuck on the dead terminal): a running
        session is stopped, released and recorded, then the program ends, as SIGHUP would end it."""
        self.stop_unattended_session(why)
        os._exit(exit_codes.RUNTIME_FAILURE)

    def stop_unattended_session(self, why: str) -> None:
        """Stop a running session for good; wait (bounded) until it has released and been recorded."""
        live = self.live_session
        if live is not None and not live.done.is_set():
            live.stop_unattended(why)
            live.done.wait(UNATTENDED_FINISH_S)

    def on_ready(self) -> None:
        self.ready_at = time.time()  # the first screen is painted (bench/patient_app_start.py)
        self.run_worker(_load_the_driver, name="preload", thread=True)
        tune_for_the_control_loop()


def _load_the_driver() -> None:
    """Import the driver (scipy) while the person reads the home screen, so S starts at once."""
    import exo_driver.runtime.session_builder
    import exo_driver.sim.simulated_finger  # noqa: F401


def make_patient_app(
    settings: AppSettings,
    *,
    engine=None,
    rig_factory: RigFactory | None = None,
    clock_factory: ClockFactory | None = None,
    now: Now | None = None,
) -> PatientApp:
    """The patient app on `settings`; tests inject the database, the rig, the clock and the time.

    Opens (and migrates) the record, seeds demo data with `settings.demo` (making the record's
    folder if it is not there: a demo starts anywhere), and resolves the
    patient; an unknown patient or an unusable database raises db.errors.RecordError (one line).
    """
    from app.tui.patient_data import resolve_patient, seed_demo
    from db import get_patient, open_database

    now = now or (lambda: datetime.now(UTC))
    engine = engine if engine is not None else open_database(settings.db, make_folder=settings.demo)
    patient_id = resolve_patient(engine, settings.patient, settings.demo)
    if settings.demo:
        seed_demo(engine, patient_id, now())
    get_patient(engine, patient_id)
    return PatientApp(
        settings,
        engine,
        patient_id,
        rig_factory or simulated_rig_factory(settings.finger, settings.seed, settings.faults),
        clock_factory or clock_factory_for(settings.speed),
        now,
    )
