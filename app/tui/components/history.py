"""Past sessions and the range of motion over them: each joint's best flexion per session as bars."""

from __future__ import annotations

from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import DataTable, Static

from app.tui.components.keys import KeyBar, letter_binding
from app.tui.handles import PatientHandle
from app.tui.patient_data import history_rows
from app.tui.plain import as_typed, plain
from app.tui.text_charts import bar_row
from protocols.records import JOINTS

#: The newest sessions the chart shows, one column each.
CHART_SESSIONS = 40
JOINT_NAMES = {"mcp": "Knuckle (MCP)", "pip": "Middle (PIP)", "dip": "Tip (DIP)"}
STATUS_WORDS = {"completed": "completed", "stopped": "stopped", "tripped": "safety stop", "interrupted": "interrupted"}


def rom_chart(sessions) -> Text:
    """Each joint's best flexion per completed session as bars (a session cut short says little about
    how far the finger bends), and its change over the record as the therapist's review gives it:
    the middle value of the first completed sessions and of the last (db.progress.period_change)."""
    from db.progress import period_change

    completed = [s for s in sessions if s.status == "completed"]
    text = Text(
        "How far each joint bent (best of each completed session, oldest on the left)\n", style="bold bright_cyan"
    )
    counted = 0
    for joint in JOINTS:
        values = [s.flexion_max_deg[joint] for s in completed][-CHART_SESSIONS:]
        change = period_change(sessions, lambda s, joint=joint: s.flexion_max_deg[joint])
        text.append(f" {JOINT_NAMES[joint]:<15}", style="bold bright_white")
        text.append(bar_row(values, 110.0), style="bright_green")
        if change.start is not None:
            text.append(f"  {change.start:.0f}° → {change.end:.0f}°", style="bold bright_white")
            counted = max(counted, change.sessions)
        text.append("\n")
    if counted:
        text.append(change_words(counted), style="white")
    return text


def change_words(sessions: int) -> str:
    """What the two numbers after each joint's bars are, in plain words."""
    if sessions == 1:
        return "The numbers: your first completed session → your latest.\n"
    return f"The numbers: your usual best in your first {sessions} completed sessions → in your last {sessions}.\n"


class HistoryScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        letter_binding("b", "back"),
        Binding("escape", "back", "Back", show=False),
    ]

    def __init__(self, handle: PatientHandle) -> None:
        super().__init__()
        self.handle = handle

    def compose(self) -> ComposeResult:
        with Vertical(id="history"):
            yield Static(Text("Your sessions", style="bold bright_white"), classes="title")
            yield Static(id="chart")
            yield DataTable(id="sessions", zebra_stripes=True, cursor_type="row")
        yield KeyBar([("↑ ↓", "Scroll"), ("B", "Back")], id="keys")

    def on_mount(self) -> None:
        rows, sessions = history_rows(self.handle.engine, self.handle.patient_id, self.handle.now())
        self.query_one("#chart", Static).update(rom_chart(sessions))
        table = self.query_one("#sessions", DataTable)
        table.add_columns("When", "How it ended", "Minutes", "Knuckle", "Middle", "Tip", "Pain")
        for row in rows:
            degrees = [("—" if row.flexion_max_deg[j] is None else f"{row.flexion_max_deg[j]:.0f}°") for j in JOINTS]
            table.add_row(
                row.local_start,
                plain(as_typed(STATUS_WORDS.get(row.status, row.status))),
                "—" if row.minutes is None else ("<1" if row.minutes < 1 else f"{row.minutes:.0f}"),
                *degrees,
                "—" if row.pain is None else f"{row.pain}/10",
            )
        table.focus()

    def action_back(self) -> None:
        self.app.pop_screen()
