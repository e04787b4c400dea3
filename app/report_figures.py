"""Report-style figures (like Figures 23–29): strain against desired on top, effort below."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt
from matplotlib.backends.backend_agg import FigureCanvasAgg

from app.arguments import UsageError
from app.output import write_output
from exo_driver.testbed.experiments import ExperimentResult

#: The file types a plot can be, told by its extension (what matplotlib infers the format from).
PLOT_EXTENSIONS = tuple(f".{kind}" for kind in sorted(FigureCanvasAgg.get_supported_filetypes()))

_NAMES = {"pi": "PI", "mrac": "MRAC", "hybrid": "Hybrid"}
_SIGNAL_NAMES = {"step": "a step of 0.2", "ramp": "a ramp of slope 0.02/s to 0.2", "sine": "0.1(1 − cos 0.1πt)"}


def check_plot_name(path: Path) -> None:
    """A plot's file type is its extension: refuse, before any work, a name without a known one."""
    if path.suffix.lower() not in PLOT_EXTENSIONS:
        raise UsageError(
            f"exo-session sim: argument --plot: {path} does not end in a file type extension; "
            f"use one of {', '.join(PLOT_EXTENSIONS)}"
        )


def plot_experiment(result: ExperimentResult, path: Path, option: str = "--plot") -> Path:
    """Write the figure to `path`, given by `option`, in the file type its extension names."""
    c = result.config
    mean, std = result.mean_series(), result.std_series()
    t = mean["t"]
    banded = c.trials > 1
    # Fixed margins (inches over the 8 x 6.5 figure) that fit the labels: a constrained layout
    # measured every label twice and cost 40 % of the plot.
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    fig.subplots_adjust(left=0.75 / 8, right=1 - 0.1 / 8, bottom=0.45 / 6.5, top=1 - 0.3 / 6.5, hspace=0.06)
    signal = _SIGNAL_NAMES[c.signal] if abs(c.amplitude - 0.2) < 1e-12 else c.signal
    trials = f"mean of {c.trials} trials, ±1 σ shaded" if banded else "noise-free simulation"
    top.set_title(f"{_NAMES.get(c.controller, c.controller)} response to {signal} ({trials})")
    top.plot(t, mean["desired"], "r--", lw=1.6, label="desired $x_d(t)$")
    if "reference" in mean:
        top.plot(t, mean["reference"], color="tab:blue", ls=":", lw=1.8, label="reference model $x_r(t)$")
    top.plot(t, mean["strain"], "k", lw=1.6, label="FAM strain $x(t)$")
    if banded:
        top.fill_between(
            t, mean["strain"] - std["strain"], mean["strain"] + std["strain"], color="0.6", alpha=0.5, lw=0
        )
    top.set_ylabel("strain (m/m)")
    top.set_ylim(min(0.0, float(mean["strain"].min())) - 0.01, max(0.25, float(mean["strain"].max()) + 0.02))
    top.grid(True, alpha=0.4)
    top.legend(loc="lower right")
    bottom.plot(t, mean["u"], color="tab:green", lw=1.2, label="control effort $u(t)$")
    if banded:
        bottom.fill_between(t, mean["u"] - std["u"], mean["u"] + std["u"], color="tab:green", alpha=0.25, lw=0)
    bottom.set_ylim(-1.05, 1.05)
    bottom.set_ylabel("PWM duty")
    bottom.set_xlabel("time (s)")
    bottom.set_xlim(t[0], t[-1])
    bottom.grid(True, alpha=0.4)
    extras = ["friction + 0.53 boost" if c.friction else "friction-free"]
    if c.hanging_load_n:
        extras.append(f"load {c.hanging_load_n:g} N")
    if c.plant_gain_scale != 1.0:
        extras.append(f"plant gain ×{c.plant_gain_scale:g}")
    bottom.legend(loc="upper right", title=", ".join(extras), title_fontsize="small")
    try:
        return write_output(path, lambda out: fig.savefig(out, format=path.suffix[1:].lower(), dpi=110), option)
    finally:
        plt.close(fig)
