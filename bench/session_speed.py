"""A 10-minute standard session in simulation (`--fast`): speed against real time, cost per tick.

The peer is the wall clock itself: a session must run at least 200x faster than real time in
simulation (so a fault campaign of hundreds of sessions takes minutes). The per-tick cost of
executor + supervisor + PI alone is measured on a stand-in rig that replays the finger's
readings, recorded in a run of their own: the host sees the same readings, so it runs the same
whole session (a single reading replayed forever is a jammed pump to the supervisor, which
stops the session within two seconds), and the finger simulation's own cost is split out.
"""

from __future__ import annotations

import time

from exo_driver.runtime.clock import SyntheticClock
from exo_driver.runtime.rig_interface import RigCommand, RigInfo, RigReading
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from protocols import resolve_protocol, validate_protocol

GOAL_REAL_TIME_FACTOR = 200.0


def ten_minute_standard():
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(repetitions=9)  # 9 repetitions of the standard protocol are about 10 minutes
    return validate_protocol(data, "bench")


class RecordingRig:
    """A rig in front of another that keeps every reading it passes on."""

    def __init__(self, rig: SimulatedFinger) -> None:
        self.rig = rig
        self.readings: list[RigReading | None] = []

    def start(self) -> RigInfo:
        return self.rig.start()

    def read(self) -> RigReading | None:
        reading = self.rig.read()
        self.readings.append(reading)
        return reading

    def write(self, command: RigCommand) -> None:
        self.rig.write(command)

    def stop(self) -> None:
        self.rig.stop()

    def close(self) -> None:
        self.rig.close()


class ReplayRig:
    """Returns recorded readings in order: what is left is the host's own per-tick work."""

    def __init__(self, readings: list[RigReading | None]) -> None:
        self._next = iter(readings).__next__

    def start(self) -> RigInfo:
        return RigInfo("replay")

    def read(self) -> RigReading | None:
        return self._next()

    def write(self, command: RigCommand) -> None:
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

    recording_clock = SyntheticClock()
    recorder = RecordingRig(SimulatedFinger(recording_clock, seed=1))
    build_executor(protocol, recorder, recording_clock).run()
    replay_clock = SyntheticClock()
    host = build_executor(protocol, ReplayRig(recorder.readings), replay_clock)
    start = time.perf_counter()
    replay = host.run()
    host_wall = time.perf_counter() - start
    same = replay.ticks == outcome.ticks and replay.step_results == outcome.step_results
    print(
        f"  executor + supervisor + PI per tick (the finger's readings replayed, {replay.ticks} ticks, "
        f"{'the same session' if same else 'NOT the same session'}): {host_wall / replay.ticks * 1e6:.1f} us "
        f"of the 10 000 us a tick allows"
    )


if __name__ == "__main__":
    main()
