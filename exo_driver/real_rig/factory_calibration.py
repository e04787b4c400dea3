"""The factory calibration: measured once at manufacture, kept in the rig, read at every handshake.

The rig keeps it as a 53-byte record (docs/wire-protocol.md, "Factory calibration") that only
the host interprets. The host uses, in order: the user's own calibration of the device, else
this one, else nothing (the rig is "not calibrated"). A record that fails any of its checks (a
CRC over the device id, so a record copied onto another board fails too; every mapping inside
the sensor's range and moving the right way) is refused, never used.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from datetime import UTC, datetime

from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import (
    DEFAULT_BEND_DEG,
    FLEX_VALID_COUNTS,
    MIN_FLEX_CHANGE_COUNTS,
    NOMINAL_PRESSURE_PA_PER_COUNT,
    Calibration,
    CalibrationError,
    CalibrationStore,
    LinearMap,
    RigLimits,
)
from protocols.records import CHANNELS, JOINTS

#: format, calibrated_at, (counts at zero, gain) × 3 flex + 2 plunger + 2 pressure, 2 touch thresholds, CRC.
RECORD = struct.Struct("<BI" + "Hi" * 7 + "HHH")
#: Counts at zero are kept in 1/16 count; the gains in µdeg, pm and mPa per count.
ZERO_STEPS_PER_COUNT = 16
GAIN_STEPS_PER_UNIT = {"joint_deg": 1e6, "piston_m": 1e12, "pressure_pa": 1e3}
#: A plunger potentiometer must move by at least this much per millimetre of plunger.
MIN_PLUNGER_COUNTS_PER_MM = 10.0
#: The pressure gain is the electronics' own, not measured at home: within a factor of two of nominal.
PRESSURE_GAIN_SPAN = 2.0


def implausible(calibration: Calibration, limits: RigLimits | None = None) -> str | None:
    """Why `calibration` cannot be a rig's true mapping, or None: every joint's straight and bent
    readings, the plunger's working stroke and the pressure limit (of `limits`, the session's
    defaults unless given) must fall inside the sensors' valid counts, each mapping moving the
    way the wiring conventions (docs/firmware.md) say."""
    limits = limits or RigLimits()
    low, high = FLEX_VALID_COUNTS
    for joint, m in zip(JOINTS, calibration.joint_deg, strict=True):
        if m.per_count == 0:
            return f"the {joint.upper()} flex sensor's gain is 0: its reading would never move"
        ends = m.counts(0.0), m.counts(DEFAULT_BEND_DEG[joint])
        if not all(low <= c <= high for c in ends) or abs(ends[1] - ends[0]) < MIN_FLEX_CHANGE_COUNTS:
            return (
                f"the {joint.upper()} flex sensor would read {ends[0]:.0f} straight and {ends[1]:.0f} at "
                f"{DEFAULT_BEND_DEG[joint]:g}°: both must be {low}-{high} and {MIN_FLEX_CHANGE_COUNTS} apart"
            )
    for ch, channel in enumerate(CHANNELS):
        m = calibration.piston_m[ch]
        if not 0 < m.per_count <= 1e-3 / MIN_PLUNGER_COUNTS_PER_MM:
            return (
                f"the {channel} plunger gain is {m.per_count * 1e6:g} µm per count: it must be positive and "
                f"at least {MIN_PLUNGER_COUNTS_PER_MM:g} counts per mm"
            )
        stroke = [m.counts(x) for x in limits.piston_range_m[ch]]
        if not all(low <= c <= high for c in stroke):
            return (
                f"the {channel} plunger's working stroke would read {stroke[0]:.0f}-{stroke[1]:.0f} counts: "
                f"it must be {low}-{high}"
            )
    for ch, channel in enumerate(CHANNELS):
        m = calibration.pressure_pa[ch]
        nominal = NOMINAL_PRESSURE_PA_PER_COUNT
        if not nominal / PRESSURE_GAIN_SPAN <= m.per_count <= nominal * PRESSURE_GAIN_SPAN:
            return (
                f"the {channel} pressure gain is {m.per_count:g} Pa per count: it must be "
                f"{nominal / PRESSURE_GAIN_SPAN:g}-{nominal * PRESSURE_GAIN_SPAN:g}"
            )
        span = m.counts(0.0), m.counts(limits.max_pressure_pa[ch])
        if not all(low <= c <= high for c in span):
            return (
                f"the {channel} pressure sensor would read {span[0]:.0f} at 0 kPa and {span[1]:.0f} at the "
                f"{limits.max_pressure_pa[ch] / 1000:g} kPa limit: both must be {low}-{high}"
            )
    if not all(1 <= t < wire.ADC_MAX for t in calibration.touch_threshold_counts):
        return f"the touch thresholds must be 1-{wire.ADC_MAX - 1} counts"
    return None


def pack_record(calibration: Calibration) -> bytes:
    """The record that keeps `calibration` in its rig; CalibrationError if it is implausible."""
    if problem := implausible(calibration):
        raise CalibrationError(f"not stored in the rig: {problem}")
    fields: list[int] = [wire.FACTORY_RECORD_FORMAT, _seconds(calibration.calibrated_at)]
    for group, steps in GAIN_STEPS_PER_UNIT.items():
        for m in getattr(calibration, group):
            fields += [round(m.counts_at_zero * ZERO_STEPS_PER_COUNT), round(m.per_count * steps)]
    fields += [*calibration.touch_threshold_counts, 0]
    try:
        unsealed = RECORD.pack(*fields)
    except struct.error as error:
        raise CalibrationError(f"not stored in the rig: a value does not fit its field ({error})") from None
    crc = wire.factory_record_crc(int(calibration.device_id, 16), unsealed)
    return unsealed[:-2] + struct.pack("<H", crc)


def unpack_record(record: bytes, device_id: str) -> Calibration:
    """The calibration a record holds (no checks: see factory_calibration)."""
    fields = RECORD.unpack(record)
    maps, k = {}, 2
    for group, count in (("joint_deg", 3), ("piston_m", 2), ("pressure_pa", 2)):
        maps[group] = tuple(
            LinearMap(fields[k + 2 * i] / ZERO_STEPS_PER_COUNT, fields[k + 2 * i + 1] / GAIN_STEPS_PER_UNIT[group])
            for i in range(count)
        )
        k += 2 * count
    calibrated_at = datetime.fromtimestamp(fields[1], UTC).isoformat(timespec="seconds") if fields[1] else ""
    return Calibration(
        device_id,
        maps["joint_deg"],
        maps["piston_m"],
        maps["pressure_pa"],  # type: ignore[arg-type]
        (fields[k], fields[k + 1]),
        calibrated_at,
    )


def factory_calibration(answer: wire.FactoryCalibration | None, device_id: str) -> Calibration | None:
    """The rig's factory calibration from its FACTORY_CALIBRATION `answer`, None when it keeps
    none; CalibrationError (one line, why) when the record fails a check."""
    if answer is None or not answer.stored:
        return None
    record = answer.record
    if record[0] != wire.FACTORY_RECORD_FORMAT:
        raise CalibrationError(
            f"the rig's factory calibration is refused: its format {record[0]} is unknown to "
            f"this exo-session (update exo-session)"
        )
    if not wire.factory_record_sealed(int(device_id, 16), record):
        raise CalibrationError(
            "the rig's factory calibration is refused: its CRC does not match (the record is "
            "damaged, or was written for another rig)"
        )
    calibration = unpack_record(record, device_id)
    if problem := implausible(calibration):
        raise CalibrationError(f"the rig's factory calibration is refused: {problem}")
    return calibration


@dataclass(frozen=True, slots=True)
class CalibrationChoice:
    """The calibration a rig runs with (None: not calibrated) and, for a person, where it comes from
    or why there is none and what to do."""

    calibration: Calibration | None
    description: str


def choose_calibration(
    store: CalibrationStore, device_id: str, factory: wire.FactoryCalibration | None, url: str
) -> CalibrationChoice:
    """The user's own calibration of `device_id`, else the rig's factory calibration, else none.

    A damaged file of the user's raises CalibrationError (it is theirs to mend, not passed over);
    a factory calibration that fails its checks is never used.
    """
    own = store.load(device_id)
    calibrate = f"run `exo-session rig calibrate --port {url}`"
    try:
        from_factory, refused = factory_calibration(factory, device_id), None
    except CalibrationError as error:
        from_factory, refused = None, str(error)
    if own is not None:
        factory_note = (
            f"; it overrides the rig's factory calibration of {_date(from_factory)}"
            if from_factory
            else f"; {refused}"
            if refused
            else ""
        )
        return CalibrationChoice(own, f"yours of {_date(own)} ({store.path_for(device_id)}){factory_note}")
    if from_factory is not None:
        return CalibrationChoice(
            from_factory,
            f"the rig's factory calibration of {_date(from_factory)} (one of your own overrides it: {calibrate})",
        )
    return CalibrationChoice(None, f"{refused}: {calibrate}" if refused else calibrate)


def _date(calibration: Calibration) -> str:
    return calibration.calibrated_at or "unknown date"


def _seconds(iso: str) -> int:
    return round(datetime.fromisoformat(iso).timestamp()) if iso else 0
