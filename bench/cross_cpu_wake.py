"""Are this machine's missed deadlines the machine's? Two 100 Hz loops at once, each in its own
process at the loop's real-time priority, seeing the same moments of the host:

- the product's pacing, `MonotonicClock.sleep_until` (sleep, then spin the last millisecond);
- the peer: a loop woken from whichever CPU runs first. One waker thread pinned to each CPU
  sleeps to the deadline at a priority above the loop's; the first awake moves the loop's
  thread onto its own CPU and wakes it. A host that pauses one virtual CPU cannot delay it.

If the peer misses deadlines too, no CPU ran its waker in time (the host paused them all), and
no pacing in the program can meet "no deadline missed by more than 5 ms" on this machine. The
peer is not the product's pacing: on hardware that does not pause its CPUs it would only add a
hand-over (about 0.2 ms) and two threads to the control loop.
Run: python -m bench.cross_cpu_wake [--seconds 180]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from exo_driver.runtime.clock import MonotonicClock
from exo_driver.runtime.realtime import LOOP_PRIORITY, request_realtime

PERIOD_S = 0.01
MISS_S = 0.005


def product_pacing(start: float, n: int) -> np.ndarray:
    """Wake-up times of `n` ticks from `start`, paced as the product paces its loop."""
    clock, woke = MonotonicClock(), np.empty(n)
    for k in range(n):
        clock.sleep_until(start + k * PERIOD_S)
        woke[k] = time.monotonic()
    return woke


def woken_by_any_cpu(start: float, n: int) -> np.ndarray:
    """Wake-up times of `n` ticks, each woken by the first of one waker per CPU to wake."""
    loop_thread = threading.get_native_id()
    changed = threading.Condition()
    tick = {"k": -1, "claimed": -1, "stop": False}
    go = threading.Event()

    def waker(cpu: int) -> None:
        os.sched_setaffinity(0, {cpu})
        request_realtime(LOOP_PRIORITY + 1)
        seen = -1
        while True:
            with changed:
                changed.wait_for(lambda seen=seen: tick["k"] > seen or tick["stop"])
                if tick["stop"]:
                    return
                seen = tick["k"]
            delay = start + seen * PERIOD_S - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with changed:
                if tick["claimed"] < seen:
                    tick["claimed"] = seen
                    os.sched_setaffinity(loop_thread, {cpu})
                    go.set()

    cpus = sorted(os.sched_getaffinity(0))
    for cpu in cpus:
        threading.Thread(target=waker, args=(cpu,), daemon=True).start()
    woke = np.empty(n)
    for k in range(n):
        go.clear()
        with changed:
            tick["k"] = k
            changed.notify_all()
        go.wait(1.0)
        woke[k] = time.monotonic()
    with changed:
        tick["stop"] = True
        changed.notify_all()
    os.sched_setaffinity(loop_thread, set(cpus))
    return woke


LOOPS = {"product": product_pacing, "any-cpu": woken_by_any_cpu}


def run_one(name: str, start: float, seconds: float) -> dict:
    refused = request_realtime(LOOP_PRIORITY)
    n = round(seconds / PERIOD_S)
    lateness = (LOOPS[name](start, n) - (start + np.arange(n) * PERIOD_S)) * 1e3
    return {
        "loop": name,
        "ticks": n,
        "p50": float(np.percentile(lateness, 50)),
        "p99": float(np.percentile(lateness, 99)),
        "max": float(lateness.max()),
        "late": int(np.sum(lateness > MISS_S * 1e3)),
        "scheduling": refused or f"SCHED_FIFO {LOOP_PRIORITY}",
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench.cross_cpu_wake", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=180.0)
    parser.add_argument("--run", choices=LOOPS, help=argparse.SUPPRESS)  # one loop, in a child process
    parser.add_argument("--start", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.run:
        print(json.dumps(run_one(args.run, args.start, args.seconds)))
        return

    print(
        f"cross-CPU wake: two 100 Hz loops at once for {args.seconds:g} s, the product's pacing "
        f"beside a loop woken from whichever CPU runs first"
    )
    start = time.monotonic() + 1.0  # both children are running by then
    # Half a period apart, so neither loop's tick waits behind the other's; a host pause of
    # tens of milliseconds still falls on both.
    children = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "bench.cross_cpu_wake",
                "--run",
                name,
                "--start",
                repr(start + i * PERIOD_S / 2),
                "--seconds",
                repr(args.seconds),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for i, name in enumerate(LOOPS)
    ]
    results = {r["loop"]: r for r in (json.loads(child.communicate()[0]) for child in children)}
    for r in results.values():
        print(
            f"  {r['loop']:<8} {r['ticks']:6d} ticks  lateness p50 {r['p50']:.3f} ms  p99 {r['p99']:.3f} ms  "
            f"max {r['max']:.1f} ms  later than 5 ms: {r['late']}  ({r['scheduling']})"
        )
    product, peer = results["product"]["late"], results["any-cpu"]["late"]
    print(
        f"  late ticks, product / any-CPU wake: {product} / {peer}"
        + (f" = {product / peer:.1f}x" if peer else "")
        + (
            "; the any-CPU loop was late too: no CPU ran its waker in time"
            if peer
            else "; the any-CPU loop was never late"
        )
    )


if __name__ == "__main__":
    main()
