"""Wire protocol 1 between the host and the finger rig: the messages, their frames, a decoder.

A frame on the line is COBS(type | seq | payload | CRC-16) followed by one 0x00; integers are
little-endian and every type has one fixed payload layout (docs/wire-protocol.md). The
device's twin is firmware/core/wire.c; the two are cross-tested byte for byte, so a change
here is a change there and a new protocol version.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar, Literal, NamedTuple

from cobs import cobs

PROTOCOL_VERSION = 1
#: COMMAND duty and TELEMETRY applied duty: ±10000 is ±1.0.
DUTY_SCALE = 10_000
#: Raw ADC counts are 12-bit.
ADC_MAX = 4095
#: A receiver buffers at most this many bytes before a delimiter; longer runs are "oversize".
MAX_ENCODED = 64
FIRMWARE_VERSION_BYTES = 16
#: The factory calibration record the device keeps for the host (its layout: factory_calibration.py):
#: a format byte first, its own CRC last.
FACTORY_RECORD_BYTES = 53
FACTORY_RECORD_FORMAT = 1
#: Why a run of bytes was not accepted, in the order the checks run.
REJECT_REASONS = ("empty", "oversize", "cobs", "short", "crc", "type", "length", "invalid", "stale")

_HEADER = struct.Struct("<BH")
_CRC = struct.Struct("<H")
_MIN_FRAME = _HEADER.size + _CRC.size


class MessageType(IntEnum):
    HELLO = 0x01
    CONFIGURE = 0x02
    COMMAND = 0x03
    HEARTBEAT = 0x04
    RELEASE = 0x05
    EMERGENCY_STOP = 0x06
    READ_FACTORY_CALIBRATION = 0x07
    WRITE_FACTORY_CALIBRATION = 0x08
    HELLO_REPLY = 0x81
    CONFIGURED = 0x82
    TELEMETRY = 0x83
    FAULT = 0x84
    FACTORY_CALIBRATION = 0x85


class CommandFlag(IntFlag):
    BRAKE = 0x01  # an idle channel keeps its driver enabled, holding the plunger


COMMAND_FLAGS_KNOWN = 0x01


class Status(IntFlag):
    """TELEMETRY status bits: what the device is doing and which of its own limits hold."""

    SESSION = 1 << 0
    WATCHDOG = 1 << 1  # no valid COMMAND within the watchdog time: motors stopped
    ESTOP = 1 << 2  # latched until the next HELLO
    RELEASING = 1 << 3
    RELEASED = 1 << 4
    PRESSURE_LIMIT_PROXIMAL = 1 << 5
    PRESSURE_LIMIT_DISTAL = 1 << 6
    END_STOP_PROXIMAL = 1 << 7
    END_STOP_DISTAL = 1 << 8
    SENSOR_FAULT_PROXIMAL = 1 << 9
    SENSOR_FAULT_DISTAL = 1 << 10
    RELEASE_TIMEOUT = 1 << 11
    ESTOP_BUTTON = 1 << 12


STATUS_KNOWN = (1 << 13) - 1
#: Per-channel status bits in CHANNELS order.
PRESSURE_LIMIT = (Status.PRESSURE_LIMIT_PROXIMAL, Status.PRESSURE_LIMIT_DISTAL)
END_STOP = (Status.END_STOP_PROXIMAL, Status.END_STOP_DISTAL)
SENSOR_FAULT = (Status.SENSOR_FAULT_PROXIMAL, Status.SENSOR_FAULT_DISTAL)


class Capability(IntFlag):
    TWO_CHANNELS = 1 << 0
    FLEX_SENSORS = 1 << 1
    TOUCH_SENSORS = 1 << 2
    ESTOP_BUTTON = 1 << 3
    LINK_LOSS_RELEASE = 1 << 4
    FACTORY_CALIBRATION = 1 << 5  # answers READ_ and WRITE_FACTORY_CALIBRATION
    EMULATOR = 1 << 7


class FaultCode(IntEnum):
    WATCHDOG = 1  # value: ms since the last command; limit: the watchdog time
    PRESSURE_LIMIT = 2  # value: pressure counts; limit: the configured maximum
    END_STOP = 3  # value: plunger counts; limit: the stop reached
    PLUNGER_SENSOR = 4  # value: counts next to a rail (broken wire)
    PRESSURE_SENSOR = 5
    ESTOP = 6  # value: 1 the button, 2 a host EMERGENCY_STOP
    RELEASE_TIMEOUT = 7  # value: plunger counts of the channel still short; limit: ms elapsed
    LINK_LOSS = 8  # value: ms of silence; limit: the configured release delay
    CONFIG_REFUSED = 9  # end stops outside the firmware's own; value, limit: min and max after clamping


_FAULT_CODES = frozenset(int(code) for code in FaultCode)
NO_CHANNEL = 0xFF
ESTOP_BY_BUTTON = 1
ESTOP_BY_COMMAND = 2


class FactoryAnswer(IntEnum):
    """What a FACTORY_CALIBRATION answers: a READ, or how a WRITE went."""

    READ = 0
    WRITTEN = 1  # stored and read back equal
    REFUSED_MOTORS_ON = 2  # a command or a release was in force
    REFUSED_RECORD = 3  # an unknown format, or a CRC that is not over this device's id
    STORAGE_FAILED = 4  # no storage, the write failed, or it read back different


_FACTORY_ANSWERS = frozenset(int(answer) for answer in FactoryAnswer)


class InvalidMessage(ValueError):
    """A message with a field outside its range: never sent, and dropped when received."""


def _duty_ok(duty: int) -> bool:
    return -DUTY_SCALE <= duty <= DUTY_SCALE


def _counts_ok(*counts: int) -> bool:
    return all(0 <= c <= ADC_MAX for c in counts)


@dataclass(frozen=True, slots=True)
class Hello:
    """Host → device: the first frame of a session. Its layout never changes between versions."""

    protocol_version: int = PROTOCOL_VERSION

    TYPE: ClassVar = MessageType.HELLO
    LAYOUT: ClassVar = struct.Struct("<H")

    def values(self) -> tuple:
        return (self.protocol_version,)

    @classmethod
    def from_values(cls, v: tuple) -> Hello:
        return cls(*v)

    def problem(self) -> str | None:
        return None if 0 <= self.protocol_version <= 0xFFFF else "protocol_version must be 0..65535"


@dataclass(frozen=True, slots=True)
class HelloReply:
    """Device → host, to every HELLO. Its layout never changes between versions."""

    protocol_version: int
    capabilities: int
    device_id: int
    firmware_version: str

    TYPE: ClassVar = MessageType.HELLO_REPLY
    LAYOUT: ClassVar = struct.Struct("<HIQ16s")

    def values(self) -> tuple:
        return (self.protocol_version, self.capabilities, self.device_id, self.firmware_version.encode("ascii"))

    @classmethod
    def from_values(cls, v: tuple) -> HelloReply:
        raw = v[3]
        text = raw.rstrip(b"\0")
        if b"\0" in text or not text.isascii():
            raise InvalidMessage("firmware_version must be ASCII followed only by NUL padding")
        return cls(v[0], v[1], v[2], text.decode("ascii"))

    def problem(self) -> str | None:
        text = self.firmware_version
        if not (1 <= len(text) <= FIRMWARE_VERSION_BYTES and all(" " <= c <= "~" for c in text)):
            return f"firmware_version must be 1..{FIRMWARE_VERSION_BYTES} printable ASCII characters"
        if not (
            0 <= self.protocol_version <= 0xFFFF
            and 0 <= self.capabilities <= 0xFFFFFFFF
            and 0 <= self.device_id < 1 << 64
        ):
            return "protocol_version, capabilities or device_id out of range"
        return None

    @property
    def device_id_text(self) -> str:
        """The device id as people and file names see it: 16 hex digits."""
        return f"{self.device_id:016x}"


@dataclass(frozen=True, slots=True)
class ChannelLimits:
    """One channel's hard limits in raw counts; the device only ever tightens them."""

    max_pressure_counts: int
    plunger_min_counts: int
    plunger_max_counts: int
    touch_threshold_counts: int  # at or above: the plunger is unloaded, at its touch point

    def problem(self) -> str | None:
        if not 1 <= self.max_pressure_counts <= ADC_MAX:
            return f"max_pressure_counts must be 1..{ADC_MAX}"
        if not 0 <= self.plunger_min_counts < self.plunger_max_counts <= ADC_MAX:
            return f"plunger end stops must satisfy 0 <= min < max <= {ADC_MAX}"
        if not 1 <= self.touch_threshold_counts < ADC_MAX:
            return f"touch_threshold_counts must be 1..{ADC_MAX - 1}"
        return None


@dataclass(frozen=True, slots=True)
class Configure:
    """Host → device: rates, channels and limits for this session."""

    telemetry_rate_hz: int
    enabled_channels: int  # bit 0 proximal, bit 1 distal
    watchdog_ms: int
    link_loss_release_ms: int  # silence after which the device releases by itself
    limits: tuple[ChannelLimits, ChannelLimits]

    TYPE: ClassVar = MessageType.CONFIGURE
    LAYOUT: ClassVar = struct.Struct("<HBHH8H")

    def values(self) -> tuple:
        flat = [self.telemetry_rate_hz, self.enabled_channels, self.watchdog_ms, self.link_loss_release_ms]
        for limit in self.limits:
            flat += [
                limit.max_pressure_counts,
                limit.plunger_min_counts,
                limit.plunger_max_counts,
                limit.touch_threshold_counts,
            ]
        return tuple(flat)

    @classmethod
    def from_values(cls, v: tuple):
        return cls(v[0], v[1], v[2], v[3], (ChannelLimits(*v[4:8]), ChannelLimits(*v[8:12])))

    def problem(self) -> str | None:
        if not 1 <= self.telemetry_rate_hz <= 100:
            return "telemetry_rate_hz must be 1..100"
        if not 0 <= self.enabled_channels <= 3:
            return "enabled_channels must be 0..3"
        if not 10 <= self.watchdog_ms <= 100:
            return "watchdog_ms must be 10..100"
        if not 500 <= self.link_loss_release_ms <= 60000:
            return "link_loss_release_ms must be 500..60000"
        if len(self.limits) != 2:
            return "limits needs one ChannelLimits per channel"
        for limit in self.limits:
            if problem := limit.problem():
                return problem
        return None


@dataclass(frozen=True, slots=True)
class Configured(Configure):
    """Device → host: the configuration it applied (its compiled-in limits may be tighter)."""

    TYPE: ClassVar = MessageType.CONFIGURED


@dataclass(frozen=True, slots=True)
class Command:
    """Host → device: the motor duties until the next command (its frame seq is its number)."""

    duty: tuple[int, int]  # ±DUTY_SCALE; positive advances the plunger
    flags: int = CommandFlag.BRAKE

    TYPE: ClassVar = MessageType.COMMAND
    LAYOUT: ClassVar = struct.Struct("<hhB")

    def values(self) -> tuple:
        return (self.duty[0], self.duty[1], self.flags)

    @classmethod
    def from_values(cls, v: tuple) -> Command:
        return cls((v[0], v[1]), v[2])

    def problem(self) -> str | None:
        if not (_duty_ok(self.duty[0]) and _duty_ok(self.duty[1])):
            return f"duty must be within ±{DUTY_SCALE}"
        if not 0 <= self.flags <= 0xFF or self.flags & ~COMMAND_FLAGS_KNOWN:
            return "flags has unknown bits"
        return None


@dataclass(frozen=True, slots=True)
class _Empty:
    LAYOUT: ClassVar = struct.Struct("<")

    def values(self) -> tuple:
        return ()

    @classmethod
    def from_values(cls, v: tuple):
        return cls()

    def problem(self) -> str | None:
        return None


@dataclass(frozen=True, slots=True)
class Heartbeat(_Empty):
    """Host → device: the host is alive (keeps the link, not the motors)."""

    TYPE: ClassVar = MessageType.HEARTBEAT


@dataclass(frozen=True, slots=True)
class Release(_Empty):
    """Host → device: retract both plungers to their touch point at the release duty."""

    TYPE: ClassVar = MessageType.RELEASE


@dataclass(frozen=True, slots=True)
class EmergencyStop(_Empty):
    """Host → device: drivers off, latched until the next HELLO."""

    TYPE: ClassVar = MessageType.EMERGENCY_STOP


@dataclass(frozen=True, slots=True)
class ReadFactoryCalibration(_Empty):
    """Host → device: send the factory calibration record you keep."""

    TYPE: ClassVar = MessageType.READ_FACTORY_CALIBRATION


@dataclass(frozen=True, slots=True)
class WriteFactoryCalibration:
    """Host → device, once at manufacture: keep this record in non-volatile storage."""

    record: bytes

    TYPE: ClassVar = MessageType.WRITE_FACTORY_CALIBRATION
    LAYOUT: ClassVar = struct.Struct(f"<{FACTORY_RECORD_BYTES}s")

    def values(self) -> tuple:
        return (self.record,)

    @classmethod
    def from_values(cls, v: tuple) -> WriteFactoryCalibration:
        return cls(v[0])

    def problem(self) -> str | None:
        return None if len(self.record) == FACTORY_RECORD_BYTES else f"record must be {FACTORY_RECORD_BYTES} bytes"


@dataclass(frozen=True, slots=True)
class FactoryCalibration:
    """Device → host: the record it keeps (all zeros when none is stored), answering a READ or a WRITE.

    The device vouches only for having stored the bytes; whether they make a usable calibration
    is the host's judgement (exo_driver.real_rig.factory_calibration).
    """

    stored: bool
    answer: int  # FactoryAnswer
    record: bytes

    TYPE: ClassVar = MessageType.FACTORY_CALIBRATION
    LAYOUT: ClassVar = struct.Struct(f"<BB{FACTORY_RECORD_BYTES}s")

    def values(self) -> tuple:
        return (int(self.stored), self.answer, self.record)

    @classmethod
    def from_values(cls, v: tuple) -> FactoryCalibration:
        if v[0] > 1:
            raise InvalidMessage("stored must be 0 or 1")
        return cls(bool(v[0]), v[1], v[2])

    def problem(self) -> str | None:
        if len(self.record) != FACTORY_RECORD_BYTES:
            return f"record must be {FACTORY_RECORD_BYTES} bytes"
        if self.answer not in _FACTORY_ANSWERS:
            return f"unknown answer {self.answer}"
        if not self.stored and any(self.record):
            return "a record that is not stored must be all zeros"
        return None


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Device → host at the telemetry rate: raw sensors, what the motors do, the status."""

    device_time_us: int  # wraps every 71.6 minutes
    last_command_seq: int
    plunger: tuple[int, int]
    pressure: tuple[int, int]
    touch: tuple[int, int]
    flex: tuple[int, int, int]
    status: int
    applied_duty: tuple[int, int]
    rx_rejected: int  # frames the device dropped since boot (saturates at 65535)

    TYPE: ClassVar = MessageType.TELEMETRY
    LAYOUT: ClassVar = struct.Struct("<IH9HHhhH")

    def values(self) -> tuple:
        return (
            self.device_time_us,
            self.last_command_seq,
            self.plunger[0],
            self.pressure[0],
            self.touch[0],
            self.plunger[1],
            self.pressure[1],
            self.touch[1],
            *self.flex,
            self.status,
            *self.applied_duty,
            self.rx_rejected,
        )

    @classmethod
    def from_values(cls, v: tuple) -> Telemetry:
        return cls(
            v[0], v[1], (v[2], v[5]), (v[3], v[6]), (v[4], v[7]), (v[8], v[9], v[10]), v[11], (v[12], v[13]), v[14]
        )

    def problem(self) -> str | None:
        if not _counts_ok(*self.plunger, *self.pressure, *self.touch, *self.flex):
            return f"raw counts must be 0..{ADC_MAX}"
        if self.status & ~STATUS_KNOWN:
            return "status has unknown bits"
        if not (_duty_ok(self.applied_duty[0]) and _duty_ok(self.applied_duty[1])):
            return f"applied_duty must be within ±{DUTY_SCALE}"
        return None


@dataclass(frozen=True, slots=True)
class Fault:
    """Device → host, once when one of its own protections acts."""

    code: int
    channel: int  # 0 proximal, 1 distal, NO_CHANNEL
    value: int
    limit: int

    TYPE: ClassVar = MessageType.FAULT
    LAYOUT: ClassVar = struct.Struct("<BBii")

    def values(self) -> tuple:
        return (self.code, self.channel, self.value, self.limit)

    @classmethod
    def from_values(cls, v: tuple) -> Fault:
        return cls(*v)

    def problem(self) -> str | None:
        if self.code not in _FAULT_CODES:
            return f"unknown fault code {self.code}"
        if self.channel not in (0, 1, NO_CHANNEL):
            return "channel must be 0, 1 or 255"
        return None


Message = (
    Hello
    | HelloReply
    | Configure
    | Configured
    | Command
    | Heartbeat
    | Release
    | EmergencyStop
    | ReadFactoryCalibration
    | WriteFactoryCalibration
    | Telemetry
    | Fault
    | FactoryCalibration
)
MESSAGE_CLASSES = (
    Hello,
    HelloReply,
    Configure,
    Configured,
    Command,
    Heartbeat,
    Release,
    EmergencyStop,
    ReadFactoryCalibration,
    WriteFactoryCalibration,
    Telemetry,
    Fault,
    FactoryCalibration,
)
_BY_TYPE = {cls.TYPE: cls for cls in MESSAGE_CLASSES}
End = Literal["device", "host"]


class Frame(NamedTuple):
    seq: int
    message: Message


def encode_frame(message: Message, seq: int) -> bytes:
    """The frame for `message` with sequence number `seq`, delimiter included."""
    if problem := message.problem():
        raise InvalidMessage(f"{type(message).__name__}: {problem}")
    if not 0 <= seq <= 0xFFFF:
        raise InvalidMessage(f"sequence number must be 0..65535, got {seq}")
    try:
        body = _HEADER.pack(message.TYPE, seq) + message.LAYOUT.pack(*message.values())
    except struct.error as error:
        raise InvalidMessage(f"{type(message).__name__}: {error}") from None
    return cobs.encode(body + _CRC.pack(crc_hqx(body, 0xFFFF))) + b"\0"


class FrameDecoder:
    """Turns any byte stream into valid messages; counts every rejected frame by reason.

    `at` is the end this decoder sits at: it accepts only the other end's message types.
    Memory is bounded: at most MAX_ENCODED bytes are held between delimiters. Sequence
    numbers must increase (serial-number arithmetic mod 2^16); a gap is counted in `lost`
    and the frame accepted, an old or repeated number is rejected as "stale". HELLO (at the
    device) and HELLO_REPLY (at the host) restart the sequence.
    """

    def __init__(self, at: End) -> None:
        if at not in ("device", "host"):
            raise ValueError(f"at must be 'device' or 'host', got {at!r}")
        from_host = at == "device"
        self._accepts = {t: cls for t, cls in _BY_TYPE.items() if (t < 0x80) == from_host}
        self._restart_type = MessageType.HELLO if from_host else MessageType.HELLO_REPLY
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.lost = 0
        self._buffer = bytearray()
        self._overflowed = False
        self._last_seq: int | None = None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        start, end = 0, len(data)
        while start < end:
            delimiter = data.find(0, start)
            if delimiter < 0:
                self._hold(data[start:])
                break
            self._hold(data[start:delimiter])
            frame = self._finish()
            if frame is not None:
                frames.append(frame)
            start = delimiter + 1
        return frames

    def _hold(self, piece: bytes) -> None:
        if self._overflowed or not piece:
            return
        if len(self._buffer) + len(piece) > MAX_ENCODED:
            self._overflowed = True
            self._buffer.clear()
        else:
            self._buffer += piece

    def _finish(self) -> Frame | None:
        reason, frame = self._judge()
        self._buffer.clear()
        self._overflowed = False
        if reason is None:
            self.accepted += 1
            return frame
        self.rejected[reason] += 1
        return None

    def _judge(self) -> tuple[str | None, Frame | None]:
        if self._overflowed:
            return "oversize", None
        if not self._buffer:
            return "empty", None
        try:
            raw = cobs.decode(self._buffer)
        except cobs.DecodeError:
            return "cobs", None
        if len(raw) < _MIN_FRAME:
            return "short", None
        body = len(raw) - _CRC.size
        if crc_hqx(raw[:body], 0xFFFF) != _CRC.unpack_from(raw, body)[0]:
            return "crc", None
        kind, seq = _HEADER.unpack_from(raw)
        cls = self._accepts.get(kind)
        if cls is None:
            return "type", None
        if body - _HEADER.size != cls.LAYOUT.size:
            return "length", None
        try:
            message = cls.from_values(cls.LAYOUT.unpack_from(raw, _HEADER.size))
        except InvalidMessage:
            return "invalid", None
        if message.problem():
            return "invalid", None
        if self._last_seq is not None and kind != self._restart_type:
            ahead = (seq - self._last_seq) & 0xFFFF
            if ahead == 0 or ahead >= 0x8000:
                return "stale", None
            self.lost += ahead - 1
        self._last_seq = seq
        return None, Frame(seq, message)


def factory_record_crc(device_id: int, record: bytes) -> int:
    """The record's own check: CRC-16/CCITT-FALSE over the device id (u64, little-endian) and the
    record before its CRC. A record copied onto another board fails it."""
    return crc_hqx(struct.pack("<Q", device_id) + record[: -_CRC.size], 0xFFFF)


def factory_record_sealed(device_id: int, record: bytes) -> bool:
    """Whether `record` is of a known format and carries the right CRC for device `device_id`."""
    return (
        len(record) == FACTORY_RECORD_BYTES
        and record[0] == FACTORY_RECORD_FORMAT
        and _CRC.unpack_from(record, len(record) - _CRC.size)[0] == factory_record_crc(device_id, record)
    )


def duty_to_wire(duty: float) -> int:
    """A duty in [−1, 1] as COMMAND counts; NaN is 0 and anything beyond ±1 is clipped."""
    if duty != duty:
        return 0
    return round(max(-1.0, min(1.0, duty)) * DUTY_SCALE)
