"""How the 100 Hz loop waits for its next tick: lateness and CPU of each way, side by side.

- today's peer (before 2026-12-25): sleep to 1 ms before the deadline, spin the last millisecond;
- a plain sleep to the deadline;
- the product's `WallPacer` (exo_driver/runtime/clock.py): sleep to a window before the deadline
  that follows the oversleeps it sees, spin through the window.

Each runs in turns of 2 s, one after the other, so that all see the same moments of the host; once
quiet and once with another process keeping a core busy. Lateness is the wake-up's time after the
deadline; CPU is the loop thread's own (time.thread_time) per tick. Exits 1 if the product's pacing
misses its goals: at most 2 % of a core, no more ticks late by over 5 ms than the peer, and a p99
lateness within 20 µs of the peer's (the timer's own resolution) or below it.
Run: python -m bench.pacing [--seconds 60]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from collections.abc import Callable

import numpy as np

from exo_driver.runtime.clock import WallPacer

PERIOD_S = 0.01
TURN_S = 2.0
MISS_S = 0.005
CPU_GOAL = 0.02  # of a core
P99_RESOLUTION_S = 20e-6


def spin_last_millisecond(deadline: float) -> float:
    """The pacing before WallPacer: sleep to 1 ms before the deadline, spin the rest."""
    remaining = deadline - time.monotonic()
    if remaining > 0.002:
        time.sleep(remaining - 0.001)
    while (now := time.monotonic()) < deadline:
        pass
    return now


def plain_sleep(deadline: float) -> float:
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)
    return time.monotonic()


def _turn(wait: Callable[[float], float], ticks: int) -> tuple[np.ndarray, float]:
    """`ticks` wake-ups from the next period on: their lateness, and the thread's CPU for them."""
    start, late = time.monotonic() + PERIOD_S, np.empty(ticks)
    cpu = time.thread_time()
    for k in range(ticks):
        deadline = start + k * PERIOD_S
        late[k] = wait(deadline) - deadline
    return late, time.thread_time() - cpu


def _busy(stop: multiprocessing.synchronize.Event) -> None:
    while not stop.is_set():
        pass


def measure(seconds: float) -> dict[str, tuple[np.ndarray, float]]:
    ways: dict[str, Callable[[float], float]] = {
        "spin the last 1 ms (peer)": spin_last_millisecond,
        "plain sleep": plain_sleep,
        "WallPacer (product)": WallPacer().wait_until,
    }
    found: dict[str, tuple[list[np.ndarray], float]] = {name: ([], 0.0) for name in ways}
    for _ in range(max(1, round(seconds / TURN_S))):
        for name, wait in ways.items():
            late, cpu = _turn(wait, round(TURN_S / PERIOD_S))
            found[name][0].append(late)
            found[name] = (found[name][0], found[name][1] + cpu)
    return {name: (np.concatenate(lates), cpu) for name, (lates, cpu) in found.items()}


def report(title: str, results: dict[str, tuple[np.ndarray, float]]) -> list[str]:
    """Print one table; the goals the product's pacing missed against the peer, in words."""
    print(title)
    print(
        f"  {'pacing':28} {'ticks':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'> 5 ms':>7} {'CPU/tick':>10} {'core':>7}"
    )
    for name, (late, cpu) in results.items():
        print(
            f"  {name:28} {late.size:6d} {np.median(late) * 1e3:8.3f} {np.percentile(late, 99) * 1e3:8.3f} "
            f"{late.max() * 1e3:8.3f} {int((late > MISS_S).sum()):7d} {cpu / late.size * 1e6:8.1f} µs "
            f"{cpu / (late.size * PERIOD_S):6.1%}"
        )
    (peer_late, peer_cpu), (late, cpu) = results["spin the last 1 ms (peer)"], results["WallPacer (product)"]
    print(f"  WallPacer against the peer: CPU {peer_cpu / cpu:.1f}× less")
    missed = []
    if cpu / (late.size * PERIOD_S) > CPU_GOAL:
        missed.append(f"{title}: WallPacer uses {cpu / (late.size * PERIOD_S):.1%} of a core (goal ≤ 2 %)")
    if (late > MISS_S).sum() > (peer_late > MISS_S).sum():
        missed.append(f"{title}: WallPacer has more ticks late by over 5 ms than the peer")
    if np.percentile(late, 99) > np.percentile(peer_late, 99) + P99_RESOLUTION_S:
        missed.append(f"{title}: WallPacer's p99 lateness is worse than the peer's")
    return missed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.pacing", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="of each pacing, quiet and loaded (default 60)")
    args = parser.parse_args(argv)
    missed = report(f"quiet, {args.seconds:.0f} s of each:", measure(args.seconds))
    stop = multiprocessing.Event()
    busy = multiprocessing.Process(target=_busy, args=(stop,), daemon=True)
    busy.start()
    try:
        missed += report(f"another process keeping a core busy, {args.seconds:.0f} s of each:", measure(args.seconds))
    finally:
        stop.set()
        busy.join()
    for line in missed:
        print(f"goal NOT met: {line}")
    if not missed:
        print("goals met: at most 2 % of a core, no more misses than the peer, p99 lateness no worse")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
