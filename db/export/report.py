"""A PDF report for the clinician: summary, range-of-motion trends, adherence calendar, safety events.

Written with matplotlib's PdfPages with fixed metadata (no creation date), so the same record
gives the same bytes. Every day and time is in the patient's zone (docs/record.md, "Time"), and
each time axis says so; the start and end of each figure over the period is
db.progress.period_change, as in the review. What a clinician must not miss is drawn so it
cannot be: the worst pain and the lowest total passive motion are named on the first page and
marked on their plots, every stop is listed, every legend sits outside its plot and names only
what is drawn. The events are db.event_lines' (a busy computer's late ticks one line a session).
"""

from __future__ import annotations

import itertools
import math
import textwrap
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import date, datetime, timedelta
from statistics import median
from types import SimpleNamespace
from typing import Any, BinaryIO
from zoneinfo import ZoneInfo

import matplotlib

matplotlib.use("Agg")
import matplotlib.dates as mdates
import matplotlib.pyplot as plt
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from db.event_lines import LATE_TICK, action_words, check_words, event_lines, plural
from db.export.collect import ExportData
from db.progress import PERIOD_END_SESSIONS, pain_change, period_change, step_record
from db.schedule_rules import first_occurrence
from protocols.printable import printable
from protocols.records import JOINTS, why_not_reached

A4 = (8.27, 11.69)
JOINT_TITLES = {"mcp": "MCP (knuckle)", "pip": "PIP (middle joint)", "dip": "DIP (fingertip joint)"}
EVENT_LINE_HEIGHT = 0.0135  # of the page height, one line of text in the events table
#: Rows of the poses table on its one page (a year of one protocol has six; several versions more).
POSE_ROWS_SHOWN = 24
MAX_EVENT_PAGES = 6  # the warnings stop there; every stop is listed however many pages it takes
EVENT_TEXT_WIDTH = 56  # characters of "what happened" a line
SEVERE_PAIN = 7  # and above: marked on the pain plot
STOPPED_COLOUR = "tab:red"
#: Tick labels of a time axis: day ticks name the weekday; the offset names the year.
DATE_FORMATS = ["%Y", "%b", "%a\n%d %b", "%H:%M", "%H:%M", "%S"]
DATE_ZERO_FORMATS = ["", "%b\n%Y", "%a\n%d %b", "%a\n%d %b", "%H:%M", "%H:%M"]
DATE_OFFSET_FORMATS = ["", "%Y", "%b %Y", "%b %Y", "%d %b %Y", "%d %b %Y %H:%M"]
CALENDAR_COLOURS = ["#d7301f", "#fc8d59", "#a6d96a", "#1a9850"]
CALENDAR_LABELS = ["none done", "less than half", "half or more", "all done"]


def _calendar_level(done: int, scheduled: int) -> int:
    if done == 0:
        return 0
    if done == scheduled:
        return 3
    return 2 if 2 * done >= scheduled else 1


def _local(text: str, zone: ZoneInfo) -> datetime:
    return datetime.fromisoformat(text).astimezone(zone).replace(tzinfo=None)


def _fmt(value: float | None, unit: str = "°", digits: int = 0) -> str:
    if value is None:
        return "—"
    text = f"{value:.{digits}f}"
    return (text[1:] if text.startswith("-") and float(text) == 0 else text) + unit


def _change(first: float | None, last: float | None, unit: str = "°", digits: int = 0) -> str:
    """The change between the two figures as printed, so that start + change = end on the page."""
    if first is None or last is None:
        return "—"
    text = _fmt(round(last, digits) - round(first, digits), unit, digits)
    return text if text.startswith(("-", "0")) else "+" + text


def _weekly(sessions: list[dict], key: str, zone: ZoneInfo) -> tuple[list[datetime], list[float]]:
    """Median of a per-session figure per ISO week (of local days), placed midway between the
    week's first and last session: a line never starts before the first session or ends after the
    last, and a NaN between weeks apart breaks it."""
    weeks: dict[date, list[tuple[datetime, float]]] = defaultdict(list)
    for s in sessions:
        if s[key] is None:
            continue
        at = _local(s["started_at"], zone)
        weeks[at.date() - timedelta(days=at.weekday())].append((at, s[key]))
    points: list[tuple[datetime, float]] = []
    for monday, week in sorted(weeks.items()):
        if points and monday - timedelta(days=7) not in weeks:
            # A week without sessions breaks the line: no line across weeks that had none.
            points.append((points[-1][0] + (week[0][0] - points[-1][0]) / 2, math.nan))
        points.append((week[0][0] + (week[-1][0] - week[0][0]) / 2, median(v for _, v in week)))
    return [at for at, _ in points], [value for _, value in points]


def _first_scheduled(data: ExportData, zone: ZoneInfo) -> str:
    """When the first session of the period is (or was) due, for a record with none yet."""
    times = [
        first_occurrence(
            a["rrule"],
            datetime.fromisoformat(a["starts_at"]),
            datetime.fromisoformat(a["ends_at"]) if a["ends_at"] else None,
            a["timezone"],
            data.start,
        )
        for a in data.tables["assignments"]
    ]
    times = [t for t in times if t is not None]
    return min(times).astimezone(zone).strftime("%a %Y-%m-%d %H:%M") if times else "nothing scheduled"


def _when(data: ExportData, session_id: int, t_s: float, zone: ZoneInfo) -> str:
    """A moment of a session as a person reads it: weekday, date and time in the patient's zone."""
    started = {s["id"]: s["started_at"] for s in data.tables["sessions"]}[session_id]
    return (_local(started, zone) + timedelta(seconds=t_s)).strftime("%a %Y-%m-%d %H:%M")


def _summary_page(data: ExportData, zone: ZoneInfo) -> plt.Figure:
    patient = data.tables["patient"][0]
    sessions = data.tables["sessions"]
    schedule = data.tables["schedule"]
    fig = plt.figure(figsize=A4)
    fig.text(0.08, 0.95, "Tendon-glide therapy report", fontsize=20, weight="bold")
    first_day = data.start.astimezone(zone).date()
    last_day = (data.end.astimezone(zone) - timedelta(days=1)).date()
    lines = [
        ("Patient", printable(patient["name"]) if patient["name"] else "(de-identified)"),
        ("Identifier", printable(patient["identifier"])),
        ("Birth date", patient["birth_date"] or "—"),
        ("Affected hand", patient["affected_hand"] or "—"),
        (
            "Period",
            f"{first_day.isoformat()} to {last_day.isoformat()}" + (" (dates shifted)" if data.deidentified else ""),
        ),
        (
            "Protocols",
            ", ".join(f"{printable(p['name'])} v{p['version']}" for p in data.tables["protocol_versions"]) or "—",
        ),
        ("Days and times in", f"{zone.key} (the patient's time zone)"),
    ]
    y = _label_lines(fig, 0.90, lines)
    statuses = Counter(s["status"] for s in sessions)
    done = sum(o["state"] == "done" for o in schedule)
    decided = sum(o["state"] in ("done", "overdue") for o in schedule)
    y -= 0.02
    fig.text(0.08, y, "Sessions, adherence and what to look at first", fontsize=14, weight="bold")
    status_text = ", ".join(
        f"{statuses[k]} {k}" for k in ("completed", "stopped", "tripped", "interrupted", "recording") if statuses[k]
    )
    y = _label_lines(
        fig,
        y - 0.032,
        [
            (
                "Sessions",
                f"{plural(len(sessions), 'session')} ({status_text})"
                if sessions
                else f"none recorded yet; first scheduled: {_first_scheduled(data, zone)}",
            ),
            (
                "Adherence",
                f"{done} of the {plural(decided, 'session')} due so far done ({100 * done / decided:.0f} %)"
                if decided
                else "no session due yet",
            ),
            *_worst_lines(data, zone),
        ],
    )
    y -= 0.02
    fig.text(0.08, y, "Range of motion: start of the period → end of the period", fontsize=14, weight="bold")
    y -= 0.02
    fig.text(
        0.08,
        y,
        f"Start: the median of the period's first {PERIOD_END_SESSIONS} completed sessions; end: of its last "
        f"{PERIOD_END_SESSIONS} (half of them when\nthere are fewer than {2 * PERIOD_END_SESSIONS}); pain: of every "
        "report, stopped sessions' too. From the exoskeleton's sensors; 0° is straight.",
        fontsize=9,
        color="0.35",
        va="top",
    )
    rows = [
        [label, _fmt(c.start, unit, digits), _fmt(c.end, unit, digits), _change(c.start, c.end, unit, digits)]
        for label, c, unit, digits in _period_rows(data)
    ]
    _table(
        fig,
        (0.08, y - 0.05 - 0.026 * (len(rows) + 1), 0.84, 0.026 * (len(rows) + 1)),
        rows,
        ["", "start", "end", "change"],
        [0.52, 0.16, 0.16, 0.16],
        fontsize=10,
    )
    fig.text(
        0.08,
        0.04,
        "Total passive motion (device-assisted): the sum of MCP, PIP and DIP flexion minus their extension\n"
        "deficits, with the exoskeleton moving the finger. Definitions: docs/record.md of exo-session.",
        fontsize=8,
        color="0.4",
    )
    return fig


def _label_lines(fig, y: float, lines: list[tuple[str, ...]]) -> float:
    """Label and value (and its colour), a line each (a long value wraps onto more); the y below the last.
    A value is drawn as it is written: a name's "$" is a dollar sign, not mathtext."""
    for label, value, *colour in lines:
        fig.text(0.08, y, label, fontsize=11, color="0.35")
        for n, part in enumerate(textwrap.wrap(value, 62)):
            if n:
                y -= 0.018
            fig.text(0.30, y, part, fontsize=11, color=colour[0] if colour else "black", parse_math=False)
        y -= 0.027
    return y


def _worst_lines(data: ExportData, zone: ZoneInfo) -> list[tuple[str, ...]]:
    """The worst pain, the lowest total passive motion and the safety stops, said in words."""
    sessions = data.tables["sessions"]
    reported = [s for s in sessions if s["pain"] is not None]
    worst = max(reported, key=lambda s: s["pain"], default=None)
    lowest = min(
        (s for s in sessions if s["total_passive_motion_deg"] is not None),
        key=lambda s: s["total_passive_motion_deg"],
        default=None,
    )
    lines = [
        (
            "Pain",
            "no report"
            if worst is None
            else f"{plural(len(reported), 'report')}; the worst {worst['pain']}/10, after session {worst['id']} "
            f"({_when(data, worst['id'], 0.0, zone)}, {worst['status']})",
            "darkred" if worst is not None and worst["pain"] >= SEVERE_PAIN else "black",
        ),
        (
            "Total passive motion",
            "—"
            if lowest is None
            else f"lowest {lowest['total_passive_motion_deg']:.0f}° (device-assisted), session {lowest['id']} "
            f"({_when(data, lowest['id'], 0.0, zone)}, {lowest['status']})",
        ),
    ]
    lines += _event_summary(event_lines(data.tables["safety_events"]))
    return lines


def _period_rows(data: ExportData):
    """(label, PeriodChange, unit, digits) of each figure in the summary table."""
    sessions = data.progress
    for joint in JOINTS:
        yield (
            f"{joint.upper()} flexion (largest angle)",
            period_change(sessions, lambda s, j=joint: s.flexion_max_deg[j]),
            "°",
            0,
        )
        yield (
            f"{joint.upper()} extension deficit (0° = straight)",
            period_change(sessions, lambda s, j=joint: s.extension_deficit_deg[j]),
            "°",
            0,
        )
    yield (
        "Total passive motion (device-assisted)",
        period_change(sessions, lambda s: s.total_passive_motion_deg),
        "°",
        0,
    )
    yield ("Tracking error (mean |measured − target|)", period_change(sessions, lambda s: s.tracking_error_deg), "°", 1)
    yield "Pain (0 none – 10 worst), every report", pain_change(sessions), "", 0


def _event_summary(lines) -> list[tuple[str, ...]]:
    """The summary's two event lines: the stops by what the device did, the warnings with the late ticks apart."""
    stops = Counter(line.action for line in lines if line.stopped)
    late = [line for line in lines if line.reason == LATE_TICK and not line.stopped]
    warnings = sum(line.count for line in lines if not line.stopped)
    stop_text = (
        f"{plural(stops.total(), 'stop')}: "
        + ", ".join(f"{stops[a]} {action_words(a)}" for a in ("hold", "release", "disable") if stops[a])
        + " (all listed on the safety events page)"
        if stops
        else "none"
    )
    warning_text = plural(warnings, "warning")
    if late:
        ticks = sum(line.count for line in late)
        warning_text += (
            f", of which {plural(ticks, 'late control tick')} in {plural(len(late), 'session')} (the computer was busy)"
        )
    return [("Safety stops", stop_text, "darkred" if stops else "black"), ("Warnings", warning_text)]


def _blank(ax, message: str) -> None:
    """An empty plot says why instead of drawing axes with no data on them."""
    ax.axis("off")
    ax.text(0.5, 0.5, message, ha="center", va="center", fontsize=14, transform=ax.transAxes)


def _time_axis(ax, zone: ZoneInfo, what: str) -> None:
    """Dates (and times, when the axis spans hours) as a person reads them, and the zone they are in."""
    locator = mdates.AutoDateLocator(minticks=3, maxticks=7)
    ax.xaxis.set_major_locator(locator)
    ax.xaxis.set_major_formatter(
        mdates.ConciseDateFormatter(
            locator, formats=DATE_FORMATS, zero_formats=DATE_ZERO_FORMATS, offset_formats=DATE_OFFSET_FORMATS
        )
    )
    ax.set_xlabel(f"{what}, local time in {zone.key}\n(the patient's time zone)", fontsize=9)


def _outside_legend(ax) -> None:
    """The legend to the right of the plot, never over its data (none for a plot with nothing drawn)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False, borderaxespad=0.0)


def _session_series(ax, sessions: list[dict], times: list[datetime], key: str, colour: str, label: str, zone) -> None:
    """A figure per session (dots) and its weekly median over completed sessions (squares on a line,
    in the same colour: the legend's "weekly median" below a series is that series')."""
    points = [(t, s[key]) for t, s in zip(times, sessions, strict=True) if s[key] is not None]
    if not points:
        return
    ax.plot([p[0] for p in points], [p[1] for p in points], "o", ms=3.5, color=colour, alpha=0.75, label=label)
    weeks, values = _weekly([s for s in sessions if s["status"] == "completed"], key, zone)
    if weeks:
        ax.plot(weeks, values, "s-", ms=4, color=colour, lw=1.8, label="weekly median")


def _stopped_marks(ax, sessions: list[dict], times: list[datetime]) -> None:
    """A thin red line at each session that ended early (stopped, tripped or interrupted)."""
    early = [t for t, s in zip(times, sessions, strict=True) if s["status"] in ("stopped", "tripped", "interrupted")]
    for n, t in enumerate(early):
        ax.axvline(t, color=STOPPED_COLOUR, lw=0.8, alpha=0.6, label=None if n else "session ended early")


def _trends_page(data: ExportData, zone: ZoneInfo) -> plt.Figure:
    sessions = data.tables["sessions"]
    title = (
        "Range of motion per session, with the exoskeleton moving the finger\n"
        "0° is straight; above 0 the joint is bent, below 0 hyperextended\n"
        "dots: each session; squares: the weekly median of the completed sessions"
    )
    if not sessions:
        fig = plt.figure(figsize=A4)
        fig.suptitle(title, fontsize=12, weight="bold")
        _blank(fig.add_axes((0.1, 0.1, 0.8, 0.8)), "No sessions in this period")
        return fig
    fig, axes = plt.subplots(4, 1, figsize=A4, sharex=True, constrained_layout=True)
    fig.suptitle(title, fontsize=12, weight="bold")
    times = [_local(s["started_at"], zone) for s in sessions]
    for ax, joint in zip(axes[: len(JOINTS)], JOINTS, strict=True):  # the last axes is the total's
        _session_series(ax, sessions, times, f"{joint}_flexion_max_deg", "tab:blue", "maximum flexion", zone)
        _session_series(
            ax, sessions, times, f"{joint}_extension_min_deg", "tab:orange", "maximum extension\n(lowest angle)", zone
        )
        ax.axhline(0, color="0.5", lw=0.8, ls="--")
        ax.set_title(JOINT_TITLES[joint], loc="left", fontsize=11)
    ax = axes[3]
    key = "total_passive_motion_deg"
    _session_series(ax, sessions, times, key, "tab:green", "total passive motion", zone)
    measured = [(t, s[key]) for t, s in zip(times, sessions, strict=True) if s[key] is not None]
    if measured:
        t, lowest = min(measured, key=lambda p: p[1])
        right = t > times[0] + (times[-1] - times[0]) / 2
        ax.annotate(
            f"lowest: {lowest:.0f}°",
            xy=(t, lowest),
            xytext=(-8 if right else 8, 6),
            textcoords="offset points",
            ha="right" if right else "left",
            fontsize=8,
            weight="bold",
        )
    ax.set_title(
        "Total passive motion, device-assisted (MCP + PIP + DIP flexion − extension deficits)", loc="left", fontsize=10
    )
    for ax in axes:
        _stopped_marks(ax, sessions, times)
        ax.set_ylabel("degrees")
        ax.grid(True, alpha=0.3)
        _outside_legend(ax)
    _time_axis(axes[3], zone, "session start")
    return fig


def _adherence_page(data: ExportData, zone: ZoneInfo) -> plt.Figure:
    schedule = data.tables["schedule"]
    sessions = data.tables["sessions"]
    per_day: dict[date, list[str]] = defaultdict(list)
    for o in schedule:
        per_day[date.fromisoformat(o["local_day"])].append(o["state"])
    fig = plt.figure(figsize=A4)
    fig.suptitle("Adherence and comfort", fontsize=14, weight="bold", y=0.97)
    calendar = fig.add_axes((0.1, 0.55, 0.85, 0.36))
    if per_day:
        first = min(per_day) - timedelta(days=min(per_day).weekday())
        weeks = (max(per_day) - first).days // 7 + 1
        grid = [[float("nan")] * weeks for _ in range(7)]
        for day, states in per_day.items():
            week, weekday = divmod((day - first).days, 7)
            decided = [s for s in states if s != "due"]
            if decided:
                grid[weekday][week] = _calendar_level(sum(s == "done" for s in decided), len(decided))
        colours = ListedColormap(CALENDAR_COLOURS)
        calendar.imshow(grid, aspect="auto", cmap=colours, vmin=0, vmax=4, interpolation="nearest")
        calendar.set_yticks(range(7), ["Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"])
        step = max(1, weeks // 12)
        calendar.set_xticks(
            range(0, weeks, step),
            [(first + timedelta(weeks=w)).strftime("%d %b\n%Y") for w in range(0, weeks, step)],
            fontsize=8,
        )
        calendar.set_title(
            "Scheduled sessions done per day (white: no session due, or the day is not over)", loc="left", fontsize=11
        )
        calendar.legend(
            handles=[Patch(color=c, label=label) for c, label in zip(CALENDAR_COLOURS, CALENDAR_LABELS, strict=True)],
            loc="upper center",
            bbox_to_anchor=(0.5, -0.12),
            ncol=4,
            fontsize=9,
            frameon=False,
        )
    else:
        _blank(calendar, "No schedule in this period")
    weekly = fig.add_axes((0.1, 0.29, 0.85, 0.16))
    rows = data.tables["adherence"]
    if not rows:
        _blank(weekly, "No session due in this period")
    else:
        decided = [(n, r["adherence"]) for n, r in enumerate(rows) if r["adherence"] is not None]
        weekly.bar([n for n, _ in decided], [100 * ratio for _, ratio in decided], color="tab:green")
        for n, row in enumerate(rows):
            if row["adherence"] is None:  # a week whose sessions are all still to come: not a 0 % one
                weekly.text(n, 4, "none due\nyet", ha="center", fontsize=6, color="0.4")
        weekly.set_xlim(-0.6, len(rows) - 0.4)
        step = max(1, len(rows) // 12)
        weekly.set_xticks(
            range(0, len(rows), step), [r["iso_week"].replace("-", "\n") for r in rows][::step], fontsize=7
        )
        weekly.set_ylim(0, 105)
        weekly.set_ylabel("% done")
        weekly.grid(True, axis="y", alpha=0.3)
    weekly.set_title("Adherence per ISO week (done of those due so far)", loc="left", fontsize=11)
    pain = fig.add_axes((0.1, 0.07, 0.62, 0.15))
    points = [(_local(s["started_at"], zone), s["pain"]) for s in sessions if s["pain"] is not None]
    if not points:
        _blank(pain, "No pain reported in this period" if sessions else "No sessions in this period")
    else:
        pain.plot(
            [p[0] for p in points], [p[1] for p in points], "o", ms=3.5, color="tab:red", alpha=0.75, label="report"
        )
        severe = [p for p in points if p[1] >= SEVERE_PAIN]
        if severe:
            pain.plot(
                [p[0] for p in severe],
                [p[1] for p in severe],
                "o",
                ms=7,
                color="darkred",
                label=f"{SEVERE_PAIN} or more",
            )
            at, worst = max(severe, key=lambda p: p[1])
            pain.annotate(
                f"{worst}/10", xy=(at, worst), xytext=(6, -3), textcoords="offset points", fontsize=8, weight="bold"
            )
        weeks, values = _weekly(sessions, "pain", zone)
        pain.plot(weeks, values, "s-", ms=4, color="tab:red", lw=1.8, label="weekly median, every report")
        _outside_legend(pain)
        _time_axis(pain, zone, "session start")
        pain.set_ylim(-0.5, 10.9)
        pain.set_yticks(range(0, 11, 2))
        pain.set_ylabel("pain (0–10)")
        pain.grid(True, alpha=0.3)
    pain.set_title("Pain reported after each session, stopped ones too (0 none, 10 worst)", loc="left", fontsize=11)
    return fig


def _event_pages(data: ExportData, zone: ZoneInfo) -> Iterator[plt.Figure]:
    """The events by check and action, then every stop, then the warnings (a session's late ticks on one line)."""
    lines = event_lines(data.tables["safety_events"])
    counts = Counter((line.reason, line.action) for line in lines for _ in range(line.count))
    ordered = [line for line in lines if line.stopped] + [line for line in lines if not line.stopped]
    stops = sum(line.stopped for line in lines)
    rows = [
        [
            _when(data, line.session_id, line.t_s, zone),
            str(line.session_id),
            textwrap.fill(check_words(line.reason), 20),
            textwrap.fill(action_words(line.action), 12),
            textwrap.fill(line.text, EVENT_TEXT_WIDTH),
        ]
        for line in ordered
    ]
    shown = 0
    for number in itertools.count():
        fig = plt.figure(figsize=A4)
        fig.text(
            0.06,
            0.95,
            "Safety events" + (f" (continued, page {number + 1})" if number else ""),
            fontsize=14,
            weight="bold",
        )
        y = 0.91
        if number == 0:
            fig.text(0.06, y, "All events by check and what the exoskeleton did:", fontsize=10)
            y -= 0.022
            for (reason, action), count in sorted(counts.items(), key=lambda item: (-item[1], item[0])):
                fig.text(
                    0.08,
                    y,
                    f"{count:5d} × {check_words(reason)}: {action_words(action)}",
                    fontsize=9,
                    family="monospace",
                )
                y -= 0.018
            if not counts:
                fig.text(0.08, y, "none", fontsize=9)
                y -= 0.018
            y -= 0.015
            fig.text(
                0.06,
                y,
                "Every stop (the exoskeleton held, released or switched off), then the warnings; a session's late\n"
                "control ticks are one line, with their count and the worst. Every event is a row of the CSV and JSON.",
                fontsize=9,
                va="top",
            )
            y -= 0.04
        capacity = y - 0.07
        page: list[list[str]] = []
        used = EVENT_LINE_HEIGHT * 1.6  # the header row
        while shown + len(page) < len(rows) and used + _row_height(rows[shown + len(page)]) <= capacity:
            used += _row_height(rows[shown + len(page)])
            page.append(rows[shown + len(page)])
        if page:
            _table(
                fig,
                (0.06, y - used, 0.9, used),
                page,
                [f"time ({zone.key})", "session", "check", "action", "what happened"],
                [0.18, 0.06, 0.18, 0.13, 0.45],
                fontsize=7,
                heights=[1] + [_lines(row) for row in page],
            )
        shown += len(page)
        last = shown >= len(rows) or (shown >= stops and number >= MAX_EVENT_PAGES - 1)
        if last and shown < len(rows):
            left = len(rows) - shown
            fig.text(0.06, 0.04, f"… and {plural(left, 'more warning line')}: see the CSV or JSON export.", fontsize=9)
        yield fig
        if last:
            return


def _lines(row: list[str]) -> int:
    return max(cell.count("\n") + 1 for cell in row)


def _row_height(row: list[str]) -> float:
    return EVENT_LINE_HEIGHT * (_lines(row) + 0.6)


def _table(
    fig,
    box,
    rows: list[list[str]],
    header: list[str],
    widths: list[float],
    fontsize: float,
    heights: list[float] | None = None,
) -> None:
    """A plain table filling `box` (figure coordinates), bold header, light rules; rows as tall as
    `heights` says, relative to each other (lines of text), else all alike."""
    axes = fig.add_axes(box)
    axes.axis("off")
    table = axes.table(cellText=rows, colLabels=header, cellLoc="left", colWidths=widths, bbox=(0, 0, 1, 1))
    table.auto_set_font_size(False)
    table.set_fontsize(fontsize)
    for (row, _), cell in table.get_celld().items():
        cell.set_edgecolor("0.82")
        if heights is not None:
            cell.set_height(heights[row] + 0.6)
        if row == 0:
            cell.set_text_props(weight="bold")


@dataclass
class _FullRange:
    """What the poses table needs of one step's full-range repetitions, taken a step result at a
    time (a year has tens of thousands): counts, the held and past angles, the latest miss."""

    pose: str
    repetitions: int = 0
    reached: int = 0
    held: list[list[float]] = field(default_factory=lambda: [[] for _ in JOINTS])
    past: list[list[float]] = field(default_factory=lambda: [[] for _ in JOINTS])
    latest_miss: dict | None = None

    def add(self, step: dict) -> None:
        self.repetitions += 1
        self.reached += bool(step["reached"])
        for j, held, past in zip(JOINTS, self.held, self.past, strict=True):
            if step[f"held_{j}_deg"] is not None:
                held.append(step[f"held_{j}_deg"])
            if step[f"past_{j}_deg"] is not None:
                past.append(step[f"past_{j}_deg"])
        if not step["reached"]:
            self.latest_miss = step


def _pose_rows(data: ExportData) -> list[list[str]]:
    """Per protocol version and step, over its full-range repetitions (the warm-up's are smaller):
    the target, how often every joint was held within tolerance, each joint's held angle (median),
    the furthest any went past its target, and why the latest miss was missed."""
    versions = {v["id"]: v for v in data.tables["protocol_versions"]}
    of_session = {s["id"]: s["protocol_version_id"] for s in data.tables["sessions"]}
    targets: dict[tuple[int, int], list[float]] = {}
    for step in data.step_results:  # first each step's full range: its largest targets
        key = (of_session.get(step["session_id"], -1), step["step"])
        largest = targets.get(key, [-math.inf] * len(JOINTS))
        targets[key] = [max(t, step[f"target_{j}_deg"]) for t, j in zip(largest, JOINTS, strict=True)]
    groups: dict[tuple[int, int], _FullRange] = {}
    for step in data.step_results:  # then its repetitions that went there
        key = (of_session.get(step["session_id"], -1), step["step"])
        if [step[f"target_{j}_deg"] for j in JOINTS] == targets[key]:
            groups.setdefault(key, _FullRange(step["pose"])).add(step)
    rows = []
    for (version_id, index), full in sorted(groups.items()):
        version = versions.get(version_id, {})
        target = targets[version_id, index]
        tolerance = (version.get("content") or {}).get("overshoot_tolerance_deg")
        why = ""
        if full.latest_miss is not None and isinstance(tolerance, int | float):
            why = why_not_reached(step_record(SimpleNamespace(**full.latest_miss)), float(tolerance))
        rows.append(
            [
                textwrap.fill(
                    f"{printable(version.get('name', '?'))} v{version.get('version', '?')}, {index + 1} {full.pose}",
                    24,
                ),
                "/".join(f"{v:.0f}" for v in target),
                f"{full.reached} of {full.repetitions}",
                "/".join(f"{median(h):.0f}" if h else "—" for h in full.held),
                "/".join(f"{max(p):.0f}" if p else "—" for p in full.past),
                textwrap.fill(why or ("—" if full.latest_miss is None else "(no per-joint figures)"), 40),
            ]
        )
    return rows


def _poses_page(data: ExportData) -> plt.Figure:
    """Each pose per joint: what was asked, how often the finger held it, where each joint was held."""
    fig = plt.figure(figsize=A4)
    fig.text(0.06, 0.95, "Poses, per joint", fontsize=14, weight="bold")
    fig.text(
        0.06,
        0.92,
        "Full-range repetitions of each step (warm-up cycles are smaller). Angles MCP/PIP/DIP in degrees: the\n"
        "target; reached when every joint was held within the protocol's tolerance; held, each joint's median\n"
        "over the holds; past, the furthest any repetition went past the target. One tendon bends the PIP and\n"
        "DIP together and the finger decides the split, so a joint can be past its target while another is short.",
        fontsize=9,
        va="top",
    )
    rows = _pose_rows(data)
    if not rows:
        fig.text(0.06, 0.8, "No poses recorded in this period.", fontsize=10)
        return fig
    rows = rows[:POSE_ROWS_SHOWN]
    heights = [1] + [_lines(row) for row in rows]
    used = EVENT_LINE_HEIGHT * (sum(heights) + 0.6 * len(heights))
    _table(
        fig,
        (0.06, 0.83 - used, 0.9, used),
        rows,
        ["protocol, step", "target", "reached", "held", "past", "latest miss"],
        [0.24, 0.1, 0.08, 0.1, 0.08, 0.4],
        fontsize=7,
        heights=heights,
    )
    return fig


def report_pages(data: ExportData) -> Iterator[plt.Figure]:
    """The report's pages in order; whoever takes one closes it."""
    zone = ZoneInfo(data.timezone)
    yield _summary_page(data, zone)
    yield _trends_page(data, zone)
    yield _adherence_page(data, zone)
    yield _poses_page(data)
    yield from _event_pages(data, zone)


def write_report(data: ExportData, out: BinaryIO) -> None:
    metadata: dict[str, Any] = {
        "Title": "Tendon-glide therapy report",
        "Creator": "exo-session",
        "CreationDate": None,
        "ModDate": None,
    }
    with PdfPages(out, metadata=metadata) as pdf:
        for fig in report_pages(data):
            pdf.savefig(fig)
            plt.close(fig)
