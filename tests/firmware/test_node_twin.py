"""The emulator's firmware (exo_driver.emulator.emulated_firmware) behaves exactly as firmware/core/node.c.

Random scripts of host frames (valid, broken, silent spells, factory calibration reads and
writes), sensor readings (crossing every limit, rails, the E-stop button) and storage that
sometimes fails drive both; motor outputs and every byte each one puts on the line must be
identical.
"""

import random
import subprocess

import pytest

from exo_driver.emulator.emulated_firmware import EmulatedFirmware, Inputs, MemoryStorage
from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import (
    Command,
    Configure,
    EmergencyStop,
    Heartbeat,
    Hello,
    ReadFactoryCalibration,
    Release,
    WriteFactoryCalibration,
    encode_frame,
)
from tests.wire_streams import FrameSource, random_limits, sealed_record

FIRMWARE_VERSION, DEVICE_ID, CAPABILITIES = "1.0.0-twin", 0xFEEDFACECAFEBEEF, 0x97


def _walk(rng, value, low, high, step):
    if rng.random() < 0.01:
        return rng.choice((low, high, rng.randint(low, high)))
    return max(low, min(high, value + rng.randint(-step, step)))


def random_script(seed: int, ticks: int = 3000) -> list[str]:
    rng = random.Random(seed)
    period = rng.choice((1000, 10000))
    now = rng.choice((0, 0xFFFFFFFF - 600 * period))  # some scripts cross the clock's wrap
    seq = 0
    junk = FrameSource(rng, "device")
    plunger, pressure, touch, flex = [1000, 1000], [150, 150], [300, 300], [1500, 1500, 1500]
    silent_until = 0
    button = False
    lines = []

    def frame(message):
        nonlocal seq
        seq = (seq + 1) & 0xFFFF
        return encode_frame(message, seq)

    lines.append(f"r {now} {frame(Hello()).hex()}")
    for k in range(ticks):
        if k >= silent_until and rng.random() < 0.01:
            silent_until = k + rng.randint(5, 150)
        if k >= silent_until:
            data = b""
            roll = rng.random()
            if roll < 0.7:
                data += frame(Command((rng.randint(-10000, 10000), rng.randint(-10000, 10000)), rng.randint(0, 1)))
            elif roll < 0.73:
                data += frame(Release())
            elif roll < 0.74:
                data += frame(EmergencyStop())
            elif roll < 0.76:
                data += frame(Hello(1 if rng.random() < 0.9 else 2))
            elif roll < 0.78:
                data += frame(
                    Configure(
                        rng.choice((100, 50, 7)),
                        rng.randint(0, 3),
                        rng.randint(10, 100),
                        rng.randint(500, 3000),
                        (random_limits(rng), random_limits(rng)),
                    )
                )
            elif roll < 0.80:
                data += frame(Heartbeat())
            elif roll < 0.81:
                data += frame(ReadFactoryCalibration())
            elif roll < 0.82:
                data += frame(WriteFactoryCalibration(_factory_record(rng)))
            elif roll < 0.85:
                data += junk.make(rng.choice(("bit-flip", "junk", "stale", "wrong-type", "field", "empty")))
            if data:
                lines.append(f"r {(now + rng.randrange(period)) & 0xFFFFFFFF} {data.hex()}")
        for ch in range(2):
            plunger[ch] = _walk(rng, plunger[ch], 0, 4095, 40)
            pressure[ch] = _walk(rng, pressure[ch], 0, 4095, 30)
            touch[ch] = _walk(rng, touch[ch], 0, 4095, 200)
        flex = [_walk(rng, f, 0, 4095, 20) for f in flex]
        if rng.random() < 0.003:
            button = not button
        if rng.random() < 0.002:
            lines.append(f"w {int(rng.random() < 0.5)}")
        now = (now + period) & 0xFFFFFFFF
        serviced = (now + rng.randrange(period * 2 // 5)) & 0xFFFFFFFF  # the main loop services ticks late
        lines.append(
            f"t {serviced} {period} {plunger[0]} {pressure[0]} {touch[0]} {plunger[1]} {pressure[1]} {touch[1]} "
            f"{flex[0]} {flex[1]} {flex[2]} {int(button)}"
        )
    return lines


def _factory_record(rng) -> bytes:
    """Mostly sealed for this device; some for another, some damaged, some not records at all."""
    roll = rng.random()
    if roll < 0.6:
        return sealed_record(rng, DEVICE_ID)
    if roll < 0.75:
        return sealed_record(rng, DEVICE_ID ^ 1)
    if roll < 0.9:
        record = bytearray(sealed_record(rng, DEVICE_ID))
        record[rng.randrange(len(record))] ^= 1 << rng.randrange(8)
        return bytes(record)
    return rng.randbytes(wire.FACTORY_RECORD_BYTES)


def run_in_python(script: list[str]) -> list[str]:
    storage = MemoryStorage()
    node = EmulatedFirmware(FIRMWARE_VERSION, DEVICE_ID, CAPABILITIES, storage)
    out = []
    for line in script:
        fields = line.split()
        if fields[0] == "w":
            storage.failing = fields[1] == "1"
            continue
        if fields[0] == "r":
            node.receive(bytes.fromhex(fields[2]), int(fields[1]))
            continue
        now, period, *v = map(int, fields[1:])
        inputs = Inputs((v[0], v[3]), (v[1], v[4]), (v[2], v[5]), (v[6], v[7], v[8]), bool(v[9]))
        result = node.tick(now, period, inputs)
        out.append(f"o {result.duty[0]} {int(result.enable[0])} {result.duty[1]} {int(result.enable[1])}")
        if sent := node.take_output():
            out.append(f"x {sent.hex()}")
    return out


@pytest.mark.parametrize("seed", range(12))
def test_the_python_node_is_the_c_node(firmware_build, seed):
    script = random_script(seed)
    result = subprocess.run(
        [firmware_build.program("node_tool"), FIRMWARE_VERSION, str(DEVICE_ID), str(CAPABILITIES)],
        input="\n".join(script) + "\n",
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    c_lines, py_lines = result.stdout.splitlines(), run_in_python(script)
    first_difference = next((i for i, (a, b) in enumerate(zip(c_lines, py_lines, strict=False)) if a != b), None)
    assert first_difference is None and len(c_lines) == len(py_lines), (
        f"first difference at output line {first_difference}: C {c_lines[first_difference]!r} "
        f"Python {py_lines[first_difference]!r}"
        if first_difference is not None
        else "different lengths"
    )


def test_the_scripts_reach_every_protection():
    """The twin test means something only if the scripts trip what the node guards."""
    seen_faults, seen_status = set(), 0
    for seed in range(12):
        decoder = wire.FrameDecoder("host")
        for line in run_in_python(random_script(seed)):
            if line.startswith("x "):
                for _, message in decoder.feed(bytes.fromhex(line[2:])):
                    if isinstance(message, wire.Fault):
                        seen_faults.add(message.code)
                    elif isinstance(message, wire.Telemetry):
                        seen_status |= message.status
    assert seen_faults == set(wire.FaultCode) - {wire.FaultCode.RELEASE_TIMEOUT}
    assert seen_status == wire.STATUS_KNOWN & ~wire.Status.RELEASE_TIMEOUT


def test_the_scripts_reach_every_factory_calibration_answer():
    """Reads and writes that are kept, refused for running motors, refused as another board's
    or damaged, and lost to failing storage: the twin agrees on each only if each happens."""
    answers = set()
    for seed in range(12):
        decoder = wire.FrameDecoder("host")
        for line in run_in_python(random_script(seed)):
            if line.startswith("x "):
                answers |= {
                    m.answer for _, m in decoder.feed(bytes.fromhex(line[2:])) if isinstance(m, wire.FactoryCalibration)
                }
    assert answers == set(wire.FactoryAnswer)
