"""The patient's app (`exo-session` with no subcommand): today's exercise, the session, comfort, history.

Keyboard only, one key per action, each key shown on screen. STOP (Space or Escape) is on
the session screen at all times and stops the motors at the next control tick. Nothing here
can change a protocol or a limit: the app reads prescriptions and writes only sessions and
comfort reports (tests/app/test_patient_app.py checks that). A record linked to a clinic syncs
in the background at the start and after each session, never during one (app/tui/clinic_sync.py).
A fresh install (no patient, no clinic) first links this computer to the clinic with the code the
therapist gave (components/enrol.py), then opens that patient's home.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from datetime import UTC, datetime
from typing import ClassVar

from textual.app import App
from textual.binding import Binding, BindingType

from app import exit_codes
from app.loop_tuning import tune_for_the_control_loop
from app.tui.clinic_sync import SyncRunner
from app.tui.components.enrol import EnrolScreen
from app.tui.components.home import HomeScreen
from app.tui.components.session_screen import SessionScreen
from app.tui.handles import EnrolHandle, Now, PatientHandle
from app.tui.live_session import (
    UNATTENDED_FINISH_S,
    ClockFactory,
    LiveSession,
    RigFactory,
    clock_factory_for,
    simulated_rig_factory,
)
from app.tui.messages import HomeShown, LinkedToClinic, SessionFailed, SessionFinished, SyncEnded
from app.tui.settings import AppSettings
from app.tui.terminal_watch import TerminalWatch


class PatientApp(App):
    CSS_PATH = "components/patient.tcss"
    TITLE = "exo-session"
    ENABLE_COMMAND_PALETTE = False
    #: Over every screen's keys: a person reaches for these to get out, and mid-session that must
    #: stop the device (Textual's own Ctrl+C only says "press Ctrl+Q", over the STOP line).
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("ctrl+q", "quit", "Quit", show=False, priority=True),
        Binding("ctrl+c", "interrupt", show=False, priority=True),
    ]

    def __init__(
        self,
        settings: AppSettings,
        engine,
        patient_id: str | None,
        rig_factory: RigFactory,
        clock_factory: ClockFactory,
        now: Now,
        sync: SyncRunner | None = None,
        first_start: str | None = None,
    ) -> None:
        """`sync`: what syncs the record with its clinic (None: it has none, and nothing syncs).
        `patient_id` None: the record has no patient yet, and `first_start` (patient_data.ENROL or
        FETCH) links it to the clinic first, with `sync` fetching the patient."""
        super().__init__()
        self.settings = settings
        self.engine, self.now = engine, now
        self.rig_factory, self.clock_factory = rig_factory, clock_factory
        self.first_start = first_start
        #: The patient's screens' handle; None until the first start has brought the patient.
        self.handle: PatientHandle | None = None
        if patient_id is not None:
            self.handle = self._handle_for(patient_id)
        self.animation_level = "none"
        self.ready_at: float | None = None
        self.live_session: LiveSession | None = None  # the session screen's, once one starts
        self.sync_runner = sync
        #: Set while a session runs: no sync starts, and one under way stops at its next request.
        self.in_session = threading.Event()
        self.syncing = False
        self._sync_again = False  # asked for while one ran or a session did: run once that ends
        self._session_since_home = False
        self.quitting = False  # asked to quit: a session's end sends nothing to the clinic

    def _handle_for(self, patient_id: str) -> PatientHandle:
        return PatientHandle(
            self.engine,
            patient_id,
            self.now,
            self.rig_factory,
            self.clock_factory,
            self.settings.rig,
            self._keep_session,
        )

    def on_mount(self) -> None:
        if not self.is_headless:  # a test's app has no terminal to lose
            TerminalWatch(self._terminal_lost).start()
        if self.handle is not None:
            self.push_screen(HomeScreen(self.handle))
            return
        from app.tui.patient_data import FETCH

        self.push_screen(EnrolScreen(EnrolHandle(self.engine, self._fetch, self.first_start == FETCH)))

    def _fetch(self, engine) -> None:
        """The first start's sync, on the enrolment screen's worker: the patient and their prescriptions."""
        assert self.sync_runner is not None
        self.sync_runner(engine, self.in_session)

    def on_linked_to_clinic(self, message: LinkedToClinic) -> None:
        """Linked and fetched: the patient's home, with the prescription the sync brought."""
        self.handle = self._handle_for(message.patient_id)
        self.first_start = None
        self.switch_screen(HomeScreen(self.handle))

    def _keep_session(self, live: LiveSession) -> None:
        """The session screen's session, before it moves: stopped here if the terminal goes away."""
        self.in_session.set()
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

    def _running_session(self) -> SessionScreen | None:
        screen = self.screen
        return screen if isinstance(screen, SessionScreen) and not screen.finished else None

    async def action_quit(self) -> None:
        """Ctrl+Q (and Q at home): quit; during a session the device stops and the session is
        recorded as closed first, and the app quits once it is."""
        self.quitting = True
        session = self._running_session()
        if session is not None:
            session.close_app()
        else:
            self.exit()

    async def action_interrupt(self) -> None:
        """Ctrl+C: STOP during a session, as Space and Esc; elsewhere it quits as Ctrl+Q does."""
        session = self._running_session()
        if session is not None:
            session.action_stop()
        else:
            await self.action_quit()

    def on_ready(self) -> None:
        self.ready_at = time.time()  # the first screen is painted (bench/patient_app_start.py)
        self.run_worker(_load_the_driver, name="preload", thread=True)
        tune_for_the_control_loop()
        self.request_sync()

    # -- sync with the clinic, in the background -----------------------------------------------

    def request_sync(self) -> None:
        """Sync now on a thread worker; while a session or another sync runs, once that has ended."""
        if self.sync_runner is None or self.handle is None:  # no clinic, or the first start is linking
            return
        if self.syncing or self.in_session.is_set():
            self._sync_again = True
            return
        self.syncing = True
        self.run_worker(self._sync, name="sync", group="sync", thread=True, exit_on_error=False)

    def _sync(self) -> None:
        assert self.sync_runner is not None
        try:
            self.sync_runner(self.engine, self.in_session)
        except Exception as error:  # the network's failures are the link's; this is the home record's own
            _note_failed_sync(self.engine, self.now(), error)
        finally:
            self.post_message(SyncEnded())

    def on_sync_ended(self, message: SyncEnded) -> None:
        self.syncing = False
        if isinstance(self.screen, HomeScreen):
            self.screen.show_sync()
        if self._sync_again:
            self._sync_again = False
            self.request_sync()

    def on_session_finished(self, message: SessionFinished) -> None:
        """The session is recorded (the session screen has shown what follows): send it now."""
        self._session_ended()

    def on_session_failed(self, message: SessionFailed) -> None:
        self._session_ended()

    def _session_ended(self) -> None:
        self.in_session.clear()
        self._session_since_home = True
        if not self.quitting:
            self.request_sync()

    def on_home_shown(self, message: HomeShown) -> None:
        """Home after a session: sync again, for the pain rating given after it."""
        if self._session_since_home:
            self._session_since_home = False
            self.request_sync()


def _note_failed_sync(engine, at: datetime, error: Exception) -> None:
    """Note on the link that a sync failed (the home screen says so); the next one tries again."""
    from sqlalchemy.exc import SQLAlchemyError

    from db.errors import RecordError
    from db.sync import note_sync

    with contextlib.suppress(RecordError, SQLAlchemyError):  # the record cannot take even that now
        note_sync(engine, at, error=f"{type(error).__name__}: {error}")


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
    sync: SyncRunner | None = None,
) -> PatientApp:
    """The patient app on `settings`; tests inject the database, the rig, the clock, the time and
    the sync with the clinic (default: `clinic_sync`), which runs only on a record linked to one.

    Opens (and migrates) the record, seeds demo data with `settings.demo` (making the record's
    folder if it is not there: a demo starts anywhere), and resolves the patient; an unknown
    patient or an unusable database raises db.errors.RecordError (one line). A fresh install (no
    patient, no clinic link, no --patient, no --demo) opens on the enrolment screen instead.
    """
    from app.tui.clinic_sync import clinic_sync, linked
    from app.tui.patient_data import first_start, resolve_patient, seed_demo
    from db import get_patient, open_database

    now = now or (lambda: datetime.now(UTC))
    engine = engine if engine is not None else open_database(settings.db, make_folder=settings.demo)
    rigs = rig_factory or simulated_rig_factory(settings.finger, settings.seed, settings.faults)
    clocks = clock_factory or clock_factory_for(settings.speed)
    start = first_start(engine, settings.patient, settings.demo)
    if start is not None:  # linked (or to be) before there is a patient: the sync fetches them
        return PatientApp(settings, engine, None, rigs, clocks, now, sync or clinic_sync, first_start=start)
    patient_id = resolve_patient(engine, settings.patient, settings.demo)
    if settings.demo:
        seed_demo(engine, patient_id, now())
    patient_id = get_patient(engine, patient_id).identifier  # as the record writes it (IDs are case-blind)
    return PatientApp(
        settings, engine, patient_id, rigs, clocks, now, (sync or clinic_sync) if linked(engine) else None
    )
