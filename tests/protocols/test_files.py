"""Protocol files and the built-ins: reading, writing, and one line for every way a file can be bad."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from protocols import (
    ProtocolError,
    list_builtin_protocols,
    load_builtin_protocol,
    load_protocol_file,
    parse_protocol_toml,
    protocol_to_toml,
    resolve_protocol,
)

EXAMPLE_PROTOCOL = """\
name = "tendon-glide-standard"
version = 1
repetitions = 10
rest_s = 10
warmup_cycles = 2
overshoot_tolerance_deg = 5
max_session_s = 1200
[range_limits]
mcp = { min_deg = 0, max_deg = 90 }
pip = { min_deg = 0, max_deg = 100 }
dip = { min_deg = 0, max_deg = 80 }
[[steps]]
pose = "hook-fist"
hold_s = 5
transition_s = 3
targets = { pip_deg = 95 }
"""


def write(tmp_path: Path, content: str | bytes, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def load_error(path: Path) -> ProtocolError:
    with pytest.raises(ProtocolError) as caught:
        load_protocol_file(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return caught.value


def test_the_example_protocol_file_loads(tmp_path):
    protocol = load_protocol_file(write(tmp_path, EXAMPLE_PROTOCOL))
    assert protocol.name == "tendon-glide-standard" and protocol.steps[0].target_deg == (0, 95, 65)


def test_a_toml_syntax_error_names_the_line(tmp_path):
    error = load_error(write(tmp_path, EXAMPLE_PROTOCOL.replace("repetitions = 10", "repetitions = = 10")))
    assert error.where == "line 3, column 15" and error.problem.startswith("TOML syntax error: ")


def test_a_truncated_file_says_where_it_ended(tmp_path):
    error = load_error(write(tmp_path, EXAMPLE_PROTOCOL + "[[steps"))
    assert error.where == "end of document" and "TOML syntax error" in error.problem


def test_a_file_that_is_not_utf8_names_the_line(tmp_path):
    error = load_error(write(tmp_path, EXAMPLE_PROTOCOL.encode().replace(b'"hook-fist"', b'"hook-f\xffst"')))
    assert error.where == "line 13" and "not UTF-8" in error.problem and "0xff" in error.problem


def test_missing_folder_and_unreadable_files_are_one_line(tmp_path, monkeypatch):
    assert load_error(tmp_path / "absent.toml").problem == "no such file"
    assert "is a folder" in load_error(tmp_path).problem
    path = write(tmp_path, EXAMPLE_PROTOCOL)

    def refuse(*args, **kwargs):  # as root no file is unreadable: the refusal is stood in for
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "open", refuse)
    assert load_error(path).problem == "cannot read: Permission denied"


def test_a_validation_error_in_a_file_names_the_file_and_the_field(tmp_path):
    path = write(tmp_path, EXAMPLE_PROTOCOL.replace("pip_deg = 95", "pip_deg = 105"))
    assert str(load_error(path)) == (
        f"{path}: steps[0].targets.pip_deg: 105 deg is outside range_limits.pip; allowed: 0 to 100 deg"
    )


def test_writing_round_trips_exactly():
    protocol = parse_protocol_toml(EXAMPLE_PROTOCOL, "example")
    text = protocol_to_toml(protocol)
    assert "hold_s = 5\n" in text or "hold_s = 5," in text  # whole numbers stay whole, as a therapist writes them
    again = parse_protocol_toml(text, "written")
    assert again == protocol and protocol_to_toml(again) == text


def test_the_builtins_are_listed_validate_and_carry_their_file_name():
    names = list_builtin_protocols()
    assert names == ["tendon-glide-gentle", "tendon-glide-standard"]
    for name in names:
        protocol = load_builtin_protocol(name)
        assert protocol.name == name and protocol.description


def test_every_builtin_file_is_declared_package_data_so_a_wheel_ships_it():
    root = Path(__file__).resolve().parents[2]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["protocols"]
    shipped = {path for pattern in patterns for path in (root / "protocols").glob(pattern)}
    assert {root / "protocols" / "builtin" / f"{n}.toml" for n in list_builtin_protocols()} <= shipped


def test_resolve_takes_a_builtin_name_or_a_file(tmp_path):
    assert resolve_protocol("tendon-glide-gentle").name == "tendon-glide-gentle"
    path = write(tmp_path, EXAMPLE_PROTOCOL.replace('"tendon-glide-standard"', '"my-patient"'))
    assert resolve_protocol(str(path)).name == "my-patient"
    with pytest.raises(ProtocolError) as caught:
        resolve_protocol("tendon-glide-extreme")
    assert str(caught.value) == (
        "tendon-glide-extreme: no built-in protocol and no file of that name; "
        "built-ins: tendon-glide-gentle, tendon-glide-standard"
    )
    with pytest.raises(ProtocolError, match="no built-in protocol of that name; built-ins: tendon-glide-gentle"):
        load_builtin_protocol("nope")
