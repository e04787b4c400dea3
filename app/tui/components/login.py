"""The therapist app's door: the clinician's passphrase, or on the first run, setting it."""

from __future__ import annotations

from typing import TYPE_CHECKING

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Button, Footer, Input, Label, Static

from app.tui.messages import LoggedIn
from app.tui.passphrase import MIN_LENGTH, check_new_passphrase, hash_passphrase, verify_passphrase

if TYPE_CHECKING:  # SQLAlchemy is loaded when the record opens, not by importing the apps
    from sqlalchemy.engine import Engine


class LoginScreen(Screen):
    def __init__(self, engine: Engine, suggested_clinician: str | None) -> None:
        """`suggested_clinician`: the ID the form starts with (from the settings), if any."""
        super().__init__()
        self.engine = engine
        self.suggested_clinician = suggested_clinician

    def compose(self) -> ComposeResult:
        from db import list_clinicians

        clinicians = [c for c in list_clinicians(self.engine) if c.passphrase_hash]
        self.first_run = not clinicians
        wanted = self.suggested_clinician or (clinicians[0].identifier if len(clinicians) == 1 else "")
        with Vertical(id="login"):
            if self.first_run:
                yield Static("First start: set the clinician's passphrase", classes="title")
                yield Static(
                    f"It protects patients' records on this computer. At least {MIN_LENGTH} characters; "
                    "it cannot be recovered, only set again by an administrator.",
                    classes="help",
                )
                yield Label("Clinician ID")
                yield Input(wanted, placeholder="e.g. ot-jane", id="clinician")
                yield Label("Your name")
                yield Input(placeholder="e.g. Jane Example, OT", id="name")
                yield Label("Passphrase")
                yield Input(password=True, id="passphrase")
                yield Label("Passphrase again")
                yield Input(password=True, id="repeat")
                yield Button("Set passphrase and open", id="open", variant="primary")
            else:
                yield Static("Therapist login", classes="title")
                yield Label("Clinician ID")
                yield Input(wanted, id="clinician")
                yield Label("Passphrase")
                yield Input(password=True, id="passphrase")
                yield Button("Open", id="open", variant="primary")
            yield Static(id="login-error", classes="error")
        yield Footer()

    def on_mount(self) -> None:
        target = "#passphrase" if self.query_one("#clinician", Input).value else "#clinician"
        self.query_one(target, Input).focus()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        last = event.input.id == ("repeat" if self.first_run else "passphrase")
        if last:
            self._open()
        else:
            self.focus_next()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self._open()

    def _error(self, text: str) -> None:
        self.query_one("#login-error", Static).update(text)

    def _open(self) -> None:
        from db import get_clinician
        from db.errors import NotFoundError

        identifier = self.query_one("#clinician", Input).value.strip()
        passphrase = self.query_one("#passphrase", Input).value
        if self.first_run:
            self._set_first_passphrase(identifier, passphrase)
            return
        try:
            stored = get_clinician(self.engine, identifier).passphrase_hash
        except NotFoundError:
            stored = None
        if not verify_passphrase(passphrase, stored):
            self.query_one("#passphrase", Input).value = ""
            self._error("Wrong clinician ID or passphrase.")
            return
        self.post_message(LoggedIn(identifier))

    def _set_first_passphrase(self, identifier: str, passphrase: str) -> None:
        from db import add_clinician, list_clinicians, set_clinician_passphrase_hash
        from db.errors import RecordError

        name = self.query_one("#name", Input).value.strip()
        problem = check_new_passphrase(passphrase, self.query_one("#repeat", Input).value)
        if problem:
            self._error(f"Passphrase: {problem}.")
            return
        try:
            if identifier not in {c.identifier for c in list_clinicians(self.engine)}:
                add_clinician(self.engine, identifier, name, actor=identifier)
            set_clinician_passphrase_hash(self.engine, identifier, hash_passphrase(passphrase), actor=identifier)
        except RecordError as error:
            self._error(str(error))
            return
        self.post_message(LoggedIn(identifier))
