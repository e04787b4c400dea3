"""The host's wire codec: identity for every message, and a decoder that survives anything."""

import random
import re
import struct
from binascii import crc_hqx
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    InvalidMessage,
    ReadFactoryCalibration,
    Release,
    Telemetry,
    WriteFactoryCalibration,
    encode_frame,
)
from tests.wire_streams import FrameSource, ReferenceReceiver, chunks, random_message, seal

counts = st.integers(0, wire.ADC_MAX)
duties = st.integers(-wire.DUTY_SCALE, wire.DUTY_SCALE)
u16 = st.integers(0, 0xFFFF)
seqs = u16


@st.composite
def channel_limits(draw):
    low = draw(st.integers(0, 4094))
    return ChannelLimits(draw(st.integers(1, 4095)), low, draw(st.integers(low + 1, 4095)), draw(st.integers(1, 4094)))


def configs(cls):
    return st.builds(
        cls,
        st.integers(1, 100),
        st.integers(0, 3),
        st.integers(10, 100),
        st.integers(500, 60000),
        st.tuples(channel_limits(), channel_limits()),
    )


printable = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), min_size=1, max_size=16)
records = st.binary(min_size=wire.FACTORY_RECORD_BYTES, max_size=wire.FACTORY_RECORD_BYTES)
host_messages = st.one_of(
    st.builds(Hello, u16),
    configs(Configure),
    st.builds(Command, st.tuples(duties, duties), st.integers(0, 1)),
    st.just(Heartbeat()),
    st.just(Release()),
    st.just(EmergencyStop()),
    st.just(ReadFactoryCalibration()),
    st.builds(WriteFactoryCalibration, records),
)
device_messages = st.one_of(
    st.builds(HelloReply, u16, st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), printable),
    configs(Configured),
    st.builds(
        Telemetry,
        st.integers(0, 2**32 - 1),
        u16,
        st.tuples(counts, counts),
        st.tuples(counts, counts),
        st.tuples(counts, counts),
        st.tuples(counts, counts, counts),
        st.integers(0, wire.STATUS_KNOWN),
        st.tuples(duties, duties),
        u16,
    ),
    st.builds(
        Fault,
        st.integers(1, 9),
        st.sampled_from((0, 1, wire.NO_CHANNEL)),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
    ),
    st.builds(FactoryCalibration, st.just(True), st.sampled_from(list(FactoryAnswer)), records),
    st.builds(
        FactoryCalibration,
        st.just(False),
        st.sampled_from(list(FactoryAnswer)),
        st.just(bytes(wire.FACTORY_RECORD_BYTES)),
    ),
)


@settings(deadline=None)  # a busy machine makes any example slow
@given(host_messages, seqs)
def test_every_host_message_decodes_to_itself_at_the_device(message, seq):
    frame = encode_frame(message, seq)
    assert frame.count(0) == 1 and frame.endswith(b"\0")
    assert FrameDecoder("device").feed(frame) == [(seq, message)]


@settings(deadline=None)  # a busy machine makes any example slow
@given(device_messages, seqs)
def test_every_device_message_decodes_to_itself_at_the_host(message, seq):
    frame = encode_frame(message, seq)
    assert len(frame) <= wire.MAX_ENCODED + 1
    assert FrameDecoder("host").feed(frame) == [(seq, message)]


@settings(deadline=None)  # a busy machine makes any example slow
@given(st.lists(device_messages, min_size=1, max_size=20), st.data())
def test_a_stream_cut_anywhere_yields_the_same_messages(messages, data):
    stream = b"".join(encode_frame(m, i) for i, m in enumerate(messages))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = FrameDecoder("host")
    got = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        got += decoder.feed(stream[start:end])
    assert [f.message for f in got] == messages
    assert decoder.rejected_total == 0 and decoder.lost == 0


def test_the_crc_is_ccitt_false():
    assert crc_hqx(b"123456789", 0xFFFF) == 0x29B1


def test_configured_is_not_a_configure():
    """The device's echo and the host's request share a layout but not a type."""
    config = Configure(100, 3, 100, 1000, (ChannelLimits(800, 100, 3995, 901),) * 2)
    echo = FrameDecoder("host").feed(encode_frame(Configured(*_fields(config)), 1))[0].message
    assert isinstance(echo, Configured) and echo != config
    assert FrameDecoder("device").feed(encode_frame(Configured(*_fields(config)), 1)) == []


def _fields(config):
    return (
        config.telemetry_rate_hz,
        config.enabled_channels,
        config.watchdog_ms,
        config.link_loss_release_ms,
        config.limits,
    )


@pytest.mark.parametrize(
    "message",
    [
        Command((10001, 0)),
        Command((0, -10001)),
        Command((0, 0), flags=2),
        Configure(0, 3, 100, 1000, (ChannelLimits(800, 100, 3995, 901),) * 2),
        Configure(100, 4, 100, 1000, (ChannelLimits(800, 100, 3995, 901),) * 2),
        Configure(100, 3, 101, 1000, (ChannelLimits(800, 100, 3995, 901),) * 2),
        Configure(100, 3, 100, 499, (ChannelLimits(800, 100, 3995, 901),) * 2),
        Configure(100, 3, 100, 1000, (ChannelLimits(800, 3995, 3995, 901),) * 2),
        Configure(100, 3, 100, 1000, (ChannelLimits(0, 100, 3995, 901),) * 2),
        HelloReply(1, 0, 0, ""),
        HelloReply(1, 0, 0, "seventeen chars!!"),
        HelloReply(1, 0, 0, "tab\there"),
        Telemetry(0, 0, (4096, 0), (0, 0), (0, 0), (0, 0, 0), 0, (0, 0), 0),
        Telemetry(0, 0, (0, 0), (0, 0), (0, 0), (0, 0, 0), 1 << 13, (0, 0), 0),
        Fault(10, 0, 0, 0),
        Fault(1, 2, 0, 0),
        Hello(70000),
        WriteFactoryCalibration(bytes(52)),
        FactoryCalibration(True, 5, bytes(53)),
        FactoryCalibration(False, 0, b"\x01" + bytes(52)),  # "none kept" with bytes in the record
        FactoryCalibration(True, 0, bytes(54)),
    ],
)
def test_the_encoder_refuses_messages_out_of_range(message):
    with pytest.raises(InvalidMessage):
        encode_frame(message, 1)


def test_sequence_numbers_must_fit():
    with pytest.raises(InvalidMessage, match="sequence"):
        encode_frame(Heartbeat(), 65536)


def _decoder_after(at, *pieces):
    decoder = FrameDecoder(at)
    frames = [f for piece in pieces for f in decoder.feed(piece)]
    return decoder, frames


def test_each_malformed_frame_is_dropped_and_counted_by_reason():
    decoder, frames = _decoder_after(
        "device",
        b"\0",  # empty
        b"\x05\x11\0",  # cobs
        seal(b"\x03\x01"),  # short (4 bytes decoded)
        encode_frame(Heartbeat(), 1)[:-2] + b"\x42\0",  # crc
        seal(b"\x42\x01\x00"),  # type: unknown
        seal(b"\x83\x01\x00" + bytes(32)),  # type: the device never receives telemetry
        seal(b"\x04\x01\x00\x99"),  # length
        seal(b"\x03\x01\x00" + struct.pack("<hhB", 10001, 0, 0)),  # invalid
        b"\x55" * 1000 + b"\0",  # oversize
    )
    assert frames == []
    assert decoder.rejected == {
        "empty": 1,
        "oversize": 1,
        "cobs": 1,
        "short": 1,
        "crc": 1,
        "type": 2,
        "length": 1,
        "invalid": 1,
        "stale": 0,
    }


def test_old_numbers_are_stale_gaps_are_lost_and_hello_restarts():
    decoder, frames = _decoder_after(
        "device",
        encode_frame(Heartbeat(), 10),
        encode_frame(Command((5, 5)), 10),  # the same number: stale, not acted on
        encode_frame(Command((6, 6)), 9),  # older: stale
        encode_frame(Command((7, 7)), 13),  # 11 and 12 lost
        encode_frame(Hello(), 2),  # a new session restarts the sequence
        encode_frame(Command((8, 8)), 3),
        encode_frame(Command((9, 9)), 0x8003),  # half the sequence space ahead counts as behind
    )
    assert [f.message for f in frames] == [Heartbeat(), Command((7, 7)), Hello(), Command((8, 8))]
    assert decoder.rejected["stale"] == 3 and decoder.lost == 2


def test_the_sequence_wraps():
    _, frames = _decoder_after("host", encode_frame(Fault(1, 0, 0, 0), 0xFFFF), encode_frame(Fault(2, 0, 0, 0), 0))
    assert len(frames) == 2


def test_junk_without_a_delimiter_does_not_grow_memory():
    decoder = FrameDecoder("host")
    for _ in range(100):
        assert decoder.feed(bytes(range(1, 256)) * 400) == []
        assert len(decoder._buffer) <= wire.MAX_ENCODED
    frame = encode_frame(Fault(1, 0, 0, 0), 1)
    assert [f.message for f in decoder.feed(b"\0" + frame)] == [Fault(1, 0, 0, 0)]
    assert decoder.rejected["oversize"] == 1 and decoder.rejected_total == 1


def test_the_factory_calibration_is_the_largest_frame_and_fits_the_receiver():
    frame = encode_frame(FactoryCalibration(True, FactoryAnswer.WRITTEN, b"\xff" * wire.FACTORY_RECORD_BYTES), 1)
    assert len(frame) == 62 and len(frame) - 1 <= wire.MAX_ENCODED


def test_a_stored_flag_other_than_0_or_1_is_invalid():
    decoder, frames = _decoder_after("host", seal(b"\x85\x01\x00\x02\x00" + bytes(wire.FACTORY_RECORD_BYTES)))
    assert frames == [] and decoder.rejected["invalid"] == 1


def test_a_factory_record_is_sealed_over_its_device_id():
    record = bytes([wire.FACTORY_RECORD_FORMAT]) + bytes(range(50))
    record += struct.pack("<H", crc_hqx(struct.pack("<Q", 0xE301_0000_0000_0007) + record, 0xFFFF))
    assert wire.factory_record_sealed(0xE301_0000_0000_0007, record)
    assert not wire.factory_record_sealed(0xE301_0000_0000_0006, record)
    assert not wire.factory_record_sealed(0xE301_0000_0000_0007, b"\x02" + record[1:])


def test_firmware_version_padding_must_be_nul():
    good = encode_frame(HelloReply(1, 0, 7, "1.0"), 1)
    raw = bytearray(wire.cobs.decode(good[:-1])[:-2])
    raw[3 + 14 + 5] = ord("x")  # a character after the NUL that ends "1.0"
    decoder, frames = _decoder_after("host", seal(bytes(raw)))
    assert frames == [] and decoder.rejected["invalid"] == 1


@pytest.mark.parametrize("at", ["device", "host"])
def test_fifty_thousand_random_and_mutated_frames_agree_with_the_reference(at):
    source = FrameSource(random.Random(20240 + len(at)), at)
    decoder, reference = FrameDecoder(at), ReferenceReceiver(at)
    expected = dict.fromkeys(wire.REJECT_REASONS, 0)
    accepted = delimited = 0
    for kind, frame in source.frames(50_000):
        for chunk in chunks(frame):
            delimited += 1
            verdict = reference.judge(chunk)
            got = decoder.feed(chunk + b"\0")
            assert bool(got) == (verdict is None), (kind, chunk.hex(), verdict)
            if verdict is None:
                accepted += 1
                seq, message = got[0]  # what was accepted is exactly what was sent
                assert wire.cobs.decode(encode_frame(message, seq)[:-1]) == wire.cobs.decode(chunk)
            else:
                expected[verdict] += 1
    assert decoder.rejected == expected
    assert decoder.accepted == accepted and accepted + sum(expected.values()) == delimited
    assert decoder.lost == reference.lost
    assert all(expected[reason] > 0 for reason in wire.REJECT_REASONS)  # every reason was exercised


def test_random_messages_of_the_helper_are_valid():
    rng = random.Random(3)
    for at in ("device", "host"):
        for _ in range(2000):
            message = random_message(rng, at)
            assert message.problem() is None


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_duty_to_wire_always_gives_a_valid_duty(duty):
    counts_ = wire.duty_to_wire(duty)
    assert -wire.DUTY_SCALE <= counts_ <= wire.DUTY_SCALE
    if -1.0 <= duty <= 1.0:
        assert abs(counts_ - duty * wire.DUTY_SCALE) <= 0.5


def test_the_worked_example_in_the_protocol_document_is_what_we_send():
    doc = (Path(__file__).resolve().parents[3] / "docs" / "wire-protocol.md").read_text()
    on_the_line = re.search(r"on the line: ((?:[0-9a-f]{2} ?)+)", doc).group(1)
    assert encode_frame(Command((2500, -10000)), 7) == bytes.fromhex(on_the_line)
