"""Patients: the list, the selected one's prescriptions in words and home devices (enrol one with a
one-time code, revoke one: components/devices.py), and a form that edits the selected patient (its
ID fixed: sessions and exports refer to it) or, after "New patient", starts empty to add one."""

from __future__ import annotations

from datetime import date

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, DataTable, Input, Label, Select, Static

from app.tui.components.devices import DevicesPanel
from app.tui.handles import ClinicHandle
from app.tui.messages import PatientChosen
from app.tui.plain import as_typed, kept, plain

HAND_CHOICES = [("left", "left"), ("right", "right")]
TEXT_FIELDS = ("#p-id", "#p-name", "#p-birth", "#p-notes")


class PatientsPane(Horizontal):
    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle
        self.editing: str | None = None  # the patient the form edits; None: a new one
        self.filled: dict[str, str | None] = {}  # the record's name and notes the form was filled with
        self.chosen: str | None = None  # the patient selected in the list, whom the other tabs show

    def compose(self) -> ComposeResult:
        with Vertical(id="patient-list"):
            yield DataTable(id="patients-table", cursor_type="row", zebra_stripes=True)
            yield Static(id="patient-detail", classes="help")
            yield DevicesPanel(self.handle)
        with Vertical(id="patient-form", classes="form"):
            yield Static("New patient", id="p-title", classes="title")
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
                yield Button("Save changes", id="p-save", variant="primary")
                yield Button("New patient", id="p-new")
            yield Static(id="p-status", classes="error")

    def on_mount(self) -> None:
        table = self.query_one("#patients-table", DataTable)
        self.columns = table.add_columns("ID", "Name", "Born", "Hand", "Sessions")
        self._new_form()
        self.reload()

    def reload(self, select: str | None = None) -> None:
        from db import list_patients

        table = self.query_one("#patients-table", DataTable)
        table.clear()
        for patient in list_patients(self.handle.engine):
            table.add_row(*self._cells(patient), key=patient.identifier)
        if select is not None:
            table.move_cursor(row=table.get_row_index(select))

    def refresh_patients(self, patients: frozenset[str]) -> None:
        """Those patients' rows read again in place (sessions recorded meanwhile): the highlighted
        row and the form, saved or not, stay as they are."""
        from db import list_patients

        table = self.query_one("#patients-table", DataTable)
        shown = {key.value for key in table.rows}
        for patient in list_patients(self.handle.engine):
            if patient.identifier not in patients:
                continue
            if patient.identifier not in shown:
                table.add_row(*self._cells(patient), key=patient.identifier)
                continue
            for column, cell in zip(self.columns, self._cells(patient), strict=True):
                table.update_cell(patient.identifier, column, cell)

    def _cells(self, patient) -> tuple[object, ...]:
        from db import patient_sessions

        return (
            plain(patient.identifier),
            plain(as_typed(patient.name)),
            patient.birth_date.isoformat() if patient.birth_date else "—",
            patient.affected_hand or "—",
            str(len(patient_sessions(self.handle.engine, patient.identifier))),
        )

    def choose(self, identifier: str) -> None:
        """Select `identifier` in the list (read again if a colleague added them since) and edit it."""
        table = self.query_one("#patients-table", DataTable)
        if identifier not in {key.value for key in table.rows}:
            self.reload()
            if identifier not in {key.value for key in table.rows}:
                return  # not in the record (any more): the pane stays as it was
        table.move_cursor(row=table.get_row_index(identifier))
        if identifier != self.editing:
            self._fill(identifier)
        else:  # opened again from the caseload: a device may have enrolled since
            self.query_one(DevicesPanel).reload()

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        if event.row_key.value is not None and event.row_key.value != self.editing:
            self._fill(event.row_key.value)

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        """Enter or a click on the highlighted patient edits it again after "New patient"."""
        if event.row_key.value is not None and event.row_key.value != self.editing:
            self._fill(event.row_key.value)

    def _new_form(self) -> None:
        """An empty form with the ID open, to add a patient."""
        self.editing, self.filled = None, {}
        for field in TEXT_FIELDS:
            self.query_one(field, Input).value = ""
        self.query_one("#p-hand", Select).clear()
        self.query_one("#p-id", Input).disabled = False
        self.query_one("#p-title", Static).update("New patient")
        self.query_one("#p-add").display, self.query_one("#p-save").display = True, False
        self.query_one("#p-status", Static).update("")

    def _fill(self, identifier: str) -> None:
        """The form edits `identifier`; the other tabs work on it."""
        from db import get_patient

        patient = get_patient(self.handle.engine, identifier)
        self.editing = self.chosen = identifier
        self.filled = {"name": patient.name, "notes": patient.notes}
        self.query_one("#p-id", Input).value = as_typed(patient.identifier)
        self.query_one("#p-id", Input).disabled = True
        self.query_one("#p-name", Input).value = as_typed(patient.name)
        self.query_one("#p-birth", Input).value = patient.birth_date.isoformat() if patient.birth_date else ""
        self.query_one("#p-hand", Select).value = patient.affected_hand or Select.NULL
        self.query_one("#p-notes", Input).value = as_typed(patient.notes or "")
        self.query_one("#p-title", Static).update(plain(f"Edit patient {as_typed(identifier)}"))
        self.query_one("#p-add").display, self.query_one("#p-save").display = False, True
        self.query_one("#p-status", Static).update("")
        self.show_prescriptions()
        self.query_one(DevicesPanel).show_patient(identifier)
        self.post_message(PatientChosen(identifier))

    def show_prescriptions(self) -> None:
        """The chosen patient's prescriptions in force, in words, with the sessions due next."""
        from db import get_patient, patient_assignments

        now = self.handle.now()
        lines = [
            prescription_lines(a, now)
            for a in patient_assignments(self.handle.engine, self.chosen)
            if a.ends_at is None or a.ends_at > now
        ]
        self.query_one("#patient-detail", Static).update(
            plain(
                f"{as_typed(get_patient(self.handle.engine, self.chosen).name)}: prescriptions in force\n"
                + ("\n".join(lines) or "  none (assign one on the Assign tab, F3)")
            )
        )

    def _form(self) -> dict:
        birth = self.query_one("#p-birth", Input).value.strip()
        hand = self.query_one("#p-hand", Select).value
        return {
            "name": kept(self.query_one("#p-name", Input).value.strip(), self.filled.get("name")),
            "birth_date": date.fromisoformat(birth) if birth else None,
            "affected_hand": None if hand is Select.NULL else hand,
            "notes": kept(self.query_one("#p-notes", Input).value.strip(), self.filled.get("notes")) or None,
        }

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "p-new":
            self._new_form()
            self.query_one("#p-id", Input).focus()
        elif event.button.id in ("p-add", "p-save"):
            self._write(adding=event.button.id == "p-add")

    def _write(self, adding: bool) -> None:
        from db import add_patient, update_patient
        from db.errors import RecordError

        status = self.query_one("#p-status", Static)
        try:
            form = self._form()
        except ValueError:
            typed = self.query_one("#p-birth", Input).value.strip()
            status.update(plain(f"Birth date: {typed!r} is not a day; give it as YYYY-MM-DD, e.g. 1961-05-06."))
            return
        identifier = self.query_one("#p-id", Input).value.strip() if adding else self.editing
        try:
            if adding:
                add_patient(self.handle.engine, identifier, **form, actor=self.handle.clinician)
            else:
                update_patient(self.handle.engine, identifier, **form, actor=self.handle.clinician)
        except RecordError as error:
            status.update(plain(error))
            return
        self.reload(select=identifier)
        self._fill(identifier)
        status.update(plain(f"{'Added' if adding else 'Saved'} patient {identifier}."))


def prescription_lines(assignment, now) -> str:
    """ "  tendon-glide-standard v1: 3 times a day at …, Europe/Berlin" and its next sessions."""
    from db.schedule_rules import next_sessions, schedule_in_words, sessions_in_words

    version = assignment.protocol_version
    rule = (assignment.rrule, assignment.starts_at, assignment.ends_at, assignment.timezone)
    return (
        f"  {as_typed(version.name)} v{version.version}: {schedule_in_words(*rule)}\n"
        f"    next: {sessions_in_words(next_sessions(*rule, now))}"
    )
