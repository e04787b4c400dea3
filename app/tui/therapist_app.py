"""The therapist's app (`exo-session therapist`): patients, the protocol editor, schedules, review.

It opens only with the clinician's passphrase (app/tui/passphrase.py; the first run sets
it). Every change it makes goes through the record's audited writes with the logged-in
clinician as the actor.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

from textual.app import App
from textual.binding import Binding
from textual.message import Message

from app import exit_codes
from app.tui.settings import AppSettings
from app.tui.terminal_watch import TerminalWatch

Now = Callable[[], datetime]


class LoggedIn(Message):
    def __init__(self, clinician: str) -> None:
        super().__init__()
        self.clinician = clinician


class PatientChosen(Message):
    """The patient the other tabs work on changed."""

    def __init__(self, identifier: str) -> None:
        super().__init__()
        self.identifier = identifier


class ProtocolSaved(Message):
    """A new protocol version was stored (the assignment tab lists it)."""


class AssignmentsChanged(Message):
    """A patient's prescriptions changed (the patients and review tabs show them)."""

    def __init__(self, identifier: str) -> None:
        super().__init__()
        self.identifier = identifier


class ExportProgress(Message):
    """Posted from the export's worker thread: `done` of `total` steps."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__()
        self.done, self.total = done, total


class ExportFinished(Message):
    def __init__(self, path: Path | None, problem: str | None = None) -> None:
        super().__init__()
        self.path, self.problem = path, problem


class TherapistApp(App):
    CSS_PATH = "components/therapist.tcss"
    TITLE = "exo-session · therapist"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS = [Binding("ctrl+q", "quit", "Quit", priority=True)]

    def __init__(self, settings: AppSettings, engine, now: Now, export_dir: Path) -> None:
        super().__init__()
        self.settings = settings
        self.engine = engine
        self.now = now
        self.export_dir = export_dir
        self.clinician: str | None = None
        self.animation_level = "none"

    def on_mount(self) -> None:
        from app.tui.components.login import LoginScreen

        if not self.is_headless:  # its terminal gone, it ends as SIGHUP would end it, not spin on dead input
            TerminalWatch(lambda why: os._exit(exit_codes.RUNTIME_FAILURE)).start()
        self.push_screen(LoginScreen())

    def on_logged_in(self, message: LoggedIn) -> None:
        from app.tui.components.clinic import ClinicScreen

        self.clinician = message.clinician
        self.sub_title = f"clinician {message.clinician}"
        self.switch_screen(ClinicScreen())


def make_therapist_app(settings: AppSettings, *, engine=None, now: Now | None = None,
                       export_dir: Path | None = None) -> TherapistApp:
    """The therapist app on `settings`; tests inject the database, the time and the export folder."""
    from db import open_database

    engine = engine if engine is not None else open_database(settings.db)
    return TherapistApp(settings, engine, now or (lambda: datetime.now(timezone.utc)), export_dir or Path.cwd())
