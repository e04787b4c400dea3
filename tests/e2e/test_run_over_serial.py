"""A session through the emulated rig over real pyserial: the same as on the simulated finger."""

import gc
import os
import subprocess
import sys

import pytest

from app.loop_tuning import loop_priority, tune_for_the_control_loop
from exo_driver.emulator.pty_device import EmulatedDevice
from exo_driver.real_rig.serial_link import LINK_TIMEOUT_S as PRODUCT_LINK_TIMEOUT_S  # before the tests' own
from exo_driver.real_rig.serial_rig import SerialRig
from exo_driver.runtime.clock import MonotonicClock, SyntheticClock
from exo_driver.runtime.executor import CONTROL_PERIOD_S
from exo_driver.runtime.realtime import LOOP_PRIORITY, request_realtime
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from protocols import load_protocol_file
from protocols.records import SessionStatus
from tests.e2e.short_protocols import short_protocol_file
from tests.emulated_rigs import EMULATOR_SEED, EXO, RELAXED_DEADLINES, in_a_thread, served, true_calibration
from tests.standin_finger import StandInFinger

#: Three full-range poses, each held long enough to be reached and its hold error measured:
#: with the moves at the speed cap, a real-time session of about 20 seconds.
SHORT_HOLDS_S = {"tabletop": 1.5, "straight-fist": 1.5, "straight-hand": 1.0}


@pytest.fixture
def short_protocol(tmp_path):
    return short_protocol_file(tmp_path / "short.toml", SHORT_HOLDS_S)


#: How many seeds of the simulated finger show the spread sensor noise alone gives a session.
SIMULATED_SEEDS = 16


def _simulated_spread(protocol):
    """Per step, the lowest and highest mean error, time to reach and overshoot over the seeds.

    Sensor noise alone moves where the pump's stick-slip lets the finger settle: one step's hold
    error ranges 0.2-1.4 degrees from seed to seed, more than any one tolerance could allow
    against a single simulated session.
    """
    runs = []
    for seed in range(SIMULATED_SEEDS):
        clock = SyntheticClock()
        outcome = build_executor(protocol, SimulatedFinger(clock, seed=seed), clock).run()
        assert outcome.status is SessionStatus.COMPLETED, outcome.events
        runs.append(outcome.step_results)
    metrics = ("mean_error_deg", "time_to_reach_s", "max_overshoot_deg")
    return [
        {m: (min(getattr(r, m) for r in step), max(getattr(r, m) for r in step)) for m in metrics}
        for step in zip(*runs, strict=True)
    ], runs[0]


def test_a_session_over_the_emulator_matches_the_simulated_rig(emulator_process, short_protocol):
    """In this process, so the loop's deadline and stale-reading checks can be relaxed for a shared,
    loaded test machine (a 50 ms stall of the whole machine is a real trip on a patient's computer,
    not a finding here); the link, the emulated firmware and the finger are the real ones."""
    _, device = emulator_process
    protocol = load_protocol_file(short_protocol)
    clock = MonotonicClock()
    executor = build_executor(
        protocol, SerialRig(device, true_calibration(EMULATOR_SEED)), clock, supervisor_config=RELAXED_DEADLINES
    )
    ticks: list[int] = []
    executor.on_tick = ticks.append  # the ticks the loop ran: those it skipped, it woke too late for

    def run_as_the_product_does():  # at the loop's priority, as `exo-session run` asks for it
        with loop_priority(clock):
            return executor.run()

    # As `exo-session run` tunes its process for the loop: the GIL handed over every 0.5 ms, and no
    # full collection walking this test process's heap (GIL held ~100 ms) while the loop runs.
    switch_interval = sys.getswitchinterval()
    tune_for_the_control_loop()
    try:
        over_serial = in_a_thread(run_as_the_product_does)
    finally:
        gc.unfreeze()
        sys.setswitchinterval(switch_interval)
    # A tick the loop skipped (the machine held it up) holds the plan back that long: it comes on
    # top of when the simulated finger reached the pose. None on a machine that keeps up.
    skipped_s = (ticks[-1] - len(ticks)) * CONTROL_PERIOD_S
    spread, simulated = _simulated_spread(protocol)
    assert over_serial.status is SessionStatus.COMPLETED, over_serial.events
    assert [r.pose for r in over_serial.step_results] == [r.pose for r in simulated]
    # Beyond what sensor noise gives the simulated finger: ADC quantisation and the link's latency
    # and jitter, a few tenths of a degree and of a second. (Tried: readings 150 ms late fall
    # outside; a calibration 1.5 degrees off trips the model residual before any step ends.)
    margins = {"mean_error_deg": 0.5, "time_to_reach_s": 0.25 + skipped_s, "max_overshoot_deg": 1.0}
    for step, (result, ranges) in enumerate(zip(over_serial.step_results, spread, strict=True)):
        assert result.reached, result
        for metric, margin in margins.items():
            low, high = ranges[metric]
            value = getattr(result, metric)
            assert low - margin <= value <= high + margin, (
                f"step {step} ({result.pose}) {metric} {value} over serial, {low}..{high} simulated"
            )
        assert result.max_overshoot_deg < protocol.overshoot_tolerance_deg


@pytest.mark.wall_clock
def test_an_uncalibrated_rig_is_one_line_and_nothing_moves(short_protocol, tmp_path):
    """A board on which no factory calibration was ever written, and no calibration of one's own."""
    finger = StandInFinger()
    with served(EmulatedDevice(finger, EMULATOR_SEED, factory_calibration=False)) as device:
        env = {**os.environ, "EXO_SESSION_DATA_DIR": str(tmp_path / "empty")}
        result = subprocess.run(
            [EXO, "run", "--protocol", str(short_protocol), "--rig", device], capture_output=True, text=True, env=env
        )
    # Where this machine refuses the loop real time, the session's note on it comes first (as for
    # every session on such a machine: tests/app/test_app_parts.py).
    refused = in_a_thread(lambda: request_realtime(LOOP_PRIORITY))
    note = f"exo-session: note: {refused}\n" if refused else ""
    assert result.returncode == 1
    assert result.stderr == note + (
        f"exo-session run: the rig {true_calibration().device_id} on {device} is not calibrated: "
        f"run `exo-session rig calibrate --port {device}`\n"
    )
    assert finger.piston_m == [0.0, 0.0]


def test_killing_the_emulator_mid_session_ends_it_in_the_safe_state_with_the_event(emulator_process, short_protocol):
    process, device = emulator_process
    protocol = load_protocol_file(short_protocol)
    rig = SerialRig(device, true_calibration(EMULATOR_SEED))  # the tests' long link timeout until the kill
    executor = build_executor(protocol, rig, MonotonicClock(), supervisor_config=RELAXED_DEADLINES)

    killed = []

    def kill_at_tick_150(tick):  # 1.5 s in, mid-move; the product's own link timeout from the kill on
        if tick >= 150 and not killed:  # (a loop held up by the machine may skip tick 150 itself)
            rig.link.monitor.timeout_s = PRODUCT_LINK_TIMEOUT_S
            process.kill()
            killed.append(tick)

    executor.on_tick = kill_at_tick_150
    outcome = executor.run()
    assert outcome.status is SessionStatus.TRIPPED and outcome.trip_reason == "link_lost", outcome.events
    (event,) = [e for e in outcome.events if e.reason == "link_lost"]
    assert event.action.value == "disable" and event.t_s > 1.5
    assert rig.link_lost and rig.read() is None  # nothing more from the device, and no reconnect
