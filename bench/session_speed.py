"""A 10-minute standard session in simulation (`--fast`): speed against real time, cost per tick.

The peer is the wall clock itself: a session must run at least 200x faster than real time in
simulation (so a fault campaign of hundreds of sessions takes minutes). The per-tick cost of
executor + supervisor + PI alone is measured on a stand-in rig that replays a recorded
reading, so the finger simulation's own cost is split out.
"""

from __future__ import annotations

import time

from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.rig_interface import RigInfo, RigReading
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from protocols import resolve_protocol, validate_protocol

GOAL_REAL_TIME_FACTOR = 200.0


def ten_minute_standard():
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=9)  # 9 repetitions of the standard protocol are about 10 minutes
    return validate_protocol(data, "bench")


class ReplayRig:
    """Returns one fixed reading forever: what is left is the host's own per-tick work."""

    def __init__(self, reading: RigReading) -> None:
        self.reading = reading

    def start(self) -> RigInfo:
        return RigInfo("replay")

    def read(self) -> RigReading:
        return self.reading

    def write(self, command) -> None:
        pass

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def main() -> None:
    protocol = ten_minute_standard()
    clock = SyntheticClock()
    rig = SimulatedFinger(clock, seed=1)
    executor = build_executor(protocol, rig, clock)
    start = time.perf_counter()
    outcome = executor.run()
    wall = time.perf_counter() - start
    factor = outcome.duration_s / wall
    print(
        f"standard protocol, {protocol.repetitions} repetitions, {outcome.duration_s / 60:.1f} min simulated, "
        f"status {outcome.status.value}"
    )
    print(
        f"  wall time {wall:.2f} s: {factor:.0f}x faster than real time "
        f"(goal >= {GOAL_REAL_TIME_FACTOR:.0f}x: {'met' if factor >= GOAL_REAL_TIME_FACTOR else 'NOT met'})"
    )
    print(f"  whole tick (finger simulation included): {wall / outcome.ticks * 1e6:.1f} us")

    still = RigReading(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    replay_clock = SyntheticClock()
    host = build_executor(protocol, ReplayRig(still), replay_clock)
    start = time.perf_counter()
    replay = host.run()
    host_wall = time.perf_counter() - start
    print(
        f"  executor + supervisor + PI per tick (replayed readings): {host_wall / replay.ticks * 1e6:.1f} us "
        f"of the 10 000 us a tick allows"
    )


if __name__ == "__main__":
    main()
