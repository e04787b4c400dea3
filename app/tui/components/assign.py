"""Assign a stored protocol version to the chosen patient on a schedule: a preset or any RRULE."""

from __future__ import annotations

from datetime import date, datetime, time

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Input, Label, Select, Static

CUSTOM = "custom"
PRESETS = [
    ("3 times a day (9:00, 14:00, 19:00)", "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0;BYSECOND=0"),
    ("twice a day (9:00, 18:00)", "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"),
    ("once a day (10:00)", "FREQ=DAILY;BYHOUR=10;BYMINUTE=0;BYSECOND=0"),
    ("weekdays, twice a day (9:00, 18:00)", "FREQ=WEEKLY;BYDAY=MO,TU,WE,TH,FR;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"),
    ("every other day (10:00)", "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"),
]


class AssignPane(Vertical):
    def __init__(self) -> None:
        super().__init__(classes="form")
        self.patient: str | None = None

    def compose(self) -> ComposeResult:
        yield Static("Choose a patient on the Patients tab (F1).", id="a-patient", classes="title")
        yield Label("Protocol version")
        yield Select([], id="a-version", prompt="choose a stored version")
        yield Label("Schedule")
        yield Select([(label, rule) for label, rule in PRESETS] + [("custom RRULE (type below)", CUSTOM)],
                     id="a-preset", value=PRESETS[0][1], allow_blank=False)
        yield Label("RRULE (RFC 5545)")
        yield Input(PRESETS[0][1], id="a-rrule")
        with Horizontal(classes="row"):
            yield Label("First day (YYYY-MM-DD)")
            yield Input(id="a-start")
            yield Label("Last day (optional)")
            yield Input(id="a-end")
        yield Label("Time zone (IANA, e.g. Europe/Paris)")
        yield Input(id="a-timezone")
        yield Button("Assign", id="a-assign", variant="primary")
        yield Static(id="a-status", classes="status")

    def on_mount(self) -> None:
        self.query_one("#a-start", Input).value = self.app.now().date().isoformat()
        self.query_one("#a-timezone", Input).value = self.app.settings.timezone
        self.reload_versions()

    def reload_versions(self) -> None:
        from db import protocol_versions

        versions = protocol_versions(self.app.engine)
        self.query_one("#a-version", Select).set_options([(f"{v.name} v{v.version}", v.id) for v in versions])

    def show_patient(self, identifier: str) -> None:
        from db import get_patient, patient_assignments

        self.patient = identifier
        patient = get_patient(self.app.engine, identifier)
        self.query_one("#a-patient", Static).update(f"Assign to {patient.name} ({identifier})")
        assignments = patient_assignments(self.app.engine, identifier)
        if assignments:
            self.query_one("#a-timezone", Input).value = assignments[-1].timezone

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "a-preset" and event.value not in (CUSTOM, Select.NULL):
            self.query_one("#a-rrule", Input).value = event.value

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "a-assign":
            self.assign()

    def assign(self) -> None:
        from zoneinfo import ZoneInfo

        from db import assign_protocol
        from db.errors import RecordError
        from db.store import check_timezone

        status = self.query_one("#a-status", Static)
        version = self.query_one("#a-version", Select).value
        if self.patient is None or version is Select.NULL:
            status.update("Choose a patient (Patients tab) and a protocol version first.")
            return
        try:
            zone_name = self.query_one("#a-timezone", Input).value.strip()
            check_timezone(zone_name)
            zone = ZoneInfo(zone_name)
            first = date.fromisoformat(self.query_one("#a-start", Input).value.strip())
            last_text = self.query_one("#a-end", Input).value.strip()
            starts = datetime.combine(first, time(0), tzinfo=zone)
            ends = datetime.combine(date.fromisoformat(last_text), time(23, 59, 59), tzinfo=zone) if last_text else None
        except ValueError:
            status.update("First and last day: give them as YYYY-MM-DD.")
            return
        except RecordError as error:
            status.update(str(error))
            return
        try:
            row = assign_protocol(self.app.engine, self.patient, version, self.query_one("#a-rrule", Input).value.strip(),
                                  starts, ends, zone_name, clinician_identifier=self.app.clinician,
                                  actor=self.app.clinician)
        except RecordError as error:
            status.update(str(error))
            return
        status.update(f"Assigned (assignment {row.id}) to {self.patient}.")
