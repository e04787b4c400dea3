"""The factory calibration record: its layout, its checks, and which calibration a rig runs with."""

import json
import struct
from dataclasses import replace

import pytest

from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import CalibrationError, CalibrationStore, LinearMap
from exo_driver.real_rig.factory_calibration import (
    choose_calibration,
    factory_calibration,
    implausible,
    pack_record,
    unpack_record,
)
from exo_driver.real_rig.wire import FactoryAnswer, FactoryCalibration
from tests.emulated_rigs import true_calibration

URL = "/dev/pts/9"


def _calibration(**changes):
    return replace(true_calibration(), calibrated_at="2026-03-04T05:06:07+00:00", **changes)


def _answer(record: bytes) -> FactoryCalibration:
    return FactoryCalibration(True, FactoryAnswer.READ, record)


def _close(a, b):
    """Equal to the record's resolution: 1/16 count, and six significant digits of each gain."""
    for group in ("joint_deg", "piston_m", "pressure_pa"):
        for m, n in zip(getattr(a, group), getattr(b, group), strict=True):
            assert m.counts_at_zero == pytest.approx(n.counts_at_zero, abs=1 / 32)
            assert m.per_count == pytest.approx(n.per_count, rel=2e-5)
    assert (a.device_id, a.touch_threshold_counts, a.calibrated_at) == (
        b.device_id,
        b.touch_threshold_counts,
        b.calibrated_at,
    )


def test_a_record_holds_the_calibration_in_the_53_bytes_the_wire_carries():
    calibration = _calibration(touch_threshold_counts=(850, 990))
    record = pack_record(calibration)
    assert len(record) == wire.FACTORY_RECORD_BYTES and record[0] == wire.FACTORY_RECORD_FORMAT
    assert wire.factory_record_sealed(int(calibration.device_id, 16), record)
    _close(factory_calibration(_answer(record), calibration.device_id), calibration)


def test_the_layout_is_the_documented_one():
    """docs/wire-protocol.md: format, calibrated_at, then each map's zero in 1/16 count and gain."""
    calibration = _calibration()
    record = pack_record(calibration)
    fmt, seconds, mcp_zero, mcp_gain = struct.unpack_from("<BIHi", record)
    assert (fmt, seconds) == (1, 1772600767)  # 2026-03-04T05:06:07Z
    assert mcp_zero == round(calibration.joint_deg[0].counts_at_zero * 16)
    assert mcp_gain == round(calibration.joint_deg[0].per_count * 1e6)  # µdeg per count
    (plunger_gain,) = struct.unpack_from("<i", record, 25)
    assert plunger_gain == round(calibration.piston_m[0].per_count * 1e12)  # pm per count
    (pressure_gain,) = struct.unpack_from("<i", record, 37)
    assert pressure_gain == round(calibration.pressure_pa[0].per_count * 1e3)  # mPa per count
    assert struct.unpack_from("<HH", record, 47) == calibration.touch_threshold_counts


def test_none_kept_is_no_factory_calibration():
    assert factory_calibration(None, true_calibration().device_id) is None
    assert factory_calibration(FactoryCalibration(False, 0, bytes(wire.FACTORY_RECORD_BYTES)), "00") is None


def test_a_record_copied_onto_another_rig_is_refused():
    record = pack_record(_calibration())
    with pytest.raises(CalibrationError, match=r"CRC does not match .*written for another rig"):
        factory_calibration(_answer(record), f"{int(true_calibration().device_id, 16) ^ 1:016x}")


@pytest.mark.parametrize("at", [1, 10, 30, 50, 52])
def test_a_damaged_record_is_refused(at):
    record = bytearray(pack_record(_calibration()))
    record[at] ^= 0x10
    with pytest.raises(CalibrationError, match="CRC does not match"):
        factory_calibration(_answer(bytes(record)), true_calibration().device_id)


def test_a_record_of_an_unknown_format_is_refused_even_when_sealed():
    device_id = true_calibration().device_id
    unsealed = b"\x02" + pack_record(_calibration())[1:]
    record = unsealed[:-2] + struct.pack("<H", wire.factory_record_crc(int(device_id, 16), unsealed))
    with pytest.raises(CalibrationError, match=r"format 2 is unknown .*update exo-session"):
        factory_calibration(_answer(record), device_id)


def _sealed(calibration) -> bytes:
    """`calibration` as a record, sealed, without pack_record's refusal of implausible ones."""
    good = pack_record(_calibration())
    fields = list(struct.unpack("<BI" + "Hi" * 7 + "HHH", good))
    for i, m in enumerate([*calibration.joint_deg, *calibration.piston_m, *calibration.pressure_pa]):
        steps = (1e6, 1e6, 1e6, 1e12, 1e12, 1e3, 1e3)[i]
        fields[2 + 2 * i : 4 + 2 * i] = [round(m.counts_at_zero * 16), round(m.per_count * steps)]
    unsealed = struct.pack("<BI" + "Hi" * 7 + "HHH", *fields)
    return unsealed[:-2] + struct.pack("<H", wire.factory_record_crc(int(calibration.device_id, 16), unsealed))


def _with_map(group, index, m):
    maps = list(getattr(true_calibration(), group))
    maps[index] = m
    return replace(true_calibration(), **{group: tuple(maps)})


@pytest.mark.parametrize(
    "calibration, words",
    [
        (_with_map("joint_deg", 0, LinearMap(1500.0, 0.0)), "the MCP flex sensor's gain is 0"),
        (_with_map("joint_deg", 1, LinearMap(1500.0, 10.0)), "the PIP flex sensor would read 1500 straight and 1510"),
        (_with_map("joint_deg", 2, LinearMap(4080.0, -0.05)), "the DIP flex sensor would read 4080 straight"),
        (_with_map("piston_m", 0, LinearMap(600.0, -1.35e-5)), "the proximal plunger gain is -13.5 µm per count"),
        (_with_map("piston_m", 1, LinearMap(600.0, 2e-4)), "the distal plunger gain is 200 µm per count"),
        (_with_map("piston_m", 1, LinearMap(3900.0, 1.35e-5)), "the distal plunger's working stroke would read"),
        (_with_map("pressure_pa", 0, LinearMap(110.0, 300.0)), "the proximal pressure gain is 300 Pa per count"),
        (_with_map("pressure_pa", 1, LinearMap(1500.0, 90.0)), "the distal pressure sensor would read 1500 at 0 kPa"),
    ],
)
def test_an_implausible_record_is_refused_naming_the_sensor(calibration, words):
    with pytest.raises(CalibrationError) as refused:
        factory_calibration(_answer(_sealed(calibration)), calibration.device_id)
    message = str(refused.value)
    assert message.startswith("the rig's factory calibration is refused: " + words) and "\n" not in message
    with pytest.raises(CalibrationError, match="not stored in the rig: " + words.split(" would")[0]):
        pack_record(calibration)  # and never written in the first place


def test_the_emulated_devices_true_calibration_is_plausible():
    for seed in range(50):
        assert implausible(true_calibration(seed)) is None, seed


def test_unpack_reads_back_what_pack_wrote():
    calibration = _calibration()
    _close(unpack_record(pack_record(calibration), calibration.device_id), calibration)


# ---- which calibration a rig runs with ---------------------------------------------------------


def _factory_answer():
    return _answer(pack_record(_calibration()))


def _own(store):
    own = replace(
        true_calibration(),
        joint_deg=(LinearMap(1400.0, 0.1), *true_calibration().joint_deg[1:]),
        calibrated_at="2026-05-06T07:08:09+00:00",
    )
    return own, store.save(own)


def test_the_users_own_calibration_beats_the_factory_one(tmp_path):
    store = CalibrationStore(tmp_path)
    own, path = _own(store)
    choice = choose_calibration(store, own.device_id, _factory_answer(), URL)
    assert choice.calibration == own
    assert choice.description == (
        f"yours of 2026-05-06T07:08:09+00:00 ({path}); it overrides the rig's factory "
        f"calibration of 2026-03-04T05:06:07+00:00"
    )


def test_without_ones_own_the_factory_calibration_is_used(tmp_path):
    choice = choose_calibration(CalibrationStore(tmp_path), true_calibration().device_id, _factory_answer(), URL)
    _close(choice.calibration, _calibration())
    assert choice.description == (
        "the rig's factory calibration of 2026-03-04T05:06:07+00:00 (one of your own "
        f"overrides it: run `exo-session rig calibrate --port {URL}`)"
    )


def test_neither_is_not_calibrated_with_what_to_do(tmp_path):
    choice = choose_calibration(CalibrationStore(tmp_path), true_calibration().device_id, None, URL)
    assert choice.calibration is None and choice.description == f"run `exo-session rig calibrate --port {URL}`"


def test_a_refused_factory_calibration_is_never_used_and_says_why(tmp_path):
    record = bytearray(pack_record(_calibration()))
    record[7] ^= 1
    choice = choose_calibration(CalibrationStore(tmp_path), true_calibration().device_id, _answer(bytes(record)), URL)
    assert choice.calibration is None
    assert choice.description.startswith("the rig's factory calibration is refused: its CRC does not match")
    assert choice.description.endswith(f": run `exo-session rig calibrate --port {URL}`")


def test_ones_own_still_runs_beside_a_refused_factory_calibration_and_says_so(tmp_path):
    store = CalibrationStore(tmp_path)
    own, _ = _own(store)
    record = bytearray(pack_record(_calibration()))
    record[7] ^= 1
    choice = choose_calibration(store, own.device_id, _answer(bytes(record)), URL)
    assert choice.calibration == own and "; the rig's factory calibration is refused: its CRC" in choice.description


def test_a_damaged_file_of_ones_own_is_not_passed_over_for_the_factory_one(tmp_path):
    store = CalibrationStore(tmp_path)
    _, path = _own(store)
    data = json.loads(path.read_text())
    data["joint_deg"].pop("pip")
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=f"{path}: joint_deg.pip is missing"):
        choose_calibration(store, true_calibration().device_id, _factory_answer(), URL)
