"""The rig firmware's I/O node in Python: what the emulator runs behind its serial port.

A line-by-line twin of firmware/core/node.c (read that for the why of each rule); a test
drives both with the same random scripts and requires identical motor outputs and identical
bytes on the line. Times are the device's wrapping 32-bit microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import (
    ChannelLimits,
    Command,
    Configure,
    Configured,
    EmergencyStop,
    FactoryAnswer,
    FactoryCalibration,
    Fault,
    FaultCode,
    FrameDecoder,
    Hello,
    HelloReply,
    ReadFactoryCalibration,
    Release,
    Status,
    Telemetry,
    WriteFactoryCalibration,
)

FW_MAX_PRESSURE_COUNTS = 3450  # ~300 kPa: the firmware backstop above the host's 250 kPa reverse-on-load
FW_PLUNGER_MIN_COUNTS = 100
FW_PLUNGER_MAX_COUNTS = 3995
FW_WATCHDOG_MS = 100
DEFAULT_TOUCH_THRESHOLD = 901
DEFAULT_TELEMETRY_HZ = 100
DEFAULT_LINK_LOSS_RELEASE_MS = 1000
RELEASE_DUTY = 500  # beyond friction: about 1 mm/s of plunger (node.h)
#: The drive stage's load-aware friction boost, as node.h defines it.
BOOST_DUTY = 5300
BOOST_DEADBAND = 50
PRESSURE_ZERO_COUNTS = 110
ASSIST_PER_1000_COUNTS = 1208
RELEASE_TIMEOUT_MS = 20000
SENSOR_LOW = 20
SENSOR_HIGH = 4075
TX_CAPACITY = 512

_U32 = 0xFFFFFFFF
_PLUNGER_FAULT, _PRESSURE_FAULT = 1, 2


def default_config() -> Configure:
    limits = ChannelLimits(
        FW_MAX_PRESSURE_COUNTS, FW_PLUNGER_MIN_COUNTS, FW_PLUNGER_MAX_COUNTS, DEFAULT_TOUCH_THRESHOLD
    )
    return Configure(DEFAULT_TELEMETRY_HZ, 3, FW_WATCHDOG_MS, DEFAULT_LINK_LOSS_RELEASE_MS, (limits, limits))


def drive_duty(duty: int, pressure_counts: int) -> int:
    """node.c's node_drive_duty, the same integers: the drive stage after the node's decision,
    A.1's friction boost less the pressure's help when pulling back."""
    if -BOOST_DEADBAND < duty < BOOST_DEADBAND:
        return 0
    if duty > 0:
        return min(10000, duty + BOOST_DUTY)
    above_zero = pressure_counts - PRESSURE_ZERO_COUNTS
    assist = above_zero * ASSIST_PER_1000_COUNTS // 1000 if above_zero > 0 else 0  # both ≥ 0: // truncates as C does
    return max(-10000, duty - max(0, BOOST_DUTY - assist))


def _since(now: int, then: int) -> int:
    elapsed = (now - then) & _U32
    return 0 if elapsed >= 0x80000000 else elapsed


class FactoryStorage(Protocol):
    """node.h's node_storage_t: where the device keeps its factory calibration record."""

    def read(self) -> bytes | None:
        """The kept record, or None when none was ever written."""

    def write(self, record: bytes) -> bool:
        """Keep `record` through power-off; False when storing failed."""


@dataclass
class MemoryStorage:
    """Storage in memory: the emulator's, and the twin test's (`failing` makes writes fail)."""

    record: bytes | None = None
    failing: bool = False

    def read(self) -> bytes | None:
        return self.record

    def write(self, record: bytes) -> bool:
        if self.failing:
            return False
        self.record = bytes(record)
        return True


@dataclass(frozen=True, slots=True)
class Inputs:
    """Raw ADC counts as the firmware samples them."""

    plunger: tuple[int, int]
    pressure: tuple[int, int]
    touch: tuple[int, int]
    flex: tuple[int, int, int]
    estop_button: bool = False


@dataclass(frozen=True, slots=True)
class Outputs:
    duty: tuple[int, int]  # ±10000
    enable: tuple[bool, bool]


@dataclass
class EmulatedFirmware:
    firmware_version: str
    device_id: int
    capabilities: int
    storage: FactoryStorage | None = None
    rx: FrameDecoder = field(default_factory=lambda: FrameDecoder("device"))
    tx_seq: int = 0
    tx: bytearray = field(default_factory=bytearray)
    tx_dropped: int = 0
    last_frame_us: int = 0
    link_loss_handled: bool = False
    session_open: bool = False
    config: Configure = field(default_factory=default_config)
    have_command: bool = False
    last_command_us: int = 0
    last_command_seq: int = 0
    command_duty: tuple[int, int] = (0, 0)
    command_flags: int = 0
    button_pressed: bool = False
    estop: bool = False
    releasing: bool = False
    released: bool = False
    release_timeout: bool = False
    release_started_us: int = 0
    previous_status: int = 0
    previous_sensor_faults: list[int] = field(default_factory=lambda: [0, 0])
    telemetry_started: bool = False
    last_telemetry_us: int = 0  # the grid point of the last frame sent

    # ---- the line ----------------------------------------------------------------------

    def receive(self, data: bytes, now_us: int) -> None:
        """Bytes that arrived from the host at `now_us`."""
        for seq, message in self.rx.feed(data):
            self._handle(seq, message, now_us & _U32)

    def take_output(self) -> bytes:
        """The queued replies, telemetry and faults, as bytes for the line."""
        out = bytes(self.tx)
        self.tx.clear()
        return out

    def _send(self, message: wire.Message) -> None:
        frame = wire.encode_frame(message, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        if len(frame) > TX_CAPACITY - len(self.tx):
            self.tx_dropped += 1
            return
        self.tx += frame

    def _fault(self, code: FaultCode, channel: int, value: int, limit: int) -> None:
        if self.session_open:
            self._send(Fault(code, channel, value, limit))

    # ---- frames ------------------------------------------------------------------------

    def _handle(self, seq: int, message: wire.Message, now: int) -> None:
        self.last_frame_us = now
        self.link_loss_handled = False
        if isinstance(message, Hello):
            self._send(HelloReply(wire.PROTOCOL_VERSION, self.capabilities, self.device_id, self.firmware_version))
            if message.protocol_version == wire.PROTOCOL_VERSION:
                self._open_session()
            else:
                self.session_open = False
                self.have_command = False
        elif isinstance(message, Configure):
            if self.session_open:
                self._configure(message)
        elif isinstance(message, Command):
            if self.session_open:
                self.last_command_seq = seq
            if self.session_open and not self.releasing:
                self.have_command = True
                self.last_command_us = now
                self.command_duty = message.duty
                self.command_flags = message.flags
                self.released = False
        elif isinstance(message, Release):
            if self.session_open and not self.estop and not self.releasing:
                self._start_release(now)
        elif isinstance(message, EmergencyStop):
            self._emergency_stop(wire.ESTOP_BY_COMMAND)
        elif isinstance(message, ReadFactoryCalibration):
            if self.session_open:
                self._reply_factory(FactoryAnswer.READ)
        elif isinstance(message, WriteFactoryCalibration) and self.session_open:
            self._write_factory(message.record)

    def _reply_factory(self, answer: FactoryAnswer) -> None:
        record = self.storage.read() if self.storage is not None else None
        self._send(FactoryCalibration(record is not None, answer, record or bytes(wire.FACTORY_RECORD_BYTES)))

    def _write_factory(self, record: bytes) -> None:
        if self.have_command or self.releasing:
            answer = FactoryAnswer.REFUSED_MOTORS_ON
        elif not wire.factory_record_sealed(self.device_id, record):
            answer = FactoryAnswer.REFUSED_RECORD
        elif self.storage is None or not self.storage.write(record) or self.storage.read() != record:
            answer = FactoryAnswer.STORAGE_FAILED
        else:
            answer = FactoryAnswer.WRITTEN
        self._reply_factory(answer)

    def _open_session(self) -> None:
        self.session_open = True
        self.config = default_config()
        self.have_command = False
        self.last_command_seq = 0
        self.estop = self.button_pressed
        self.release_timeout = False
        self.telemetry_started = False
        self.previous_status = 0
        self.previous_sensor_faults = [0, 0]

    def _configure(self, requested: Configure) -> None:
        limits = tuple(
            replace(
                limit,
                max_pressure_counts=min(limit.max_pressure_counts, FW_MAX_PRESSURE_COUNTS),
                plunger_min_counts=max(limit.plunger_min_counts, FW_PLUNGER_MIN_COUNTS),
                plunger_max_counts=min(limit.plunger_max_counts, FW_PLUNGER_MAX_COUNTS),
            )
            for limit in requested.limits
        )
        for ch, limit in enumerate(limits):
            if limit.plunger_min_counts >= limit.plunger_max_counts:
                self._fault(FaultCode.CONFIG_REFUSED, ch, limit.plunger_min_counts, limit.plunger_max_counts)
                return
        self.config = Configure(
            requested.telemetry_rate_hz,
            requested.enabled_channels,
            min(requested.watchdog_ms, FW_WATCHDOG_MS),
            requested.link_loss_release_ms,
            limits,
        )
        c = self.config
        self._send(Configured(c.telemetry_rate_hz, c.enabled_channels, c.watchdog_ms, c.link_loss_release_ms, c.limits))

    def _start_release(self, now: int) -> None:
        self.have_command = False
        self.releasing = True
        self.released = False
        self.release_timeout = False
        self.release_started_us = now

    def _emergency_stop(self, cause: int) -> None:
        if not self.estop:
            self.estop = True
            self._fault(FaultCode.ESTOP, wire.NO_CHANNEL, cause, 0)
        self.releasing = False
        self.have_command = False

    # ---- the tick ----------------------------------------------------------------------

    def _channel_enabled(self, ch: int) -> bool:
        return bool(self.config.enabled_channels >> ch & 1)

    def _watchdog_fed(self, now: int, period: int) -> bool:
        if not self.have_command:
            return False
        elapsed = _since(now, self.last_command_us)
        limit = self.config.watchdog_ms * 1000
        if elapsed <= limit and period <= limit - elapsed:
            return True
        self.have_command = False
        self._fault(FaultCode.WATCHDOG, wire.NO_CHANNEL, elapsed // 1000, self.config.watchdog_ms)
        return False

    def _watch_link(self, now: int) -> None:
        if not self.session_open or self.link_loss_handled:
            return
        silent = _since(now, self.last_frame_us)
        if silent >= self.config.link_loss_release_ms * 1000:
            self.link_loss_handled = True
            self._fault(FaultCode.LINK_LOSS, wire.NO_CHANNEL, silent // 1000, self.config.link_loss_release_ms)
            if not self.estop and not self.releasing:
                self._start_release(now)

    def _follow_release(self, now: int, inputs: Inputs, faults: list[int]) -> list[bool]:
        done = []
        pending = None
        for ch in range(2):
            limits = self.config.limits[ch]
            finished = (
                not self._channel_enabled(ch)
                or faults[ch] != 0
                or inputs.touch[ch] >= limits.touch_threshold_counts
                or inputs.plunger[ch] <= limits.plunger_min_counts
            )
            done.append(finished)
            if not finished and pending is None:
                pending = ch
        if not self.releasing:
            return done
        if pending is None:
            self.releasing = False
            self.released = True
            return done
        elapsed = _since(now, self.release_started_us)
        if elapsed >= RELEASE_TIMEOUT_MS * 1000:
            self.releasing = False
            self.release_timeout = True
            self._fault(FaultCode.RELEASE_TIMEOUT, pending, inputs.plunger[pending], elapsed // 1000)
        return done

    def tick(self, now_us: int, period_us: int, inputs: Inputs) -> Outputs:
        """Decide the motor outputs that hold from `now_us` for `period_us`."""
        now = now_us & _U32
        status = 0
        self.button_pressed = inputs.estop_button
        if inputs.estop_button:
            status |= Status.ESTOP_BUTTON
            self._emergency_stop(wire.ESTOP_BY_BUTTON)
        commanded = self._watchdog_fed(now, period_us)
        self._watch_link(now)

        faults = [0, 0]
        for ch in range(2):
            if not self._channel_enabled(ch):
                continue
            limits = self.config.limits[ch]
            if not SENSOR_LOW <= inputs.plunger[ch] <= SENSOR_HIGH:
                faults[ch] |= _PLUNGER_FAULT
            if not SENSOR_LOW <= inputs.pressure[ch] <= SENSOR_HIGH:
                faults[ch] |= _PRESSURE_FAULT
            if faults[ch]:
                status |= wire.SENSOR_FAULT[ch]
            if inputs.pressure[ch] >= limits.max_pressure_counts:
                status |= wire.PRESSURE_LIMIT[ch]
            if inputs.plunger[ch] >= limits.plunger_max_counts or inputs.plunger[ch] <= limits.plunger_min_counts:
                status |= wire.END_STOP[ch]
        release_done = self._follow_release(now, inputs, faults)

        duties, enables = [], []
        for ch in range(2):
            limits = self.config.limits[ch]
            allowed = self.session_open and not self.estop and self._channel_enabled(ch)
            duty = 0
            if allowed and self.releasing:
                duty = 0 if release_done[ch] else -RELEASE_DUTY
            elif allowed and commanded:
                duty = self.command_duty[ch]
            if faults[ch]:
                duty = 0
            if duty > 0 and (status & wire.PRESSURE_LIMIT[ch] or inputs.plunger[ch] >= limits.plunger_max_counts):
                duty = 0
            if duty < 0 and inputs.plunger[ch] <= limits.plunger_min_counts:
                duty = 0
            braking = commanded and not self.releasing and bool(self.command_flags & wire.CommandFlag.BRAKE)
            duties.append(duty)
            enables.append(allowed and (duty != 0 or braking))

        if self.session_open:
            status |= Status.SESSION
            if not commanded:
                status |= Status.WATCHDOG
        if self.estop:
            status |= Status.ESTOP
        if self.releasing:
            status |= Status.RELEASING
        if self.released:
            status |= Status.RELEASED
        if self.release_timeout:
            status |= Status.RELEASE_TIMEOUT

        rising = status & ~self.previous_status
        for ch in range(2):
            limits = self.config.limits[ch]
            if rising & wire.PRESSURE_LIMIT[ch]:
                self._fault(FaultCode.PRESSURE_LIMIT, ch, inputs.pressure[ch], limits.max_pressure_counts)
            if rising & wire.END_STOP[ch]:
                stop = (
                    limits.plunger_max_counts
                    if inputs.plunger[ch] >= limits.plunger_max_counts
                    else limits.plunger_min_counts
                )
                self._fault(FaultCode.END_STOP, ch, inputs.plunger[ch], stop)
            new_faults = faults[ch] & ~self.previous_sensor_faults[ch]
            if new_faults & _PLUNGER_FAULT:
                self._fault(FaultCode.PLUNGER_SENSOR, ch, inputs.plunger[ch], 0)
            if new_faults & _PRESSURE_FAULT:
                self._fault(FaultCode.PRESSURE_SENSOR, ch, inputs.pressure[ch], 0)
            self.previous_sensor_faults[ch] = faults[ch]
        self.previous_status = int(status)

        outputs = Outputs((duties[0], duties[1]), (enables[0], enables[1]))
        # On a fixed grid of the configured rate, at the tick nearest each grid point (node.c says why).
        interval = 1_000_000 // self.config.telemetry_rate_hz
        if self.session_open and (
            not self.telemetry_started or _since(now, self.last_telemetry_us) + period_us // 2 >= interval
        ):
            resync = not self.telemetry_started or _since(now, self.last_telemetry_us) >= 2 * interval
            self._send(
                Telemetry(
                    now,
                    self.last_command_seq,
                    inputs.plunger,
                    inputs.pressure,
                    inputs.touch,
                    inputs.flex,
                    int(status),
                    outputs.duty,
                    min(self.rx.rejected_total, 0xFFFF),
                )
            )
            self.telemetry_started = True
            self.last_telemetry_us = now if resync else (self.last_telemetry_us + interval) & _U32
        return outputs
