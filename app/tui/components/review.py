"""Review one patient: sessions, range of motion per joint over time, tracking error, safety
events, comfort; and the export for clinical review, written on a thread worker with its
progress on a bar (Escape, bound on the clinic screen, cancels it; nothing half-written is
left). Times are the patient's local ones: the zone of their newest assignment."""

from __future__ import annotations

import math
from datetime import UTC
from pathlib import Path

from rich.text import Text
from textual import work
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, DataTable, Input, ProgressBar, Select, Static
from textual.worker import get_current_worker

from app.tui.components.confirm import Confirm
from app.tui.handles import ClinicHandle
from app.tui.messages import ExportFinished, ExportProgress
from app.tui.plain import as_typed, plain
from app.tui.text_charts import bar_row
from protocols.records import JOINTS, StepResult, why_not_reached

FORMATS = [
    ("PDF report", "report"),
    ("CSV tables (zip)", "csv"),
    ("JSON", "json"),
    ("FHIR R4 bundle", "fhir"),
    ("schedule (iCalendar)", "ics"),
]
SUFFIX = {"report": ".pdf", "csv": ".zip", "json": ".json", "fhir": ".fhir.json", "ics": ".ics"}
CHART_SESSIONS = 60
NO_SESSION_CHOSEN = "Select a session to see its safety events and comfort."
NO_SESSIONS = "No sessions recorded yet."


class ExportCancelled(Exception):
    """The therapist cancelled the export; the partial file is removed by the writer."""


class ReviewPane(Vertical):
    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle
        self.patient: str | None = None
        self.sessions: list = []
        self.chosen: str | None = None  # the session whose events are shown (its row key)
        self.exporting = False

    def compose(self) -> ComposeResult:
        yield Static("Choose a patient on the Patients tab (F1).", id="r-patient", classes="title")
        yield Static(id="r-charts", classes="plot")
        with Horizontal(id="r-tables"):
            yield DataTable(id="r-sessions", cursor_type="row", zebra_stripes=True)
            yield Static(id="r-events", classes="help")
        with Horizontal(classes="row"):
            yield Select(FORMATS, id="r-format", value="report", allow_blank=False)
            yield Input(id="r-path", placeholder="file to write")
            yield Button("Export", id="r-export", variant="primary")
        with Horizontal(classes="row"):
            yield ProgressBar(total=100, show_eta=False, id="r-progress")
            yield Static(id="r-status", classes="status")

    def show_patient(self, identifier: str) -> None:
        self.patient, self.chosen = identifier, None
        self._show_sessions(identifier)
        suffix = SUFFIX[self.query_one("#r-format", Select).value]
        self.query_one("#r-path", Input).value = str(self.handle.export_dir / f"{identifier}{suffix}")
        self.query_one("#r-events", Static).update(NO_SESSION_CHOSEN if self.sessions else NO_SESSIONS)
        if not self.exporting:
            self.query_one("#r-status", Static).update("")
            self.query_one("#r-progress", ProgressBar).update(total=100, progress=0)

    def refresh_sessions(self) -> None:
        """The patient's sessions read again (recorded meanwhile), keeping the session highlighted,
        the scroll, the file typed and an export under way."""
        if self.patient is None:
            return
        table = self.query_one("#r-sessions", DataTable)
        chosen, scrolled = self.chosen, table.scroll_y
        self._show_sessions(self.patient)
        if chosen is not None and chosen in {key.value for key in table.rows}:
            table.move_cursor(row=table.get_row_index(chosen), scroll=False)
        self.call_after_refresh(table.scroll_to, y=scrolled, animate=False)

    def _show_sessions(self, identifier: str) -> None:
        from datetime import datetime, timedelta

        from db import get_patient
        from db.progress import patient_progress
        from db.schedule import LOOKBACK_WEEKS, patient_zone

        patient = get_patient(self.handle.engine, identifier)
        zone = patient_zone(self.handle.engine, identifier)
        progress = patient_progress(
            self.handle.engine,
            identifier,
            datetime(1970, 1, 1, tzinfo=UTC),
            self.handle.now() + timedelta(days=1),
            now=self.handle.now(),
        )
        self.sessions = progress.sessions
        adherence = progress.adherence
        sessions = f"{len(progress.sessions)} session{'' if len(progress.sessions) == 1 else 's'}"
        self.query_one("#r-patient", Static).update(
            plain(
                f"{as_typed(patient.name)} ({as_typed(identifier)}): {sessions}"
                + ("" if adherence is None else f", adherence {adherence:.0%} over the last {LOOKBACK_WEEKS} weeks")
            )
        )
        self.query_one("#r-charts", Static).update(self._charts(progress.sessions))
        table = self.query_one("#r-sessions", DataTable)
        table.clear(columns=True)
        table.add_columns(
            f"Started ({zone.key})", "Status", "Min", "MCP°", "PIP°", "DIP°", "Total passive°", "Error°", "Pain"
        )
        for s in reversed(progress.sessions):
            table.add_row(
                s.started_at.astimezone(zone).strftime("%Y-%m-%d %H:%M"),
                plain(as_typed(s.status or "—")),
                "—" if s.recorded_s is None else f"{s.recorded_s / 60:.1f}",
                *[_deg(s.flexion_max_deg[j]) for j in JOINTS],
                _deg(s.total_passive_motion_deg),
                "—" if s.tracking_error_deg is None else f"{s.tracking_error_deg:.1f}",
                "—" if s.pain is None else str(s.pain),
                key=str(s.session_id),
            )

    @staticmethod
    def _charts(sessions) -> Text:
        """Bars for the latest completed sessions; beside each, its start → end over all the period's
        sessions as db.progress.period_change defines it, the numbers the PDF report gives."""
        from db.progress import PERIOD_END_SESSIONS, pain_change, period_change

        completed = [s for s in sessions if s.status == "completed"]
        shown = completed[-CHART_SESSIONS:]
        errors = [s.tracking_error_deg for s in shown]
        error_top = 5 * math.ceil(max([10.0, *(e for e in errors if e is not None)]) / 5)
        text = Text(
            f"Completed sessions, oldest on the left ({len(shown)} of {len(completed)}). Bars: best flexion "
            f"0–110°, tracking error 0–{error_top}°, pain 0–10\n"
            f"start → end: the median of the first and of the last {PERIOD_END_SESSIONS} completed sessions "
            "(pain: of every report), as in the PDF report\n",
            style="bold",
        )
        for joint in JOINTS:
            values = [s.flexion_max_deg[joint] for s in shown]
            change = period_change(sessions, lambda s, j=joint: s.flexion_max_deg[j])
            text.append(f" {joint.upper():<6}{bar_row(values, 110.0)}  {_span(change, '°')}\n")
        text.append(
            f" {'error':<6}{bar_row(errors, error_top)}  "
            f"{_span(period_change(sessions, lambda s: s.tracking_error_deg), '°', 1)}\n"
        )
        pains = [None if s.pain is None else float(s.pain) for s in shown]
        text.append(f" {'pain':<6}{bar_row(pains, 10.0)}  {_span(pain_change(sessions))}")
        return text

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        if event.data_table.id != "r-sessions" or event.row_key.value is None:
            return
        from sqlalchemy import select

        from db.audit import record_session
        from db.export.collect import event_row
        from db.models import ComfortReport, SafetyEventRow
        from db.progress import session_steps

        self.chosen = event.row_key.value
        session_id = int(event.row_key.value)
        with record_session(self.handle.engine) as orm:
            events = [
                event_row(e)
                for e in orm.scalars(
                    select(SafetyEventRow).where(SafetyEventRow.session_id == session_id).order_by(SafetyEventRow.t_s)
                )
            ]
            comfort = orm.scalar(select(ComfortReport).where(ComfortReport.session_id == session_id))
        started = event.data_table.get_row(event.row_key)[0]
        lines = [f"Session {session_id}, {started}", *steps_text(*session_steps(self.handle.engine, session_id))]
        lines.append("Safety events:")
        lines += events_text(events) or ["  none"]
        lines.append(
            "Comfort: "
            + (
                "not reported"
                if comfort is None
                else f"pain {comfort.pain}/10" + (f", “{as_typed(comfort.note)}”" if comfort.note else "")
            )
        )
        self.query_one("#r-events", Static).update(plain("\n".join(lines)))

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "r-format" and self.patient:
            path = Path(self.query_one("#r-path", Input).value or self.patient)
            stem = path.name.split(".")[0]
            self.query_one("#r-path", Input).value = str(path.with_name(stem + SUFFIX[event.value]))

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id != "r-export":
            return
        status = self.query_one("#r-status", Static)
        if self.patient is None:
            status.update("Choose a patient first.")
            return
        path = Path(self.query_one("#r-path", Input).value.strip())
        if not path.parent.is_dir():
            status.update(plain(f"Folder {as_typed(path.parent)} does not exist."))
            return
        if path.exists():
            self.app.push_screen(
                Confirm(f"{as_typed(path)} exists already. Replace it?", yes="Replace it", no="Cancel"),
                lambda replace: self._replace(path, replace),
            )
            return
        self._start_export(path)

    def _replace(self, path: Path, replace: bool | None) -> None:
        if replace:
            self._start_export(path)
        else:
            self.query_one("#r-status", Static).update("Not exported; the file is as it was.")

    def _start_export(self, path: Path) -> None:
        self.query_one("#r-progress", ProgressBar).update(total=100, progress=0)
        self.query_one("#r-status", Static).update("Exporting… (Escape cancels)")
        self._exporting(True)
        self.export(self.patient, self.query_one("#r-format", Select).value, path)

    def _exporting(self, running: bool) -> None:
        self.exporting = running
        self.screen.refresh_bindings()

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        return self.exporting if action == "cancel_export" else True

    @work(thread=True, exclusive=True, group="export", exit_on_error=False)
    def export(self, identifier: str, fmt: str, path: Path) -> None:
        from db.errors import RecordError
        from db.export import export_patient

        worker = get_current_worker()

        def progress(done: int, total: int) -> None:
            if worker.is_cancelled:
                raise ExportCancelled()
            self.post_message(ExportProgress(done, total))

        try:
            written = export_patient(
                self.handle.engine, identifier, fmt, path, now=self.handle.now(), progress=progress
            )
        except ExportCancelled:
            self.post_message(ExportFinished(None, "Export cancelled; nothing was written."))
        except (RecordError, OSError) as error:
            self.post_message(ExportFinished(None, f"Export failed: {as_typed(error)}"))
        else:
            self.post_message(ExportFinished(written))

    def action_cancel_export(self) -> None:
        self.workers.cancel_group(self, "export")

    def on_export_progress(self, message: ExportProgress) -> None:
        self.query_one("#r-progress", ProgressBar).update(total=message.total, progress=message.done)

    def on_export_finished(self, message: ExportFinished) -> None:
        self._exporting(False)
        status = self.query_one("#r-status", Static)
        if message.path is None:
            status.update(plain(message.problem))
        else:
            bar = self.query_one("#r-progress", ProgressBar)
            bar.update(progress=bar.total)
            status.update(plain(f"Written: {as_typed(message.path)}"))


#: Poses not reached listed one by one in a session's detail; the rest are counted.
MISSED_LISTED = 6


def steps_text(results: list[StepResult], tolerance_deg: float | None) -> list[str]:
    """Per pose: how often reached, and the last time each joint's held angle against its target
    (mcp/pip/dip); every repetition not reached, with why in words."""
    if not results:
        return ["Poses: none finished"]
    lines = ["Poses (mcp/pip/dip °, held is the median over the hold):"]
    last = {r.pose: r for r in results}
    for pose, result in last.items():
        of_pose = [r for r in results if r.pose == pose]
        held = "—" if result.held_deg is None else "/".join(str(round(v)) for v in result.held_deg)
        target = "/".join(str(round(v)) for v in result.target_deg)
        lines.append(
            f"  {as_typed(pose)}: reached {sum(r.reached for r in of_pose)} of {len(of_pose)}; last held {held} "
            f"against {target}"
        )
    missed = [r for r in results if not r.reached]
    for r in missed[:MISSED_LISTED]:
        why = why_not_reached(r, tolerance_deg) if tolerance_deg is not None else ""
        lines.append(f"  repetition {r.repetition + 1} {as_typed(r.pose)} not reached" + (f": {why}" if why else ""))
    if len(missed) > MISSED_LISTED:
        lines.append(f"  and {len(missed) - MISSED_LISTED} more not reached")
    return lines


def events_text(events: list[dict]) -> list[str]:
    """A session's safety events, a line each (its late ticks in one: db.event_lines), in words."""
    from db.event_lines import action_words, event_lines

    return [
        f"  {line.t_s:.1f} s, {as_typed(action_words(line.action))}: {as_typed(line.text)}"
        for line in event_lines(events)
    ]


def _deg(value) -> str:
    return "—" if value is None else f"{value:.0f}"


def _span(change, unit: str = "", digits: int = 0) -> str:
    """A figure's start → end over the period, written as the PDF report writes it."""
    if change.start is None:
        return ""
    return f"{change.start:.{digits}f}{unit} → {change.end:.{digits}f}{unit}"
