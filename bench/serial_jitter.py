"""SerialRig at 100 Hz against the emulator over a pty: the control loop's period jitter.

The emulator runs in its own process (`exo-session rig emulate`), as the LPC1768 would. The
loop paces itself with MonotonicClock at the real-time priority `exo-session run` asks for (when
granted), reads, and writes a slow sine of duty. It prints the
period jitter |period − 10 ms| (p50, p99, max), deadline misses (a tick starting more than
5 ms late) and how many of those the witnesses of the CPUs the loop slept and woke on saw
those CPUs stand still through (bench.stall_witness), reads with nothing new, reading age,
link losses and the decode counters — beside the peer: the same loop with no rig, on the same
machine, just before. A lost link is counted and reconnected (the bench plays the user), so
the run covers its whole duration.
Run: python -m bench.serial_jitter [--seconds 600] [--baseline-seconds 60]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.loop_tuning import loop_priority, tune_for_the_control_loop
from bench.stall_witness import StallWitness, current_cpu
from exo_driver.real_rig.serial_rig import SerialRig
from exo_driver.runtime.clock import MonotonicClock
from exo_driver.runtime.realtime import LOOP_PRIORITY
from exo_driver.runtime.rig_interface import RigCommand
from tests.emulated_rigs import true_calibration

PERIOD_S = 0.01
MISS_S = 0.005
SEED = 1


def paced_loop(seconds: float, rig: SerialRig | None) -> dict:
    witness = StallWitness()
    clock = MonotonicClock()
    n = round(seconds / PERIOD_S)
    starts = np.empty(n)
    cpus = np.empty((n, 2), dtype=int)  # the CPU the loop slept on and the one it woke on
    ages, empty, losses, reconnects = [], 0, [], []
    with loop_priority(clock) as refused:  # as `exo-session run` asks for its loop's thread
        start = clock.now() + PERIOD_S
        for k in range(n):
            slept_on = current_cpu()
            clock.sleep_until(start + k * PERIOD_S)
            starts[k] = now = clock.now()
            cpus[k] = slept_on, current_cpu()
            if rig is None:
                continue
            if rig.link_lost:
                losses.append(f"at {now - start:.1f} s: {rig.link_lost_reason}")
                rig.reconnect()
                reconnects.append((now, clock.now()))
                continue
            reading = rig.read()
            if reading is None:
                empty += 1
            else:
                ages.append(now - rig.link.latest().arrived_s)
            duty = 0.3 * math.sin(2 * math.pi * 0.05 * k * PERIOD_S)
            rig.write(RigCommand(duty=(duty, -duty)))
    witness.collect()
    periods = np.diff(starts)
    deadlines = start + np.arange(n) * PERIOD_S
    lateness = starts - deadlines
    late = lateness > MISS_S
    jitter = np.abs(periods - PERIOD_S) * 1e3
    return {
        "ticks": n,
        "p50": float(np.percentile(jitter, 50)),
        "p99": float(np.percentile(jitter, 99)),
        "max": float(jitter.max()),
        "misses": int(np.sum(late)),
        "empty": empty,
        "losses": losses,
        "machine": witness.explain(
            list(zip(deadlines[late], starts[late], map(tuple, cpus[late]), strict=True)), MISS_S, reconnects
        ),
        "age_p50": float(np.percentile(ages, 50) * 1e3) if ages else math.nan,
        "age_p99": float(np.percentile(ages, 99) * 1e3) if ages else math.nan,
        "load": os.getloadavg()[0],
        "scheduling": refused or f"SCHED_FIFO {LOOP_PRIORITY}",
    }


def line(name: str, r: dict) -> str:
    return (
        f"  {name:<26} {r['ticks']:7d} ticks  jitter p50 {r['p50']:.3f} ms  p99 {r['p99']:.3f} ms  "
        f"max {r['max']:.2f} ms  misses >5 ms: {r['misses']}  (load average {r['load']:.1f}, "
        f"{r['scheduling']})\n"
        f"  {'':<26} {r['machine']}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench.serial_jitter", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--baseline-seconds", type=float, default=60.0)
    args = parser.parse_args(argv)

    print(
        f"serial jitter: SerialRig at 100 Hz over a pty for {args.seconds:g} s "
        f"(peer: the bare loop for {args.baseline_seconds:g} s)"
    )
    tune_for_the_control_loop()  # as `exo-session run --rig URL` does before its loop
    baseline = paced_loop(args.baseline_seconds, None)
    exo = str(Path(sys.executable).with_name("exo-session"))
    emulator = subprocess.Popen([exo, "rig", "emulate", "--seed", str(SEED)], stdout=subprocess.PIPE, text=True)
    try:
        path = emulator.stdout.readline().strip()
        rig = SerialRig(path, true_calibration(SEED))
        rig.start()
        try:
            result = paced_loop(args.seconds, rig)
            counters = rig.counters()
        finally:
            rig.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
    print(line("bare MonotonicClock loop", baseline))
    print(line("SerialRig read + write", result))
    print(
        f"  reads with nothing new: {result['empty']} of {result['ticks']}; reading age p50 "
        f"{result['age_p50']:.2f} ms, p99 {result['age_p99']:.2f} ms"
    )
    losses = result["losses"]
    print(f"  link losses: {len(losses)}" + "".join(f"\n    {loss}" for loss in losses))
    print("  host decoder (since the last connect): " + ", ".join(f"{k} {v}" for k, v in counters.items()))
    if baseline["p99"] > 0:
        print(f"  p99 jitter with the rig / without: {result['p99'] / baseline['p99']:.2f}x")


if __name__ == "__main__":
    main()
