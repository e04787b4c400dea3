"""The session screen: the pose and its drawing, the hold countdown, the repetition, progress,
each joint's angle against its target, and STOP, on screen and one key away, all the time.

The executor runs on a thread worker; this screen only reads it (polling `executor.latest`
at `REFRESH_HZ`) and sets its thread-safe controls. Safety events arrive as messages posted
from the control thread by `UiSink`, which never blocks the loop.
"""

from __future__ import annotations

import math
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import ProgressBar, Static

from app.loop_tuning import freeze_garbage, loop_priority
from app.tui.components.comfort import ComfortScreen
from app.tui.components.keys import KeyBar, letter_binding
from app.tui.components.summary import SummaryScreen, held_words
from app.tui.guidance import UNTOLD_WARNINGS, guidance_for, lead, one_per_trip, what_happened
from app.tui.hand_art import POSE_HINTS, pose_art, pose_title
from app.tui.handles import PatientHandle
from app.tui.live_session import CLOSED_BY_THE_PERSON, UNATTENDED_FINISH_S, LiveSession, SessionView
from app.tui.messages import SafetyEventPosted, SessionFailed, SessionFinished
from app.tui.plain import as_typed, plain
from app.tui.words import for_the_therapist
from protocols.records import JOINTS, SafetyAction, SafetyEvent

REFRESH_HZ = 25
BAR_WIDTH = 32  # at most: less on a narrow terminal
JOINT_LABELS = {"mcp": "Knuckle (MCP)", "pip": "Middle (PIP)", "dip": "Tip (DIP)"}
#: The angle the joint bars span (the widest range limit a protocol may set is 110°).
BAR_TOP_DEG = 110.0
#: How long the note about a session the record could not take stays on screen: through the comfort question.
RECORD_NOTE_S = 60.0


class UiSink:
    """The UI's session sink: forwards safety events to the screen as messages (thread-safe, non-blocking)."""

    def __init__(self) -> None:
        self.target = None

    def sample(self, sample) -> None:  # the screen polls executor.latest instead
        pass

    def event(self, event: SafetyEvent) -> None:
        if self.target is not None:
            self.target.post_message(SafetyEventPosted(event))


def clock_text(seconds: float) -> str:
    seconds = max(0, int(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


def joint_bars(view: SessionView, width: int = BAR_WIDTH) -> Text:
    """Each joint's angle as a bar `width` cells long, its target marked."""
    text = Text()
    for j, joint in enumerate(JOINTS):
        measured, target = view.measured_deg[j], view.target_deg[j]
        cells = ["░"] * width
        if math.isfinite(measured):
            for i in range(min(width, round(max(0.0, measured) / BAR_TOP_DEG * width))):
                cells[i] = "█"
        marker = min(width - 1, max(0, round(target / BAR_TOP_DEG * width)))
        text.append(f" {JOINT_LABELS[joint]:<16}", style="bold bright_white")
        for i, cell in enumerate(cells):
            if i == marker:
                text.append("┃", style="bold bright_yellow")
            else:
                text.append(cell, style="bright_cyan" if cell == "█" else "grey42")
        shown = f"{round(measured) + 0:5d}°" if math.isfinite(measured) else "    —"
        text.append(f" {shown}", style="bold bright_white")
        text.append(f"  target {round(target) + 0:3d}°\n", style="bright_yellow")
    return text


class SessionScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("space", "stop", "STOP", priority=True, show=False),
        Binding("escape", "stop", "STOP", priority=True, show=False),
        letter_binding("p", "pause"),
        letter_binding("c", "continue"),
        letter_binding("e", "end"),
        Binding("enter", "home", "Home", show=False),
    ]

    def __init__(self, live: LiveSession, sink: UiSink, handle: PatientHandle) -> None:
        super().__init__()
        self.handle = handle
        self.live = live
        self.executor = live.executor
        sink.target = self
        self.events: list[SafetyEvent] = []
        self._shown: dict[str, object] = {}
        self.stop_pressed = False
        self.ending = False
        self.closing = False  # Ctrl+Q: the session is ending, and the app quits once it is recorded
        self.finished = False

    def compose(self) -> ComposeResult:
        with Vertical(id="session"):
            with Horizontal(id="pose-row"):
                yield Static(id="art")
                with Vertical(id="pose-info"):
                    yield Static(id="pose", classes="title")
                    yield Static(id="repetition")
                    yield Static(id="countdown")
                    yield Static(id="hint")
            yield Static(id="joints")
            with Horizontal(id="progress-row"):
                yield ProgressBar(total=100, show_eta=False, id="progress")
                yield Static(id="elapsed")
            yield Static(id="note")
        with Vertical(id="bottom"):  # docked: on screen however small the terminal (the session may be cut above)
            yield Static(id="trip", classes="trip")
            yield Static(Text("STOP:  press SPACE  or  ESC", style="bold bright_white on red"), id="stop-bar")
            yield KeyBar([], id="session-keys")

    def on_mount(self) -> None:
        self.handle.keep_session(self.live)  # the app stops it if the terminal goes away
        self.query_one("#trip").display = False
        self.refresh_view()
        self.set_interval(1 / REFRESH_HZ, self.refresh_view)
        freeze_garbage()  # the session's plan is built: keep full collections short while it runs
        # Start the loop once this screen is painted: its first layout is the UI's heaviest moment.
        self.call_after_refresh(
            self.run_worker, self._run_session, name="session", thread=True, exclusive=True, exit_on_error=False
        )

    def _show(self, selector: str, content) -> None:
        """Update a widget only when what it shows changed: every redraw costs the loop's thread GIL time."""
        if self._shown.get(selector) != content:
            self._shown[selector] = content
            self.query_one(selector, Static).update(content)

    def on_unmount(self) -> None:
        if not self.finished:  # leaving (the app quits or fails, or its terminal went away)
            self.live.stop_for_closing()

    def _run_session(self) -> None:
        try:
            with loop_priority(self.executor.clock):  # refused: `exo-session rig check` says so and why
                finished = self.live.run()
        except Exception as error:  # shown on screen as one line; the rig is stopped below
            self.post_message(SessionFailed(f"{type(error).__name__}: {error}"))
        else:
            self.post_message(SessionFinished(finished))
        finally:
            self.live.rig.stop()

    # -- what the person does ---------------------------------------------------------------

    def action_stop(self) -> None:
        if self.closing:  # already stopped, and ending: a person's STOP now would undo the ending
            return
        self.executor.stop()
        self.stop_pressed = True
        self.refresh_view()

    def action_pause(self) -> None:
        if self._waiting() or self.ending:
            return
        if self.executor.controls.pause:
            self.executor.resume()
        else:
            self.executor.pause()
        self.refresh_view()

    def action_continue(self) -> None:
        trip = self._trip()
        latched = self.executor.supervisor.action not in (None, SafetyAction.WARN)
        if not latched or (trip is not None and not guidance_for(lead(trip)).can_continue):
            return  # an acknowledgement sent before the trip latched would clear it unseen
        self.executor.acknowledge()
        self.stop_pressed = False
        self.refresh_view()

    def action_end(self) -> None:
        if not (self._waiting() or self.executor.controls.pause):
            return
        self.ending = True
        self.executor.end()
        self.refresh_view()

    def close_app(self) -> None:
        """Ctrl+Q: the motors off at the next tick and the session ended and recorded as closed by
        the person; the app quits when it is (or, should the loop hang, after UNATTENDED_FINISH_S)."""
        if self.closing:
            return
        self.closing = True
        self.live.stop_for_closing(CLOSED_BY_THE_PERSON)
        self.set_timer(UNATTENDED_FINISH_S, self.app.exit)
        self.refresh_view()

    # -- messages ---------------------------------------------------------------------------

    def on_safety_event_posted(self, message: SafetyEventPosted) -> None:
        self.events.append(message.event)
        self.refresh_view()

    def on_session_finished(self, message: SessionFinished) -> None:
        self.finished = True
        if self.closing:
            self.app.exit()
            return
        finished = message.finished
        if finished.record_note is not None:  # the record was busy or failed: said over the comfort question
            self.app.notify(
                plain(finished.record_note).plain,
                title="Your session",
                severity="warning",
                timeout=RECORD_NOTE_S,
                markup=False,
            )
        if finished.session_id is not None:
            self.app.switch_screen(ComfortScreen(finished, self.live.protocol, self.handle))
        else:
            self.app.switch_screen(SummaryScreen(finished, self.live.protocol))

    def on_session_failed(self, message: SessionFailed) -> None:
        self.finished = True
        if self.closing:
            self.app.exit()
            return
        said = "The session stopped because of a problem in the program. The device is off. Please call your therapist."
        self.query_one("#note", Static).update(
            Text(for_the_therapist(said, as_typed(message.problem)), style="bold bright_red")
        )
        self._panel(None, [("ENTER", "Home")])

    def action_home(self) -> None:
        if self.finished:  # only after a failure: a running session leaves through STOP and E
            self.app.pop_screen()

    # -- drawing ----------------------------------------------------------------------------

    def _waiting(self) -> bool:
        """A trip or STOP is latched and waiting for the person."""
        return self.stop_pressed or self.executor.supervisor.action not in (None, SafetyAction.WARN)

    def _trip(self) -> list[SafetyEvent] | None:
        """The last trip's events (one tick's: two joints can trip at once)."""
        trips = one_per_trip(self.events)
        return trips[-1] if trips else None

    def refresh_view(self) -> None:
        if self.finished:
            return
        view = self.live.view()
        self._show("#art", Text(pose_art(view.pose), style="bold bright_white"))
        waiting = self._waiting()
        pose_line = f"Stopped: {pose_title(view.pose)}" if waiting else self._pose_line(view)
        self._show("#pose", Text(pose_line, style="bold bright_white"))
        self._show("#repetition", Text(f"Repetition {view.repetition} of {view.repetitions}", style="bold bright_cyan"))
        self._show(
            "#countdown", Text("The motors are off.", style="bold bright_yellow") if waiting else self._countdown(view)
        )
        self._show("#hint", Text(POSE_HINTS.get(view.pose or "", "Relax your hand."), style="bright_white"))
        # a bar line is BAR_WIDTH + 38 cells: on a narrow terminal the bars shrink rather than wrap
        self._show("#joints", joint_bars(view, max(8, min(BAR_WIDTH, self.size.width - 42))))
        progress = round(100 * view.progress, 1)
        if self._shown.get("#progress") != progress:
            self._shown["#progress"] = progress
            self.query_one("#progress", ProgressBar).update(progress=progress)
        self._show(
            "#elapsed",
            Text(f"{clock_text(view.progress * view.planned_s)} of {clock_text(view.planned_s)}", style="bright_white"),
        )
        notes = [e for e in self.events if e.action is SafetyAction.WARN and e.reason not in UNTOLD_WARNINGS]
        if notes:
            self._show("#note", Text(f"Note: {what_happened(notes[-1:])}", style="bright_yellow"))
        else:  # the pose just held, each joint against what was asked
            last = self.executor.last_step
            said = held_words(last) if last is not None else ""
            self._show(
                "#note", Text(f"Last: {pose_title(last.pose)}, {said}" if said and last else "", style="bright_white")
            )
        self._show_trip(view)

    @staticmethod
    def _pose_line(view: SessionView) -> str:
        if view.kind == "starting":
            return "Getting ready"
        if view.kind == "rest":
            return "Rest"
        verb = "Hold" if view.kind == "hold" else "Moving to"
        return f"{verb}: {pose_title(view.pose)}"

    @staticmethod
    def _countdown(view: SessionView) -> Text:
        if view.hold_left_s is None:
            return Text("Relax and let the device move your finger.", style="bright_white")
        return Text(
            f"{'Hold' if view.kind == 'hold' else 'Rest'} {math.ceil(view.hold_left_s):d} s",
            style="bold black on bright_green",
        )

    def _show_trip(self, view: SessionView) -> None:
        if self.live.saving:  # a busy record can keep the recorder waiting (up to 20 s) before the next screen
            self._panel(Text("Saving your session for your therapist…", style="bold bright_white"), [])
            return
        if self.closing:
            self._panel(
                Text("Stopping the device and saving your session, then the app closes…", style="bold bright_white"), []
            )
            return
        if self.ending:
            self._panel(
                Text("Ending the session: the device is letting go of your finger…", style="bold bright_white"), []
            )
            return
        if not self._waiting():
            if self.executor.controls.pause:
                self._panel(
                    Text("Paused. The motors are off.", style="bold bright_white"),
                    [("P", "Resume"), ("E", "End the session")],
                )
            else:
                self._panel(None, [("P", "Pause")])
            return
        trip = self._trip()
        event = None if trip is None else lead(trip)
        if event is None or (self.stop_pressed and event.reason != "user_stop" and view.latched is None):
            title, message, next_step, can_continue = (
                "You pressed STOP",
                "The motors are off.",
                "Continue when you are ready, or end the session.",
                True,
            )
        else:
            guidance = guidance_for(event)
            message = "The motors are off." if event.reason == "user_stop" else what_happened(trip)
            title, next_step, can_continue = guidance.title, guidance.next_step, guidance.can_continue
        text = Text(f"{title}\n", style="bold bright_yellow")
        text.append(f"{message}\n", style="bright_white")
        text.append(next_step, style="bold bright_white")
        self._panel(text, [("C", "Continue"), ("E", "End the session")] if can_continue else [("E", "End the session")])

    def _panel(self, text: Text | None, keys: list[tuple[str, str]]) -> None:
        """The explanation panel (hidden when `text` is None) and the keys under it, redrawn on change only."""
        if self._shown.get("#trip") != text:
            self._shown["#trip"] = text
            trip = self.query_one("#trip", Static)
            trip.display = text is not None
            if text is not None:
                trip.update(text)
        if self._shown.get("#session-keys") != keys:
            self._shown["#session-keys"] = keys
            self.query_one("#session-keys", KeyBar).show(keys)
