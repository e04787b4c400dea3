"""`exo-session rig ...` as a user runs it, against emulated rigs: through `app.cli.main` in this
process (tests/cli.py), and `rig emulate` as a program of its own, which the signals stop."""

import json
import os
import re
import signal
from argparse import Namespace
from datetime import UTC, datetime
from types import SimpleNamespace

import pytest

from app.cli import main
from app.commands import rig as rig_command
from exo_driver.emulator.pty_device import FACTORY_CALIBRATED_AT, EmulatedDevice
from exo_driver.real_rig.calibration import CalibrationStore
from exo_driver.real_rig.serial_rig import SerialRig
from tests.cli import run_cli
from tests.emulated_rigs import EMULATOR_SEED, realtime_allowed, served, true_calibration
from tests.exo_driver.real_rig.test_calibration import Patient
from tests.standin_finger import StandInFinger


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("EXO_SESSION_DATA_DIR", str(tmp_path))
    return tmp_path


def test_ports_lists_every_port_and_marks_the_mbed(monkeypatch, capsys):
    ports = [
        SimpleNamespace(device="/dev/ttyACM0", description="mbed Serial Port", vid=0x0D28),
        SimpleNamespace(device="/dev/ttyUSB0", description="FT232R USB UART", vid=0x0403),
    ]
    monkeypatch.setattr(rig_command.list_ports, "comports", lambda: ports)
    assert main(["rig", "ports"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "/dev/ttyACM0  mbed Serial Port  <- mbed",
        "/dev/ttyUSB0  FT232R USB UART",
    ]


def test_without_a_port_and_no_mbed_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setattr(rig_command.list_ports, "comports", lambda: [])
    assert main(["rig", "check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "exo-session rig: no mbed on USB: name the rig with --port URL (`exo-session rig ports` lists the serial ports)"
    )


def test_the_one_mbed_is_found_without_a_port(monkeypatch, emulator, data_dir, capsys):
    monkeypatch.setattr(
        rig_command.list_ports,
        "comports",
        lambda: [SimpleNamespace(device=emulator.path, description="mbed", vid=0x0D28)],
    )
    assert main(["rig", "check", "--readings", "1"]) == 0
    assert f"port          {emulator.path}" in capsys.readouterr().out


def test_check_shows_the_device_its_factory_calibration_and_readings(emulator, data_dir, capsys):
    assert main(["rig", "check", "--port", emulator.path, "--readings", "3"]) == 0
    out = capsys.readouterr().out
    device_id = true_calibration().device_id
    assert "firmware      1.1.0-emulator (wire protocol 1)" in out
    assert f"device id     {device_id}" in out
    assert "factory calibration" in next(line for line in out.splitlines() if line.startswith("capabilities"))
    assert (
        f"calibration   the rig's factory calibration of {FACTORY_CALIBRATED_AT} (one of your own overrides "
        f"it: run `exo-session rig calibrate --port {emulator.path}`)"
    ) in out
    assert sum(line.startswith("MCP PIP DIP ") and " kPa   | raw plunger" in line for line in out.splitlines()) == 3
    assert "host decoder  accepted" in out and "status        session, watchdog" in out


@pytest.mark.wall_clock
def test_check_of_a_rig_without_any_calibration_says_what_to_do_and_shows_raw_counts(data_dir, capsys):
    with served(EmulatedDevice(StandInFinger(), EMULATOR_SEED, factory_calibration=False)) as path:
        assert main(["rig", "check", "--port", path, "--readings", "2"]) == 0
    out = capsys.readouterr().out
    assert f"calibration   none: run `exo-session rig calibrate --port {path}`" in out
    assert sum(line.startswith("raw plunger") for line in out.splitlines()) == 2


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
    assert f"({path}); it overrides the rig's factory calibration of {FACTORY_CALIBRATED_AT}\n" in out
    assert "calibration   yours of 20" in out and " kPa   | raw plunger" in out


def test_calibrate_factory_keeps_the_result_in_the_rig_where_every_host_finds_it(
    emulator, data_dir, monkeypatch, capsys
):
    patient = Patient(emulator.finger)
    with monkeypatch.context() as m:
        m.setattr("builtins.input", patient.ask)
        m.setattr(rig_command, "print", lambda *args: patient.say(" ".join(map(str, args))), raising=False)
        assert rig_command.run_calibrate(Namespace(port=emulator.path, factory=True)) == 0
    device_id = true_calibration().device_id
    assert patient.prompts[0] == "The rig keeps a factory calibration already: this one replaces it."
    assert patient.prompts[-1] == f"Stored the factory calibration of rig {device_id} in the rig."
    assert not (data_dir / "calibration").exists()  # nothing of the user's

    assert main(["rig", "check", "--port", emulator.path, "--readings", "1"]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("calibration")]
    today = datetime.now(UTC).date().isoformat()
    assert line.startswith(f"calibration   the rig's factory calibration of {today}T")
    rig = SerialRig(emulator.path, CalibrationStore(data_dir))
    rig.start()
    try:
        kept = rig.calibration
    finally:
        rig.close()
    assert kept.calibrated_at.startswith(today)
    for m, t in zip(kept.joint_deg, true_calibration().joint_deg, strict=True):  # and it reads the finger right
        assert m.value(t.counts(60.0)) == pytest.approx(60.0, abs=1.5)


def test_calibrate_with_a_finger_that_never_bends_fails_clearly(emulator_process, data_dir, capsys):
    """The emulator in its own process cannot be bent: the MCP sensor never changes."""
    _, path = emulator_process
    result = run_cli(capsys, "rig", "calibrate", "--port", path, stdin="\n\n")
    assert result.returncode == 1
    assert re.fullmatch(
        r"exo-session rig calibrate: the MCP flex sensor read \d+ straight and \d+ bent: check that "
        r"it sits over the joint and is plugged in\n",
        result.stderr,
    )
    assert not (data_dir / "calibration").exists()


def test_calibrate_stops_cleanly_when_input_ends(emulator_process, data_dir, capsys):
    _, path = emulator_process
    result = run_cli(capsys, "rig", "calibrate", "--port", path, stdin="")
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


def test_check_of_a_troubled_rig_names_its_status_rejects_faults_and_why_not_real_time():
    from exo_driver.real_rig import wire

    telemetry = wire.Telemetry(
        device_time_us=0,
        last_command_seq=0,
        plunger=(600, 610),
        pressure=(100, 120),
        touch=(0, 0),
        flex=(1500, 1501, 1502),
        status=wire.Status.ESTOP | wire.Status.PRESSURE_LIMIT_DISTAL,
        applied_duty=(0, 0),
        rx_rejected=4,
    )
    counters = {
        "accepted": 9,
        "lost": 2,
        **dict.fromkeys(wire.REJECT_REASONS, 0),
        "crc": 3,
        "stale": 1,
        "device_rejected": 4,
        "write_timeouts": 0,
    }
    check = rig_command.RigCheck(
        url="/dev/ttyACM0",
        hello=wire.HelloReply(1, int(wire.Capability.TWO_CHANNELS), 0xABC, "1.0.0"),
        calibration=None,
        calibration_text="none: run `exo-session rig calibrate`",
        readings=[telemetry],
        counters=counters,
        realtime_refused="refused: no permission",
        faults=[wire.Fault(int(wire.FaultCode.PRESSURE_LIMIT), 1, 2100, 2000), wire.Fault(99, 255, 1, 2)],
    )
    assert rig_command.format_check(check).splitlines() == [
        "port          /dev/ttyACM0",
        "firmware      1.0.0 (wire protocol 1)",
        f"device id     {check.hello.device_id_text}",
        "capabilities  two channels",
        "calibration   none: run `exo-session rig calibrate`",
        "",
        "raw plunger  600  610  pressure  100  120  touch    0    0  flex 1500 1501 1502",
        "",
        "status        estop, pressure_limit_distal",
        "host decoder  accepted 9, lost 2, rejected: crc 3, stale 1",
        "device        rejected 4 frames since power-on",
        "real time     refused: no permission",
        "fault         pressure limit on the distal channel (value 2100, limit 2000)",
        "fault         code 99 (value 1, limit 2)",
    ]
