"""The therapist app's door: a clinician's ID and passphrase, checked by db.accounts.

There is no first-start form: the first clinician is made at a terminal (`exo-session
clinician add`), so whoever sits at the app first cannot make themselves the clinician.
Wrong passphrases slow down and lock the account (db/accounts.py); each refusal is one line.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Button, Input, Label, Static

from app.tui.components.footer import SteadyFooter
from app.tui.handles import Now
from app.tui.messages import LoggedIn
from app.tui.plain import as_typed, plain

if TYPE_CHECKING:  # SQLAlchemy is loaded when the record opens, not by importing the apps
    from sqlalchemy.engine import Engine


def sentence(line: str) -> str:
    """A record's one-line message as the form shows it: capitalised, with a full stop."""
    return line[:1].upper() + line[1:] + ("" if line.endswith(".") else ".")


class LoginScreen(Screen):
    def __init__(self, engine: Engine, suggested_clinician: str | None, now: Now, notice: str = "") -> None:
        """`suggested_clinician`: the ID the form starts with, if any; `notice`: why it is shown again."""
        super().__init__()
        self.engine = engine
        self.suggested_clinician = suggested_clinician
        self.now = now
        self.notice = notice

    def compose(self) -> ComposeResult:
        from db.accounts import accounts

        listed = accounts(self.engine)
        wanted = self.suggested_clinician or (listed[0].identifier if len(listed) == 1 else "")
        with Vertical(id="login"):
            yield Static("Therapist login", classes="title")
            yield Static(plain(self.notice), id="login-notice", classes="help")
            yield Label("Clinician ID")
            yield Input(as_typed(wanted), id="clinician")
            yield Label("Passphrase")
            yield Input(password=True, id="passphrase")
            yield Button("Open", id="open", variant="primary")
            yield Static(id="login-error", classes="error")
        yield SteadyFooter()

    def on_mount(self) -> None:
        self.query_one("#login-notice").display = bool(self.notice)
        target = "#passphrase" if self.query_one("#clinician", Input).value else "#clinician"
        self.query_one(target, Input).focus()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id == "passphrase":
            self._open()
        else:
            self.focus_next()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self._open()

    def _open(self) -> None:
        from db.accounts import authenticate
        from db.errors import RecordError

        identifier = self.query_one("#clinician", Input).value.strip()
        passphrase = self.query_one("#passphrase", Input)
        for field, value, ask in (
            ("#clinician", identifier, "Type your clinician ID."),
            ("#passphrase", passphrase.value, "Type your passphrase."),
        ):
            if not value:  # an Enter or Open pressed too soon is not a wrong passphrase: no try used up
                self.query_one(field, Input).focus()
                self.query_one("#login-error", Static).update(ask)
                return
        try:
            signer = authenticate(self.engine, identifier, passphrase.value, now=self.now())
        except RecordError as error:
            passphrase.value = ""
            passphrase.focus()  # the next try starts where it is typed, whether Enter or Open sent this one
            self.query_one("#login-error", Static).update(plain(sentence(str(error))))
            return
        self.post_message(LoggedIn(signer))
