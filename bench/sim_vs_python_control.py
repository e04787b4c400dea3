"""One closed-loop PI ramp trial: our test bed against the same plant built with python-control.

The peer is the same motor, lead screw, syringe and fixed-end FAM written as a python-control
`nlsys`, integrated by `input_output_response` one 10 ms control period at a time (a
zero-order hold, exactly what our loop does), under the same discrete PI controller.
Goal: the same final strain within 1e-3; ours at least 50x faster for one trial, and 500x for a
trial of the report's 30 run as one numpy batch (the peer runs them one at a time).
"""

from __future__ import annotations

import time

import numpy as np

from exo_driver.controllers import PIController
from exo_driver.testbed.batch import run_experiment_batch
from exo_driver.testbed.experiments import CONTROL_PERIOD_S, ExperimentConfig, desired_strain, plant_options, run_trial
from exo_driver.testbed.linear_test_bed import LinearTestBed

DURATION_S = 20.0
#: The report's trials per experiment, as `exo-session sim --trials 30` runs them.
TRIALS = 30


def python_control_trial() -> float:
    import control as ct

    options = plant_options(ExperimentConfig(), None)
    bed = LinearTestBed(options)  # only for its FAM model and pressure law
    p, fam = options.pump, bed.fam
    area, screw = p.syringe_area_m2, p.lead_m_per_rev / (2 * np.pi)

    def strain_of(piston: float) -> float:
        return float(np.clip(fam.strain_from_volume(min(max(piston * area, 0.0), fam.max_volume_change)), 0, None))

    def update(t, x, u, params):
        current, speed, piston = x
        strain = strain_of(piston)
        pressure = bed.syringe_pressure(strain, piston * area)
        voltage = float(np.clip(u[0], -1, 1)) * p.supply_v
        d_current = (voltage - p.resistance_ohm * current - p.back_emf_v_s_per_rad * speed) / p.inductance_h
        torque = p.torque_constant_nm_per_a * current - p.damping_nm_s_per_rad * speed - pressure * p.load_torque_per_pa
        return [d_current, torque / p.inertia_kg_m2, speed * screw]

    plant = ct.nlsys(update, lambda t, x, u, params: [strain_of(x[2])], inputs=1, outputs=1, states=3, name="pump_fam")
    controller = PIController()
    state = np.zeros(3)
    n = round(DURATION_S / CONTROL_PERIOD_S)
    desired = desired_strain("ramp", np.arange(n) * CONTROL_PERIOD_S)
    strain = 0.0
    for k in range(n):
        u = controller.step(float(desired[k]), strain, CONTROL_PERIOD_S)
        response = ct.input_output_response(
            plant,
            [0.0, CONTROL_PERIOD_S],
            [u, u],
            state,
            return_states=True,
            solve_ivp_kwargs={"rtol": 1e-7, "atol": 1e-10},
        )
        state = response.states[:, -1]
        strain = strain_of(state[2])
    return strain


def ours_trial() -> float:
    return float(run_trial(ExperimentConfig(controller="pi", signal="ramp", duration_s=DURATION_S)).strain[-1])


def ours_batch_s() -> float:
    """Seconds for the report's 30 seeded trials of the same experiment, as one numpy batch."""
    config = ExperimentConfig(controller="pi", signal="ramp", duration_s=DURATION_S, trials=TRIALS)
    start = time.perf_counter()
    run_experiment_batch(config)
    return time.perf_counter() - start


def main() -> None:
    print("closed-loop PI ramp, 20 s at 100 Hz, friction-free report plant")
    start = time.perf_counter()
    ours_final = ours_trial()
    ours_s = time.perf_counter() - start
    batch_s = ours_batch_s() / TRIALS
    start = time.perf_counter()
    peer_final = python_control_trial()
    peer_s = time.perf_counter() - start
    diff = abs(ours_final - peer_final)
    print(f"  ours, one trial (exact ZOH, 1 kHz sub-steps): {ours_s * 1e3:9.1f} ms   final strain {ours_final:.5f}")
    print(f"  ours, {TRIALS} trials as one numpy batch:  {batch_s * 1e3:9.1f} ms a trial (the batch's time / {TRIALS})")
    print(f"  python-control nlsys + input_output_response: {peer_s * 1e3:9.1f} ms   final strain {peer_final:.5f}")
    print(
        f"  speed ratio, one trial: ours {peer_s / ours_s:.0f}x faster (goal >= 50x: "
        f"{'met' if peer_s / ours_s >= 50 else 'NOT met'})"
    )
    print(
        f"  speed ratio, a trial of {TRIALS} (the peer runs one at a time): ours {peer_s / batch_s:.0f}x faster "
        f"(goal >= 500x: {'met' if peer_s / batch_s >= 500 else 'NOT met'})"
    )
    print(f"  final strain difference: {diff:.2e} (goal <= 1e-3: {'met' if diff <= 1e-3 else 'NOT met'})")


if __name__ == "__main__":
    main()
