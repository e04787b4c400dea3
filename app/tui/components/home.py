"""The patient's home: today's sessions, the last result, this week's adherence; S starts."""

from __future__ import annotations

from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import BindingType
from textual.containers import Vertical
from textual.screen import Screen
from textual.widgets import Static

from app.tui.components.history import HistoryScreen
from app.tui.components.keys import KeyBar, letter_binding
from app.tui.components.session_screen import SessionScreen, UiSink
from app.tui.handles import PatientHandle
from app.tui.live_session import LiveSession
from app.tui.messages import HomeShown
from app.tui.patient_data import HomeData, SyncState, home_data
from app.tui.plain import as_typed, plain
from app.tui.words import duration_words, for_the_therapist
from db.errors import RecordError

STATE_STYLE = {
    "done": ("done  ✓", "bold bright_green"),
    "due": ("to do", "bold bright_yellow"),
    "overdue": ("missed", "bold bright_red"),
}
STATUS_WORDS = {
    "completed": "completed",
    "stopped": "stopped early",
    "tripped": "ended by a safety stop",
    "interrupted": "interrupted",
}
#: What the patient sees when the session they are due has no prescription in force now.
NOT_PRESCRIBED_MESSAGE = "This exercise is not prescribed for you now: ask your therapist"
#: The sync line: calm, one line, nothing to do but in the last case.
NOT_SYNCED_YET = "Not synced with your clinic yet."
SYNC_FAILED = "Could not reach the clinic, will try again later."
#: The clinic was reached and refused a session or the prescriptions: trying again will not help.
SYNC_REFUSED = "The clinic did not take everything from this device: ask your therapist."
REVOKED_MESSAGE = "This device is no longer linked to your clinic: ask your therapist."


def greeting(hour: int) -> str:
    return "Good morning" if hour < 12 else "Good afternoon" if hour < 18 else "Good evening"


class HomeScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        letter_binding("s", "start"),
        letter_binding("h", "history"),
        letter_binding("q", "app.quit"),
    ]

    def __init__(self, handle: PatientHandle) -> None:
        super().__init__()
        self.handle = handle

    def compose(self) -> ComposeResult:
        with Vertical(id="home"):
            yield Static(id="greeting", classes="title")
            yield Static(id="today", classes="panel")
            yield Static(id="last", classes="panel")
            yield Static(id="week", classes="panel")
            yield Static(id="problem", classes="problem")
            yield Static(id="sync", classes="sync")
        yield KeyBar([("S", "Start the next session"), ("H", "History"), ("Q", "Quit")], id="keys")

    def on_mount(self) -> None:
        self.reload()

    def on_screen_resume(self) -> None:
        self.reload()
        self.post_message(HomeShown())  # back from a session: the app syncs what it added

    def reload(self) -> None:
        self.data = home_data(self.handle.engine, self.handle.patient_id, self.handle.now())
        self.query_one("#greeting", Static).update(self._greeting())
        self.query_one("#today", Static).update(self._today(self.data))
        self.query_one("#last", Static).update(self._last(self.data))
        self.query_one("#week", Static).update(self._week(self.data))
        problem = self.data.next.problem or ""
        self.query_one("#problem", Static).update(plain(problem))
        self.query_one("#problem").set_class(False, "refused")
        self.query_one("#problem").display = bool(problem)
        self.query_one("#sync", Static).update(sync_words(self.data.sync))
        self.query_one("#sync").display = self.data.sync is not None

    def _greeting(self) -> Text:
        hour = self.data.local_hour
        words = self.data.patient_name.split()  # never none in a name the record checked; one synced may be blank
        said = f"{greeting(hour)}, {as_typed(words[0])}" if words else greeting(hour)
        return Text(said, style="bold bright_white")

    @staticmethod
    def _today(data: HomeData) -> Text:
        text = Text("Today's exercise\n", style="bold bright_cyan")
        if not data.today:
            text.append("Nothing scheduled today.", style="bright_white")
        marked = False
        for item in data.today:
            word, style = STATE_STYLE[item.state]
            text.append(f"  {item.local_time}   ", style="bold bright_white")
            text.append(f"{word:<8}", style=style)
            text.append(f"  {as_typed(item.protocol)}", style="white")
            if item.state != "done" and not marked:
                text.append("   ◀ next: press S", style="bold bright_yellow")
                marked = True
            text.append("\n")
        text.rstrip()
        return text

    @staticmethod
    def _last(data: HomeData) -> Text:
        text = Text("Last session\n", style="bold bright_cyan")
        last = data.last
        if last is None:
            return text.append("  None yet.", style="bright_white")
        text.append(
            f"  {last.local_start}: {STATUS_WORDS.get(last.status, last.status)}, {duration_words(last.minutes * 60)}",
            style="bright_white",
        )
        if last.poses_total:
            text.append(f", {last.poses_reached} of {last.poses_total} poses reached", style="bright_white")
        if last.pain is not None:
            text.append(f", pain {last.pain} of 10", style="bright_white")
        return text

    @staticmethod
    def _week(data: HomeData) -> Text:
        text = Text("This week\n", style="bold bright_cyan")
        scheduled = data.week_done + data.week_missed + data.week_to_come
        if not scheduled:
            return text.append("  No sessions scheduled this week.", style="bright_white")
        width = 30
        done = round(width * data.week_done / scheduled)
        missed = round(width * data.week_missed / scheduled)
        text.append("  " + "█" * done, style="bright_green")
        text.append("█" * missed, style="bright_red")
        text.append("░" * (width - done - missed), style="grey50")
        text.append(f"  {data.week_done} done", style="bold bright_green")
        text.append(f", {data.week_missed} missed", style="bold bright_red")
        text.append(f", {data.week_to_come} still to do", style="bold bright_white")
        return text

    def show_sync(self) -> None:
        """A sync has ended: what it brought (a new prescription, say) and its line."""
        if self.is_current:
            self.reload()

    def action_start(self) -> None:
        """Build the session, its prescription verified (db/prescriptions.py), before anything moves;
        a refusal is one plain line on this screen, and the rig is never started."""
        from app.session_lock import SessionRunning
        from db.prescriptions import PATIENT_MESSAGE, NotPrescribedError, PrescriptionRefused
        from exo_driver.runtime.executor import SessionRefused  # scipy: not at the app's start

        upcoming = self.data.next
        if upcoming.protocol is None:
            self.app.bell()
            return
        handle, sink = self.handle, UiSink()
        try:
            live = LiveSession(
                upcoming.protocol,
                handle.rig_factory,
                handle.clock_factory,
                [sink],
                handle.engine,
                handle.patient_id,
                upcoming.scheduled_at,
                handle.rig_name,
            )
        except SessionRunning as running:  # another program's session (or this one's): nothing started
            self._show_problem(running.plain_words())
            return
        except SessionRefused as refused:
            self._show_problem(
                for_the_therapist(
                    "This exercise cannot start: it would bend your finger past the limits your therapist set. "
                    "Please call your therapist.",
                    str(refused),
                )
            )
            return
        except PrescriptionRefused:  # its reason is in the audit log, for the therapist
            self._show_problem(PATIENT_MESSAGE, refused=True)
            return
        except NotPrescribedError:
            self._show_problem(NOT_PRESCRIBED_MESSAGE, refused=True)
            return
        except RecordError as error:
            self._show_problem(
                for_the_therapist(
                    "The session cannot start: this computer cannot save it. Please call your therapist.", str(error)
                )
            )
            return
        self.app.push_screen(SessionScreen(live, sink, handle))

    def _show_problem(self, problem: str, refused: bool = False) -> None:
        """`refused`: a prescription the session may not run, said large, on its own."""
        widget = self.query_one("#problem", Static)
        widget.update(plain(problem))
        widget.set_class(refused, "refused")
        widget.display = True

    def action_history(self) -> None:
        self.app.push_screen(HistoryScreen(self.handle))


def sync_words(state: SyncState | None) -> Text:
    """The home screen's line about the clinic: when it last got the sessions, or why not."""
    if state is None:
        return Text()
    if state.revoked:
        return Text(REVOKED_MESSAGE, style="bold bright_yellow")
    synced = f"Last synced with your clinic {state.last_sync_local}." if state.last_sync_local else NOT_SYNCED_YET
    if state.refused:
        return Text(f"{synced} {SYNC_REFUSED}", style="bold bright_yellow")
    if state.failed:
        return Text(f"{synced} {SYNC_FAILED}" if state.last_sync_local else SYNC_FAILED, style="white")
    return Text(synced, style="white")
