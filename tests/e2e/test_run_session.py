"""Whole sessions through `exo-session run`, as a user runs them: the standard protocol as a
program of its own, the rest through `app.cli.main` in this process (tests/cli.py)."""

import csv
import json
import subprocess
from pathlib import Path

import pytest

from tests.cli import run_cli
from tests.emulated_rigs import EXO


def run(capsys, *args):
    return run_cli(capsys, "run", *args)


@pytest.fixture(scope="module")
def standard(tmp_path_factory):
    """The ten-minute standard session, once for the tests that read it, in a process of its own."""
    folder = tmp_path_factory.mktemp("standard")
    result = subprocess.run(
        [
            EXO,
            "run",
            "--protocol",
            "tendon-glide-standard",
            "--fast",
            "--seed",
            "7",
            "--json",
            "--samples",
            str(folder / "samples.csv"),
        ],
        capture_output=True,
        text=True,
    )
    return result, json.loads(result.stdout), folder / "samples.csv"


def test_the_standard_protocol_reaches_every_pose_without_a_trip(standard):
    result, summary, _ = standard
    assert result.returncode == 0, result.stderr
    assert summary["status"] == "completed" and summary["events"] == []
    assert len(summary["steps"]) == 60
    assert all(s["reached"] for s in summary["steps"])
    assert all(s["max_overshoot_deg"] <= 5.0 for s in summary["steps"])
    full = [s for s in summary["steps"] if s["repetition"] > 2 and s["pose"] != "straight-hand"]
    assert {s["pose"] for s in full} == {"hook-fist", "tabletop", "straight-fist", "full-fist"}


def test_the_samples_csv_has_what_the_issue_names_and_the_truth(standard):
    _, summary, path = standard
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [
        "t_s",
        "mcp_deg",
        "pip_deg",
        "dip_deg",
        "mcp_target_deg",
        "pip_target_deg",
        "dip_target_deg",
        "u_proximal",
        "u_distal",
        "true_mcp_deg",
        "true_pip_deg",
        "true_dip_deg",
    ]
    assert float(rows[-1]["t_s"]) == pytest.approx(summary["duration_s"], abs=0.02)
    peak = {j: max(float(r[f"true_{j}_deg"]) for r in rows) for j in ("mcp", "pip", "dip")}
    # The five positions were really made by the simulated finger, and within its limits.
    assert 80 < peak["mcp"] < 90 and 90 < peak["pip"] < 100 and 60 < peak["dip"] < 80


def test_the_simulated_finger_makes_all_five_tendon_glide_positions(standard):
    _, _, path = standard
    with path.open() as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    poses = {
        "straight-hand": (0, 0, 0),
        "hook-fist": (0, 90, 65),
        "tabletop": (85, 0, 0),
        "straight-fist": (85, 90, 5),
        "full-fist": (85, 95, 70),
    }
    for name, pose in poses.items():
        nearest = min(
            max(abs(r[f"true_{j}_deg"] - p) for j, p in zip(("mcp", "pip", "dip"), pose, strict=True)) for r in rows
        )
        assert nearest < 8.0, f"the finger never came within 8° of {name} on every joint"


def test_a_sensor_fault_trips_with_exit_3_and_a_plain_explanation(capsys):
    result = run(capsys, "--protocol", "tendon-glide-standard", "--fast", "--fault", "dropout@30:distal", "--json")
    assert result.returncode == 3
    summary = json.loads(result.stdout)
    assert summary["status"] == "tripped" and summary["trip_reason"] == "missing_sensor"
    event = summary["events"][0]
    assert event["t_s"] == pytest.approx(30.0) and event["action"] == "release" and event["joint"] in ("pip", "dip")
    assert "sensor" in event["message"]


def test_spasticity_that_resists_triggers_reverse_on_load_not_a_fight(capsys):
    result = run(capsys, "--protocol", "tendon-glide-standard", "--fast", "--finger", "spastic", "--json")
    summary = json.loads(result.stdout)
    assert result.returncode == 3
    first = summary["events"][0]
    assert first["reason"] == "reverse_on_load" and first["action"] == "release"
    assert first["values"]["pressure_kpa"] > first["values"]["limit_kpa"]


def test_the_table_output_reads_like_a_report(capsys):
    result = run(capsys, "--protocol", "tendon-glide-gentle", "--fast")
    assert result.returncode == 0
    assert result.stdout.startswith("tendon-glide-gentle v1 on sim: completed after")
    assert "poses reached: 20 of 20" in result.stdout


@pytest.mark.parametrize(
    "name, body, field",
    [
        ("syntax.toml", "name = \n", "line 1"),
        ("nan.toml", None, "overshoot_tolerance_deg"),
        ("negative-hold.toml", None, "steps[0].hold_s"),
        ("min-above-max.toml", None, "range_limits.mcp"),
        ("unknown-pose.toml", None, "steps[0].pose"),
        ("too-many.toml", None, "repetitions"),
        ("beyond-limit.toml", None, "steps[0].targets.pip_deg"),
        ("text.toml", None, "rest_s"),
    ],
)
def test_bad_protocol_files_exit_2_naming_file_and_field_and_nothing_runs(tmp_path, name, body, field, capsys):
    good = (Path(__file__).parents[2] / "protocols" / "builtin" / "tendon-glide-standard.toml").read_text()
    edits = {
        "nan.toml": ("overshoot_tolerance_deg = 5", "overshoot_tolerance_deg = nan"),
        "negative-hold.toml": ('pose = "hook-fist"\nhold_s = 5', 'pose = "hook-fist"\nhold_s = -5'),
        "min-above-max.toml": ("mcp = { min_deg = 0, max_deg = 90 }", "mcp = { min_deg = 0, max_deg = -10 }"),
        "unknown-pose.toml": ('pose = "hook-fist"', 'pose = "claw"'),
        "too-many.toml": ("repetitions = 10", "repetitions = 10000"),
        "beyond-limit.toml": ("targets = { pip_deg = 95 }", "targets = { pip_deg = 105 }"),
        "text.toml": ("rest_s = 10", 'rest_s = "ten"'),
    }
    path = tmp_path / name
    if body is None:
        old, new = edits[name]
        assert old in good
        body = good.replace(old, new, 1)
    path.write_text(body)
    samples = tmp_path / "samples.csv"
    result = run(capsys, "--protocol", str(path), "--fast", "--samples", str(samples))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and field in lines[0], result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert not samples.exists()


def test_a_target_off_the_fingers_path_is_refused_with_the_nearest_on_it(tmp_path, capsys):
    """A partial hook fist (PIP 60° with DIP 40°) is held by the finger as PIP 82°, DIP 0°: one
    tendon bends both joints, the PIP first. Refused before anything moves, saying so."""
    good = (Path(__file__).parents[2] / "protocols" / "builtin" / "tendon-glide-gentle.toml").read_text()
    path = tmp_path / "partial-hook.toml"
    path.write_text(
        good.replace(
            'pose = "tabletop"\nhold_s = 8\ntargets = { mcp_deg = 55 }',
            'pose = "hook-fist"\nhold_s = 8\ntargets = { pip_deg = 60, dip_deg = 40 }',
        )
    )
    result = run(capsys, "--protocol", str(path), "--fast")
    assert result.returncode == 2 and result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"{path}: steps[0].targets: hook-fist asks PIP 60 deg with DIP 40 deg")
    assert "would hold PIP at 82 deg and DIP at 0 deg" in line and "pip_deg = 60, dip_deg = 0" in line


def test_a_plan_the_finger_cannot_make_within_its_limits_does_not_start(tmp_path, capsys):
    """On the path, but the straight fist's PIP 69° lies inside the hard-limit trip of a 70° limit."""
    good = (Path(__file__).parents[2] / "protocols" / "builtin" / "tendon-glide-gentle.toml").read_text()
    path = tmp_path / "near-limit.toml"
    old = "targets = { mcp_deg = 55, pip_deg = 60, dip_deg = 0 }"
    assert old in good
    path.write_text(good.replace(old, "targets = { mcp_deg = 55, pip_deg = 69, dip_deg = 0 }"))
    result = run(capsys, "--protocol", str(path), "--fast")
    assert result.returncode == 2
    assert "not started" in result.stderr and "pip would reach 69.0" in result.stderr


@pytest.mark.parametrize(
    "args, names",
    [
        (["--protocol", "no-such-protocol", "--fast"], "no-such-protocol"),
        (["--protocol", "tendon-glide-standard", "--fault", "melt@3"], "--fault"),
        (["--protocol", "tendon-glide-standard", "--fault", "stuck@soon"], "--fault"),
        (["--protocol", "tendon-glide-standard", "--fault", "stuck@3:thumb"], "--fault"),
        (["--protocol", "tendon-glide-standard", "--rig", "/dev/ttyNOPE", "--fast"], "--fast"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, names, capsys):
    result = run(capsys, *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0] and "Traceback" not in result.stderr


def test_a_rig_that_cannot_be_reached_is_one_line_and_exit_1(capsys):
    result = run(capsys, "--protocol", "tendon-glide-standard", "--rig", "/dev/ttyNOPE")
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "/dev/ttyNOPE" in lines[0] and "Traceback" not in result.stderr
