"""After the session: how much pain (0–10, one key each: 0–9 and T for ten), an optional note."""

from __future__ import annotations

from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Input, Static

from app.tui.components.keys import KeyBar, letter_binding
from app.tui.components.summary import COMFORT_KEPT, COMFORT_NOT_SAVED, SummaryScreen, pain_advice
from app.tui.handles import PatientHandle
from app.tui.live_session import FinishedSession
from protocols import Protocol

TEN_KEY = "t"
SCALE = ("0 = no pain", "5 = moderate", "10 = worst pain imaginable")


class ComfortScreen(Screen):
    AUTO_FOCUS = None  # the digit keys are the rating; the note field takes keys only after N
    BINDINGS: ClassVar[list[BindingType]] = [
        *[Binding(str(d), f"pain({d})", show=False) for d in range(10)],
        letter_binding(TEN_KEY, "pain(10)"),
        letter_binding("n", "note"),
        Binding("enter", "save", "Save", show=False),
    ]

    def __init__(self, finished: FinishedSession, protocol: Protocol, handle: PatientHandle) -> None:
        super().__init__()
        self.handle = handle
        self.finished = finished
        self.protocol = protocol
        self.pain: int | None = None

    def compose(self) -> ComposeResult:
        with Vertical(id="comfort"):
            yield Static(Text("How much pain do you feel now?", style="bold bright_white"), classes="title")
            yield Static(
                Text(
                    "Press a number key: " + ",  ".join(SCALE) + f"  (press {TEN_KEY.upper()} for 10)",
                    style="bright_white",
                )
            )
            yield Static(id="scale")
            yield Static(id="chosen")
            yield Input(
                placeholder="A note for your therapist (optional), then Enter", id="note", max_length=500, disabled=True
            )
        yield KeyBar([("0-9", "Pain"), (TEN_KEY.upper(), "Pain 10")], id="keys")

    def on_mount(self) -> None:
        self.query_one("#note").display = False
        self._draw()

    def _draw(self) -> None:
        scale = Text()
        for value in range(11):
            style = "bold black on bright_yellow" if value == self.pain else "bold bright_white on grey23"
            scale.append(f" {value} ", style=style)
            scale.append(" ")
        self.query_one("#scale", Static).update(scale)
        chosen = Text("" if self.pain is None else f"Your pain: {self.pain} of 10", style="bold bright_green")
        if (advice := pain_advice(self.pain)) is not None:
            chosen.append(f"\n{advice}", style="bold bright_red")
        self.query_one("#chosen", Static).update(chosen)
        keys = [("0-9", "Pain"), (TEN_KEY.upper(), "Pain 10")]
        if self.pain is not None:
            keys += [("N", "Add a note"), ("ENTER", "Save")]
        self.query_one("#keys", KeyBar).show(keys)

    def action_pain(self, value: int) -> None:
        if self.query_one("#note", Input).has_focus:
            return
        self.pain = value
        self._draw()

    def action_note(self) -> None:
        if self.pain is None:
            return
        note = self.query_one("#note", Input)
        note.display, note.disabled = True, False
        note.focus()
        self.query_one("#keys", KeyBar).show([("ENTER", "Save")])

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.action_save()

    def action_save(self) -> None:
        if self.pain is None:
            return
        from db import RecordError, record_comfort

        note = self.query_one("#note", Input).value.strip() or None
        try:
            stored = record_comfort(
                self.handle.engine, self.finished.session_id, self.pain, note, actor=f"patient {self.handle.patient_id}"
            )
        except RecordError:  # neither the record nor a spool file could take it: the patient must know
            problem = COMFORT_NOT_SAVED
        else:
            problem = None if stored else COMFORT_KEPT
        self.app.switch_screen(SummaryScreen(self.finished, self.protocol, self.pain, note, problem))
