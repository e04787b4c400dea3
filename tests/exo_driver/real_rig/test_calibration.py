"""Calibration: the mapping, its file, and the walk-through against the emulated rig."""

import json
import math
from typing import ClassVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_driver.real_rig.calibration import (
    NOMINAL_PRESSURE_PA_PER_COUNT,
    CalibrationError,
    CalibrationStore,
    LinearMap,
    RigLimits,
    run_calibration,
)
from exo_driver.real_rig.serial_link import SerialLink
from exo_driver.real_rig.serial_rig import SerialRig
from exo_driver.real_rig.wire import Telemetry
from exo_driver.runtime.clock import MonotonicClock
from tests.emulated_rigs import true_calibration

finite = st.floats(-1e4, 1e4, allow_nan=False)
#: The plungers' stroke in these walk-throughs: shorter than a user's (ADVANCE_S), still real time
#: over the pty and far enough for the potentiometer and the answered displacement to give the gain.
SHORT_ADVANCE_S = 0.25


@settings(deadline=None)  # a busy machine makes any example slow
@given(finite, finite, finite, finite, finite)
def test_a_map_through_two_points_hits_both_and_inverts(c0, v0, c1, v1, x):
    if abs(c1 - c0) < 1e-3 or abs(v1 - v0) < 1e-3:
        return
    m = LinearMap.through(c0, v0, c1, v1)
    assert m.value(c0) == pytest.approx(v0, abs=1e-6) and m.value(c1) == pytest.approx(v1, abs=1e-6)
    assert m.value(m.counts(x)) == pytest.approx(x, abs=1e-6)


def test_a_flex_sensor_at_a_rail_reads_nan():
    t = Telemetry(0, 0, (600, 600), (110, 110), (2700, 2700), (0, 1500, 4095), 0, (0, 0), 0)
    reading = true_calibration().reading(t, 0.0)
    assert (
        math.isnan(reading.joint_deg[0]) and math.isnan(reading.joint_deg[2]) and not math.isnan(reading.joint_deg[1])
    )


def test_the_file_round_trips_and_is_written_whole(tmp_path):
    store = CalibrationStore(tmp_path)
    calibration = true_calibration()
    path = store.save(calibration)
    assert path == tmp_path / "calibration" / f"{calibration.device_id}.json"
    assert store.load(calibration.device_id) == calibration
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no partial file left behind
    assert store.load("0000000000000000") is None


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.update(format=2), "format"),
        (lambda d: d.update(device_id="XYZ"), "device_id"),
        (lambda d: d["joint_deg"].pop("pip"), "joint_deg.pip"),
        (lambda d: d["piston_m"]["distal"].update(per_count=0), "piston_m.distal.per_count"),
        (lambda d: d["pressure_pa"]["proximal"].update(counts_at_zero="high"), "pressure_pa.proximal"),
        (lambda d: d.update(touch_threshold_counts={"proximal": 5000}), "touch_threshold_counts"),
    ],
)
def test_a_damaged_file_is_one_line_naming_the_file_and_field(tmp_path, change, field):
    store = CalibrationStore(tmp_path)
    calibration = true_calibration()
    path = store.save(calibration)
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError) as caught:
        store.load(calibration.device_id)
    message = str(caught.value)
    assert message.startswith(f"{path}: {field}") and "\n" not in message


def test_a_file_that_is_not_json_names_itself(tmp_path):
    store = CalibrationStore(tmp_path)
    path = store.path_for("00000000000000aa")
    path.parent.mkdir(parents=True)
    path.write_text("{not json")
    with pytest.raises(CalibrationError, match=f"{path}: not valid JSON"):
        store.load("00000000000000aa")


def test_the_device_limits_are_the_si_limits_in_counts():
    calibration = true_calibration()
    config = calibration.device_config(RigLimits(max_pressure_pa=(40e3, 30e3)))
    for ch in range(2):
        limit = config.limits[ch]
        assert calibration.pressure_pa[ch].value(limit.max_pressure_counts) == pytest.approx((40e3, 30e3)[ch], abs=100)
        assert calibration.piston_m[ch].value(limit.plunger_min_counts) == pytest.approx(-0.004, abs=2e-5)
        assert calibration.piston_m[ch].value(limit.plunger_max_counts) == pytest.approx(0.015, abs=2e-5)


class Patient:
    """Answers the prompts as a person at the emulated rig would, bending its stand-in finger."""

    BENT: ClassVar[dict[str, float]] = {"MCP": 80.0, "PIP": 95.0, "DIP": 70.0}

    def __init__(self, finger, answer_angles=True):
        self.finger, self.answer_angles = finger, answer_angles
        self.prompts, self.start_piston = [], None

    def ask(self, prompt: str) -> str:
        self.prompts.append(prompt)
        if prompt.startswith("Put the glove on"):
            self.finger.bend((0.0, 0.0, 0.0))
        elif prompt.startswith("Bend the"):
            joint = prompt.split()[2]
            angles = [0.0, 0.0, 0.0]
            angles[["MCP", "PIP", "DIP"].index(joint)] = self.BENT[joint]
            self.finger.bend(tuple(angles))
        elif prompt.startswith("How many degrees"):
            return str(self.BENT[prompt.split()[5]]) if self.answer_angles else ""
        elif prompt.startswith("Now take the glove off"):
            self.finger.bend((0.0, 0.0, 0.0))
        elif prompt.startswith("How far did the"):
            channel = 0 if "proximal" in prompt else 1
            return f"{(self.finger.piston_m[channel] - self.touch_piston[channel]) * 1000:.3f}"
        return ""

    def say(self, line: str) -> None:
        self.prompts.append(line)
        if line.startswith("Advancing the proximal"):
            self.touch_piston = list(self.finger.piston_m)  # the calipers' zero: where the release stopped


def _reading_where(rig, condition, seconds=5.0):
    clock = MonotonicClock()
    deadline = clock.now() + seconds
    while True:
        reading = rig.read()
        if reading is not None and condition(reading):
            return reading
        assert clock.now() < deadline, "no such reading"
        clock.sleep_until(clock.now() + 0.005)


def test_calibration_against_the_emulator_recovers_the_device(emulator, tmp_path):
    patient = Patient(emulator.finger)
    link = SerialLink(emulator.path)
    link.open()
    try:
        calibration = run_calibration(link, patient.ask, patient.say, advance_s=SHORT_ADVANCE_S)
    finally:
        link.close()
    assert calibration.device_id == true_calibration().device_id
    CalibrationStore(tmp_path).save(calibration)

    rig = SerialRig(emulator.path, CalibrationStore(tmp_path))
    rig.start()
    try:
        emulator.finger.bend((20.0, 45.0, 30.0))
        reading = _reading_where(rig, lambda r: r.joint_deg[1] > 40)
    finally:
        rig.close()
    assert reading.joint_deg == pytest.approx((20.0, 45.0, 30.0), abs=1.5)
    assert reading.pressure_pa == pytest.approx((0.0, 0.0), abs=300)
    truth = true_calibration()
    for ch in range(2):  # the potentiometer gain comes from the measured displacement
        assert calibration.piston_m[ch].per_count == pytest.approx(truth.piston_m[ch].per_count, rel=0.05)
        assert calibration.pressure_pa[ch].per_count == NOMINAL_PRESSURE_PA_PER_COUNT


def test_enter_takes_the_default_angle_and_bad_numbers_are_asked_again(emulator):
    answers = iter(["ninety", "500", ""])
    patient = Patient(emulator.finger, answer_angles=False)
    asked = patient.ask

    def ask(prompt):
        if prompt.startswith("How many degrees is the MCP"):
            patient.prompts.append(prompt)
            return next(answers)
        return asked(prompt)

    link = SerialLink(emulator.path)
    link.open()
    try:
        calibration = run_calibration(link, ask, patient.say, advance_s=SHORT_ADVANCE_S)
    finally:
        link.close()
    retries = [p for p in patient.prompts if p.startswith("Please type a number of degrees from 5 to 180")]
    assert len(retries) == 2
    straight = true_calibration().joint_deg[0].counts(0.0)
    bent = true_calibration().joint_deg[0].counts(80.0)  # the finger was bent 80°, the default says 90°
    assert calibration.joint_deg[0].value(bent) - calibration.joint_deg[0].value(straight) == pytest.approx(
        90.0, abs=1.5
    )


def test_a_flex_sensor_that_does_not_change_stops_the_calibration(emulator):
    patient = Patient(emulator.finger)
    patient.BENT = {"MCP": 0.0, "PIP": 95.0, "DIP": 70.0}  # the MCP sensor sees nothing
    link = SerialLink(emulator.path)
    link.open()
    try:
        with pytest.raises(CalibrationError, match=r"the MCP flex sensor read .* straight and .* bent: check"):
            run_calibration(link, patient.ask, patient.say)
    finally:
        link.close()
