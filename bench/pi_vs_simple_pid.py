"""Per-tick cost of our PI step against simple-pid's `PID.__call__`, same gains and limits.

Both are timed in this process, interleaved, best of several repeats. Goal: ours no slower.
"""

from __future__ import annotations

import timeit

from exo_driver.controllers import PIController

CALLS = 200_000
REPEATS = 7


def main() -> None:
    from simple_pid import PID

    ours = PIController()
    peer = PID(2.35, 0.28, 0.0, setpoint=0.2, sample_time=None, output_limits=(-1.0, 1.0))
    measurements = [0.1 + 1e-6 * (k % 1000) for k in range(1000)]

    def run_ours() -> None:
        step = ours.step
        for k in range(CALLS):
            step(0.2, measurements[k % 1000], 0.01)

    def run_peer() -> None:
        for k in range(CALLS):
            peer(measurements[k % 1000], dt=0.01)

    best_ours = best_peer = float("inf")
    for _ in range(REPEATS):
        best_ours = min(best_ours, timeit.timeit(run_ours, number=1))
        best_peer = min(best_peer, timeit.timeit(run_peer, number=1))
    ours_ns, peer_ns = best_ours / CALLS * 1e9, best_peer / CALLS * 1e9
    print(f"PI step, best of {REPEATS} x {CALLS} calls")
    print(f"  ours   PIController.step: {ours_ns:7.0f} ns per tick")
    print(f"  simple-pid PID.__call__:  {peer_ns:7.0f} ns per tick")
    print(f"  ratio: ours {peer_ns / ours_ns:.2f}x the peer's speed (goal >= 1.0: {'met' if ours_ns <= peer_ns else 'NOT met'})")


if __name__ == "__main__":
    main()
