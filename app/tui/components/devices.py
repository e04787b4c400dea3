"""A patient's home devices, on the Patients tab: "Enrol a device" makes a one-time code
(db.devices.new_enrolment_code, signed in as the clinician), shown once in a window large enough
to read out; the devices enrolled with their state and when they were last heard from; "Revoke
device" after a question (db.devices.revoke_device). The db functions audit every step.

Times are the patient's (the zone of their newest prescription, UTC without one), named on screen:
the patient reads the code's expiry at home.
"""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, ClassVar
from zoneinfo import ZoneInfo

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, DataTable, Static

from app.tui.components.caseload import when
from app.tui.components.confirm import Confirm
from app.tui.components.footer import SteadyFooter
from app.tui.handles import ClinicHandle
from app.tui.plain import as_typed, plain

if TYPE_CHECKING:  # the record's modules load with the record, not with the apps
    from db.devices import DeviceInfo, EnrolmentCode

NO_DEVICES = "No home device yet: Enrol a device makes a one-time code for one."
#: The home command when the app is not told the clinic server's address (EXO_SESSION_SERVER_URL).
NO_SERVER_URL = "URL"


def code_for_reading(code: str) -> str:
    """K7QM-2XDA-9TRH-CP4W as it is read out: the groups apart (the patient app takes it with or without)."""
    return "   ".join(" ".join(group) for group in code.split("-"))


def local_moment(at: datetime, zone: ZoneInfo) -> str:
    """ "Fri 9 Jan 2026 at 08:30" in `zone`."""
    local = at.astimezone(zone)
    return f"{local:%a} {local.day} {local:%b} {local.year} at {local:%H:%M}"


def home_command(code: str, server_url: str | None) -> str:
    return f"exo-session enrol --server {server_url or NO_SERVER_URL} --code {code}"


class EnrolmentCodeScreen(ModalScreen[None]):
    """The code, once: large, with its expiry and how it is used at home. Done (or Escape) closes it
    and the code is gone from the screen; the record keeps only its digest."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss", "Done")]

    def __init__(self, code: EnrolmentCode, patient_name: str, zone: ZoneInfo, server_url: str | None) -> None:
        super().__init__()
        self.code, self.patient_name, self.zone, self.server_url = code, patient_name, zone, server_url

    def compose(self) -> ComposeResult:
        code = self.code
        with Vertical(id="enrolment-code"):
            yield Static(
                plain(f"Enrolment code for {as_typed(self.patient_name)} ({as_typed(code.patient_identifier)})"),
                classes="title",
                id="ec-title",
            )
            yield Static(Text(code_for_reading(code.code), style="bold"), id="ec-code")
            yield Static(
                plain(
                    f"Single use, valid until {local_moment(code.expires_at, self.zone)} ({self.zone.key}). "
                    "It is shown only now: read it out to the patient, or copy it."
                ),
                id="ec-expiry",
            )
            home = (
                "At home, the patient app's first screen asks for the clinic's address and this code; "
                f"at a terminal:\n  {home_command(code.code, self.server_url)}"
            )
            if self.server_url is None:
                home += f"\n{NO_SERVER_URL}: the clinic server's address (EXO_SESSION_SERVER_URL shows it here)."
            yield Static(plain(home), id="ec-home")
            with Horizontal(classes="buttons"):
                yield Button("Done", id="ec-done", variant="primary")
                yield Button("Copy code", id="ec-copy")
            yield Static(id="ec-status", classes="help")
        yield SteadyFooter()

    def on_mount(self) -> None:
        self.query_one("#ec-done", Button).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        event.stop()
        if event.button.id == "ec-copy":
            self.app.copy_to_clipboard(self.code.code)
            self.query_one("#ec-status", Static).update(
                plain(f"Copied {self.code.code} (a terminal that does not pass copies on: select it with the mouse).")
            )
        else:
            self.dismiss()


class DevicesPanel(Vertical):
    """The chosen patient's home devices, with the buttons that enrol one and revoke one."""

    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__(id="devices")
        self.handle = handle
        self.patient: str | None = None
        self.devices: list[DeviceInfo] = []

    def compose(self) -> ComposeResult:
        yield Static("Home devices", id="d-title", classes="subtitle")
        yield DataTable(id="devices-table", cursor_type="row", zebra_stripes=True)
        yield Static(NO_DEVICES, id="d-none", classes="help")
        with Horizontal(classes="buttons"):
            yield Button("Enrol a device", id="d-enrol", variant="primary", disabled=True)
            yield Button("Revoke device", id="d-revoke", variant="warning", disabled=True)
        yield Static(id="d-status", classes="status")

    def on_mount(self) -> None:
        self.query_one("#devices-table", DataTable).add_columns(
            "ID", "Device", "State", "Enrolled", "Last seen", "Last push"
        )
        self.query_one("#devices-table").display = False

    def zone(self) -> ZoneInfo:
        from db.schedule import patient_zone

        assert self.patient is not None
        return patient_zone(self.handle.engine, self.patient)

    def show_patient(self, identifier: str) -> None:
        """Another patient: their devices; nothing said of the one before stays."""
        if identifier != self.patient:
            self.query_one("#d-status", Static).update("")
        self.patient = identifier
        self.reload()

    def reload(self) -> None:
        from db.devices import list_devices
        from db.errors import RecordError

        if self.patient is None:
            return
        try:
            self.devices = list_devices(self.handle.engine, self.patient)
        except RecordError as error:  # the patient is gone (a colleague), or the record is busy
            self.devices = []
            self._status(f"The devices could not be read: {error}")
        zone, now = self.zone(), self.handle.now()
        table = self.query_one("#devices-table", DataTable)
        table.clear()
        for device in self.devices:
            table.add_row(
                str(device.id),
                plain(as_typed(device.label)),
                plain(device.state, style="bold" if device.revoked_at is None else "dim"),
                when(device.enrolled_at, now, zone),
                when(device.last_seen_at, now, zone),
                when(device.last_push_at, now, zone),
                key=str(device.id),
            )
        table.display = bool(self.devices)
        self.query_one("#d-none").display = not self.devices
        self.query_one("#d-title", Static).update(plain(f"Home devices (times in {zone.key})"))
        self.query_one("#d-enrol", Button).disabled = False
        self.query_one("#d-revoke", Button).disabled = not any(d.revoked_at is None for d in self.devices)

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        event.stop()  # a device, not a patient: the patients list around this panel must not take it

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        event.stop()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "d-enrol":
            event.stop()
            self.enrol()
        elif event.button.id == "d-revoke":
            event.stop()
            self.ask_revoke()

    def _status(self, text: str) -> None:
        self.query_one("#d-status", Static).update(plain(text))

    def enrol(self) -> None:
        """A new one-time code, signed for by the logged-in clinician, shown in its own window."""
        from db import get_patient
        from db.devices import new_enrolment_code
        from db.errors import RecordError

        if self.patient is None:
            return
        try:
            name = get_patient(self.handle.engine, self.patient).name
            code = new_enrolment_code(self.handle.engine, self.handle.signer, self.patient, now=self.handle.now())
        except RecordError as error:
            self._status(f"No code made: {error}")
            return
        self._status(
            f"Made a code for {as_typed(self.patient)}. It is not shown again: for a lost one, make a new one."
        )
        self.app.push_screen(
            EnrolmentCodeScreen(code, name, self.zone(), self.handle.server_url), lambda _: self.reload()
        )

    def highlighted(self) -> DeviceInfo | None:
        table = self.query_one("#devices-table", DataTable)
        if not table.row_count:
            return None
        key = table.coordinate_to_cell_key(table.cursor_coordinate).row_key.value
        return next((d for d in self.devices if str(d.id) == key), None)

    def ask_revoke(self) -> None:
        device = self.highlighted()
        if device is None:
            self._status("Choose a device in the list first.")
            return
        if device.revoked_at is not None:
            zone = self.zone()
            self._status(
                f"{as_typed(device.label)} (device {device.id}) was revoked {local_moment(device.revoked_at, zone)} "
                "already."
            )
            return
        self.app.push_screen(
            Confirm(
                f"Revoke {as_typed(device.label)} (device {device.id}) of {as_typed(self.patient)}? It can no "
                "longer send sessions or fetch prescriptions, from its next request on; enrolling it again takes "
                "a new code.",
                yes="Revoke it",
                no="Keep it",
            ),
            lambda revoke: self._revoke(device, revoke),
        )

    def _revoke(self, device: DeviceInfo, revoke: bool | None) -> None:
        from db.devices import revoke_device
        from db.errors import RecordError

        if not revoke:
            self._status(f"{as_typed(device.label)} (device {device.id}) stays enrolled.")
            return
        try:
            revoke_device(self.handle.engine, self.handle.signer, device.id, now=self.handle.now())
        except RecordError as error:
            self._status(f"Not revoked: {error}")
            self.reload()
            return
        self.reload()
        self._status(f"Revoked {as_typed(device.label)} (device {device.id}): its token is refused from now on.")
