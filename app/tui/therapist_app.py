"""The therapist's app (`exo-session therapist`): patients, the protocol editor, schedules, review.

It opens only with the clinician's passphrase (app/tui/passphrase.py; the first run sets
it). Every change it makes goes through the record's audited writes with the logged-in
clinician as the actor.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path
from typing import ClassVar

from textual.app import App
from textual.binding import Binding, BindingType

from app import exit_codes
from app.tui.components.clinic import ClinicScreen
from app.tui.components.login import LoginScreen
from app.tui.handles import ClinicHandle, Now
from app.tui.messages import LoggedIn
from app.tui.settings import AppSettings
from app.tui.terminal_watch import TerminalWatch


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
        self.clinician: str | None = None
        self.animation_level = "none"

    def on_mount(self) -> None:
        if not self.is_headless:  # its terminal gone, it ends as SIGHUP would end it, not spin on dead input
            TerminalWatch(lambda why: os._exit(exit_codes.RUNTIME_FAILURE)).start()
        self.push_screen(LoginScreen(self.engine, self.settings.clinician))

    def on_logged_in(self, message: LoggedIn) -> None:
        self.clinician = message.clinician
        self.sub_title = f"clinician {message.clinician}"
        handle = ClinicHandle(self.engine, message.clinician, self.now, self.settings.timezone, self.export_dir)
        self.switch_screen(ClinicScreen(handle))


def make_therapist_app(
    settings: AppSettings, *, engine=None, now: Now | None = None, export_dir: Path | None = None
) -> TherapistApp:
    """The therapist app on `settings`; tests inject the database, the time and the export folder."""
    from db import open_database

    engine = engine if engine is not None else open_database(settings.db)
    return TherapistApp(settings, engine, now or (lambda: datetime.now(UTC)), export_dir or Path.cwd())
