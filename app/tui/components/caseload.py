"""The caseload: the therapist's first screen after the login, every patient in one table with
what to look at first (db/caseload.py), the flagged ones on top.

Read on a thread worker (a clinic's few hundred patients take a moment on a busy record), again
on R, whenever the screen comes back, and when the app sees the record change under it (a
session recorded or synced: `record_changed`), keeping the highlighted patient, the scroll, the
filter and the order, since colleagues and patients work on the same record. Enter opens
the highlighted patient in the workspace (the Patients tab, as choosing them there does; F1–F5
open it at that tab); M marks them reviewed, which starts "since the last review" again.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import date, datetime
from typing import TYPE_CHECKING, ClassVar
from zoneinfo import ZoneInfo

from rich.text import Text
from textual import work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.screen import Screen
from textual.widgets import Checkbox, DataTable, Header, Input, Label, Static

from app.tui.components.footer import SteadyFooter
from app.tui.handles import ClinicHandle
from app.tui.messages import PatientOpened
from app.tui.plain import as_typed, plain
from app.tui.safety_words import stop_in_words

if TYPE_CHECKING:  # the record's modules load with the record, not with the apps
    from db.caseload import CaseloadRow

ENDED = {"completed": "done", "stopped": "stopped", "tripped": "tripped", "interrupted": "interrupted"}
TREND = {"rising": "↑ rising", "falling": "↓ falling", "better": "↑ better", "worse": "↓ worse", "steady": "steady"}
#: Trends a therapist should look at: red in the table.
BAD_TRENDS = frozenset({"rising", "worse"})
LOADING = "Reading the caseload…"
#: A name longer than this is cut in the table (the line below it has it whole).
NAME_WIDTH = 18


class CaseloadRead(Message):
    """The worker's rows (or the record's one line, when it could not read them)."""

    def __init__(self, rows: list[CaseloadRow] | None, problem: str | None = None) -> None:
        super().__init__()
        self.rows, self.problem = rows, problem


def when(at: datetime | None, now: datetime, zone: ZoneInfo) -> str:
    """A time as a person scans a list for it: "today 09:12", "Mon 14:05" (this past week), "28 Dec"."""
    if at is None:
        return "—"
    local, today = at.astimezone(zone), now.astimezone(zone).date()
    days = (today - local.date()).days
    if days == 0:
        return f"today {local:%H:%M}"
    if 0 < days < 7:
        return f"{local:%a %H:%M}"
    return day(at, now, zone)


def day(at: date | datetime, now: datetime, zone: ZoneInfo) -> str:
    """ "Sun 4 Jan" (with the year when it is not this one); a date is a day already."""
    local = at.astimezone(zone) if isinstance(at, datetime) else at
    year = "" if local.year == now.astimezone(zone).year else f" {local.year}"
    return f"{local:%a} {local.day} {local:%b}{year}"


def _sync(row: CaseloadRow, now: datetime, zone: ZoneInfo) -> str:
    if not row.enrolled:
        return "not enrolled"
    return "never" if row.last_sync_at is None else when(row.last_sync_at, now, zone)


def _week(row: CaseloadRow) -> str:
    return "—" if row.adherence is None else f"{row.week_done}/{row.week_decided} {row.adherence:.0%}"


def _name(row: CaseloadRow) -> Text:
    name = as_typed(row.name)
    return Text(name if len(name) <= NAME_WIDTH else name[: NAME_WIDTH - 1] + "…")


def _trend(word: str) -> Text:
    return Text(TREND.get(word, "—"), style="bold red" if word in BAD_TRENDS else "")


def _count(value: int, bad_from: int) -> Text:
    return Text(str(value), style="bold red" if value >= bad_from else "")


def _missed(row: CaseloadRow) -> Text:
    from db.caseload import MISSED_IN_A_WEEK  # loaded by then: the rows come from it

    return _count(row.missed_this_week, MISSED_IN_A_WEEK)


#: The columns: header, cell, sort key. A click on a header or S sorts; again, or D, reverses.
Column = tuple[str, Callable[["CaseloadRow", datetime, ZoneInfo], object], Callable[["CaseloadRow"], object]]
COLUMNS: list[Column] = [
    ("!", lambda r, n, z: Text("!" * len(r.flags), style="bold red"), lambda r: (len(r.flags), len(r.stops))),
    ("ID", lambda r, n, z: plain(r.identifier), lambda r: r.identifier.casefold()),
    ("Name", lambda r, n, z: _name(r), lambda r: r.name.casefold()),
    (
        "Last session",
        lambda r, n, z: (
            "—"
            if r.last_session_at is None
            else f"{when(r.last_session_at, n, z)} {ENDED.get(r.last_session_status or '', 'recording')}"
        ),
        lambda r: r.last_session_at or datetime.min.replace(tzinfo=ZoneInfo("UTC")),
    ),
    (
        "Last sync",
        lambda r, n, z: _sync(r, n, z),
        lambda r: (r.enrolled, r.last_sync_at or datetime.min.replace(tzinfo=ZoneInfo("UTC"))),
    ),
    ("Week", lambda r, n, z: _week(r), lambda r: -1.0 if r.adherence is None else r.adherence),
    ("Missed wk", lambda r, n, z: _missed(r), lambda r: r.missed_this_week),
    ("since Rx", lambda r, n, z: str(r.missed_since_start), lambda r: r.missed_since_start),
    ("Stops", lambda r, n, z: _count(len(r.stops), 1), lambda r: len(r.stops)),
    ("Pain", lambda r, n, z: _trend(r.pain), lambda r: ("falling", "none", "steady", "rising").index(r.pain)),
    ("ROM", lambda r, n, z: _trend(r.rom), lambda r: ("worse", "none", "steady", "better").index(r.rom)),
]
#: The order the screen opens in: the most flagged first (db.caseload's own order).
FLAGS_COLUMN = 0


class CaseloadTable(DataTable):
    """The table, its Enter named in the footer: it opens the patient (on_data_table_row_selected)."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("enter", "select_cursor", "Open")]


class CaseloadScreen(Screen):
    BINDINGS: ClassVar[list[BindingType]] = [
        # The workspace's tabs, on the highlighted patient (F1 is Enter; the footer has room for Review).
        Binding("f1", "open('patients')", "Patients", show=False),
        Binding("f2", "open('protocols')", "Protocol editor", show=False),
        Binding("f3", "open('assign')", "Assign", show=False),
        Binding("f4", "open('review')", "Review"),
        Binding("f5", "open('clinicians')", "Clinicians", show=False),
        Binding("m", "mark_reviewed", "Mark reviewed"),
        Binding("r", "reload", "Refresh"),
        Binding("s", "sort_next", "Sort"),
        Binding("d", "reverse", "Reverse"),
        Binding("f", "flagged_only", "Flagged only", show=False),
        Binding("slash", "find", "Find"),
        Binding("ctrl+l", "app.log_out", "Log out"),
    ]

    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__()
        self.handle = handle
        self.zone = ZoneInfo(handle.timezone)
        self.rows: list[CaseloadRow] = []
        self.read_at: datetime | None = None
        self.sort_column, self.reverse = FLAGS_COLUMN, True
        self.keep_scroll = False  # the read under way is a refresh: the table stays where it is scrolled

    def compose(self) -> ComposeResult:
        yield Header()
        with Vertical(id="caseload"):
            with Horizontal(classes="row"):
                yield Label("Find")
                yield Input(id="cl-find", placeholder="patient ID or name")
                yield Checkbox("Flagged only (F)", id="cl-flagged")
            yield Static(LOADING, id="cl-summary", classes="help")
            yield CaseloadTable(id="cl-table", cursor_type="row", zebra_stripes=True)
            yield Static(id="cl-detail", classes="detail")
            yield Static(id="cl-status", classes="status")
        yield SteadyFooter()

    def on_mount(self) -> None:
        table = self.query_one("#cl-table", DataTable)
        for index, (header, _, _) in enumerate(COLUMNS):
            table.add_column(header, key=str(index))
        table.focus()
        self.reload()

    def on_screen_resume(self) -> None:
        if self.read_at is not None:  # back from the workspace: what colleagues (and the clinician) changed
            self.reload()

    def record_changed(self, patients: frozenset[str]) -> None:
        """Sessions recorded or synced meanwhile (the app looks): read again, where the therapist was.
        Not shown, it reads when it comes back."""
        if self.is_current and self.read_at is not None:
            self.keep_scroll = True
            self.read()

    # -- reading ---------------------------------------------------------------------------------

    def action_reload(self) -> None:
        self.query_one("#cl-status", Static).update("")
        self.reload()

    def reload(self) -> None:
        self.query_one("#cl-summary", Static).update(LOADING)
        self.read()

    @work(thread=True, exclusive=True, group="caseload", exit_on_error=False)
    def read(self) -> None:
        from db.caseload import caseload
        from db.errors import RecordError

        try:
            rows = caseload(self.handle.engine, self.handle.now(), self.zone)
        except RecordError as error:
            self.post_message(CaseloadRead(None, str(error)))
            return
        self.post_message(CaseloadRead(rows))

    def on_caseload_read(self, message: CaseloadRead) -> None:
        if message.rows is None:
            self.query_one("#cl-summary", Static).update(plain(f"The caseload could not be read: {message.problem}"))
            return
        self.rows, self.read_at = message.rows, self.handle.now()
        keep_scroll, self.keep_scroll = self.keep_scroll, False
        self.show(keep_scroll)

    # -- showing ---------------------------------------------------------------------------------

    def shown_rows(self) -> list[CaseloadRow]:
        """The rows that pass the filter, in the chosen order (ties: db.caseload's order)."""
        wanted = self.query_one("#cl-find", Input).value.strip().casefold()
        flagged = self.query_one("#cl-flagged", Checkbox).value
        rows = [
            r
            for r in self.rows
            if (not flagged or r.flags) and (wanted in r.identifier.casefold() or wanted in r.name.casefold())
        ]
        if self.sort_column == FLAGS_COLUMN and self.reverse:
            return rows  # the record's order: flags, then stops, then ID
        return sorted(rows, key=COLUMNS[self.sort_column][2], reverse=self.reverse)

    def show(self, keep_scroll: bool = False) -> None:
        table = self.query_one("#cl-table", DataTable)
        highlighted = self.highlighted()
        scrolled = table.scroll_y
        now = self.handle.now()
        table.clear()
        for index, column in enumerate(table.ordered_columns):
            header = COLUMNS[index][0]
            mark = (" ▼" if self.reverse else " ▲") if index == self.sort_column else ""
            column.label = Text(header + mark)
        shown = self.shown_rows()
        for row in shown:
            table.add_row(*[cell(row, now, self.zone) for _, cell, _ in COLUMNS], key=row.identifier)
        keys = [r.identifier for r in shown]
        if highlighted in keys:
            table.move_cursor(row=keys.index(highlighted), scroll=not keep_scroll)
        if keep_scroll:  # once the new rows are laid out (until then the table is as high as none)
            self.call_after_refresh(table.scroll_to, y=scrolled, animate=False)
        flagged = sum(bool(r.flags) for r in self.rows)
        self.query_one("#cl-summary", Static).update(
            f"{len(self.rows)} patient{'' if len(self.rows) == 1 else 's'}, {flagged} flagged"
            + (f"; {len(shown)} shown" if len(shown) != len(self.rows) else "")
            + f". Read at {now.astimezone(self.zone):%H:%M} ({self.zone.key}); R reads it again."
        )
        self.show_detail()
        self.refresh_bindings()  # M needs a highlighted patient

    def highlighted(self) -> str | None:
        table = self.query_one("#cl-table", DataTable)
        if not table.row_count:
            return None
        return table.coordinate_to_cell_key(table.cursor_coordinate).row_key.value

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        self.show_detail()

    def show_detail(self) -> None:
        """The highlighted patient's flags and figures in words."""
        identifier = self.highlighted()
        row = next((r for r in self.rows if r.identifier == identifier), None)
        detail = self.query_one("#cl-detail", Static)
        if row is None:
            detail.update("No patient matches." if self.rows else "")
            return
        detail.update(detail_text(row, self.handle.now(), self.zone))

    # -- keys --------------------------------------------------------------------------------------

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        """Enter (or a click) on a patient opens them."""
        self.post_message(PatientOpened(event.row_key.value, "patients"))

    def on_data_table_header_selected(self, event: DataTable.HeaderSelected) -> None:
        index = int(event.column_key.value or 0)
        self.sort_by(index, not self.reverse if index == self.sort_column else index == FLAGS_COLUMN)

    def sort_by(self, index: int, reverse: bool) -> None:
        self.sort_column, self.reverse = index, reverse
        self.show()

    def action_sort_next(self) -> None:
        index = (self.sort_column + 1) % len(COLUMNS)
        self.sort_by(index, index == FLAGS_COLUMN)

    def action_reverse(self) -> None:
        self.sort_by(self.sort_column, not self.reverse)

    def action_open(self, tab: str) -> None:
        self.post_message(PatientOpened(self.highlighted(), tab))

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "open" and parameters == ("clinicians",):
            return self.handle.signer.is_admin
        if action == "mark_reviewed":
            return self.highlighted() is not None
        return True

    def action_mark_reviewed(self) -> None:
        from db.caseload import mark_reviewed
        from db.errors import RecordError

        identifier = self.highlighted()
        if identifier is None:
            return
        status = self.query_one("#cl-status", Static)
        try:
            at = mark_reviewed(self.handle.engine, self.handle.signer, identifier, self.handle.now())
        except RecordError as error:
            status.update(plain(f"Not marked reviewed: {error}"))
            return
        status.update(
            plain(f"Marked {identifier} reviewed at {at.astimezone(self.zone):%H:%M}: safety stops count from now.")
        )
        self.reload()

    def action_find(self) -> None:
        self.query_one("#cl-find", Input).focus()

    def action_flagged_only(self) -> None:
        box = self.query_one("#cl-flagged", Checkbox)
        box.value = not box.value

    def on_input_changed(self, event: Input.Changed) -> None:
        self.show()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.query_one("#cl-table", DataTable).focus()

    def on_checkbox_changed(self, event: Checkbox.Changed) -> None:
        self.show()


def detail_text(row: CaseloadRow, now: datetime, zone: ZoneInfo) -> Text:
    """What the row's cells abbreviate: why it is flagged, and each figure with what it counts."""
    text = Text()
    text.append(f"{as_typed(row.name)} ({as_typed(row.identifier)})", style="bold")
    if row.flags:
        text.append(": " + "; ".join(row.flags), style="bold red")
    text.append("\n")
    reviewed = "never reviewed" if row.reviewed_at is None else f"reviewed {when(row.reviewed_at, now, zone)}"
    stops = ", ".join(f"{as_typed(stop_in_words(s.reason, s.action))} {when(s.at, now, zone)}" for s in row.stops)
    text.append(f"Safety stops since the last review ({reviewed}): {stops or 'none'}.\n")
    if row.prescribed_since is None:
        text.append("No prescription in force.")
    else:
        from db.schedule import LOOKBACK_WEEKS

        counted = row.missed_counted_since or row.prescribed_since
        began = day(row.prescribed_since, now, zone)
        text.append(
            f"Missed {row.missed_this_week} this week, {row.missed_since_start} since the prescription began ({began})."
            if counted <= row.prescribed_since
            else f"Missed {row.missed_this_week} this week, {row.missed_since_start} since {day(counted, now, zone)} "
            f"(the last {LOOKBACK_WEEKS} weeks; the prescription began {began})."
        )
    if row.pain_means is not None:
        before, recent = row.pain_means
        text.append(f" Pain {before:.1f} → {recent:.1f} (recent reports against those before).")
    if row.rom_change_deg:
        changes = ", ".join(f"{joint.upper()} {change:+.0f}°" for joint, change in row.rom_change_deg.items())
        text.append(f" Flexion over the last sessions: {changes}.")
    if row.enrolled and row.last_sync_at is None:
        text.append(" Its home device has not synced yet.")
    return text
