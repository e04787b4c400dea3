"""The therapist's workspace, opened from the caseload on a patient: four tabs, and a fifth,
Clinicians, for an admin only (a non-admin does not see it); each a pane of its own module.

Every key is bound here, on the screen, so it works wherever the focus is (a form field, a
button, the tab bar); a pane's keys work while its tab is shown. Escape goes back to the
caseload (unless it is cancelling an export); the workspace is kept for the sitting, so what
a tab was doing (an unsaved protocol, say) is still there when a patient is opened again.
"""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.screen import Screen
from textual.widget import Widget
from textual.widgets import Header, TabbedContent, TabPane

from app.tui.components.assign import AssignPane
from app.tui.components.clinicians import CliniciansPane
from app.tui.components.footer import SteadyFooter
from app.tui.components.patients import PatientsPane
from app.tui.components.protocol_editor import ProtocolEditor
from app.tui.components.review import ReviewPane
from app.tui.handles import ClinicHandle
from app.tui.messages import AssignmentsChanged, PatientChosen, ProtocolSaved

PANES: dict[str, type[Widget]] = {
    "patients": PatientsPane,
    "protocols": ProtocolEditor,
    "assign": AssignPane,
    "review": ReviewPane,
    "clinicians": CliniciansPane,
}


class ClinicScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("f1", "tab('patients')", "Patients"),
        Binding("f2", "tab('protocols')", "Protocol editor"),
        Binding("f3", "tab('assign')", "Assign"),
        Binding("f4", "tab('review')", "Review"),
        Binding("f5", "tab('clinicians')", "Clinicians"),
        Binding("ctrl+l", "app.log_out", "Log out"),
        Binding("ctrl+s", "in_tab('protocols', 'save')", "Save"),
        # The step keys are shown on the editor's step buttons.
        Binding("ctrl+n", "in_tab('protocols', 'add_step')", "Add step", show=False),
        Binding("ctrl+r", "in_tab('protocols', 'remove_step')", "Remove step", show=False),
        Binding("ctrl+up", "in_tab('protocols', 'move_step(-1)')", "Step up", show=False),
        Binding("ctrl+down", "in_tab('protocols', 'move_step(1)')", "Step down", show=False),
        Binding("escape", "in_tab('review', 'cancel_export')", "Cancel export"),
        Binding("escape", "caseload", "Caseload"),  # when no export is running to cancel
    ]

    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle
        #: What the caseload asked to open, done when the screen is shown: (patient or None, tab).
        self.wanted: tuple[str | None, str] | None = None

    def compose(self) -> ComposeResult:
        yield Header()
        with TabbedContent(initial="patients"):
            with TabPane("Patients (F1)", id="patients"):
                yield PatientsPane(self.handle)
            with TabPane("Protocol editor (F2)", id="protocols"):
                yield ProtocolEditor(self.handle)
            with TabPane("Assign (F3)", id="assign"):
                yield AssignPane(self.handle)
            with TabPane("Review (F4)", id="review"):
                yield ReviewPane(self.handle)
            if self.handle.signer.is_admin:
                with TabPane("Clinicians (F5)", id="clinicians"):
                    yield CliniciansPane(self.handle)
        yield SteadyFooter()

    def open_patient(self, identifier: str | None, tab: str) -> None:
        """Show `identifier` (chosen for every tab, as the Patients tab chooses) at `tab`, once shown."""
        self.wanted = (identifier, tab)
        if self.is_current:
            self._open_wanted()

    def on_screen_resume(self) -> None:
        self.call_after_refresh(self._open_wanted)

    def _open_wanted(self) -> None:
        if self.wanted is None:
            return
        (identifier, tab), self.wanted = self.wanted, None
        if identifier is not None:
            self.query_one(PatientsPane).choose(identifier)
        self.action_tab(tab if self.check_action("tab", (tab,)) else "patients")

    def action_caseload(self) -> None:
        self.dismiss()

    def action_tab(self, tab: str) -> None:
        # A focused widget that the switch hides gives its focus to a sibling, whose tab then
        # comes back: let go of it first.
        self.set_focus(None)
        self.query_one(TabbedContent).active = tab

    def on_tabbed_content_tab_activated(self, event: TabbedContent.TabActivated) -> None:
        self.refresh_bindings()
        pane = self.query_one(PANES[event.pane.id])
        if self.focused is None or pane not in self.focused.ancestors:
            self.call_after_refresh(self._focus_first, pane)

    def _focus_first(self, pane: Widget) -> None:
        """Put the focus on the pane's first field, so Tab goes on from there."""
        for widget in self.focus_chain:
            if pane in widget.ancestors:
                widget.focus()
                return

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "tab":
            return parameters[0] != "clinicians" or self.handle.signer.is_admin
        if action != "in_tab":
            return True
        tab, pane_action = parameters
        return (
            self.query_one(TabbedContent).active == tab
            and self.query_one(PANES[tab]).check_action(pane_action.split("(")[0], ()) is not False
        )

    async def action_in_tab(self, tab: str, pane_action: str) -> None:
        await self.query_one(PANES[tab]).run_action(pane_action)

    def on_patient_chosen(self, message: PatientChosen) -> None:
        self.query_one(AssignPane).show_patient(message.identifier)
        self.query_one(ReviewPane).show_patient(message.identifier)

    def record_changed(self, patients: frozenset[str]) -> None:
        """Sessions recorded or synced meanwhile (the app looks): the patients' rows and the review
        read again in place; what is being edited or exported is left as it is."""
        for pane in self.query(PatientsPane):  # none while the screen is not (or no longer) composed
            pane.refresh_patients(patients)
        for review in self.query(ReviewPane):
            if review.patient in patients:
                review.refresh_sessions()

    def on_protocol_saved(self, message: ProtocolSaved) -> None:
        self.query_one(AssignPane).reload_versions()

    def on_assignments_changed(self, message: AssignmentsChanged) -> None:
        self.query_one(PatientsPane).show_prescriptions()
        self.query_one(ReviewPane).show_patient(message.identifier)
