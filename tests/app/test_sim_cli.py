"""`exo-session sim` as a user runs it, through `app.cli.main` in this process (tests/cli.py)."""

import json
import subprocess

import pytest

from tests.cli import run_cli
from tests.emulated_rigs import EXO


def run_json(capsys, *args):
    result = run_cli(capsys, "sim", *args, "--json")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_json_has_the_metrics_and_equal_length_series(capsys):
    out = run_json(capsys, "--controller", "pi", "--signal", "ramp")
    for key in (
        "mean_abs_error",
        "mean_abs_error_vs_desired",
        "lag_s",
        "max_overshoot",
        "final_value",
        "settling_time_s",
    ):
        assert key in out["metrics"]
    series = out["series"]
    assert set(series) == {"t", "desired", "strain", "u"}
    assert len({len(v) for v in series.values()}) == 1 and len(series["t"]) == 2000
    assert 0.3 <= out["metrics"]["lag_s"] <= 1.5
    assert out["report_table_3_mean_abs_error"] == 0.0137


def test_mrac_json_carries_the_reference_model(capsys):
    out = run_json(capsys, "--controller", "mrac", "--signal", "sine", "--trials", "3", "--seed", "4")
    assert len(out["series"]["reference"]) == len(out["series"]["t"]) == 4000
    assert out["metrics_std"]["mean_abs_error"] > 0
    assert set(out["series_std"]) == {"strain", "u", "reference"}


def test_gains_change_the_result(capsys):
    slow = run_json(capsys, "--signal", "ramp", "--kp", "1.0")["metrics"]["lag_s"]
    fast = run_json(capsys, "--signal", "ramp", "--kp", "4.0")["metrics"]["lag_s"]
    assert slow > fast


def test_plot_and_csv_files(tmp_path, capsys):
    png, csv_path = tmp_path / "pi.png", tmp_path / "pi.csv"
    assert run_cli(capsys, "sim", "--trials", "2", "--plot", png, "--csv", csv_path).returncode == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "t_s,desired,strain,u,strain_std,u_std"
    assert len(lines) == 2001
    assert not list(tmp_path.glob("*.partial*"))


def test_all_prints_a_table_beside_table_3_and_writes_nine_plots(tmp_path, capsys):
    result = run_cli(capsys, "sim", "--all", "--out-dir", tmp_path / "plots")
    assert result.returncode == 0
    out = result.stdout
    assert "Table 3" in out
    for value in ("0.0102", "0.0034", "0.0137", "0.0045", "0.0197", "0.0106"):
        assert value in out
    assert [line.split()[1] for line in out.splitlines()[2:11]] == ["PI", "MRAC", "HYBRID"] * 3
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(
        f"{c}-{s}.png" for c in ("pi", "mrac", "hybrid") for s in ("step", "ramp", "sine")
    )


def test_all_draws_the_same_plots_and_table_in_one_process_as_in_several(tmp_path, capsys):
    """With workers the plots are drawn in the pool's processes as batches end; the files must be
    those this process draws itself, byte for byte, and the table the same."""
    outputs = {}
    for workers in ("1", "2"):
        result = run_cli(capsys, "sim", "--all", "--trials", "2", "--workers", workers, "--out-dir", tmp_path / workers)
        assert result.returncode == 0, result.stderr
        table = result.stdout.split("\nplots: ")[0]
        outputs[workers] = table, {p.name: p.read_bytes() for p in (tmp_path / workers).iterdir()}
    (table_1, plots_1), (table_2, plots_2) = outputs["1"], outputs["2"]
    assert table_1 == table_2 and "HYBRID" in table_1
    assert len(plots_1) == 9 and plots_1 == plots_2
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" for png in plots_1.values())


def test_hybrid_tracks_the_ramp_where_pi_lags(capsys):
    hybrid = run_json(capsys, "--controller", "hybrid", "--signal", "ramp")
    pi = run_json(capsys, "--controller", "pi", "--signal", "ramp")
    assert hybrid["metrics"]["lag_s"] < 0.05 < 0.3 < pi["metrics"]["lag_s"]
    assert hybrid["metrics"]["mean_abs_error_vs_desired"] < pi["metrics"]["mean_abs_error_vs_desired"] / 10
    assert hybrid["parameters"]["kp"] == 10.0 and "reference" not in hybrid["series"]


def test_a_plant_gain_error_reaches_the_plant_not_the_controller(capsys):
    exact = run_json(capsys, "--controller", "pi", "--signal", "ramp")
    weak = run_json(capsys, "--controller", "pi", "--signal", "ramp", "--plant-gain", "0.7")
    assert weak["plant_gain"] == 0.7
    assert weak["metrics"]["lag_s"] > exact["metrics"]["lag_s"]  # PI's loop gain fell by 30 %


@pytest.mark.parametrize(
    "args, names",
    [
        (["--trials", "-3"], "--trials"),
        (["--trials", "many"], "--trials"),
        (["--controller", "pid"], "--controller"),
        (["--kp", "nan"], "--kp"),
        (["--ki", "inf"], "--ki"),
        (["--amplitude", "0.6"], "--amplitude"),
        (["--amplitude", "nan"], "--amplitude"),
        (["--plot", "/no/such/folder/x.png"], "--plot"),
        (["--all", "--csv", "x.csv"], "--all"),
        (["--plant-gain", "0"], "--plant-gain"),
        (["--plant-gain", "nan"], "--plant-gain"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_the_problem(args, names, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    result = run_cli(capsys, "sim", *args)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_help_shows_the_commands_and_the_patient_app_options():
    """The installed `exo-session` script itself, in a process of its own: the one test here of
    the entry point that every other test reaches through `app.cli.main`."""
    result = subprocess.run([EXO, "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert all(word in result.stdout for word in ("sim", "therapist", "--patient", "--demo", "--speed"))


def test_no_subcommand_on_a_fresh_install_opens_the_patient_apps_first_start(capsys, monkeypatch):
    """An empty record in the private data folder: no patient, no clinic link, so the enrolment screen."""
    from app.tui.patient_app import PatientApp

    started: list[PatientApp] = []
    monkeypatch.setattr(PatientApp, "run", lambda self, *a, **k: started.append(self))
    result = run_cli(capsys)
    assert (result.returncode, result.stderr) == (0, "")
    (app,) = started
    assert app.handle is None and app.first_start == "enrol"
