"""`exo-session compare` as a user runs it: through `app.cli.main` in this process (tests/cli.py),
and the whole step grid as a program of its own."""

import json
import re
import subprocess

import pytest

from app.cli import main
from tests.app.terminal_screen import at_a_terminal, lines_seen, screen
from tests.cli import run_cli
from tests.emulated_rigs import EXO


@pytest.fixture(scope="module")
def step_grid():
    """The whole grid of plants on the step, two trials each: small but complete. In a process of
    its own, as a user runs it: with its default workers `compare` opens a process pool, which
    must not be forked from a test worker (the other tests here ask for --workers 1)."""
    result = subprocess.run(
        [EXO, "compare", "--signal", "step", "--trials", "2", "--json"], capture_output=True, text=True, check=True
    )
    return json.loads(result.stdout)


def test_every_plant_of_the_grid_gets_a_row_with_all_three_controllers(step_grid):
    rows = step_grid["rows"]
    assert len(rows) == 12 and {r["signal"] for r in rows} == {"step"}
    assert rows[0]["condition"] == "no friction" and rows[-1]["condition"] == "friction, gain ×1.3"
    assert any("load 7.58 N" in r["condition"] for r in rows)
    for row in rows:
        for controller in ("pi", "mrac", "hybrid"):
            assert set(row[controller]) == {
                "mean_abs_error_vs_desired",
                "max_overshoot",
                "worst_overshoot",
                "most_excess_reversals",
                "failures",
            }


def test_the_verdicts_tell_mracs_oscillation_from_hybrids_smoothness(step_grid):
    rows = step_grid["rows"]
    assert all("oscillation" in r["mrac"]["failures"] for r in rows)
    assert all(r["hybrid"]["failures"] == [] for r in rows)


def test_the_table_names_the_limits_and_sums_up_after_counting_the_experiments(capsys, monkeypatch):
    terminal = at_a_terminal(monkeypatch)  # at a terminal: progress on stderr
    assert main(["compare", "--signal", "ramp", "--trials", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["condition", "signal", "PI"]
    assert "2 % of the peak" in out and "hybrid passes 12 of 12" in out
    seen = lines_seen(terminal.getvalue())
    assert re.fullmatch(r"\S{30}  0/36 experiments of 2 trials", seen[0]), seen  # at once, then per batch
    assert re.fullmatch(r"\S{30} 36/36 experiments of 2 trials", seen[-1]), seen
    assert screen(terminal.getvalue()) == [""]  # the line is emptied for the table


@pytest.mark.parametrize("args", [["--trials", "1"], ["--signal", "square"], ["--workers", "0"]])
def test_bad_input_exits_2_with_one_line(args, capsys):
    result = run_cli(capsys, "compare", *args)
    assert result.returncode == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and args[0] in result.stderr
