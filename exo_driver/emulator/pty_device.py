"""An emulated finger rig that speaks wire protocol 1 on a pseudo-terminal, backed by any Rig.

`serve_emulator(rig)` is the plug-in point: give it the simulated finger (or the stand-in)
and a host talks to it through pyserial exactly as to the LPC1768. Behind the pty sits
`EmulatedDevice`: the firmware's node logic (exo_driver.emulator.emulated_firmware, the twin of
firmware/core/node.c), sensors with per-device gains and offsets (seeded, so calibration
matters), and motors whose duty drives the backing rig one control period per tick. Like a
board from the factory it keeps a factory calibration: its sensors' true gains and offsets,
so a host without a calibration of its own can run a session on it.
"""

from __future__ import annotations

import contextlib
import os
import random
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from exo_driver.emulator.emulated_firmware import EmulatedFirmware, Inputs, MemoryStorage, Outputs, drive_duty
from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import Calibration, LinearMap
from exo_driver.real_rig.factory_calibration import pack_record
from exo_driver.runtime.realtime import EMULATOR_PRIORITY, realtime
from exo_driver.runtime.rig_interface import MOTORS_OFF, Rig, RigCommand, RigReading

FIRMWARE_VERSION = "1.1.0-emulator"
CAPABILITIES = (
    wire.Capability.TWO_CHANNELS
    | wire.Capability.FLEX_SENSORS
    | wire.Capability.TOUCH_SENSORS
    | wire.Capability.LINK_LOSS_RELEASE
    | wire.Capability.FACTORY_CALIBRATION
    | wire.Capability.EMULATOR
)
TICK_US = 10_000  # the emulator's firmware ticks with the backing rig's 100 Hz period
#: When every emulated device was "calibrated at the factory".
FACTORY_CALIBRATED_AT = "2026-01-01T00:00:00+00:00"


def device_id_for(seed: int) -> int:
    """A stable 64-bit device id per seed (a real LPC1768 reads its serial number)."""
    return 0xE301 << 48 | random.Random(f"device-{seed}").getrandbits(48)


@dataclass(frozen=True)
class SensorCharacteristics:
    """How one device's electronics turn the physical values into 12-bit counts."""

    plunger_counts_per_m: tuple[float, float]
    plunger_counts_at_touch: tuple[float, float]
    pressure_counts_per_pa: tuple[float, float]
    pressure_counts_at_zero: tuple[float, float]
    flex_counts_per_deg: tuple[float, float, float]
    flex_counts_straight: tuple[float, float, float]
    touch_unloaded_counts: float = 2700.0
    touch_loaded_counts: float = 300.0
    #: Syringe pressure over which the touch sensor goes from unloaded to loaded.
    touch_span_pa: float = 300.0
    noise_counts: float = 1.0

    @classmethod
    def seeded(cls, seed: int) -> SensorCharacteristics:
        """Nominal values (a 55 mm pot, the report's 90 Pa per count, resistive flex sensors) with spread."""
        rng = random.Random(f"sensors-{seed}")

        def spread(nominal: float, fraction: float, n: int) -> tuple:
            return tuple(nominal * (1.0 + rng.uniform(-fraction, fraction)) for _ in range(n))

        def offset(nominal: float, width: float, n: int) -> tuple:
            return tuple(nominal + rng.uniform(-width, width) for _ in range(n))

        return cls(
            spread(74_000.0, 0.05, 2),
            offset(600.0, 60.0, 2),
            spread(1 / 90.0, 0.03, 2),
            offset(110.0, 30.0, 2),
            spread(11.0, 0.15, 3),
            offset(1500.0, 150.0, 3),
        )

    def inputs(self, reading: RigReading, rng: random.Random) -> Inputs:
        def count(value: float) -> int:
            if value != value:
                return 0  # a sensor that gave nothing reads like a broken wire
            return max(0, min(wire.ADC_MAX, round(value + rng.gauss(0.0, self.noise_counts))))

        plunger = tuple(
            count(self.plunger_counts_at_touch[ch] + self.plunger_counts_per_m[ch] * reading.piston_m[ch])
            for ch in range(2)
        )
        pressure = tuple(
            count(self.pressure_counts_at_zero[ch] + self.pressure_counts_per_pa[ch] * reading.pressure_pa[ch])
            for ch in range(2)
        )
        loaded = [min(1.0, max(0.0, p / self.touch_span_pa)) for p in reading.pressure_pa]
        touch = tuple(
            count(self.touch_unloaded_counts + (self.touch_loaded_counts - self.touch_unloaded_counts) * x)
            for x in loaded
        )
        flex = tuple(
            count(self.flex_counts_straight[j] + self.flex_counts_per_deg[j] * reading.joint_deg[j]) for j in range(3)
        )
        return Inputs(plunger, pressure, touch, flex)  # type: ignore[arg-type]

    def calibration(self, device_id: str, calibrated_at: str = "") -> Calibration:
        """The mapping an ideal calibration of these sensors finds: the inverse of `inputs`."""
        return Calibration(
            device_id,
            tuple(LinearMap(self.flex_counts_straight[j], 1 / self.flex_counts_per_deg[j]) for j in range(3)),
            tuple(LinearMap(self.plunger_counts_at_touch[ch], 1 / self.plunger_counts_per_m[ch]) for ch in range(2)),
            tuple(LinearMap(self.pressure_counts_at_zero[ch], 1 / self.pressure_counts_per_pa[ch]) for ch in range(2)),
            calibrated_at=calibrated_at,
        )  # type: ignore[arg-type]


class EmulatedDevice:
    """The rig as the firmware sees it: frames in, raw sensors, motor outputs, frames out.

    `factory_calibration=False` makes a board on which none was ever written.
    """

    def __init__(self, rig: Rig, seed: int = 0, factory_calibration: bool = True) -> None:
        self.rig = rig
        self.sensors = SensorCharacteristics.seeded(seed)
        device_id = device_id_for(seed)
        self.storage = MemoryStorage()
        if factory_calibration:
            self.storage.record = pack_record(self.sensors.calibration(f"{device_id:016x}", FACTORY_CALIBRATED_AT))
        self.firmware = EmulatedFirmware(FIRMWARE_VERSION, device_id, int(CAPABILITIES), self.storage)
        self.outputs = Outputs((0, 0), (False, False))
        self._noise = random.Random(f"noise-{seed}")
        self._reading: RigReading | None = None

    def start(self) -> None:
        self.rig.start()
        self._reading = self.rig.read()
        if self._reading is None:
            self.rig.write(MOTORS_OFF)
            self._reading = self.rig.read()
        if self._reading is None:
            raise RuntimeError("the rig behind the emulator gave no reading after start() and one write()")

    def receive(self, data: bytes, now_us: int) -> None:
        self.firmware.receive(data, now_us)

    def tick(self, now_us: int) -> bytes:
        """One 10 ms firmware tick: sample, decide, drive the rig for the coming period."""
        self._reading = self.rig.read() or self._reading
        inputs = self.sensors.inputs(self._reading, self._noise)
        self.outputs = out = self.firmware.tick(now_us, TICK_US, inputs)
        duty = tuple(
            drive_duty(out.duty[ch], inputs.pressure[ch]) / wire.DUTY_SCALE if out.enable[ch] else 0.0
            for ch in range(2)
        )
        self.rig.write(RigCommand(duty=duty))  # type: ignore[arg-type]
        return self.firmware.take_output()


class PtyEmulator:
    """An EmulatedDevice on a pseudo-terminal in raw mode, ticking in real time."""

    def __init__(self, device: EmulatedDevice) -> None:
        self.device = device
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # keep the host's bytes exactly as sent: no echo, no line editing
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.late_ticks = 0
        self.dropped_bytes = 0

    def serve(self, stop: threading.Event) -> None:
        # A microcontroller is never kept waiting by the host's other work: ask for that, below the
        # host's loop, for as long as this serves (the calling thread is put back afterwards).
        with realtime(EMULATOR_PRIORITY):
            self._serve(stop)

    def _serve(self, stop: threading.Event) -> None:
        period = TICK_US / 1e6
        start = time.monotonic()
        next_tick = start + period
        while not stop.is_set():
            now = time.monotonic()
            if next_tick - now > 0:
                stop.wait(next_tick - now)
                continue
            # Stamped when the sensors are sampled, as the LPC1768's own timer would: after a pause
            # of this process the scheduled time lags the backing rig's (real-time) state, and a
            # frame stamped with it makes the finger look faster to the host than it moved.
            now_us = round((now - start) * 1e6)
            self.device.receive(self._read_available(), now_us)
            self._write(self.device.tick(now_us))
            next_tick += period
            if time.monotonic() - next_tick > period:  # fell behind (machine busy): resume from now
                self.late_ticks += 1
                next_tick = time.monotonic()

    def _read_available(self) -> bytes:
        chunks = []
        while True:
            try:
                chunk = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    def _write(self, data: bytes) -> None:
        if not data:
            return
        try:
            os.write(self._master, data)
        except (BlockingIOError, OSError):
            self.dropped_bytes += len(data)  # nobody is reading: a real USB serial drops too

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def serve_emulator(
    rig: Rig,
    *,
    seed: int = 0,
    stop: threading.Event | None = None,
    on_ready: Callable[[str], None] | None = None,
    factory_calibration: bool = True,
) -> None:
    """Serve wire protocol 1 on a new pty backed by `rig` until `stop` is set.

    `on_ready` receives the device path (e.g. /dev/pts/5) once the emulator listens. The
    rig is started here and closed on the way out.
    """
    device = EmulatedDevice(rig, seed, factory_calibration)
    device.start()
    emulator = PtyEmulator(device)
    try:
        if on_ready is not None:
            on_ready(emulator.path)
        emulator.serve(stop or threading.Event())
    finally:
        emulator.close()
        rig.close()
