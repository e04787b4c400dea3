"""A PDF report for the clinician: summary, range-of-motion trends, adherence calendar, safety events.

Written with matplotlib's PdfPages with fixed metadata (no creation date), so the same record
gives the same bytes. Every day and time is in the patient's zone (docs/record.md, "Time"); the
start and end of each figure over the period is db.progress.period_change, as in the review.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterator
from datetime import date, datetime, timedelta
from statistics import median
from typing import Any, BinaryIO
from zoneinfo import ZoneInfo

import matplotlib

matplotlib.use("Agg")
import matplotlib.dates as mdates
import matplotlib.pyplot as plt
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from db.export.collect import ExportData
from db.progress import PERIOD_END_SESSIONS, period_change
from db.schedule_rules import first_occurrence
from protocols.records import JOINTS

A4 = (8.27, 11.69)
JOINT_TITLES = {"mcp": "MCP (knuckle)", "pip": "PIP (middle joint)", "dip": "DIP (fingertip joint)"}
EVENT_ROW_HEIGHT = 0.02  # of the page height
MAX_EVENT_PAGES = 6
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
    week's first and last session: a line never starts before the first session or ends after the last."""
    weeks: dict[date, list[tuple[datetime, float]]] = defaultdict(list)
    for s in sessions:
        if s[key] is None:
            continue
        at = _local(s["started_at"], zone)
        weeks[at.date() - timedelta(days=at.weekday())].append((at, s[key]))
    points = [
        (week[0][0] + (week[-1][0] - week[0][0]) / 2, median(v for _, v in week)) for _, week in sorted(weeks.items())
    ]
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


def _summary_page(data: ExportData, zone: ZoneInfo) -> plt.Figure:
    patient = data.tables["patient"][0]
    sessions = data.tables["sessions"]
    schedule = data.tables["schedule"]
    fig = plt.figure(figsize=A4)
    fig.text(0.08, 0.95, "Tendon-glide therapy report", fontsize=20, weight="bold")
    first_day = data.start.astimezone(zone).date()
    last_day = (data.end.astimezone(zone) - timedelta(days=1)).date()
    lines = [
        ("Patient", patient["name"] or "(de-identified)"),
        ("Identifier", patient["identifier"]),
        ("Birth date", patient["birth_date"] or "—"),
        ("Affected hand", patient["affected_hand"] or "—"),
        (
            "Period",
            f"{first_day.isoformat()} to {last_day.isoformat()}" + (" (dates shifted)" if data.deidentified else ""),
        ),
        ("Protocols", ", ".join(f"{p['name']} v{p['version']}" for p in data.tables["protocol_versions"]) or "—"),
        ("Days and times in", f"{zone.key} (the patient's time zone)"),
    ]
    y = 0.90
    for label, value in lines:
        fig.text(0.08, y, label, fontsize=11, color="0.35")
        fig.text(0.30, y, value, fontsize=11)
        y -= 0.027
    statuses = Counter(s["status"] for s in sessions)
    done = sum(o["state"] == "done" for o in schedule)
    decided = sum(o["state"] in ("done", "overdue") for o in schedule)
    y -= 0.02
    fig.text(0.08, y, "Sessions and adherence", fontsize=14, weight="bold")
    y -= 0.032
    status_text = ", ".join(
        f"{statuses[k]} {k}" for k in ("completed", "stopped", "tripped", "interrupted", "recording") if statuses[k]
    )
    for label, value in [
        (
            "Sessions",
            f"{len(sessions)} ({status_text})"
            if sessions
            else f"none recorded yet; first scheduled: {_first_scheduled(data, zone)}",
        ),
        (
            "Adherence",
            f"{done} of the {decided} sessions due so far done ({100 * done / decided:.0f} %)"
            if decided
            else "no session due yet",
        ),
        ("Safety events", _event_summary(data.tables["safety_events"])),
    ]:
        fig.text(0.08, y, label, fontsize=11, color="0.35")
        fig.text(0.30, y, value, fontsize=11, wrap=True)
        y -= 0.027
    y -= 0.02
    fig.text(0.08, y, "Range of motion: start of the period → end of the period", fontsize=14, weight="bold")
    y -= 0.02
    fig.text(
        0.08,
        y,
        f"Start: the median of the period's first {PERIOD_END_SESSIONS} completed sessions; end: of its last "
        f"{PERIOD_END_SESSIONS} (half of them when\nthere are fewer than {2 * PERIOD_END_SESSIONS}). "
        "From the exoskeleton's sensors; 0° is straight.",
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
    yield "Pain (0 none – 10 worst)", period_change(sessions, lambda s: s.pain), "", 0


def _event_summary(events: list[dict]) -> str:
    if not events:
        return "none"
    actions = Counter(e["action"] for e in events)
    return ", ".join(f"{actions[a]} {a}" for a in ("warn", "hold", "release", "disable") if actions[a])


def _blank(ax, message: str) -> None:
    """An empty plot says why instead of drawing axes with no data on them."""
    ax.axis("off")
    ax.text(0.5, 0.5, message, ha="center", va="center", fontsize=14, transform=ax.transAxes)


def _trends_page(data: ExportData, zone: ZoneInfo) -> plt.Figure:
    sessions = data.tables["sessions"]
    title = (
        "Range of motion per session (dots) and weekly median (lines)\n"
        "0° is straight; above 0 the joint is bent, below 0 hyperextended"
    )
    if not sessions:
        fig = plt.figure(figsize=A4)
        fig.suptitle(title, fontsize=13, weight="bold")
        _blank(fig.add_axes((0.1, 0.1, 0.8, 0.8)), "No sessions in this period")
        return fig
    fig, axes = plt.subplots(4, 1, figsize=A4, sharex=True, constrained_layout=True)
    fig.suptitle(title, fontsize=13, weight="bold")
    times = [_local(s["started_at"], zone) for s in sessions]
    for ax, joint in zip(axes[: len(JOINTS)], JOINTS, strict=True):  # the last axes is the total's
        for key, colour, label in (
            (f"{joint}_flexion_max_deg", "tab:blue", "maximum flexion"),
            (f"{joint}_extension_min_deg", "tab:orange", "maximum extension (lowest angle)"),
        ):
            points = [(t, s[key]) for t, s in zip(times, sessions, strict=True) if s[key] is not None]
            if points:
                ax.plot([p[0] for p in points], [p[1] for p in points], "o", ms=2.5, color=colour, alpha=0.35)
            weeks, values = _weekly(sessions, key, zone)
            ax.plot(weeks, values, "-", color=colour, lw=2, label=label)
        ax.axhline(0, color="0.5", lw=0.8, ls="--")
        ax.set_ylabel("degrees")
        ax.set_title(JOINT_TITLES[joint], loc="left", fontsize=11)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="center right", fontsize=8)
    ax = axes[3]
    points = [
        (t, s["total_passive_motion_deg"])
        for t, s in zip(times, sessions, strict=True)
        if s["total_passive_motion_deg"] is not None
    ]
    if points:
        ax.plot([p[0] for p in points], [p[1] for p in points], "o", ms=2.5, color="tab:green", alpha=0.35)
    weeks, values = _weekly(sessions, "total_passive_motion_deg", zone)
    ax.plot(weeks, values, "-", color="tab:green", lw=2, label="total passive motion")
    ax.set_ylabel("degrees")
    ax.set_title(
        "Total passive motion, device-assisted (MCP + PIP + DIP flexion − extension deficits)", loc="left", fontsize=11
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(ax.xaxis.get_major_locator()))
    ax.set_xlabel(f"session start ({zone.key})")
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
    pain = fig.add_axes((0.1, 0.06, 0.85, 0.16))
    points = [(_local(s["started_at"], zone), s["pain"]) for s in sessions if s["pain"] is not None]
    if not points:
        _blank(pain, "No pain reported in this period" if sessions else "No sessions in this period")
    else:
        pain.plot([p[0] for p in points], [p[1] for p in points], "o", ms=2.5, color="tab:red", alpha=0.4)
        weeks, values = _weekly(sessions, "pain", zone)
        pain.plot(weeks, values, "-", color="tab:red", lw=2, label="weekly median")
        pain.legend(loc="upper right", fontsize=8)
        pain.xaxis.set_major_formatter(mdates.ConciseDateFormatter(pain.xaxis.get_major_locator()))
        pain.set_ylim(-0.5, 10.5)
        pain.set_ylabel("pain (0–10)")
        pain.grid(True, alpha=0.3)
    pain.set_title("Pain reported after each session (0 none, 10 worst)", loc="left", fontsize=11)
    return fig


def _event_pages(data: ExportData, zone: ZoneInfo) -> Iterator[plt.Figure]:
    """A count of every event by check and action, then a table of those that stopped the motion."""
    events = data.tables["safety_events"]
    started = {s["id"]: s["started_at"] for s in data.tables["sessions"]}
    counts = Counter((e["reason"], e["action"]) for e in events)
    rows = [
        [
            (_local(started[e["session_id"]], zone) + timedelta(seconds=e["t_s"])).strftime("%Y-%m-%d %H:%M"),
            str(e["session_id"]),
            e["reason"],
            e["action"],
            _wrap(e["message"], 80),
        ]
        for e in events
        if e["action"] != "warn"
    ]
    shown = 0
    for number in range(MAX_EVENT_PAGES):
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
            fig.text(0.06, y, "All events by check and action:", fontsize=10)
            y -= 0.022
            for (reason, action), count in sorted(counts.items(), key=lambda item: (-item[1], item[0])) or [
                (("none", ""), 0)
            ]:
                fig.text(
                    0.08, y, f"{count:5d} × {reason} → {action}" if count else "none", fontsize=9, family="monospace"
                )
                y -= 0.018
            y -= 0.015
            fig.text(
                0.06,
                y,
                "Events that held, released or disabled the exoskeleton (warnings are counted above only):",
                fontsize=10,
            )
            y -= 0.015
        capacity = int((y - 0.06) / EVENT_ROW_HEIGHT) - 1
        page = rows[shown : shown + capacity]
        shown += len(page)
        if page:
            height = EVENT_ROW_HEIGHT * (len(page) + 1)
            _table(
                fig,
                (0.06, y - height, 0.9, height),
                page,
                ["time", "session", "check", "action", "what happened"],
                [0.15, 0.07, 0.13, 0.07, 0.58],
                fontsize=7,
            )
        elif number == 0:
            fig.text(0.08, y - 0.02, "none", fontsize=9)
        last = shown >= len(rows) or number == MAX_EVENT_PAGES - 1
        if last and shown < len(rows):
            fig.text(0.06, 0.03, f"… and {len(rows) - shown} more: see the CSV or JSON export.", fontsize=9)
        yield fig
        if last:
            return


def _table(fig, box, rows: list[list[str]], header: list[str], widths: list[float], fontsize: float) -> None:
    """A plain table filling `box` (figure coordinates), bold header, light rules."""
    axes = fig.add_axes(box)
    axes.axis("off")
    table = axes.table(cellText=rows, colLabels=header, cellLoc="left", colWidths=widths, bbox=(0, 0, 1, 1))
    table.auto_set_font_size(False)
    table.set_fontsize(fontsize)
    for (row, _), cell in table.get_celld().items():
        cell.set_edgecolor("0.82")
        if row == 0:
            cell.set_text_props(weight="bold")


def _wrap(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def report_pages(data: ExportData) -> Iterator[plt.Figure]:
    """The report's pages in order; whoever takes one closes it."""
    zone = ZoneInfo(data.timezone)
    yield _summary_page(data, zone)
    yield _trends_page(data, zone)
    yield _adherence_page(data, zone)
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
