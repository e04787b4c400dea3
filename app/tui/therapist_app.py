"""The therapist's app (`exo-session therapist`): the caseload first, then per patient the
workspace (patients, the protocol editor, schedules, review, and for admins the clinicians).

It opens only on a record that has a clinician (made at a terminal: `exo-session clinician
add`), and only with a clinician's passphrase (db/accounts.py). The login's opened key signs
every prescription written in the sitting, each change is audited with the clinician as the
actor, and the sitting ends with the log-out key or after `idle_lock_min` without a key or a
mouse event: the key is dropped and the login comes back.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from textual import events
from textual.app import App
from textual.binding import Binding, BindingType

from app import exit_codes
from app.tui.components.caseload import CaseloadScreen
from app.tui.components.clinic import ClinicScreen
from app.tui.components.login import LoginScreen
from app.tui.handles import ClinicHandle, Now
from app.tui.messages import LoggedIn, PatientOpened, RecordChecked
from app.tui.plain import as_typed
from app.tui.settings import AppSettings
from app.tui.terminal_watch import TerminalWatch
from db.errors import RecordError

if TYPE_CHECKING:  # the record's modules load with the record, not with the apps
    from db.prescriptions import Signer

#: How often the app looks whether it has been idle for `idle_lock_min`.
IDLE_CHECK_S = 5.0
#: How often the app looks whether the record changed under it (a session recorded or synced
#: elsewhere): what changed is on screen within 5 s, without a key.
CHANGE_CHECK_S = 2.0
#: The name the sitting's workspace is installed under: kept while the caseload is shown.
WORKSPACE = "workspace"
NO_CLINICIAN = (
    "this record has no clinician yet: create the first with "
    "`exo-session clinician add ID --name NAME --admin` at a terminal"
)


class NoClinicianError(RecordError):
    """The record has no clinician who could log in: the app does not open (a first start would be a takeover)."""

    bad_input = True


class TherapistApp(App):
    CSS_PATH = "components/therapist.tcss"
    TITLE = "exo-session · therapist"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS: ClassVar[list[BindingType]] = [Binding("ctrl+q", "quit", "Quit", priority=True)]

    def __init__(self, settings: AppSettings, engine, now: Now, export_dir: Path) -> None:
        super().__init__()
        self.settings = settings
        self.engine = engine
        self.now = now
        self.export_dir = export_dir
        self.signer: Signer | None = None  # the logged-in clinician's opened key, for this sitting only
        self.last_input = now()
        self.animation_level = "none"
        #: What the screens were read from (db/changes.py); None until the login's first look.
        self.stamp: dict[str, tuple] | None = None
        self.checking = False

    @property
    def clinician(self) -> str | None:
        return self.signer.clinician if self.signer else None

    def on_mount(self) -> None:
        if not self.is_headless:  # its terminal gone, it ends as SIGHUP would end it, not spin on dead input
            TerminalWatch(lambda why: os._exit(exit_codes.RUNTIME_FAILURE)).start()
        self.push_screen(LoginScreen(self.engine, self.settings.clinician, self.now))
        self.set_interval(IDLE_CHECK_S, self.lock_if_idle)
        self.set_interval(CHANGE_CHECK_S, self.check_record)

    async def on_event(self, event: events.Event) -> None:
        if isinstance(event, events.InputEvent):  # every key and mouse event, wherever it goes
            self.last_input = self.now()
        await super().on_event(event)

    def on_logged_in(self, message: LoggedIn) -> None:
        self.signer = message.signer
        self.sub_title = f"clinician {as_typed(message.signer.clinician)}"
        handle = ClinicHandle(
            self.engine,
            message.signer,
            self.now,
            self.settings.timezone,
            self.export_dir,
            self.settings.server_url,
        )
        self.stamp = _stamp(self.engine)  # before the caseload reads: what is recorded from now on shows
        self.install_screen(ClinicScreen(handle), WORKSPACE)
        self.switch_screen(CaseloadScreen(handle))

    def on_patient_opened(self, message: PatientOpened) -> None:
        """The caseload opens a patient: the sitting's workspace, on them, at the tab asked for."""
        workspace = self.get_screen(WORKSPACE)
        assert isinstance(workspace, ClinicScreen)
        workspace.open_patient(message.identifier, message.tab)
        self.push_screen(workspace)

    def check_record(self) -> None:
        """Look (on a thread worker, every CHANGE_CHECK_S) whether the record changed under the sitting."""
        if self.signer is None or self.checking:
            return
        self.checking = True
        self.run_worker(self._look, thread=True, group="check", exit_on_error=False)

    def _look(self) -> None:
        stamp = None
        try:
            stamp = _stamp(self.engine)
        finally:  # whatever went wrong, the next look runs
            self.post_message(RecordChecked(stamp))

    def on_record_checked(self, message: RecordChecked) -> None:
        """Sessions recorded or synced meanwhile: the screens that show those patients read again, in place."""
        from db.changes import changed_patients

        self.checking = False
        if message.stamp is None or self.signer is None:
            return
        changed = changed_patients(self.stamp, message.stamp) if self.stamp is not None else frozenset()
        self.stamp = message.stamp
        if not changed:
            return
        screens = set(self.screen_stack)
        if self.is_screen_installed(WORKSPACE):
            screens.add(self.get_screen(WORKSPACE))
        for screen in screens:
            if isinstance(screen, CaseloadScreen | ClinicScreen):
                screen.record_changed(changed)

    def lock_if_idle(self) -> None:
        """Log out a sitting left alone for `idle_lock_min` (called every IDLE_CHECK_S)."""
        minutes = self.settings.idle_lock_min
        if self.signer is not None and self.now() - self.last_input >= timedelta(minutes=minutes):
            unit = "minute" if minutes == 1 else "minutes"
            self.log_out("idle", f"Logged out after {minutes:g} {unit} without use: log in again.")

    def action_log_out(self) -> None:
        self.log_out("logged out", "Logged out.")

    async def action_quit(self) -> None:
        if self.signer is not None:
            self._end_sitting("quit")
        await super().action_quit()

    def log_out(self, why: str, notice: str) -> None:
        """End the sitting and show the login again, over nothing else (a question asked is closed unanswered)."""
        if self.signer is None:
            return
        clinician = self.signer.clinician
        problem = self._end_sitting(why)
        if problem:
            notice = f"{notice} (The log-out is not in the audit log: {problem}.)"
        while len(self.screen_stack) > 2:
            self.pop_screen()
        self.uninstall_screen(WORKSPACE)  # the next sitting starts afresh: nothing of this one is left
        self.switch_screen(LoginScreen(self.engine, clinician, self.now, notice))

    def _end_sitting(self, why: str) -> str | None:
        """Drop the key and audit the log-out; the record's one line if it could not take the row."""
        from db.accounts import log_out

        signer, self.signer = self.signer, None
        self.sub_title = ""
        try:
            log_out(self.engine, signer, why)
        except RecordError as error:  # a busy record: the sitting ends all the same
            return str(error)
        return None


def _stamp(engine) -> dict[str, tuple] | None:
    """The record's stamp now; None when it cannot be read (busy: the next look tries again)."""
    from db.changes import record_stamp

    try:
        return record_stamp(engine)
    except RecordError:
        return None


def make_therapist_app(
    settings: AppSettings, *, engine=None, now: Now | None = None, export_dir: Path | None = None
) -> TherapistApp:
    """The therapist app on `settings`; tests inject the database, the time and the export folder.

    NoClinicianError on a record with no clinician key: nobody could log in, and the app has no
    first start to offer (whoever came first would be the clinician).
    """
    from db import open_database
    from db.accounts import is_set_up

    engine = engine if engine is not None else open_database(settings.db)
    if not is_set_up(engine):
        raise NoClinicianError(NO_CLINICIAN)
    return TherapistApp(settings, engine, now or (lambda: datetime.now(UTC)), export_dir or Path.cwd())
