"""Patients: the list, and a form to add one or edit the selected one (identifier fixed once made)."""

from __future__ import annotations

from datetime import date

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, DataTable, Input, Label, Select, Static

from app.tui.therapist_app import PatientChosen

HAND_CHOICES = [("left", "left"), ("right", "right")]


class PatientsPane(Horizontal):
    def compose(self) -> ComposeResult:
        with Vertical(id="patient-list"):
            yield DataTable(id="patients-table", cursor_type="row", zebra_stripes=True)
            yield Static(id="patient-detail", classes="help")
        with Vertical(id="patient-form", classes="form"):
            yield Static("Add or edit a patient", classes="title")
            yield Label("Patient ID (fixed once added)")
            yield Input(id="p-id", placeholder="e.g. P-0001")
            yield Label("Full name")
            yield Input(id="p-name")
            yield Label("Birth date (YYYY-MM-DD)")
            yield Input(id="p-birth", placeholder="optional")
            yield Label("Affected hand")
            yield Select(HAND_CHOICES, id="p-hand", prompt="not recorded")
            yield Label("Notes")
            yield Input(id="p-notes", placeholder="optional")
            with Horizontal(classes="buttons"):
                yield Button("Add patient", id="p-add", variant="primary")
                yield Button("Save changes", id="p-save")
            yield Static(id="p-status", classes="error")

    def on_mount(self) -> None:
        table = self.query_one("#patients-table", DataTable)
        table.add_columns("ID", "Name", "Born", "Hand", "Sessions")
        self.reload()

    def reload(self, select: str | None = None) -> None:
        from db import list_patients, patient_sessions

        table = self.query_one("#patients-table", DataTable)
        table.clear()
        engine = self.app.engine
        for patient in list_patients(engine):
            table.add_row(patient.identifier, patient.name, patient.birth_date.isoformat() if patient.birth_date else "—",
                          patient.affected_hand or "—", str(len(patient_sessions(engine, patient.identifier))),
                          key=patient.identifier)
        if select is not None:
            table.move_cursor(row=table.get_row_index(select))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        shown = self.query_one("#p-id", Input).value.strip()
        if event.row_key.value is not None and event.row_key.value != shown:  # never overwrite an edit in progress
            self._fill(event.row_key.value)

    def _fill(self, identifier: str) -> None:
        from db import get_patient, patient_assignments

        patient = get_patient(self.app.engine, identifier)
        self.query_one("#p-id", Input).value = patient.identifier
        self.query_one("#p-name", Input).value = patient.name
        self.query_one("#p-birth", Input).value = patient.birth_date.isoformat() if patient.birth_date else ""
        self.query_one("#p-hand", Select).value = patient.affected_hand or Select.NULL
        self.query_one("#p-notes", Input).value = patient.notes or ""
        prescriptions = [f"{a.protocol_version.name} v{a.protocol_version.version}: {a.rrule}"
                         for a in patient_assignments(self.app.engine, identifier)]
        self.query_one("#patient-detail", Static).update(
            f"{patient.name} — prescriptions:\n" + ("\n".join(f"  {p}" for p in prescriptions) or "  none"))
        self.post_message(PatientChosen(identifier))

    def _form(self) -> dict:
        birth = self.query_one("#p-birth", Input).value.strip()
        hand = self.query_one("#p-hand", Select).value
        return {
            "identifier": self.query_one("#p-id", Input).value.strip(),
            "name": self.query_one("#p-name", Input).value.strip(),
            "birth_date": date.fromisoformat(birth) if birth else None,
            "affected_hand": None if hand is Select.NULL else hand,
            "notes": self.query_one("#p-notes", Input).value.strip() or None,
        }

    def on_button_pressed(self, event: Button.Pressed) -> None:
        from db import add_patient, update_patient
        from db.errors import RecordError

        status = self.query_one("#p-status", Static)
        try:
            form = self._form()
        except ValueError:
            status.update("Birth date: give it as YYYY-MM-DD, e.g. 1961-05-06.")
            return
        actor = self.app.clinician
        try:
            if event.button.id == "p-add":
                add_patient(self.app.engine, **form, actor=actor)
                status.update(f"Added patient {form['identifier']}.")
            elif event.button.id == "p-save":
                update_patient(self.app.engine, **form, actor=actor)
                status.update(f"Saved patient {form['identifier']}.")
        except RecordError as error:
            status.update(str(error))
            return
        self.reload(select=form["identifier"])
