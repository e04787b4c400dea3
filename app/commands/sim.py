"""`exo-session sim`: the report's control experiments on the simulated linear test bed."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import asdict
from pathlib import Path

from app import exit_codes
from app.arguments import UsageError
from app.output import check_output_path, write_text_output
from app.worker_signals import command_pool, workers_end_with_the_command
from exo_driver.controllers import HybridGains
from exo_driver.testbed.batch import run_experiments
from exo_driver.testbed.experiments import (
    CONTROLLERS,
    REPORT_TABLE_3,
    SIGNALS,
    ExperimentConfig,
    ExperimentResult,
    plant_options,
)
from exo_driver.testbed.linear_test_bed import LinearTestBed
from exo_driver.testbed.robustness import run_all, usable_cores


def run(args: argparse.Namespace) -> int:
    if args.all and (args.plot or args.csv):
        raise UsageError(
            "exo-session sim: --all writes its plots into --out-dir; --plot and --csv go with one experiment"
        )
    configs = _configs(args)
    _check_amplitude(configs[0], args.amplitude)
    if args.all:
        return _run_all(args, configs)
    _check_outputs(args)
    (result,) = run_experiments(configs)
    if args.plot:
        from app.report_figures import plot_experiment

        plot_experiment(result, args.plot)
    if args.csv:
        write_series_csv(result, args.csv)
    if args.json:
        json.dump(experiment_json(result, with_series=True), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_table([result]))
    return exit_codes.OK


def _configs(args: argparse.Namespace) -> list[ExperimentConfig]:
    common = {
        "trials": args.trials,
        "seed": args.seed,
        "kp": args.kp,
        "ki": args.ki,
        "anti_windup": args.anti_windup,
        "mrac_initial_gains": args.mrac_gains,
        "friction": args.friction,
        "amplitude": args.amplitude,
        "hanging_load_n": args.load,
        "plant_gain_scale": args.plant_gain,
    }
    if not args.all:
        return [ExperimentConfig(controller=args.controller, signal=args.signal, **common)]
    return [ExperimentConfig(controller=c, signal=s, **common) for s in SIGNALS for c in CONTROLLERS]


def _check_outputs(args: argparse.Namespace) -> None:
    """Refuse an unusable --plot or --csv before the experiment runs (their trials can take minutes)."""
    if args.plot:
        from app.report_figures import check_plot_name

        check_plot_name(args.plot)
        check_output_path(args.plot, "--plot")
    if args.csv:
        check_output_path(args.csv, "--csv")


def _check_amplitude(config: ExperimentConfig, amplitude: float) -> None:
    fam = LinearTestBed(plant_options(config, None)).fam
    if not 0.0 < amplitude < fam.max_strain:  # also rejects NaN
        raise UsageError(
            f"exo-session sim: argument --amplitude: strain {amplitude:g} is outside the {fam.name} model's "
            f"range (0, {fam.max_strain:.3f}), its maximum contraction"
        )


def _run_all(args: argparse.Namespace, configs: list[ExperimentConfig]) -> int:
    args.out_dir.mkdir(parents=True, exist_ok=True)
    paths = [args.out_dir / f"{c.controller}-{c.signal}.png" for c in configs]
    for path in paths:  # refused now rather than after the trials
        check_output_path(path, "--out-dir")
    workers = args.workers or usable_cores()
    with workers_end_with_the_command(), command_pool(workers) as pool:  # one pool: trials and plots
        plots = []

        def draw(indices: list[int], done: list[ExperimentResult]) -> None:
            """Each batch's plots as it ends, beside the trials still running (the long sine ones)."""
            for index, result in zip(indices, done, strict=True):
                if pool is None:
                    _plot(result, paths[index])
                else:
                    plots.append(pool.submit(_plot, result, paths[index]))

        results = run_all(configs, workers, pool=pool, on_batch=draw)
        for plot in plots:
            plot.result()  # an unwritable plot raises here, as it would have in this process
    if args.json:
        json.dump(
            {"experiments": [experiment_json(r, with_series=False) for r in results]}, sys.stdout, allow_nan=False
        )
        sys.stdout.write("\n")
    else:
        print(format_table(results))
        print(
            f"\nplots: {', '.join(str(args.out_dir / f'{r.config.controller}-{r.config.signal}.png') for r in results)}"
        )
    return exit_codes.OK


def _plot(result: ExperimentResult, path: Path) -> None:
    from app.report_figures import plot_experiment

    plot_experiment(result, path, "--out-dir")


def experiment_json(result: ExperimentResult, with_series: bool) -> dict:
    c = result.config
    out: dict = {
        "controller": c.controller,
        "signal": c.signal,
        "trials": c.trials,
        "seed": c.seed,
        "friction": c.friction,
        "load_n": c.hanging_load_n,
        "plant_gain": c.plant_gain_scale,
        "amplitude": c.amplitude,
        "parameters": controller_parameters(c),
        "metrics": result.metrics,
        "metrics_std": result.metrics_std,
        "report_table_3_mean_abs_error": REPORT_TABLE_3.get((c.controller, c.signal)),
    }
    if with_series:
        out["series"] = {k: [round(float(v), 6) for v in values] for k, values in result.mean_series().items()}
        if c.trials > 1:
            out["series_std"] = {
                k: [round(float(v), 6) for v in values]
                for k, values in result.std_series().items()
                if k not in ("t", "desired")
            }
    return out


def controller_parameters(config: ExperimentConfig) -> dict:
    if config.controller == "pi":
        return {"kp": config.kp, "ki": config.ki, "anti_windup": config.anti_windup}
    if config.controller == "mrac":
        return {"initial_gains": config.mrac_initial_gains}
    return asdict(HybridGains())


def write_series_csv(result: ExperimentResult, path: Path) -> None:
    mean, std = result.mean_series(), result.std_series()
    columns = [k for k in ("t", "desired", "strain", "u", "reference") if k in mean]
    header = ["t_s" if k == "t" else k for k in columns]
    spread = [k for k in ("strain", "u") if result.config.trials > 1]
    header += [f"{k}_std" for k in spread]

    def write(out) -> None:
        writer = csv.writer(out)
        writer.writerow(header)
        for i in range(len(mean["t"])):
            writer.writerow([f"{mean[k][i]:.6g}" for k in columns] + [f"{std[k][i]:.6g}" for k in spread])

    write_text_output(path, write, "--csv")


def format_table(results: list[ExperimentResult]) -> str:
    def cell(value, digits=4):
        return "—" if value is None else f"{value:.{digits}f}"

    rows = [
        (
            "signal",
            "controller",
            "|e| ours",
            "Table 3",
            "|e| vs desired",
            "lag s",
            "overshoot",
            "final",
            "settle s",
            "reversals",
        )
    ]
    for r in results:
        m, c = r.metrics, r.config
        rows.append(
            (
                c.signal,
                c.controller.upper(),
                cell(m["mean_abs_error"]),
                cell(REPORT_TABLE_3.get((c.controller, c.signal))),
                cell(m["mean_abs_error_vs_desired"]),
                cell(m["lag_s"], 2),
                cell(m["max_overshoot"]),
                cell(m["final_value"]),
                cell(m["settling_time_s"], 2),
                cell(r.worst("excess_reversals"), 0),
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(v.ljust(w) if i < 2 else v.rjust(w) for i, (v, w) in enumerate(zip(row, widths, strict=True)))
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    note = (
        "|e|: mean absolute tracking error, PI and HYBRID against the desired strain, MRAC against its reference "
        "model (as Table 3); lag: step, time to half the step; ramp and sine, best-aligning delay; reversals: "
        "the most reversals of direction the desired strain does not have, in any trial (2 or more: oscillating)."
    )
    return "\n".join(lines) + "\n" + note
