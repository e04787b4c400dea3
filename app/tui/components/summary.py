"""The session's summary: how it ended, poses reached, how long, and what the safety checks saw."""

from __future__ import annotations

from collections import Counter
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Static

from app.tui.components.keys import KeyBar
from app.tui.guidance import UNTOLD_WARNINGS, plain_words
from app.tui.hand_art import pose_title
from app.tui.live_session import FinishedSession
from protocols import Protocol
from protocols.records import SafetyAction, SessionStatus

ENDINGS = {
    SessionStatus.COMPLETED: ("Well done: the session is complete.", "bold bright_green"),
    SessionStatus.STOPPED: ("You ended the session early.", "bold bright_yellow"),
    SessionStatus.TRIPPED: ("The session was ended by a safety stop.", "bold bright_red"),
}


#: What the summary says when the pain rating is not in the record yet, or could not be kept at all.
COMFORT_KEPT = (
    "The record was busy, so your pain rating is kept on this computer for now. It will be saved "
    "for your therapist the next time the app starts."
)
COMFORT_NOT_SAVED = (
    "Your pain rating could not be saved. Please tell your therapist how much it hurt after this session."
)


class SummaryScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("enter", "home", "Home", show=False),
        Binding("h", "home", "Home", show=False),
    ]

    def __init__(
        self, finished: FinishedSession, protocol: Protocol, pain: int | None = None, comfort_note: str | None = None
    ) -> None:
        super().__init__()
        self.finished = finished
        self.protocol = protocol
        self.pain = pain
        self.comfort_note = comfort_note

    def compose(self) -> ComposeResult:
        with Vertical(id="summary"):
            yield Static(self._text(), id="summary-text")
        yield KeyBar([("ENTER", "Home")], id="keys")

    def _text(self) -> Text:
        outcome = self.finished.outcome
        heading, style = ENDINGS.get(outcome.status, (str(outcome.status), "bold bright_white"))
        text = Text(heading + "\n\n", style=style)
        results = outcome.step_results
        reached = sum(r.reached for r in results)
        minutes, seconds = divmod(int(outcome.duration_s), 60)
        text.append(f"  Time            {minutes} min {seconds:02d} s\n", style="bright_white")
        text.append(
            f"  Poses reached   {reached} of {len(results)}\n" if results else "  Poses reached   none finished\n",
            style="bright_white",
        )
        if results:
            by_pose = Counter(r.pose for r in results if r.reached)
            totals = Counter(r.pose for r in results)
            for pose, total in totals.items():
                text.append(f"      {pose_title(pose):<15}{by_pose[pose]} of {total}\n", style="white")
        if self.pain is not None:
            text.append(f"  Pain            {self.pain} of 10\n", style="bright_white")
        stops = [e for e in outcome.events if e.action is not SafetyAction.WARN]
        warnings = [e for e in outcome.events if e.action is SafetyAction.WARN and e.reason not in UNTOLD_WARNINGS]
        text.append(f"  Stops           {len(stops)}\n", style="bright_white")
        for event in stops[:4]:
            said = "You pressed STOP." if event.reason == "user_stop" else plain_words(event.message)
            text.append(f"      at {int(event.t_s) // 60}:{int(event.t_s) % 60:02d}  {said}\n", style="white")
        if warnings:
            text.append(f"  Notes           {len(warnings)} (your therapist will see them)\n", style="bright_white")
        if self.finished.session_id is not None:
            said = self.comfort_note or self.finished.record_note
            text.append(
                f"\n  {said or 'Saved for your therapist.'}", style="bold bright_yellow" if said else "bright_cyan"
            )
        return text

    def action_home(self) -> None:
        self.app.pop_screen()
