"""Random and mutated wire-protocol streams, and an independent judge of them.

Used by the codec tests, the C cross-tests and bench/fuzz_wire.py. The reference judge is
written apart from exo_driver.real_rig.wire (its own COBS decoder, bitwise CRC, type and length
tables, sequence tracking) so that agreeing with it means something.
"""

from __future__ import annotations

import random
import struct
from collections.abc import Iterator

from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import (
    ChannelLimits,
    Command,
    Configure,
    Configured,
    EmergencyStop,
    FactoryCalibration,
    Fault,
    Heartbeat,
    Hello,
    HelloReply,
    ReadFactoryCalibration,
    Release,
    Telemetry,
    WriteFactoryCalibration,
)

KINDS = (
    "valid",
    "bit-flip",
    "byte-set",
    "byte-delete",
    "byte-insert",
    "truncate",
    "junk",
    "wrong-length",
    "wrong-type",
    "field",
    "stale",
    "oversize",
    "empty",
    "short",
    "glued",
)


def random_limits(rng: random.Random) -> ChannelLimits:
    low = rng.randrange(0, 4095)
    return ChannelLimits(rng.randint(1, 4095), low, rng.randint(low + 1, 4095), rng.randint(1, 4094))


def random_config(rng: random.Random, cls=Configure):
    return cls(
        rng.randint(1, 100),
        rng.randint(0, 3),
        rng.randint(10, 100),
        rng.randint(500, 60000),
        (random_limits(rng), random_limits(rng)),
    )


def sealed_record(rng: random.Random, device_id: int) -> bytes:
    """A factory record of the known format, random inside, with its CRC sealed over `device_id`."""
    unsealed = bytes([wire.FACTORY_RECORD_FORMAT]) + rng.randbytes(wire.FACTORY_RECORD_BYTES - 1)
    return unsealed[:-2] + struct.pack("<H", wire.factory_record_crc(device_id, unsealed))


def random_message(rng: random.Random, at: wire.End) -> wire.Message:
    """A valid message of a type that arrives at `at`."""

    def duty() -> int:
        return rng.randint(-wire.DUTY_SCALE, wire.DUTY_SCALE)

    def counts(n: int) -> tuple:
        return tuple(rng.randint(0, wire.ADC_MAX) for _ in range(n))

    if at == "device":
        kind = rng.choice(
            (
                "hello",
                "configure",
                "command",
                "command",
                "command",
                "command",
                "heartbeat",
                "release",
                "estop",
                "read-factory",
                "write-factory",
            )
        )
        if kind == "hello":
            return Hello(1 if rng.random() < 0.75 else rng.randint(0, 0xFFFF))
        if kind == "configure":
            return random_config(rng)
        if kind == "command":
            return Command((duty(), duty()), rng.randint(0, 1))
        if kind == "write-factory":
            return WriteFactoryCalibration(rng.randbytes(wire.FACTORY_RECORD_BYTES))
        return {
            "heartbeat": Heartbeat,
            "release": Release,
            "estop": EmergencyStop,
            "read-factory": ReadFactoryCalibration,
        }[kind]()
    kind = rng.choice(("reply", "configured", "telemetry", "telemetry", "telemetry", "telemetry", "fault", "factory"))
    if kind == "reply":
        version = "".join(chr(rng.randint(0x20, 0x7E)) for _ in range(rng.randint(1, 16)))
        return HelloReply(rng.randint(0, 2), rng.getrandbits(32), rng.getrandbits(64), version)
    if kind == "configured":
        return random_config(rng, Configured)
    if kind == "telemetry":
        return Telemetry(
            rng.getrandbits(32),
            rng.getrandbits(16),
            counts(2),
            counts(2),
            counts(2),
            counts(3),
            rng.getrandbits(16) & wire.STATUS_KNOWN,
            (duty(), duty()),
            rng.getrandbits(16),
        )
    if kind == "factory":
        stored = rng.random() < 0.5
        record = rng.randbytes(wire.FACTORY_RECORD_BYTES) if stored else bytes(wire.FACTORY_RECORD_BYTES)
        return FactoryCalibration(stored, rng.choice(list(wire.FactoryAnswer)), record)
    channel = rng.choice((0, 1, wire.NO_CHANNEL))
    return Fault(rng.randint(1, 9), channel, rng.randint(-(2**31), 2**31 - 1), rng.randint(-(2**31), 2**31 - 1))


def seal(raw: bytes) -> bytes:
    """type | seq | payload → a delimited frame with a correct CRC."""
    return wire.cobs.encode(raw + struct.pack("<H", reference_crc(raw))) + b"\0"


class FrameSource:
    """Frames one end sends, valid or broken on purpose (the kinds of fuzz_wire.c)."""

    def __init__(self, rng: random.Random, at: wire.End) -> None:
        self.rng, self.at = rng, at
        self.seq = 0
        self.previous: bytes | None = None

    def valid(self) -> bytes:
        self.seq = (self.seq + (1 if self.rng.random() < 0.95 else self.rng.randint(1, 5))) & 0xFFFF
        frame = wire.encode_frame(random_message(self.rng, self.at), self.seq)
        if self.rng.random() < 0.125:
            self.previous = frame
        return frame

    def make(self, kind: str) -> bytes:
        rng = self.rng
        if kind == "valid":
            return self.valid()
        if kind in ("bit-flip", "byte-set", "byte-delete", "byte-insert", "truncate"):
            body = bytearray(self.valid()[:-1])
            at = rng.randrange(len(body))
            if kind == "bit-flip":
                for _ in range(rng.randint(1, 3)):
                    body[rng.randrange(len(body))] ^= 1 << rng.randrange(8)
            elif kind == "byte-set":
                body[at] = rng.randrange(256)
            elif kind == "byte-delete":
                del body[at]
            elif kind == "byte-insert":
                body.insert(at, rng.randrange(256))
            else:
                del body[at:]
            return bytes(body) + b"\0"
        if kind == "junk":
            return rng.randbytes(rng.randrange(150)) + b"\0"
        if kind in ("wrong-length", "wrong-type"):
            message = random_message(rng, self.at)
            size = message.LAYOUT.size
            kind_byte = message.TYPE
            if kind == "wrong-type":
                kind_byte = rng.randrange(256) if rng.random() < 0.5 else message.TYPE ^ 0x80
            else:
                while size == message.LAYOUT.size:
                    size = rng.randrange(40)
            self.seq = (self.seq + 1) & 0xFFFF
            return seal(struct.pack("<BH", kind_byte, self.seq) + rng.randbytes(size))
        if kind == "field":
            message = random_message(rng, self.at)
            while message.LAYOUT.size == 0:
                message = random_message(rng, self.at)
            self.seq = (self.seq + 1) & 0xFFFF
            raw = bytearray(wire.cobs.decode(wire.encode_frame(message, self.seq)[:-1])[:-2])
            raw[3 + rng.randrange(len(raw) - 3)] = rng.randrange(256)
            return seal(bytes(raw))
        if kind == "stale":
            return self.previous if self.previous is not None else self.valid()
        if kind == "oversize":
            return bytes(rng.randint(1, 255) for _ in range(wire.MAX_ENCODED + 1 + rng.randrange(300))) + b"\0"
        if kind == "empty":
            return b"\0"
        if kind == "short":
            return wire.cobs.encode(rng.randbytes(rng.randrange(5))) + b"\0"
        if kind == "glued":
            return self.valid()[:-1] + self.valid()
        raise ValueError(kind)

    def frames(self, count: int) -> Iterator[tuple[str, bytes]]:
        """`count` frames: two thirds valid, the rest spread over the broken kinds."""
        for _ in range(count):
            kind = "valid" if self.rng.random() < 2 / 3 else self.rng.choice(KINDS[1:])
            yield kind, self.make(kind)


def mixed_stream(seed: int, count: int, at: wire.End) -> bytes:
    source = FrameSource(random.Random(seed), "device" if at == "device" else "host")
    return b"".join(frame for _, frame in source.frames(count))


# ---- the reference judge -------------------------------------------------------------------


def reference_crc(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def reference_cobs_decode(chunk: bytes) -> bytes | None:
    out, i = bytearray(), 0
    while i < len(chunk):
        code = chunk[i]
        if code == 0 or i + code > len(chunk):
            return None
        out += chunk[i + 1 : i + code]
        i += code
        if i < len(chunk) and code != 0xFF:
            out.append(0)
    return bytes(out)


_LENGTHS = {
    "device": {0x01: 2, 0x02: 23, 0x03: 5, 0x04: 0, 0x05: 0, 0x06: 0, 0x07: 0, 0x08: 53},
    "host": {0x81: 30, 0x82: 23, 0x83: 32, 0x84: 10, 0x85: 55},
}


class ReferenceReceiver:
    """Judges each delimited chunk: None (accepted) or the reject reason."""

    def __init__(self, at: wire.End) -> None:
        self.at = at
        self.last_seq: int | None = None
        self.lost = 0

    def judge(self, chunk: bytes) -> str | None:
        if len(chunk) > wire.MAX_ENCODED:
            return "oversize"
        if not chunk:
            return "empty"
        raw = reference_cobs_decode(chunk)
        if raw is None:
            return "cobs"
        if len(raw) < 5:
            return "short"
        if reference_crc(raw[:-2]) != raw[-2] | raw[-1] << 8:
            return "crc"
        expected = _LENGTHS[self.at].get(raw[0])
        if expected is None:
            return "type"
        if len(raw) - 5 != expected:
            return "length"
        if not self._fields_ok(raw):
            return "invalid"
        seq = raw[1] | raw[2] << 8
        if self.last_seq is not None and raw[0] not in (0x01, 0x81):
            ahead = (seq - self.last_seq) & 0xFFFF
            if ahead == 0 or ahead >= 0x8000:
                return "stale"
            self.lost += ahead - 1
        self.last_seq = seq
        return None

    @staticmethod
    def _fields_ok(raw: bytes) -> bool:
        p, kind = raw[3:-2], raw[0]
        if kind in (0x02, 0x82):
            rate, channels, watchdog, link = struct.unpack_from("<HBHH", p)
            limits = struct.unpack_from("<8H", p, 7)
            if not (1 <= rate <= 100 and channels <= 3 and 10 <= watchdog <= 100 and 500 <= link <= 60000):
                return False
            return all(
                1 <= pr <= 4095 and lo < hi <= 4095 and 1 <= touch <= 4094
                for pr, lo, hi, touch in (limits[0:4], limits[4:8])
            )
        if kind == 0x03:
            d0, d1, flags = struct.unpack("<hhB", p)
            return abs(d0) <= 10000 and abs(d1) <= 10000 and flags <= 1
        if kind == 0x81:
            text = p[14:30]
            used = text.split(b"\0", 1)[0]
            return (
                len(used) >= 1 and all(0x20 <= c <= 0x7E for c in used) and text[len(used) :] == bytes(16 - len(used))
            )
        if kind == 0x83:
            v = struct.unpack("<IH9HHhhH", p)
            return all(c <= 4095 for c in v[2:11]) and v[11] < 1 << 13 and abs(v[12]) <= 10000 and abs(v[13]) <= 10000
        if kind == 0x84:
            return 1 <= p[0] <= 9 and p[1] in (0, 1, 0xFF)
        if kind == 0x85:
            return p[0] <= 1 and p[1] <= 4 and (p[0] == 1 or not any(p[2:]))
        return True


def chunks(stream: bytes) -> Iterator[bytes]:
    """The delimited runs of a stream (a trailing run without delimiter is not one)."""
    start = 0
    while (end := stream.find(0, start)) >= 0:
        yield stream[start:end]
        start = end + 1


# ---- the line format of firmware/tests/wire_tool.c ------------------------------------------


def message_line(seq: int, message: wire.Message) -> str:
    values = [v.hex() if isinstance(v, bytes) else v for v in message.values()]
    return " ".join(str(v) for v in (int(message.TYPE), seq, *values))
