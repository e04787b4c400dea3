"""`exo-session protocol` as a therapist runs it, through `app.cli.main` in this process (tests/cli.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocols import load_protocol_file, resolve_protocol
from tests.cli import Ran, run_cli
from tests.protocols.test_files import EXAMPLE_PROTOCOL


def exo(capsys, *args: str) -> Ran:
    return run_cli(capsys, "protocol", *args)


def test_list_shows_each_builtin_with_version_repetitions_duration_and_description(capsys):
    result = exo(capsys, "list")
    assert result.returncode == 0 and result.stderr == ""
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["name", "version", "repetitions", "duration", "description"]
    standard = next(line for line in lines if line.startswith("tendon-glide-standard"))
    assert standard.split()[1:4] == ["2", "10", "11:31"]
    assert "Five tendon-glide poses" in standard
    assert any(line.startswith("tendon-glide-gentle") for line in lines)


def test_show_prints_the_steps_limits_and_planned_duration(capsys):
    result = exo(capsys, "show", "tendon-glide-gentle")
    assert result.returncode == 0
    out = result.stdout
    assert "planned duration 6:11 (limit 15:00)" in out
    assert "warm-up 3 cycles (25%, 50%, 75% of each tendon's pull, then all of it; the PIP bends first" in out
    assert any(
        line.split()[:7] == ["3", "straight-fist", "55*", "60*", "0*", "55/60/0", "8"] for line in out.splitlines()
    )
    assert any(line.split()[:3] == ["pip", "0", "70"] for line in out.splitlines())


def test_show_says_when_a_transition_is_lengthened_for_the_speed_cap(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text(EXAMPLE_PROTOCOL)
    out = exo(capsys, "show", str(path)).stdout
    assert "(asked 3 s; lengthened for the speed cap)" in out


def test_show_json_is_the_validated_protocol(capsys):
    result = exo(capsys, "show", "tendon-glide-standard", "--json")
    assert result.returncode == 0
    data = json.loads(result.stdout)
    assert data["max_joint_speed_deg_s"] == 30 and data["description"]  # defaults filled in
    assert type(resolve_protocol("tendon-glide-standard")).model_validate(data) == resolve_protocol(
        "tendon-glide-standard"
    )


def test_validate_a_good_file(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text(EXAMPLE_PROTOCOL)
    result = exo(capsys, "validate", str(path))
    assert result.returncode == 0
    # by hand: the hook fist (PIP 95, DIP 65) at 30 deg/s peak takes 1.875 * 95 / 30 = 5.94 s each way at
    # full range; the two warm-up cycles pull the tendon 1/3 and 2/3 of the way, the PIP alone to 43.5
    # and 87 deg (3 s as asked, then 5.44 s; back 2.72 s and 5.44 s), 5 s holds, 9 rests of 10 s:
    # 10.72 + 15.88 + 8 * 21.88 + 90 = 251.6 s
    first, *steps, note = result.stdout.strip().splitlines()
    assert first == f"{path}: ok (planned duration 4:12)"
    assert steps == ["  1 hook-fist: target 0/95/65, the finger holds 0/96/64"]
    assert "nominal finger's path" in note


def test_validate_shows_where_the_finger_holds_a_target_and_refuses_one_off_its_path(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text(EXAMPLE_PROTOCOL.replace("targets = { pip_deg = 95 }", "targets = { pip_deg = 80 }"))
    result = exo(capsys, "validate", str(path))
    assert result.returncode == 2 and result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"{path}: steps[0].targets: hook-fist asks PIP 80 deg with DIP 65 deg")
    assert "hold PIP at 95 deg and DIP at 38 deg" in line and "the nearest pip_deg = 96, dip_deg = 65" in line


def test_export_writes_a_toml_file_that_loads_back_the_same(tmp_path, capsys):
    target = tmp_path / "mine.toml"
    result = exo(capsys, "export", "tendon-glide-standard", "-o", str(target))
    assert result.returncode == 0, result.stderr
    assert load_protocol_file(target) == resolve_protocol("tendon-glide-standard")
    assert [p.name for p in tmp_path.iterdir()] == ["mine.toml"]  # no temporary left behind


def test_schema_prints_or_writes_the_json_schema(tmp_path, capsys):
    printed = json.loads(exo(capsys, "schema").stdout)
    assert printed["title"] == "Protocol" and "steps" in printed["properties"]
    target = tmp_path / "schema.json"
    assert exo(capsys, "schema", "-o", str(target)).returncode == 0
    assert json.loads(target.read_text()) == printed


BAD_FILES = {
    "toml syntax": (EXAMPLE_PROTOCOL.replace("rest_s = 10", "rest_s = = 10"), "line 4"),
    "nan": (EXAMPLE_PROTOCOL.replace("rest_s = 10", "rest_s = nan"), "rest_s"),
    "negative hold": (EXAMPLE_PROTOCOL.replace("hold_s = 5", "hold_s = -5"), "steps[0].hold_s"),
    "min above max": (
        EXAMPLE_PROTOCOL.replace("mcp = { min_deg = 0, max_deg = 90 }", "mcp = { min_deg = -10, max_deg = -15 }"),
        "range_limits.mcp.max_deg",
    ),
    "unknown pose": (EXAMPLE_PROTOCOL.replace('"hook-fist"', '"claw"'), "steps[0].pose"),
    "10 000 repetitions": (EXAMPLE_PROTOCOL.replace("repetitions = 10", "repetitions = 10000"), "repetitions"),
    "target beyond a limit": (EXAMPLE_PROTOCOL.replace("pip_deg = 95", "pip_deg = 101"), "steps[0].targets.pip_deg"),
    "text for a number": (
        EXAMPLE_PROTOCOL.replace("transition_s = 3", 'transition_s = "3 s"'),
        "steps[0].transition_s",
    ),
    "unknown field": (EXAMPLE_PROTOCOL.replace("hold_s = 5", "hold_s = 5\nhold_min = 1"), "steps[0].hold_min"),
    "unknown top-level field": ("patient = 'X'\n" + EXAMPLE_PROTOCOL, "patient"),
    "not utf-8": (EXAMPLE_PROTOCOL.encode("utf-16"), "not UTF-8"),
}


def bad_file(tmp_path: Path, case: str) -> tuple[Path, str]:
    content, names = BAD_FILES[case]
    path = tmp_path / "bad.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path, names


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_validating_a_bad_file_exits_2_with_one_line_naming_file_and_field(case, tmp_path, capsys):
    path, names = bad_file(tmp_path, case)
    result = exo(capsys, "validate", str(path))
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"{path}: ") and names in lines[0]
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("action", ["show", "export"])
@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_showing_or_exporting_a_bad_file_is_the_same_one_line_and_writes_nothing(case, action, tmp_path, capsys):
    path, names = bad_file(tmp_path, case)
    extra = ["-o", str(tmp_path / "out.toml")] if action == "export" else []
    result = exo(capsys, action, str(path), *extra)
    assert result.returncode == 2
    assert result.stdout == ""
    assert len(result.stderr.splitlines()) == 1 and result.stderr.startswith(f"{path}: ") and names in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.parametrize(
    "args, names",
    [
        (["show", "no-such-protocol"], "built-ins: tendon-glide-gentle, tendon-glide-standard"),
        (["validate", "no-such-file.toml"], "no-such-file.toml: no such file"),
        (["validate", "."], "is a folder"),
        (["export", "tendon-glide-standard"], "-o/--output"),
        (["export", "tendon-glide-standard", "-o", "/no/such/folder/p.toml"], "folder /no/such/folder does not exist"),
        (["schema", "-o", "/no/such/folder/s.json"], "folder /no/such/folder does not exist"),
        (["frobnicate"], "unknown command 'frobnicate'"),
    ],
)
def test_bad_usage_exits_2_with_one_line(args, names, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    result = exo(capsys, *args)
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and names in lines[0], result.stderr
    assert list(tmp_path.iterdir()) == []


def test_protocol_without_an_action_names_the_actions_in_one_line(capsys):
    result = exo(capsys)
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1
    for action in ("list", "show", "validate", "export", "schema"):
        assert action in result.stderr


def test_validate_refuses_a_file_whose_session_would_not_start(tmp_path, capsys):
    """Valid on paper, but the straight fist's PIP 69° lies inside the hard-limit trip of a 70°
    limit: `run` would refuse it, so `validate` does not say ok."""
    gentle = (Path(__file__).parents[2] / "protocols" / "builtin" / "tendon-glide-gentle.toml").read_text()
    path = tmp_path / "near-limit.toml"
    path.write_text(gentle.replace("pip_deg = 60, dip_deg = 0", "pip_deg = 69, dip_deg = 0"))
    result = exo(capsys, "validate", str(path))
    assert result.returncode == 2 and result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"{path}: valid, but a session would not start: pip would reach 69.0")
