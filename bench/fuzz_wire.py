"""A million random and mutated frames into the host's decoder, and the firmware's C decoder on the same bytes.

Prints the reject counts (which must be identical for the two), and frames per second of
each. The C peer is firmware/tests/wire_tool.c built with gcc -O2; its time includes
printing one line per accepted message, so it is a lower bound of the C decoder's speed.
Run: python -m bench.fuzz_wire [--frames N] [--seed S]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from exo_driver.real_rig.wire import FrameDecoder
from tests.wire_streams import mixed_stream

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
READ_SIZE = 4096  # what a serial read hands the decoder at a time


def python_decode(stream: bytes) -> tuple[FrameDecoder, float]:
    decoder = FrameDecoder("host")
    start = time.perf_counter()
    for offset in range(0, len(stream), READ_SIZE):
        decoder.feed(stream[offset : offset + READ_SIZE])
    return decoder, time.perf_counter() - start


def c_decode(stream: bytes) -> tuple[str, float] | None:
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    with tempfile.TemporaryDirectory() as folder:
        tool = Path(folder) / "wire_tool"
        sources = [*map(str, sorted((FIRMWARE / "core").glob("*.c"))), str(FIRMWARE / "tests" / "wire_tool.c")]
        subprocess.run([gcc, "-std=c99", "-O2", *sources, "-o", str(tool)], check=True)
        start = time.perf_counter()
        result = subprocess.run([str(tool), "decode", "host"], input=stream, capture_output=True, check=True)
        elapsed = time.perf_counter() - start
    return result.stdout.decode().splitlines()[-1], elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench.fuzz_wire", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)

    print(f"wire fuzz: {args.frames} frames to the host, a third of them broken (seed {args.seed})")
    stream = mixed_stream(args.seed, args.frames, "host")
    decoder, python_s = python_decode(stream)
    delimited = stream.count(0)
    py_counts = f"counts accepted {decoder.accepted} lost {decoder.lost} " + " ".join(
        f"{reason} {n}" for reason, n in decoder.rejected.items()
    )
    print(
        f"  {len(stream) / 1e6:.1f} MB, {delimited} delimited runs; accepted {decoder.accepted}, "
        f"lost {decoder.lost}, rejected {decoder.rejected_total}"
    )
    print("  rejected by reason: " + ", ".join(f"{r} {n}" for r, n in decoder.rejected.items()))
    assert decoder.accepted + decoder.rejected_total == delimited, "every delimited run judged exactly once"
    print(f"  Python FrameDecoder:     {delimited / python_s:10,.0f} frames/s ({python_s:.2f} s)")
    peer = c_decode(stream)
    if peer is None:
        print("  C decoder: gcc not found, peer skipped")
        return
    c_counts, c_s = peer
    print(f"  C wire_rx (wire_tool):   {delimited / c_s:10,.0f} frames/s ({c_s:.2f} s, printing included)")
    print(
        f"  counts identical: {'yes' if c_counts == py_counts else 'NO: ' + c_counts}; "
        f"C is {python_s / c_s:.1f}x the Python decoder's speed"
    )


if __name__ == "__main__":
    main()
