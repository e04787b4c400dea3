"""Does the patient app's UI make the control loop miss deadlines? A real-time session with the
session screen running headless and refreshing at its polling rate (25 Hz).

Counted: ticks later than 5 ms (the supervisor's `deadline_warn_s`, recorded as
deadline_overrun warnings) and later than 50 ms (its hold level: the motors stop), the
supervisor's deadline_overrun events, and the lateness percentiles, from a clock that
measures every wake-up, and how many late ticks the witnesses of the CPUs the loop slept and
woke on saw those CPUs stand still through (bench.stall_witness). The peer is the same session
with no UI at all (the loop alone in the process, the garbage collector frozen once the session
is built as the app does), for up to a minute. Both loops run at the real-time priority the app
asks for when it is granted (docs/safety.md). `python -m bench.session_ui_deadlines --seconds 60`.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import threading
import time

import numpy as np

from bench.stall_witness import StallWitness, current_cpu
from exo_driver.runtime.clock import MonotonicClock

DEFAULT_SECONDS = 300.0
PEER_SECONDS = 60.0
WARN_S, HOLD_S = 0.005, 0.05


class MeasuringClock(MonotonicClock):
    """The real-time clock, noting how late each wake-up was."""

    def __init__(self) -> None:
        self.lateness_s: list[float] = []
        self.late: list[
            tuple[float, float, tuple[int, int]]
        ] = []  # (deadline, woke, cpus) of each tick later than 5 ms
        self.witness = StallWitness()

    def sleep_until(self, deadline: float) -> None:
        slept_on = current_cpu()
        super().sleep_until(deadline)
        woke = time.monotonic()
        self.lateness_s.append(woke - deadline)
        if woke - deadline > WARN_S:
            self.late.append((deadline, woke, (slept_on, current_cpu())))


def _report(label: str, clock: MeasuringClock, overrun_events: int) -> None:
    clock.witness.collect()
    late = np.asarray(clock.lateness_s)
    worst = np.flatnonzero(late > WARN_S)
    print(
        f"  {label}: {late.size} ticks, {int((late > WARN_S).sum())} later than 5 ms, "
        f"{int((late > HOLD_S).sum())} later than 50 ms, {overrun_events} deadline_overrun events; "
        f"lateness p50 {1e3 * np.percentile(late, 50):.2f} ms, p99 {1e3 * np.percentile(late, 99):.2f} ms, "
        f"max {1e3 * late.max():.2f} ms"
        + (f"; the late ticks at {', '.join(f'{k / 100:g}' for k in worst[:8])} s" if worst.size else "")
        + f"\n    {clock.witness.explain(clock.late, WARN_S)}"
    )


async def _with_ui(seconds: float) -> tuple[MeasuringClock, int]:
    from app.tui.patient_app import make_patient_app
    from app.tui.settings import AppSettings

    clock = MeasuringClock()
    with tempfile.TemporaryDirectory() as folder:
        app = make_patient_app(AppSettings(db=f"sqlite:///{folder}/bench.db", demo=True), clock_factory=lambda: clock)
        async with app.run_test(size=(100, 32)) as pilot:
            await app.workers.wait_for_complete()  # the driver preloaded, as when a person reads the home screen
            await pilot.press("s")
            screen = app.screen
            await asyncio.sleep(seconds)
            screen.action_stop()
            screen.action_end()
            await app.workers.wait_for_complete()
            overruns = sum(e.reason == "deadline_overrun" for e in screen.events)
    return clock, overruns


def _without_ui(seconds: float) -> tuple[MeasuringClock, int]:
    from app.loop_tuning import freeze_garbage, loop_priority
    from exo_driver.runtime.session_builder import build_executor
    from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
    from protocols import resolve_protocol

    clock = MeasuringClock()
    events = []

    class Count:
        def sample(self, sample) -> None:
            pass

        def event(self, event) -> None:
            events.append(event)

    executor = build_executor(
        resolve_protocol("tendon-glide-standard"),
        SimulatedFinger(clock, PATIENTS["typical"], seed=1),
        clock,
        sinks=[Count()],
        end_on_trip=False,
    )
    freeze_garbage()  # as the app does once a session is built, so only the UI differs

    def run() -> None:
        with loop_priority(clock):  # as the session screen's worker asks
            executor.run()

    loop = threading.Thread(target=run)
    loop.start()
    time.sleep(seconds)
    executor.stop()
    executor.end()
    loop.join()
    return clock, sum(e.reason == "deadline_overrun" for e in events)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=DEFAULT_SECONDS, help="session length with the UI (default 300)"
    )
    args = parser.parse_args([] if argv is None else argv)
    print(f"control-loop deadlines with the patient app's session screen running ({args.seconds:g} s real time)")
    clock, overruns = asyncio.run(_with_ui(args.seconds))
    _report("with the UI", clock, overruns)
    peer_clock, peer_overruns = _without_ui(min(args.seconds, PEER_SECONDS))
    _report("peer, loop alone", peer_clock, peer_overruns)
    print("  goal: no tick later than 5 ms with the UI")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
