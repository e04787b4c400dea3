"""`exo-session rig ...` as a user runs it, against emulated rigs."""

import json
import re
import os
import signal
import subprocess
from types import SimpleNamespace

import pytest

from app.cli import main
from app.commands import rig as rig_command
from tests.emulated_rigs import EXO, realtime_allowed, true_calibration
from tests.exo_driver.test_calibration import Patient


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_DATA_DIR", str(tmp_path))
    return tmp_path


def test_ports_lists_every_port_and_marks_the_mbed(monkeypatch, capsys):
    ports = [SimpleNamespace(device="/dev/ttyACM0", description="mbed Serial Port", vid=0x0D28),
             SimpleNamespace(device="/dev/ttyUSB0", description="FT232R USB UART", vid=0x0403)]
    monkeypatch.setattr(rig_command.list_ports, "comports", lambda: ports)
    assert main(["rig", "ports"]) == 0
    assert capsys.readouterr().out.splitlines() == ["/dev/ttyACM0  mbed Serial Port  <- mbed",
                                                    "/dev/ttyUSB0  FT232R USB UART"]


def test_without_a_port_and_no_mbed_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setattr(rig_command.list_ports, "comports", lambda: [])
    assert main(["rig", "check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("exo-session rig: no mbed on USB: name the rig with --port URL "
                   "(`exo-session rig ports` lists the serial ports)")


def test_the_one_mbed_is_found_without_a_port(monkeypatch, emulator, data_dir, capsys):
    monkeypatch.setattr(rig_command.list_ports, "comports",
                        lambda: [SimpleNamespace(device=emulator.path, description="mbed", vid=0x0D28)])
    assert main(["rig", "check", "--readings", "1"]) == 0
    assert f"port          {emulator.path}" in capsys.readouterr().out


def test_check_shows_the_device_its_calibration_and_readings(emulator, data_dir, capsys):
    assert main(["rig", "check", "--port", emulator.path, "--readings", "3"]) == 0
    out = capsys.readouterr().out
    device_id = true_calibration().device_id
    assert "firmware      1.0.0-emulator (wire protocol 1)" in out
    assert f"device id     {device_id}" in out
    assert f"calibration   none: run `exo-session rig calibrate --port {emulator.path}`" in out
    assert sum(line.startswith("raw plunger") for line in out.splitlines()) == 3
    assert "host decoder  accepted" in out and "status        session, watchdog" in out


def test_a_port_that_does_not_exist_is_one_line(data_dir, capsys):
    assert main(["rig", "check", "--port", "/dev/no-such-rig"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("exo-session rig check: cannot open /dev/no-such-rig:") and "\n" not in err


def test_calibrate_answers_prompts_stores_the_file_and_check_uses_it(emulator, data_dir, monkeypatch, capsys):
    patient = Patient(emulator.finger)
    with monkeypatch.context() as m:
        m.setattr("builtins.input", patient.ask)
        m.setattr(rig_command, "print", lambda *args: patient.say(" ".join(map(str, args))), raising=False)
        assert main(["rig", "calibrate", "--port", emulator.path]) == 0
    device_id = true_calibration().device_id
    path = data_dir / "calibration" / f"{device_id}.json"
    assert patient.prompts[1] == "Put the glove on. Straighten the finger fully and press Enter."
    assert patient.prompts[-1] == f"Saved the calibration of rig {device_id} to {path}."
    assert json.loads(path.read_text())["device_id"] == device_id
    assert main(["rig", "check", "--port", emulator.path, "--readings", "2"]) == 0
    out = capsys.readouterr().out
    assert f"({path})" in out and " kPa   | raw plunger" in out


def test_calibrate_with_a_finger_that_never_bends_fails_clearly(emulator_process, data_dir):
    """The emulator in its own process cannot be bent: the MCP sensor never changes."""
    _, path = emulator_process
    result = subprocess.run([EXO, "rig", "calibrate", "--port", path], input="\n\n", capture_output=True, text=True,
                            timeout=60, env={**os.environ, "EXO_SESSION_DATA_DIR": str(data_dir)})
    assert result.returncode == 1
    assert re.fullmatch(r"exo-session rig calibrate: the MCP flex sensor read \d+ straight and \d+ bent: check that "
                        r"it sits over the joint and is plugged in\n", result.stderr)
    assert not (data_dir / "calibration").exists()


def test_calibrate_stops_cleanly_when_input_ends(emulator_process, data_dir):
    _, path = emulator_process
    result = subprocess.run([EXO, "rig", "calibrate", "--port", path], input="", capture_output=True, text=True,
                            timeout=60, env={**os.environ, "EXO_SESSION_DATA_DIR": str(data_dir)})
    assert result.returncode == 1
    assert result.stderr == "exo-session rig calibrate: cancelled (input ended); nothing was stored\n"


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_emulate_prints_its_device_and_exits_cleanly_when_stopped(emulator_process, stop_signal):
    process, path = emulator_process
    assert os.path.exists(path) and path.startswith("/dev/pts/")
    process.send_signal(stop_signal)
    assert process.wait(timeout=10) == 0
    assert process.stderr.read() == ""


def test_check_says_whether_the_loop_may_run_real_time(emulator, data_dir, capsys):
    assert main(["rig", "check", "--port", emulator.path, "--readings", "1"]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("real time")]
    if realtime_allowed():
        assert line == "real time     granted (the loop and the reader run at SCHED_FIFO 20)"
    else:
        assert "refused" in line or "not available" in line
