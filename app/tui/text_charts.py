"""Unicode charts for the apps: joint angles over time, one value per session as bars.

Plain text, no plotting library: the terminal shows them as they are, the snapshot tests
compare them exactly, and the patient app starts fast.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

BARS = " ▁▂▃▄▅▆▇█"
JOINT_MARKS = {"mcp": "M", "pip": "P", "dip": "D"}


def bar_row(values: Sequence[float | None], high: float) -> str:
    """One character per value, a bar of height value / high; a missing value is '·'."""
    out = []
    for value in values:
        if value is None or not math.isfinite(value):
            out.append("·")
            continue
        share = min(1.0, max(0.0, value / high)) if high > 0 else 0.0
        out.append(BARS[max(1, round(share * (len(BARS) - 1)))])
    return "".join(out)


def trajectory_plot(
    t_s: np.ndarray,
    targets_deg: np.ndarray,
    width: int = 72,
    height: int = 12,
    top_deg: float = 100.0,
    joints: Sequence[str] = ("mcp", "pip", "dip"),
) -> str:
    """The three joints' targets over time as letters on a grid (M, P, D; '*' where they meet).

    Each column is the mean over its share of the session; rows are degrees from 0 (bottom)
    to `top_deg`. The axis says the angle and the time.
    """
    n = len(t_s)
    if n == 0:
        return ""
    grid = [[" "] * width for _ in range(height)]
    edges = np.linspace(0, n, width + 1).astype(int)
    for column in range(width):
        lo, hi = edges[column], max(edges[column + 1], edges[column] + 1)
        for j, joint in enumerate(joints):
            value = float(np.mean(targets_deg[lo:hi, j]))
            row = height - 1 - min(height - 1, max(0, round(value / top_deg * (height - 1))))
            cell = grid[row][column]
            grid[row][column] = JOINT_MARKS[joint] if cell == " " else "*"
    label_width = 5
    lines = []
    for r, cells in enumerate(grid):
        degrees = top_deg * (height - 1 - r) / (height - 1)
        label = f"{degrees:>3.0f}°" if r in (0, height // 2, height - 1) else ""
        lines.append(f"{label:>{label_width}}│" + "".join(cells))
    duration = float(t_s[-1])
    end_label = f"{int(duration // 60)}:{int(duration % 60):02d}"
    lines.append(" " * label_width + "└" + "─" * width)
    lines.append(" " * label_width + " 0:00" + end_label.rjust(width - 5))
    return "\n".join(lines)
