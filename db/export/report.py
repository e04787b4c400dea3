"""A PDF report for the clinician: summary, range-of-motion trends, adherence calendar, safety events.

Written with matplotlib's PdfPages with fixed metadata (no creation date), so the same record
gives the same bytes. Times are shown in the patient's schedule time zone.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from datetime import date, datetime, timedelta
from statistics import median
from typing import Any, BinaryIO
from zoneinfo import ZoneInfo

import matplotlib

matplotlib.use("Agg")
import matplotlib.dates as mdates  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from db.export.collect import ExportData  # noqa: E402
from db.progress import TAM_NORM_DEG  # noqa: E402
from protocols.records import JOINTS  # noqa: E402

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


def _zone(data: ExportData) -> ZoneInfo:
    zones = [a["timezone"] for a in data.tables["assignments"]]
    return ZoneInfo(zones[-1] if zones else "UTC")


def _local(text: str, zone: ZoneInfo) -> datetime:
    return datetime.fromisoformat(text).astimezone(zone).replace(tzinfo=None)


def _fmt(value: float | None, unit: str = "°", digits: int = 0) -> str:
    if value is None:
        return "—"
    text = f"{value:.{digits}f}"
    return (text[1:] if text.startswith("-") and float(text) == 0 else text) + unit


def _change(first: float | None, last: float | None, unit: str = "°", digits: int = 0) -> str:
    if first is None or last is None:
        return "—"
    text = _fmt(last - first, unit, digits)
    return text if text.startswith(("-", "0")) else "+" + text


def _weekly(sessions: list[dict], key: str, zone: ZoneInfo) -> tuple[list[datetime], list[float]]:
    """Median of a per-session figure per ISO week, placed at the week's Thursday."""
    weeks: dict[date, list[float]] = defaultdict(list)
    for s in sessions:
        if s[key] is None:
            continue
        day = _local(s["started_at"], zone).date()
        weeks[day - timedelta(days=day.weekday())].append(s[key])
    days = sorted(weeks)
    return [datetime.combine(d + timedelta(days=3), datetime.min.time()) for d in days], [median(weeks[d]) for d in days]


def _first_last(sessions: list[dict], key: str) -> tuple[float | None, float | None]:
    values = [s[key] for s in sessions if s[key] is not None]
    if not values:
        return None, None
    n = max(1, min(5, len(values) // 4 or 1))
    return median(values[:n]), median(values[-n:])


def _summary_page(pdf: PdfPages, data: ExportData, zone: ZoneInfo) -> None:
    patient = data.tables["patient"][0]
    sessions = data.tables["sessions"]
    schedule = data.tables["schedule"]
    fig = plt.figure(figsize=A4)
    fig.text(0.08, 0.95, "Tendon-glide therapy report", fontsize=20, weight="bold")
    shown_end = (data.end - timedelta(days=1)).date()
    lines = [
        ("Patient", patient["name"] or "(de-identified)"),
        ("Identifier", patient["identifier"]),
        ("Birth date", patient["birth_date"] or "—"),
        ("Affected hand", patient["affected_hand"] or "—"),
        ("Period", f"{data.start.date().isoformat()} to {shown_end.isoformat()}" + (" (dates shifted)" if data.deidentified else "")),
        ("Protocols", ", ".join(f"{p['name']} v{p['version']}" for p in data.tables["protocol_versions"]) or "—"),
        ("Times shown in", str(zone)),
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
    status_text = ", ".join(f"{statuses[k]} {k}" for k in ("completed", "stopped", "tripped", "interrupted", "recording") if statuses[k])
    for label, value in [
        ("Sessions", f"{len(sessions)}" + (f" ({status_text})" if status_text else "")),
        ("Adherence", f"{done} of the {decided} sessions due so far done ({100 * done / decided:.0f} %)" if decided else "no session due yet"),
        ("Safety events", _event_summary(data.tables["safety_events"])),
    ]:
        fig.text(0.08, y, label, fontsize=11, color="0.35")
        fig.text(0.30, y, value, fontsize=11, wrap=True)
        y -= 0.027
    y -= 0.02
    fig.text(0.08, y, "Range of motion: start of the period → end of the period", fontsize=14, weight="bold")
    y -= 0.02
    fig.text(0.08, y, "Median of the first and of the last sessions (up to 5 each), from the exoskeleton's sensors; "
             "0° is straight.", fontsize=9, color="0.35")
    rows = [["", "start", "end", "change"]]
    for joint in JOINTS:
        first, last = _first_last(sessions, f"{joint}_flexion_max_deg")
        rows.append([f"{joint.upper()} flexion (largest angle)", _fmt(first), _fmt(last), _change(first, last)])
        deficits = [{"d": None if s[f"{joint}_extension_min_deg"] is None else max(0.0, s[f"{joint}_extension_min_deg"])}
                    for s in sessions]
        first, last = _first_last(deficits, "d")
        rows.append([f"{joint.upper()} extension deficit (0° = straight)", _fmt(first), _fmt(last), _change(first, last)])
    for label, key, unit, digits in (("TAM (ASSH norm 260°)", "tam_deg", "°", 0),
                                     ("Tracking error (mean |measured − target|)", "tracking_error_deg", "°", 1),
                                     ("Pain (0 none – 10 worst)", "pain", "", 0)):
        first, last = _first_last(sessions, key)
        rows.append([label, _fmt(first, unit, digits), _fmt(last, unit, digits), _change(first, last, unit, digits)])
    _table(fig, (0.08, y - 0.04 - 0.026 * len(rows), 0.84, 0.026 * len(rows)), rows[1:], rows[0],
           [0.52, 0.16, 0.16, 0.16], fontsize=10)
    fig.text(0.08, 0.04, "TAM: total active motion (American Society for Surgery of the Hand): the sum of MCP, PIP\n"
             "and DIP flexion minus their extension deficits. Definitions: docs/record.md of exo-session.",
             fontsize=8, color="0.4")
    pdf.savefig(fig)
    plt.close(fig)


def _event_summary(events: list[dict]) -> str:
    if not events:
        return "none"
    actions = Counter(e["action"] for e in events)
    return ", ".join(f"{actions[a]} {a}" for a in ("warn", "hold", "release", "disable") if actions[a])


def _trends_page(pdf: PdfPages, data: ExportData, zone: ZoneInfo) -> None:
    sessions = data.tables["sessions"]
    fig, axes = plt.subplots(4, 1, figsize=A4, sharex=True, constrained_layout=True)
    fig.suptitle("Range of motion per session (dots) and weekly median (lines)\n"
                 "0° is straight; above 0 the joint is bent, below 0 hyperextended", fontsize=13, weight="bold")
    times = [_local(s["started_at"], zone) for s in sessions]
    for ax, joint in zip(axes, JOINTS):
        for key, colour, label in ((f"{joint}_flexion_max_deg", "tab:blue", "maximum flexion"),
                                   (f"{joint}_extension_min_deg", "tab:orange", "maximum extension (lowest angle)")):
            points = [(t, s[key]) for t, s in zip(times, sessions) if s[key] is not None]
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
    points = [(t, s["tam_deg"]) for t, s in zip(times, sessions) if s["tam_deg"] is not None]
    if points:
        ax.plot([p[0] for p in points], [p[1] for p in points], "o", ms=2.5, color="tab:green", alpha=0.35)
    weeks, values = _weekly(sessions, "tam_deg", zone)
    ax.plot(weeks, values, "-", color="tab:green", lw=2, label="TAM")
    ax.axhline(TAM_NORM_DEG, color="0.3", lw=1, ls=":", label="ASSH norm 260°")
    ax.set_ylim(top=TAM_NORM_DEG + 15)
    ax.set_ylabel("degrees")
    ax.set_title("Total active motion (MCP + PIP + DIP flexion − extension deficits)", loc="left", fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(ax.xaxis.get_major_locator()))
    if not sessions:
        fig.text(0.5, 0.5, "No sessions in this period", ha="center", fontsize=14)
    pdf.savefig(fig)
    plt.close(fig)


def _adherence_page(pdf: PdfPages, data: ExportData, zone: ZoneInfo) -> None:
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
        calendar.set_xticks(range(0, weeks, step),
                            [(first + timedelta(weeks=w)).strftime("%d %b\n%Y") for w in range(0, weeks, step)], fontsize=8)
        calendar.set_title("Scheduled sessions done per day (white: no session due, or the day is not over)",
                           loc="left", fontsize=11)
        calendar.legend(handles=[Patch(color=c, label=label) for c, label in zip(CALENDAR_COLOURS, CALENDAR_LABELS)],
                        loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, fontsize=9, frameon=False)
    else:
        calendar.axis("off")
        calendar.text(0.5, 0.5, "No schedule in this period", ha="center", fontsize=14)
    weekly = fig.add_axes((0.1, 0.29, 0.85, 0.16))
    rows = data.tables["adherence"]
    if rows:
        weekly.bar(range(len(rows)), [100 * (r["adherence"] or 0) for r in rows], color="tab:green")
        step = max(1, len(rows) // 12)
        weekly.set_xticks(range(0, len(rows), step), [r["iso_week"].replace("-", "\n") for r in rows][::step], fontsize=7)
        weekly.set_ylim(0, 105)
    weekly.set_ylabel("% done")
    weekly.set_title("Adherence per ISO week (done of those due so far)", loc="left", fontsize=11)
    weekly.grid(True, axis="y", alpha=0.3)
    pain = fig.add_axes((0.1, 0.06, 0.85, 0.16))
    points = [(_local(s["started_at"], zone), s["pain"]) for s in sessions if s["pain"] is not None]
    if points:
        pain.plot([p[0] for p in points], [p[1] for p in points], "o", ms=2.5, color="tab:red", alpha=0.4)
        weeks, values = _weekly(sessions, "pain", zone)
        pain.plot(weeks, values, "-", color="tab:red", lw=2, label="weekly median")
        pain.legend(loc="upper right", fontsize=8)
        pain.xaxis.set_major_formatter(mdates.ConciseDateFormatter(pain.xaxis.get_major_locator()))
    pain.set_ylim(-0.5, 10.5)
    pain.set_ylabel("pain (0–10)")
    pain.set_title("Pain reported after each session (0 none, 10 worst)", loc="left", fontsize=11)
    pain.grid(True, alpha=0.3)
    pdf.savefig(fig)
    plt.close(fig)


def _event_pages(pdf: PdfPages, data: ExportData, zone: ZoneInfo) -> None:
    """A count of every event by check and action, then a table of those that stopped the motion."""
    events = data.tables["safety_events"]
    started = {s["id"]: s["started_at"] for s in data.tables["sessions"]}
    counts = Counter((e["reason"], e["action"]) for e in events)
    rows = [[(_local(started[e["session_id"]], zone) + timedelta(seconds=e["t_s"])).strftime("%Y-%m-%d %H:%M"),
             str(e["session_id"]), e["reason"], e["action"], _wrap(e["message"], 80)]
            for e in events if e["action"] != "warn"]
    shown = 0
    for number in range(MAX_EVENT_PAGES):
        fig = plt.figure(figsize=A4)
        fig.text(0.06, 0.95, "Safety events" + (f" (continued, page {number + 1})" if number else ""), fontsize=14, weight="bold")
        y = 0.91
        if number == 0:
            fig.text(0.06, y, "All events by check and action:", fontsize=10)
            y -= 0.022
            for (reason, action), count in sorted(counts.items(), key=lambda item: (-item[1], item[0])) or [(("none", ""), 0)]:
                fig.text(0.08, y, f"{count:5d} × {reason} → {action}" if count else "none", fontsize=9, family="monospace")
                y -= 0.018
            y -= 0.015
            fig.text(0.06, y, "Events that held, released or disabled the exoskeleton (warnings are counted above only):",
                     fontsize=10)
            y -= 0.015
        capacity = int((y - 0.06) / EVENT_ROW_HEIGHT) - 1
        page = rows[shown:shown + capacity]
        shown += len(page)
        if page:
            height = EVENT_ROW_HEIGHT * (len(page) + 1)
            _table(fig, (0.06, y - height, 0.9, height), page, ["time", "session", "check", "action", "what happened"],
                   [0.15, 0.07, 0.13, 0.07, 0.58], fontsize=7)
        elif number == 0:
            fig.text(0.08, y - 0.02, "none", fontsize=9)
        last = shown >= len(rows) or number == MAX_EVENT_PAGES - 1
        if last and shown < len(rows):
            fig.text(0.06, 0.03, f"… and {len(rows) - shown} more: see the CSV or JSON export.", fontsize=9)
        pdf.savefig(fig)
        plt.close(fig)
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


def write_report(data: ExportData, out: BinaryIO) -> None:
    zone = _zone(data)
    metadata: dict[str, Any] = {"Title": "Tendon-glide therapy report", "Creator": "exo-session",
                                "CreationDate": None, "ModDate": None}
    with PdfPages(out, metadata=metadata) as pdf:
        _summary_page(pdf, data, zone)
        _trends_page(pdf, data, zone)
        _adherence_page(pdf, data, zone)
        _event_pages(pdf, data, zone)
