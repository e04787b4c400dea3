"""Raw counts to SI units for one rig: the mapping, where it is kept, and how it is measured.

Each sensor is taken as linear between two known points: a flex sensor between the
straight finger (0°) and the most comfortable bend (its angle measured with a goniometer),
a plunger potentiometer between the touch point (0 m, where the release stops) and a
displacement measured with calipers. The pressure sensor keeps the electronics' nominal
gain (the report's 9.0e-2 kPa per count) and has its zero taken at the touch point, where
the syringe is unpressured: there is no known reference pressure at home.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from statistics import fmean

from exo_driver.real_rig import wire
from exo_driver.real_rig.serial_link import RigError, SerialLink
from exo_driver.real_rig.wire import ChannelLimits, Command, Configure, Release, Status, Telemetry
from exo_driver.runtime.clock import Clock, MonotonicClock
from exo_driver.runtime.rig_interface import RigReading
from protocols.atomic_write import write_atomically
from protocols.records import CHANNELS, JOINTS, Pair

#: Section 3.2: the INA118-amplified MPX2050GP resolves 9.0e-2 kPa per count.
NOMINAL_PRESSURE_PA_PER_COUNT = 90.0
#: The report's `touch < .22` of full scale: at or above, the plunger is unloaded (firmware default).
DEFAULT_TOUCH_THRESHOLD = 901
#: A flex reading this close to a rail is an unplugged or broken sensor.
FLEX_VALID_COUNTS = (20, 4075)
FORMAT_VERSION = 1
#: A joint must move the flex reading by this much between straight and bent.
MIN_FLEX_CHANGE_COUNTS = 50
#: A plunger must move its potentiometer by this much while advancing.
MIN_PLUNGER_CHANGE_COUNTS = 10
DEFAULT_BEND_DEG = {"mcp": 90.0, "pip": 100.0, "dip": 80.0}
ADVANCE_DUTY = 0.4
#: How long each plunger is driven forward: far enough to measure with calipers.
ADVANCE_S = 1.0
SAMPLES = 10


class CalibrationError(Exception):
    """Calibration failed or a stored calibration is unusable: one line saying why and what to do."""


@dataclass(frozen=True, slots=True)
class LinearMap:
    """value = (counts − counts_at_zero) · per_count."""

    counts_at_zero: float
    per_count: float

    @classmethod
    def through(cls, counts_a: float, value_a: float, counts_b: float, value_b: float) -> LinearMap:
        per_count = (value_b - value_a) / (counts_b - counts_a)
        return cls(counts_a - value_a / per_count, per_count)

    def value(self, counts: float) -> float:
        return (counts - self.counts_at_zero) * self.per_count

    def counts(self, value: float) -> float:
        return self.counts_at_zero + value / self.per_count


@dataclass(frozen=True, slots=True)
class RigLimits:
    """The session's limits in SI units; the device enforces them in counts, on its own."""

    #: The firmware's own backstop, above the host's reverse-on-load (250 kPa) so the host acts
    #: first. The report's MPX2050GP is rated to 50 kPa only; a finger session runs to ~150 kPa,
    #: so the product needs a 0–500 kPa gauge sensor on the same 90 Pa/count scaling
    #: (docs/firmware.md). 300 kPa is 3 330 counts, inside the 12-bit range.
    max_pressure_pa: Pair = (300e3, 300e3)
    #: Plunger end stops from the touch point: 4 mm behind it, 15 mm ahead (past the FAM's
    #: maximum contraction volume with the report's syringe, so the pressure limit acts first).
    piston_range_m: tuple[Pair, Pair] = ((-0.004, 0.015), (-0.004, 0.015))
    watchdog_ms: int = 100
    link_loss_release_ms: int = 1000
    telemetry_rate_hz: int = 100


@dataclass(frozen=True, slots=True)
class Calibration:
    device_id: str  # 16 hex digits, HelloReply.device_id_text
    joint_deg: tuple[LinearMap, LinearMap, LinearMap]  # flex counts → degrees, MCP PIP DIP
    piston_m: tuple[LinearMap, LinearMap]  # plunger counts → metres from the touch point
    pressure_pa: tuple[LinearMap, LinearMap]
    touch_threshold_counts: tuple[int, int] = (DEFAULT_TOUCH_THRESHOLD, DEFAULT_TOUCH_THRESHOLD)
    calibrated_at: str = ""  # ISO 8601, UTC

    def reading(self, telemetry: Telemetry, t_s: float) -> RigReading:
        """SI readings; NaN for a flex sensor next to a rail (unplugged or broken)."""
        low, high = FLEX_VALID_COUNTS
        joints = tuple(
            m.value(c) if low <= c <= high else math.nan for m, c in zip(self.joint_deg, telemetry.flex, strict=True)
        )
        pistons = tuple(m.value(c) for m, c in zip(self.piston_m, telemetry.plunger, strict=True))
        pressures = tuple(m.value(c) for m, c in zip(self.pressure_pa, telemetry.pressure, strict=True))
        return RigReading(t_s, joints, pistons, pressures)  # type: ignore[arg-type]

    def device_config(self, limits: RigLimits) -> Configure:
        """The CONFIGURE that makes the device enforce `limits` in its own counts."""

        def count(value: float) -> int:
            return max(0, min(wire.ADC_MAX, round(value)))

        channels = []
        for ch in range(2):
            low, high = sorted(count(self.piston_m[ch].counts(x)) for x in limits.piston_range_m[ch])
            pressure = max(1, count(self.pressure_pa[ch].counts(limits.max_pressure_pa[ch])))
            channels.append(ChannelLimits(pressure, low, max(high, low + 1), self.touch_threshold_counts[ch]))
        return Configure(
            limits.telemetry_rate_hz, 3, limits.watchdog_ms, limits.link_loss_release_ms, (channels[0], channels[1])
        )

    def to_json(self) -> dict:
        def maps(items):
            return [{"counts_at_zero": m.counts_at_zero, "per_count": m.per_count} for m in items]

        return {
            "format": FORMAT_VERSION,
            "device_id": self.device_id,
            "calibrated_at": self.calibrated_at,
            "joint_deg": dict(zip(JOINTS, maps(self.joint_deg), strict=True)),
            "piston_m": dict(zip(CHANNELS, maps(self.piston_m), strict=True)),
            "pressure_pa": dict(zip(CHANNELS, maps(self.pressure_pa), strict=True)),
            "touch_threshold_counts": dict(zip(CHANNELS, self.touch_threshold_counts, strict=True)),
        }

    @classmethod
    def from_json(cls, data: object, source: str) -> Calibration:
        """Parse a stored calibration; CalibrationError names `source` and the bad field."""

        def fail(field: str, problem: str):
            raise CalibrationError(f"{source}: {field} {problem}; run `exo-session rig calibrate` again")

        if not isinstance(data, dict):
            fail("the file", "is not a JSON object")
        if data.get("format") != FORMAT_VERSION:
            fail("format", f"must be {FORMAT_VERSION}, got {data.get('format')!r}")
        device_id = data.get("device_id")
        if not (
            isinstance(device_id, str) and len(device_id) == 16 and all(c in "0123456789abcdef" for c in device_id)
        ):
            fail("device_id", "must be 16 lower-case hex digits")

        def linear(group: str, names) -> tuple:
            section = data.get(group)
            if not isinstance(section, dict):
                fail(group, "is missing")
            out = []
            for name in names:
                entry = section.get(name)
                field = f"{group}.{name}"
                if not isinstance(entry, dict):
                    fail(field, "is missing")
                zero, per = entry.get("counts_at_zero"), entry.get("per_count")
                if not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (zero, per)
                ):
                    fail(field, "needs finite numbers counts_at_zero and per_count")
                if per == 0:
                    fail(f"{field}.per_count", "must not be 0")
                out.append(LinearMap(float(zero), float(per)))
            return tuple(out)

        touch = data.get("touch_threshold_counts", {})
        thresholds = tuple(
            touch.get(name, DEFAULT_TOUCH_THRESHOLD) if isinstance(touch, dict) else None for name in CHANNELS
        )
        if not all(isinstance(t, int) and 1 <= t < wire.ADC_MAX for t in thresholds):
            fail("touch_threshold_counts", f"must be whole numbers from 1 to {wire.ADC_MAX - 1}")
        return cls(
            device_id,
            linear("joint_deg", JOINTS),
            linear("piston_m", CHANNELS),  # type: ignore[arg-type]
            linear("pressure_pa", CHANNELS),
            thresholds,
            str(data.get("calibrated_at", "")),
        )  # type: ignore[arg-type]


class CalibrationStore:
    """Calibrations as JSON files, one per device id, under `folder`/calibration/."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder) / "calibration"

    def path_for(self, device_id: str) -> Path:
        return self.folder / f"{device_id}.json"

    def load(self, device_id: str) -> Calibration | None:
        path = self.path_for(device_id)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None
        except OSError as error:
            raise CalibrationError(f"cannot read {path}: {error.strerror}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise CalibrationError(
                f"{path}: not valid JSON (line {error.lineno}); run `exo-session rig calibrate` again"
            ) from None
        calibration = Calibration.from_json(data, str(path))
        if calibration.device_id != device_id:
            raise CalibrationError(f"{path}: device_id is {calibration.device_id}, expected {device_id}")
        return calibration

    def save(self, calibration: Calibration) -> Path:
        """Written whole (protocols.atomic_write): a reader sees the old file or the new one, never half of one."""
        path = self.path_for(calibration.device_id)
        path.parent.parent.mkdir(mode=0o700, parents=True, exist_ok=True)  # the data folder: its owner's alone
        path.parent.mkdir(mode=0o700, exist_ok=True)
        text = json.dumps(calibration.to_json(), indent=2) + "\n"
        return write_atomically(path, lambda out: out.write(text.encode("utf-8")))


# ---- the walk-through ---------------------------------------------------------------------

Ask = Callable[[str], str]
Say = Callable[[str], None]


def run_calibration(
    link: SerialLink, ask: Ask, say: Say, clock: Clock | None = None, advance_s: float = ADVANCE_S
) -> Calibration:
    """Walk the user through each flex sensor and each plunger on an open link.

    `ask` shows a prompt and returns the typed line (`input`), `say` shows a line (`print`).
    The pumps move only after the user has taken the glove off the hand, each forward for
    `advance_s` (a test may take a shorter stroke than a person with calipers would).
    """
    clock = clock or MonotonicClock()
    if link.device is None:
        raise RigError("the link is not open")
    say(f"Calibrating the rig {link.device.device_id_text} on {link.url}.")
    ask("Put the glove on. Straighten the finger fully and press Enter.")
    straight = _average(link, "flex")
    bent, angles = [], []
    for j, joint in enumerate(JOINTS):
        name = joint.upper()
        ask(f"Bend the {name} joint as far as is comfortable, hold it there and press Enter.")
        bent.append(_average(link, "flex")[j])
        if abs(bent[j] - straight[j]) < MIN_FLEX_CHANGE_COUNTS:
            raise CalibrationError(
                f"the {name} flex sensor read {straight[j]:.0f} straight and {bent[j]:.0f} bent: "
                f"check that it sits over the joint and is plugged in"
            )
        angles.append(
            _ask_number(
                ask,
                say,
                f"How many degrees is the {name} joint bent now (goniometer)? "
                f"Press Enter for {DEFAULT_BEND_DEG[joint]:g}: ",
                DEFAULT_BEND_DEG[joint],
                5.0,
                180.0,
                "degrees",
            )
        )
    joint_maps = tuple(LinearMap.through(straight[j], 0.0, bent[j], angles[j]) for j in range(3))

    ask("Now take the glove off the hand and lay it flat: the pumps will move. Press Enter when it is off.")
    say("Retracting both plungers to their touch points...")
    _release(link, clock)
    touch_plunger, touch_pressure = _average(link, "plunger"), _average(link, "pressure")
    piston_maps = []
    for ch, channel in enumerate(CHANNELS):
        say(f"Advancing the {channel} plunger for {advance_s:g} s...")
        _advance(link, ch, clock, advance_s)
        moved = _average(link, "plunger")[ch] - touch_plunger[ch]
        if moved <= -MIN_PLUNGER_CHANGE_COUNTS:
            raise CalibrationError(
                f"the {channel} plunger potentiometer reads backwards (its counts fell by "
                f"{-moved:.0f} as the plunger advanced): swap its two outer wires"
            )
        if moved < MIN_PLUNGER_CHANGE_COUNTS:
            raise CalibrationError(
                f"the {channel} plunger did not move (its potentiometer changed by {moved:.0f} "
                f"counts): check the motor, its driver and the syringe"
            )
        distance_mm = _ask_number(
            ask,
            say,
            f"How far did the {channel} plunger move, in millimetres (calipers)? ",
            None,
            0.1,
            50.0,
            "millimetres",
        )
        piston_maps.append(LinearMap(touch_plunger[ch], distance_mm / 1000.0 / moved))
        _release(link, clock)
    pressure_maps = tuple(LinearMap(touch_pressure[ch], NOMINAL_PRESSURE_PA_PER_COUNT) for ch in range(2))
    return Calibration(
        link.device.device_id_text,
        joint_maps,
        tuple(piston_maps),
        pressure_maps,  # type: ignore[arg-type]
        calibrated_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )


def _ask_number(ask: Ask, say: Say, prompt: str, default: float | None, low: float, high: float, unit: str) -> float:
    while True:
        answer = ask(prompt).strip()
        if not answer and default is not None:
            return default
        try:
            value = float(answer)
        except ValueError:
            value = math.nan
        if low <= value <= high:
            return value
        hint = f", or just press Enter for {default:g}" if default is not None else ""
        say(f"Please type a number of {unit} from {low:g} to {high:g}{hint}.")


def _average(link: SerialLink, field: str) -> list[float]:
    """The mean of the next SAMPLES telemetry frames' raw `field` counts."""
    latest = link.latest()
    count = latest.count if latest else 0
    samples = []
    for _ in range(SAMPLES):
        received = link.next_telemetry(after=count, timeout_s=link.timeout_s)
        count = received.count
        samples.append(getattr(received.telemetry, field))
    return [fmean(values) for values in zip(*samples, strict=True)]


def _release(link: SerialLink, clock: Clock) -> None:
    """Retract both plungers and wait until the device reports them at their touch points."""
    # A command first clears any earlier "released"; then only telemetry that has seen it counts.
    command_seq = link.send(Command((0, 0)))
    link.send(Release())
    deadline = clock.now() + 25.0  # the firmware itself gives up after 20 s
    received = link.next_telemetry(after=link.latest().count, timeout_s=link.timeout_s)  # type: ignore[union-attr]
    while True:
        t = received.telemetry
        if t.last_command_seq == command_seq and t.status & Status.RELEASED and not t.status & Status.RELEASING:
            return
        if t.status & (Status.RELEASE_TIMEOUT | Status.ESTOP) or clock.now() > deadline:
            raise CalibrationError(
                "the plungers did not reach their touch points: check the touch sensors and the "
                "syringes, then calibrate again"
            )
        received = link.next_telemetry(after=received.count, timeout_s=link.timeout_s)


def _advance(link: SerialLink, channel: int, clock: Clock, advance_s: float) -> None:
    """Drive one plunger forward at ADVANCE_DUTY for `advance_s`, commanding at 100 Hz, then hold."""
    duty = [0, 0]
    duty[channel] = wire.duty_to_wire(ADVANCE_DUTY)
    start = clock.now()
    ticks = round(advance_s / 0.01)
    for k in range(ticks + 30):  # 0.3 s of holding at the end lets the plunger settle
        link.send(Command((duty[0], duty[1]) if k < ticks else (0, 0)))
        clock.sleep_until(start + (k + 1) * 0.01)
