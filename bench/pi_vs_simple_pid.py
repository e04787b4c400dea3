"""Per-tick cost of our PI step against simple-pid's `PID.__call__`, same gains and limits,
and of the hybrid controller's step beside them (what its model-based parts cost per tick).

All are timed in this process, interleaved, best of several repeats. Goal: our PI no slower
than simple-pid; the hybrid well inside the 10 ms control period (it is printed as a share).
"""

from __future__ import annotations

import timeit

from exo_driver.controllers import HybridController, PIController

CALLS = 200_000
REPEATS = 7


def main() -> None:
    from simple_pid import PID

    ours, hybrid = PIController(), HybridController()
    peer = PID(2.35, 0.28, 0.0, setpoint=0.2, sample_time=None, output_limits=(-1.0, 1.0))
    measurements = [0.1 + 1e-6 * (k % 1000) for k in range(1000)]

    def run_ours() -> None:
        step = ours.step
        for k in range(CALLS):
            step(0.2, measurements[k % 1000], 0.01)

    def run_hybrid() -> None:
        step = hybrid.step
        for k in range(CALLS):
            step(0.2, measurements[k % 1000], 0.01)

    def run_peer() -> None:
        for k in range(CALLS):
            peer(measurements[k % 1000], dt=0.01)

    best_ours = best_peer = best_hybrid = float("inf")
    for _ in range(REPEATS):
        best_ours = min(best_ours, timeit.timeit(run_ours, number=1))
        best_peer = min(best_peer, timeit.timeit(run_peer, number=1))
        best_hybrid = min(best_hybrid, timeit.timeit(run_hybrid, number=1))
    ours_ns, peer_ns, hybrid_ns = (best / CALLS * 1e9 for best in (best_ours, best_peer, best_hybrid))
    print(f"PI step, best of {REPEATS} x {CALLS} calls")
    print(f"  ours   PIController.step: {ours_ns:7.0f} ns per tick")
    print(f"  simple-pid PID.__call__:  {peer_ns:7.0f} ns per tick")
    print(
        f"  ratio: ours {peer_ns / ours_ns:.2f}x the peer's speed (goal >= 1.0: {'met' if ours_ns <= peer_ns else 'NOT met'})"
    )
    print(
        f"  hybrid HybridController.step: {hybrid_ns:7.0f} ns per tick, {hybrid_ns / ours_ns:.1f}x our PI's, "
        f"{hybrid_ns / 1e7:.4%} of the 10 ms control period"
    )


if __name__ == "__main__":
    main()
