"""`exo-session compare`: PI, MRAC and hybrid over the robustness grid, one table."""

from __future__ import annotations

import argparse
import json
import sys

from app import exit_codes
from app.progress import progress_bar
from app.worker_signals import command_pool, workers_end_with_the_command
from exo_driver.testbed.experiments import CONTROLLERS, SIGNALS, ExperimentResult
from exo_driver.testbed.robustness import conditions, grid_configs, run_all, usable_cores, verdict


def run(args: argparse.Namespace) -> int:
    signals = tuple(s for s in SIGNALS if s in args.signals) if args.signals else SIGNALS
    configs = grid_configs(args.trials, args.seed, signals=signals)
    workers = args.workers or usable_cores()
    with (
        workers_end_with_the_command(),
        command_pool(workers) as pool,
        progress_bar(unit=f"experiments of {args.trials} trials") as show,
    ):
        show(0, len(configs))  # at once: the first batch of experiments takes a while
        results = run_all(configs, workers, lambda done: show(done, len(configs)), pool=pool)
    rows = comparison_rows(results, signals)
    if args.json:
        json.dump({"trials": args.trials, "seed": args.seed, "rows": rows}, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_comparison(rows, args.trials))
    return exit_codes.OK


def comparison_rows(results: list[ExperimentResult], signals: tuple[str, ...] = SIGNALS) -> list[dict]:
    """One row per plant and signal: each controller's error, overshoot, reversals, verdict."""
    by_key = {
        (r.config.friction, r.config.hanging_load_n, r.config.plant_gain_scale, r.config.signal, r.config.controller): r
        for r in results
    }
    rows = []
    for plant in conditions():
        for signal in signals:
            row: dict = {"condition": plant.label, "signal": signal}
            for controller in CONTROLLERS:
                r = by_key.get((plant.friction, plant.hanging_load_n, plant.plant_gain_scale, signal, controller))
                if r is None:
                    continue
                row[controller] = {
                    "mean_abs_error_vs_desired": r.metrics["mean_abs_error_vs_desired"],
                    "max_overshoot": r.metrics["max_overshoot"],
                    "worst_overshoot": r.worst("max_overshoot"),
                    "most_excess_reversals": r.worst("excess_reversals"),
                    "failures": verdict(r),
                }
            if "hybrid" in row and "mrac" in row:
                hybrid, mrac = row["hybrid"], row["mrac"]
                if hybrid["mean_abs_error_vs_desired"] > mrac["mean_abs_error_vs_desired"]:
                    hybrid["failures"].append("error > MRAC")
            rows.append(row)
    return rows


def format_comparison(rows: list[dict], trials: int) -> str:
    controllers = [c for c in CONTROLLERS if c in rows[0]]
    header = ["condition", "signal"]
    for c in controllers:
        name = c.upper()
        header += [f"{name} |e|", "os", "rev", "verdict"]
    table = [header]
    for row in rows:
        cells = [row["condition"], row["signal"]]
        for c in controllers:
            m = row[c]
            cells += [
                f"{m['mean_abs_error_vs_desired']:.4f}",
                f"{m['max_overshoot']:.4f}",
                f"{m['most_excess_reversals']:.0f}",
                ", ".join(m["failures"]) or "ok",
            ]
        table.append(cells)
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = [
        "  ".join(
            v.ljust(w) if i < 2 or header[i] == "verdict" else v.rjust(w)
            for i, (v, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()
        for r in table
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    passed = sum(1 for row in rows if "hybrid" in row and not row["hybrid"]["failures"])
    summary = (
        f"{trials} seeded trials each. |e|: mean absolute error against the desired strain; os: mean over "
        f"trials of the largest overshoot above it (limit 2 % of the peak); rev: most reversals of direction "
        f"the desired strain does not have, in any trial (2 or more: oscillating)."
    )
    if any("hybrid" in row for row in rows):
        summary += f"\nhybrid passes {passed} of {len(rows)}: overshoot, oscillation, and error no higher than MRAC's."
    return "\n".join(lines) + "\n" + summary
