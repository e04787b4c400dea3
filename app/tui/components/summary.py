"""The session's summary: how it ended, poses reached, how long, and what the safety checks saw."""

from __future__ import annotations

from collections import Counter
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import VerticalScroll
from textual.screen import Screen
from textual.widgets import Static

from app.tui.components.keys import KeyBar, letter_binding
from app.tui.guidance import UNTOLD_WARNINGS, one_per_trip, what_happened
from app.tui.hand_art import pose_title
from app.tui.live_session import FinishedSession
from app.tui.plain import as_typed
from app.tui.words import duration_words
from protocols import Protocol
from protocols.records import JOINTS, SafetyAction, SessionStatus, StepResult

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
#: The stops listed one by one; more are counted on one line (the therapist sees them all).
STOPS_LISTED = 4


def pain_advice(pain: int | None) -> str | None:
    """What to do about the pain rated, when it is the worst there is: said on the comfort screen and the summary."""
    return f"Pain {pain} of 10: please call your therapist today." if pain == 10 else None


class SummaryScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("enter", "home", "Home", show=False),
        letter_binding("h", "home"),
    ]

    def __init__(
        self,
        finished: FinishedSession,
        protocol: Protocol,
        pain: int | None = None,
        note: str | None = None,
        saving_problem: str | None = None,
    ) -> None:
        """`note`: what the patient typed for their therapist; `saving_problem`: why the pain rating
        is not in the record (COMFORT_KEPT, COMFORT_NOT_SAVED), None when it is."""
        super().__init__()
        self.finished = finished
        self.protocol = protocol
        self.pain = pain
        self.note = note
        self.saving_problem = saving_problem

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="summary"):
            yield Static(self._text(), id="summary-text")
        yield KeyBar([("ENTER", "Home")], id="keys")

    def _text(self) -> Text:
        outcome = self.finished.outcome
        heading, style = ENDINGS.get(outcome.status, (str(outcome.status), "bold bright_white"))
        text = Text(heading + "\n\n", style=style)
        results = outcome.step_results
        reached = sum(r.reached for r in results)
        text.append(f"  Time            {duration_words(outcome.duration_s)}\n", style="bright_white")
        text.append(
            f"  Poses reached   {reached} of {len(results)}\n" if results else "  Poses reached   none finished\n",
            style="bright_white",
        )
        if results:
            by_pose = Counter(r.pose for r in results if r.reached)
            totals = Counter(r.pose for r in results)
            last = {r.pose: r for r in results}
            for pose, total in totals.items():
                text.append(f"      {pose_title(pose):<15}{by_pose[pose]} of {total}\n", style="white")
                if held := held_words(last[pose]):
                    text.append(f"          {held}\n", style="white")
        if self.pain is not None:
            text.append(f"  Pain            {self.pain} of 10\n", style="bright_white")
        if (advice := pain_advice(self.pain)) is not None:
            text.append(f"  {advice}\n", style="bold bright_red")
        if self.note:
            text.append("  Your note       ", style="bright_white")
            text.append(f"{as_typed(self.note)}\n", style="white")
        trips = one_per_trip(outcome.events)
        text.append(f"  Stops           {len(trips)}\n", style="bright_white")
        for trip in trips[:STOPS_LISTED]:
            at = int(trip[0].t_s)
            text.append(f"      at {at // 60}:{at % 60:02d}  {what_happened(trip)}\n", style="white")
        if len(trips) > STOPS_LISTED:
            text.append(f"      and {len(trips) - STOPS_LISTED} more\n", style="white")
        warnings = [e for e in outcome.events if e.action is SafetyAction.WARN and e.reason not in UNTOLD_WARNINGS]
        if warnings:
            text.append(f"  Notes           {len(warnings)} for your therapist to see\n", style="bright_white")
        if self.finished.session_id is not None:
            said = self.saving_problem or self.finished.record_note
            text.append(
                f"\n  {said or 'Saved for your therapist.'}", style="bold bright_yellow" if said else "bright_cyan"
            )
        return text

    def action_home(self) -> None:
        self.app.pop_screen()


#: The joints as the patient's screens name them: knuckle, middle joint, tip.
JOINT_WORDS = {"mcp": "knuckle", "pip": "middle", "dip": "tip"}


def held_words(result: StepResult) -> str:
    """The last time a pose was held, each joint's angle of what was asked, e.g. "knuckle 0° of
    0°, middle 95° of 95°, tip 64° of 65°"; nothing for a session recorded before the figures were kept."""
    if result.held_deg is None:
        return ""
    return ", ".join(
        f"{JOINT_WORDS[j]} {round(held)}° of {round(asked)}°"
        for j, held, asked in zip(JOINTS, result.held_deg, result.target_deg, strict=True)
    )
