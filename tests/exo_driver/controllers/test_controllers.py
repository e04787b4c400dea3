"""PI and MRAC exactly as the report writes them."""

import math

import pytest

from exo_driver.controllers import MRAC_EXPERIMENT_GAINS, MRAC_SIMULATION_GAINS, MRACController, PIController


def test_pi_is_proportional_plus_trapezoidal_integral():
    pi = PIController(kp=2.0, ki=0.5)
    errors = [0.1, 0.2, 0.05]
    integral, last = 0.0, 0.0
    for e in errors:
        integral += 0.5 * (e + last) * 0.01
        last = e
        assert pi.step(e, 0.0, 0.01) == pytest.approx(2.0 * e + 0.5 * integral)


def test_pi_uses_the_reports_gains_and_saturates():
    pi = PIController()
    assert (pi.kp, pi.ki) == (2.35, 0.28)
    assert pi.step(1.0, 0.0, 0.01) == 1.0
    assert pi.step(-1.0, 0.0, 0.01) == -1.0


def test_without_anti_windup_the_integral_winds_up_like_the_report():
    plain, guarded = PIController(), PIController(anti_windup=True)
    for _ in range(500):
        plain.step(0.5, 0.0, 0.01)
        guarded.step(0.5, 0.0, 0.01)
    assert plain.integral == pytest.approx(0.5 * 4.995, rel=1e-3)
    assert guarded.integral == 0.0
    # Unwinding: the guarded controller reverses as soon as the error does.
    assert guarded.step(-0.1, 0.0, 0.01) < 0 < plain.step(-0.1, 0.0, 0.01)


def test_reset_clears_the_state():
    pi = PIController()
    pi.step(0.2, 0.0, 0.01)
    pi.reset()
    assert pi.step(0.0, 0.0, 0.01) == 0.0


def test_nan_measurement_gives_motor_off_not_full_scale():
    assert PIController().step(0.2, math.nan, 0.01) == 0.0


def test_mrac_initial_gains_match_table_2():
    sim, exp = MRACController(MRAC_SIMULATION_GAINS), MRACController(MRAC_EXPERIMENT_GAINS)
    assert (sim.theta_r, sim.theta_x) == (2.0, -2.0)
    # Firmware convention is negated: θr(0) = −7, θx(0) = 7 there.
    assert (exp.theta_r, exp.theta_x) == (7.0, -7.0)
    g = MRAC_SIMULATION_GAINS
    assert (g.gamma_r, g.gamma_x, g.a_r, g.b_r) == (1000.0, 900.0, -0.5, 0.5)


def test_mrac_follows_eqns_20_and_23_to_25():
    mrac = MRACController(MRAC_SIMULATION_GAINS)
    dt, r, x = 0.01, 0.2, 0.05
    # Step 1 by hand, trapezoidal from zero rates.
    xr_rate = -0.5 * 0.0 + 0.5 * r
    xr = 0.5 * xr_rate * dt
    e = x - xr
    thx = -2.0 + 0.5 * (-900 * e * x) * dt
    thr = 2.0 + 0.5 * (-1000 * e * r) * dt
    u = mrac.step(r, x, dt)
    assert mrac.reference == pytest.approx(xr)
    assert (mrac.theta_x, mrac.theta_r) == (pytest.approx(thx), pytest.approx(thr))
    assert u == pytest.approx(thx * x + thr * r)


def test_mrac_reference_model_converges_to_br_over_ar():
    mrac = MRACController()
    for _ in range(3000):
        mrac.step(0.2, mrac.reference, 0.01)  # a plant that follows perfectly
    assert mrac.reference == pytest.approx(0.2, rel=1e-3)


def test_an_unstable_reference_model_is_refused():
    from exo_driver.controllers import MRACGains

    with pytest.raises(ValueError, match="a_r < 0"):
        MRACController(MRACGains(a_r=0.1))
