"""The whole tendon-glide-standard over the emulator and real pyserial, in real time (about 11
minutes), beside the same protocol on the simulated rig: does it complete, and do its results
match within sensor noise?

The e2e test runs a three-pose cut of this; here every repetition. The emulator runs in its own
process (`exo-session rig emulate`), calibrated with its device's true mapping (what an ideal
`rig calibrate` stores). The deadline checks are relaxed as in the e2e test: a stall of a shared
build machine past 50 ms is a real hold on a patient's computer, not a finding about the link.
Printed: each run's status and events, poses reached, the per-step differences (serial minus
simulated) of mean error, time to reach and overshoot, and the host decoder's counters.
Run: python -m bench.serial_session
"""

from __future__ import annotations

import subprocess

import numpy as np

from app.loop_tuning import loop_priority, tune_for_the_control_loop
from exo_driver.real_rig.serial_rig import SerialRig
from exo_driver.runtime.clock import MonotonicClock, SyntheticClock
from exo_driver.runtime.session_builder import build_executor
from exo_driver.sim.simulated_finger import SimulatedFinger
from protocols import resolve_protocol
from tests.emulated_rigs import EMULATOR_SEED, EXO, RELAXED_DEADLINES, true_calibration

PROTOCOL = "tendon-glide-standard"


def _over_serial(protocol):
    emulator = subprocess.Popen(
        [EXO, "rig", "emulate", "--seed", str(EMULATOR_SEED)], stdout=subprocess.PIPE, text=True
    )
    try:
        rig = SerialRig(emulator.stdout.readline().strip(), true_calibration(EMULATOR_SEED))
        tune_for_the_control_loop()  # as `exo-session run --rig URL` does
        try:
            executor = build_executor(protocol, rig, MonotonicClock(), supervisor_config=RELAXED_DEADLINES)
            with loop_priority(executor.clock):
                outcome = executor.run()
            return outcome, rig.counters()
        finally:
            rig.close()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)


def _line(name: str, outcome) -> str:
    events = ", ".join(f"{e.reason} ({e.action.value}) at {e.t_s:.1f} s" for e in outcome.events) or "none"
    reached = sum(r.reached for r in outcome.step_results)
    return (
        f"  {name:<16} {outcome.status.value}, {outcome.duration_s:.1f} s, {reached} of "
        f"{len(outcome.step_results)} poses reached; events: {events}"
    )


def main() -> None:
    protocol = resolve_protocol(PROTOCOL)
    print(f"serial session: {PROTOCOL} over the emulator in real time, beside the simulated rig")
    serial, counters = _over_serial(protocol)
    synthetic = SyntheticClock()
    simulated = build_executor(protocol, SimulatedFinger(synthetic, seed=0), synthetic).run()
    print(_line("over serial", serial))
    print(_line("simulated rig", simulated))
    pairs = [
        (a, b)
        for a, b in zip(
            serial.step_results, simulated.step_results, strict=False
        )  # the steps both reached if a.reached and b.reached
    ]
    for label, field, unit in (
        ("mean error", "mean_error_deg", "deg"),
        ("time to reach", "time_to_reach_s", "s"),
        ("max overshoot", "max_overshoot_deg", "deg"),
    ):
        diff = np.array([getattr(a, field) - getattr(b, field) for a, b in pairs])
        if diff.size:
            print(
                f"  {label:<14} serial − simulated per step: mean {diff.mean():+.3f} {unit}, "
                f"largest {np.abs(diff).max():.3f} {unit}"
            )
    if serial.step_results:
        print(
            f"  largest overshoot over serial {max(r.max_overshoot_deg for r in serial.step_results):.2f} deg "
            f"(tolerance {protocol.overshoot_tolerance_deg:g} deg)"
        )
    print("  host decoder: " + ", ".join(f"{k} {v}" for k, v in counters.items()))


if __name__ == "__main__":
    main()
