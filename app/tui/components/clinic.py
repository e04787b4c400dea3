"""The therapist's workspace after the login: four tabs, each a pane of its own module."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import Footer, Header, TabbedContent, TabPane

from app.tui.components.assign import AssignPane
from app.tui.components.patients import PatientsPane
from app.tui.components.protocol_editor import ProtocolEditor
from app.tui.components.review import ReviewPane
from app.tui.therapist_app import PatientChosen, ProtocolSaved


class ClinicScreen(Screen):
    BINDINGS = [
        Binding("f1", "tab('patients')", "Patients"),
        Binding("f2", "tab('protocols')", "Protocol editor"),
        Binding("f3", "tab('assign')", "Assign"),
        Binding("f4", "tab('review')", "Review"),
        Binding("ctrl+q", "app.quit", "Quit"),
    ]

    def compose(self) -> ComposeResult:
        yield Header()
        with TabbedContent(initial="patients"):
            with TabPane("Patients (F1)", id="patients"):
                yield PatientsPane()
            with TabPane("Protocol editor (F2)", id="protocols"):
                yield ProtocolEditor()
            with TabPane("Assign (F3)", id="assign"):
                yield AssignPane()
            with TabPane("Review (F4)", id="review"):
                yield ReviewPane()
        yield Footer()

    def action_tab(self, tab: str) -> None:
        self.query_one(TabbedContent).active = tab

    def on_patient_chosen(self, message: PatientChosen) -> None:
        self.query_one(AssignPane).show_patient(message.identifier)
        self.query_one(ReviewPane).show_patient(message.identifier)

    def on_protocol_saved(self, message: ProtocolSaved) -> None:
        self.query_one(AssignPane).reload_versions()
