"""The patient app's first start on a fresh install: link this computer to the clinic.

The therapist gives the clinic's address and a one-time code (and, at some clinics, a certificate
file). Enter exchanges the code (app.sync_client.enrol) and fetches the patient's profile and
prescription (the app's sync) on a thread worker, so the screen never waits on the network; each
refusal is one plain line and the form stays as typed. Linked and fetched, the app opens the
patient's home. A record linked whose first fetch failed opens here too, with only the fetch left.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual import work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.message import Message
from textual.screen import Screen
from textual.widgets import Input, Label, Static

from app.tui.components.home import REVOKED_MESSAGE
from app.tui.components.keys import KeyBar
from app.tui.handles import EnrolHandle
from app.tui.messages import LinkedToClinic
from app.tui.plain import as_typed, plain

TITLE = "Link this computer to your clinic"
INTRO = (
    "Your therapist gives you the clinic's address and a code.\nType them below and press Enter. You do this only once."
)
LINKED_INTRO = "This computer is linked to your clinic. Your exercise comes from there."
LINKING = "Linking this computer to your clinic…"
FETCHING = "Linked. Fetching your exercise from the clinic…"
CODE_EXAMPLE = "K7QM-2XDA-9TRH-CP4W"
#: The plain lines: what went wrong and what to do.
NO_ADDRESS = "Type the clinic's address first: your therapist gives it to you."
BAD_ADDRESS = "The clinic's address is not right: it looks like https://clinic.example:8443. Please check it."
NO_CODE = "Type the code your therapist gave you."
BAD_CODE = f"A code has 16 letters and digits, like {CODE_EXAMPLE}. Please check it and type it again."
CODE_REFUSED = (
    "The clinic did not accept this code: it is wrong, used already, or older than a day. "
    "Please check it, or ask your therapist for a new one."
)
UNREACHABLE = (
    "This computer cannot reach the clinic at {url}. Please check the address and that the computer "
    "is online, then press Enter to try again."
)
UNTRUSTED = (
    "This computer does not trust the clinic's certificate. Please check the address; if your clinic "
    "gave you a certificate file, type where it is."
)
NOT_FETCHED = (
    "Linked, but your exercise could not be fetched yet: the clinic could not be reached. "
    "Please check that the computer is online, then press Enter to try again."
)


class EnrolEnded(Message):
    """The worker's outcome: the patient linked and fetched, or the plain line why not."""

    def __init__(self, patient_id: str | None, problem: str | None = None, linked: bool = False) -> None:
        super().__init__()
        self.patient_id, self.problem, self.linked = patient_id, problem, linked


class EnrolStep(Message):
    """The worker has linked the record and is fetching the patient."""


def normalised_address(text: str) -> str:
    """The address as typed, https:// added when no scheme is (clinic.example:8443 is meant as https)."""
    text = text.strip()
    return text if "://" in text or not text else f"https://{text}"


def plain_enrol_problem(message: str, url: str) -> str:
    """app.sync_client.EnrolError's one line, in the patient's words (the technical line as a fallback)."""
    if message.startswith("the clinic refused the enrolment") and "HTTP 403" in message:
        return CODE_REFUSED
    if message.startswith("cannot reach"):
        return UNTRUSTED if "certificate is not trusted" in message else UNREACHABLE.format(url=as_typed(url))
    if message.startswith("--ca-file "):
        return f"The certificate file {as_typed(message.removeprefix('--ca-file '))}."
    if message.startswith("server URL"):
        return BAD_ADDRESS
    return f"This computer could not be linked: {as_typed(message)}. Please call your therapist."


class EnrolScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("enter", "link", "Link this computer", show=False),
        Binding("tab", "app.focus_next", "Next field", show=False),
        Binding("shift+tab", "app.focus_previous", "Previous field", show=False),
        Binding("escape", "app.quit", "Quit", show=False),
    ]

    def __init__(self, handle: EnrolHandle) -> None:
        super().__init__()
        self.handle = handle
        self.linked = handle.linked  # linked: only the fetch is left
        self.working = False

    def compose(self) -> ComposeResult:
        with Vertical(id="enrol"):
            yield Static(Text(TITLE, style="bold bright_white"), classes="title")
            yield Static(id="enrol-intro", classes="panel")
            with Vertical(id="enrol-form"):
                yield Label("Clinic address")
                yield Input(id="enrol-server", placeholder="https://clinic.example:8443")
                yield Label("Code")
                yield Input(id="enrol-code", placeholder=f"as your therapist gave it, e.g. {CODE_EXAMPLE}")
                yield Label("Certificate file (only if your clinic gave you one)")
                yield Input(id="enrol-ca", placeholder="where it is, e.g. /media/usb/clinic-ca.pem")
            yield Static(id="enrol-status", classes="sync")
            yield Static(id="enrol-problem", classes="enrol-problem")
        yield KeyBar([], id="keys")

    def on_mount(self) -> None:
        self._show()
        if self.linked:
            self.action_link()  # the fetch that failed before: again, at once
        else:
            self.query_one("#enrol-server", Input).focus()

    def _show(self, status: str = "", problem: str = "") -> None:
        self.query_one("#enrol-intro", Static).update(LINKED_INTRO if self.linked else INTRO)
        self.query_one("#enrol-form").display = not self.linked
        for field in self.query(Input):
            field.disabled = self.working
        self.query_one("#enrol-status", Static).update(plain(status))
        self.query_one("#enrol-status").display = bool(status)
        self.query_one("#enrol-problem", Static).update(plain(problem))
        self.query_one("#enrol-problem").display = bool(problem)
        keys = [] if self.working else [("ENTER", "Try again" if self.linked else "Link this computer")]
        if not self.linked and not self.working:
            keys.insert(0, ("TAB", "Next field"))
        self.query_one("#keys", KeyBar).show([*keys, ("ESC", "Quit")])

    def _refuse(self, problem: str, field: str) -> None:
        self._show(problem=problem)
        self.query_one(field, Input).focus()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        event.stop()
        self.action_link()

    def action_link(self) -> None:
        """Check what was typed (here: nothing is read but the file's kind), then link on the worker."""
        from db.devices import normalised_code

        if self.working:
            return
        if self.linked:
            self._start(None, None, None)
            return
        address = normalised_address(self.query_one("#enrol-server", Input).value)
        if not address:
            self._refuse(NO_ADDRESS, "#enrol-server")
            return
        from app.server.addresses import server_url_problem

        if server_url_problem(address):
            self._refuse(BAD_ADDRESS, "#enrol-server")
            return
        typed = self.query_one("#enrol-code", Input).value
        if not typed.strip():
            self._refuse(NO_CODE, "#enrol-code")
            return
        symbols = normalised_code(typed)
        if symbols is None:
            self._refuse(BAD_CODE, "#enrol-code")
            return
        ca_text = self.query_one("#enrol-ca", Input).value.strip()
        ca_file = None
        if ca_text:
            from app.arguments import input_file

            try:  # a FIFO or a folder is refused by its kind, unread (reading one would wait forever)
                ca_file = input_file(str(Path(ca_text).expanduser()))
            except argparse.ArgumentTypeError as error:
                self._refuse(f"The certificate file {as_typed(error)}.", "#enrol-ca")
                return
        code = "-".join(symbols[i : i + 4] for i in range(0, len(symbols), 4))
        self._start(address, code, ca_file)

    def _start(self, address: str | None, code: str | None, ca_file: Path | None) -> None:
        self.working = True
        self._show(status=FETCHING if self.linked else LINKING)
        self.enrol_and_fetch(address, code, ca_file)

    @work(thread=True, exclusive=True, group="enrol", exit_on_error=False)
    def enrol_and_fetch(self, address: str | None, code: str | None, ca_file: Path | None) -> None:
        """On a thread: enrol (unless linked already), then the first sync; the outcome as a message."""
        engine = self.handle.engine
        try:
            if address is not None and code is not None:
                from app.sync_client import EnrolError, enrol

                try:
                    enrol(engine, address, code, ca_file)
                except EnrolError as error:
                    self.post_message(EnrolEnded(None, plain_enrol_problem(str(error), address)))
                    return
                self.post_message(EnrolStep())
            self.handle.fetch(engine)
            patient_id, problem = fetched(engine)
        except Exception as error:  # never a traceback in front of the patient: the line, for the therapist
            self.post_message(
                EnrolEnded(
                    None,
                    f"Something went wrong ({type(error).__name__}: {as_typed(error)}). Please call your therapist.",
                )
            )
            return
        self.post_message(EnrolEnded(patient_id, problem, linked=True))

    def on_enrol_step(self, message: EnrolStep) -> None:
        self.linked = True
        self._show(status=FETCHING)

    def on_enrol_ended(self, message: EnrolEnded) -> None:
        self.working = False
        self.linked = self.linked or message.linked
        if message.patient_id is not None:
            self.post_message(LinkedToClinic(message.patient_id))
            return
        self._show(problem=message.problem or "")
        if not self.linked:
            field = {CODE_REFUSED: "#enrol-code", UNTRUSTED: "#enrol-ca"}.get(message.problem or "", "#enrol-server")
            self.query_one(field, Input).focus()


def fetched(engine) -> tuple[str | None, str | None]:
    """After the first sync: the linked patient if the record has them now, else the plain line why not."""
    from db import get_patient
    from db.errors import NotFoundError
    from db.sync import clinic_link

    link = clinic_link(engine)
    if link is None:  # cannot be after enrol; said rather than assumed
        return None, "This computer is not linked to a clinic. Please call your therapist."
    try:
        return get_patient(engine, link.patient_identifier).identifier, None
    except NotFoundError:
        pass
    if link.revoked_at is not None:
        return None, REVOKED_MESSAGE
    error = link.last_error or ""
    if error.startswith("server unreachable") or not error:
        return None, NOT_FETCHED
    return None, f"Linked, but your exercise could not be fetched: {as_typed(error)}. Please call your therapist."
