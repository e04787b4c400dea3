"""The portable firmware core on the host: its own C tests, a million fuzzed frames, and
agreement with the Python codec in both directions."""

import random
import re
import shutil
import subprocess

import pytest

from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import FrameDecoder, encode_frame
from tests.firmware.build import CORE_SOURCES, FIRMWARE, WARNINGS
from tests.wire_streams import message_line, mixed_stream, random_message


@pytest.mark.parametrize("sanitized", [True, False], ids=["asan-ubsan", "O2"])
def test_the_core_unit_tests_pass(firmware_build, sanitized):
    result = subprocess.run([firmware_build.program("test_core", sanitized)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    checks, failed = map(int, re.search(r"(\d+) checks, (\d+) failed", result.stdout).groups())
    assert checks > 1000 and failed == 0


def test_the_core_headers_work_from_cpp(firmware_build, tmp_path):
    """src/main.cpp is C++ and cannot be built here (no Arm toolchain); its use of the core can."""
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.fail("g++ is needed to check the firmware core's headers from C++ (apt-get install g++)")
    objects = []
    for source in CORE_SOURCES:
        objects.append(tmp_path / (source.stem + ".o"))
        subprocess.run([firmware_build.gcc, *WARNINGS, "-c", str(source), "-o", str(objects[-1])], check=True)
    program = tmp_path / "cpp_headers"
    result = subprocess.run(
        [
            gxx,
            "-std=c++14",
            "-Wall",
            "-Wextra",
            "-Werror",
            str(FIRMWARE / "tests" / "cpp_headers.cpp"),
            *map(str, objects),
            "-o",
            str(program),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert subprocess.run([program]).returncode == 0


def test_a_million_frames_into_the_c_decoder(firmware_build):
    result = subprocess.run([firmware_build.program("fuzz_wire"), "1000000", "7"], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "every frame judged alike" in result.stdout
    counts = dict(re.findall(r"(\w+) (\d+)", result.stdout.splitlines()[1]))
    assert set(counts) == set(wire.REJECT_REASONS) and all(int(n) > 0 for n in counts.values())
    assert int(re.search(r"accepted (\d+)", result.stdout).group(1)) > 600_000


def _c_decode(firmware_build, at, stream):
    result = subprocess.run([firmware_build.program("wire_tool"), "decode", at], input=stream, capture_output=True)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.decode().splitlines()
    return lines[:-1], lines[-1]


@pytest.mark.parametrize("at", ["device", "host"])
def test_python_frames_decode_alike_in_c(firmware_build, at):
    """Twenty thousand frames, a third of them broken: the same messages and the same counts."""
    stream = mixed_stream(seed=11 if at == "host" else 12, count=20_000, at=at)
    c_messages, c_counts = _c_decode(firmware_build, at, stream)
    decoder = FrameDecoder(at)
    py_messages = [message_line(seq, message) for seq, message in decoder.feed(stream)]
    assert c_messages == py_messages
    py_counts = f"counts accepted {decoder.accepted} lost {decoder.lost} " + " ".join(
        f"{reason} {n}" for reason, n in decoder.rejected.items()
    )
    assert c_counts == py_counts
    assert decoder.accepted > 10_000 and decoder.rejected_total > 2_000


@pytest.mark.parametrize("at", ["device", "host"])
def test_c_frames_are_byte_identical_to_python_frames(firmware_build, at):
    rng = random.Random(5 if at == "host" else 6)
    messages = [(seq, random_message(rng, at)) for seq in range(3000)]
    lines = "".join(message_line(seq, m) + "\n" for seq, m in messages)
    result = subprocess.run([firmware_build.program("wire_tool"), "encode"], input=lines.encode(), capture_output=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout == b"".join(encode_frame(m, seq) for seq, m in messages)
    assert [tuple(f) for f in FrameDecoder(at).feed(result.stdout)] == messages
