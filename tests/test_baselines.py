"""Checks of the benchmark baselines (benchmarks/baselines.py) against analytic truth.

The reference responses here are closed-form: the two-lag step response
(Seborg, Edgar, Mellichamp eq. 5-48) superposed over the steps of a ZOH
staircase, delayed by the real-valued dead time.  Nothing here uses the
simulators under test to make its expected values.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.baselines import (
    fit_least_squares_exact,
    fit_nelder_mead_odeint,
    simulate_exact,
    simulate_odeint,
    sopdt_step_response,
)


def analytic_staircase(time, cv, *, gain, tau1, tau2, dead_time, ambient):
    """PV of the two-lag model under a ZOH CV: steady state at cv[0] plus one
    delayed closed-form step response per change of the CV (superposition)."""
    time = np.asarray(time, float)
    pv = np.full(time.shape, gain * cv[0] + ambient)
    for k in np.flatnonzero(np.diff(cv)) + 1:  # cv changes at time[k] and holds
        pv += sopdt_step_response(time - time[k] - dead_time, gain=gain, tau1=tau1, tau2=tau2,
                                  step=cv[k] - cv[k - 1])
    return pv


TRUTH = dict(gain=2.5, tau1=30.0, tau2=8.0, dead_time=5.4, ambient=70.0)


def _staircase(n=300, period=1.0):
    time = np.arange(n) * period
    cv = np.full(n, 20.0)
    cv[40:] = 60.0
    cv[150:] = 35.0
    cv[230:] = 50.0
    return time, cv


def test_step_response_formula_limits():
    # analytic: y(0) = 0, y'(0) = 0 (two lags), y(inf) = G * du
    t = np.array([0.0, 1e-4, 1e4])
    y = sopdt_step_response(t, gain=2.0, tau1=10.0, tau2=3.0, step=5.0)
    assert y[0] == pytest.approx(0.0, abs=1e-12)
    assert y[1] == pytest.approx(0.0, abs=1e-6)          # ~ G du t^2 / (2 tau1 tau2) = 1.7e-9
    assert y[2] == pytest.approx(10.0, rel=1e-12)


@pytest.mark.parametrize("dead_time", [0.0, 3.0, 5.4, 7.999, 12.25])
@pytest.mark.parametrize("period", [1.0, 2.0])
def test_exact_simulator_matches_analytic_staircase(dead_time, period):
    time, cv = _staircase(period=period)
    truth = dict(TRUTH, dead_time=dead_time)
    expected = analytic_staircase(time, cv, **truth)
    # exact discretisation: only round-off separates it from the closed form (PV ~ 220, atol 1e-9)
    np.testing.assert_allclose(simulate_exact(time, cv, truth), expected, rtol=0, atol=1e-9)


def test_fractional_delay_shift():
    time, cv = _staircase()
    base = simulate_exact(time, cv, dict(TRUTH, dead_time=0.4))
    # one more whole sample of delay is exactly a one-sample shift of the output
    later = simulate_exact(time, cv, dict(TRUTH, dead_time=1.4))
    np.testing.assert_allclose(later[1:], base[:-1], rtol=0, atol=1e-9)
    # the response is continuous in the dead time across a whole sample (f -> 1 equals m + 1, f = 0)
    below = simulate_exact(time, cv, dict(TRUTH, dead_time=2.0 - 1e-9))
    at = simulate_exact(time, cv, dict(TRUTH, dead_time=2.0))
    np.testing.assert_allclose(below, at, rtol=0, atol=1e-6)
    # the first response after the step at t = 40 starts exactly 5.4 s later: at t = 45 PV is
    # still the initial steady state, at t = 46 it moved by the analytic amount for 0.6 s
    y = simulate_exact(time, cv, TRUTH)
    steady = TRUTH["gain"] * 20.0 + TRUTH["ambient"]
    assert y[45] == pytest.approx(steady, abs=1e-12)
    rise = sopdt_step_response(0.6, gain=2.5, tau1=30.0, tau2=8.0, step=40.0)
    assert y[46] - steady == pytest.approx(float(rise), rel=1e-9)


def test_odeint_simulator_agrees_with_analytic_for_zoh():
    time, cv = _staircase()
    expected = analytic_staircase(time, cv, **TRUTH)
    # odeint's default tolerances (rtol ~1.5e-8) on a discontinuous input: 1e-4 °F is ample
    np.testing.assert_allclose(simulate_odeint(time, cv, TRUTH, hold="zoh"), expected, rtol=0, atol=1e-4)


START = dict(gain=2.0, tau1=40.0, tau2=5.0, dead_time=3.0, ambient=75.0)
# Nelder-Mead + odeint costs ~10 ms per evaluation here; start it closer to keep the test short
NEAR = dict(gain=2.3, tau1=33.0, tau2=7.0, dead_time=5.0, ambient=72.0)


def _assert_recovered(params, rtol):
    for name, value in TRUTH.items():
        assert params[name] == pytest.approx(value, rel=rtol), name


def test_least_squares_recovers_noise_free_truth():
    time, cv = _staircase()
    pv = analytic_staircase(time, cv, **TRUTH)
    fit = fit_least_squares_exact(time, cv, pv, START)
    assert fit.success
    # noise-free data from the closed form: the truth is the exact minimiser, recovered to 1e-6
    _assert_recovered(fit.params, rtol=1e-6)
    assert fit.mse < 1e-12


@pytest.mark.slow
def test_nelder_mead_recovers_noise_free_truth():
    """Slow (about 6 s of CPU: 1000 odeint simulations).  Covered by default: the Nelder-Mead + odeint baseline
    converges on the same noise-free staircase in test_linear_hold_dead_time_is_half_a_sample_longer (its dead
    time to 0.02 s), its odeint simulator is checked against the closed form in
    test_odeint_simulator_agrees_with_analytic_for_zoh, and the recovery of every parameter from this data in
    test_least_squares_recovers_noise_free_truth."""
    time, cv = _staircase()
    pv = analytic_staircase(time, cv, **TRUTH)
    fit = fit_nelder_mead_odeint(time, cv, pv, NEAR, hold="zoh", maxiter=1000, restarts=1)
    # Nelder-Mead in 5 dimensions within 1000 evaluations (one run; the benchmark does two): within 1e-4
    # (measured ~1e-7; the odeint tolerances and the simplex tolerances limit it)
    assert fit.converged
    _assert_recovered(fit.params, rtol=1e-4)
    assert fit.evaluations <= 1000 + 1


def test_linear_hold_dead_time_is_half_a_sample_longer():
    # the scripts' interp1d ramps the input over the sample before each change, which
    # for a slow process is a ZOH step half a sample earlier: the fitted dead time is
    # the ZOH truth + period/2 (to within the curvature error of that equivalence)
    time, cv = _staircase()
    pv = analytic_staircase(time, cv, **TRUTH)
    fit = fit_nelder_mead_odeint(time, cv, pv, dict(NEAR, dead_time=5.9), hold="linear", maxiter=500, restarts=1)
    assert fit.params["dead_time"] == pytest.approx(TRUTH["dead_time"] + 0.5, abs=0.02)


def test_nonuniform_time_is_refused():
    time = np.array([0.0, 1.0, 2.5, 3.5])
    with pytest.raises(ValueError, match="uniformly sampled"):
        simulate_exact(time, np.ones(4), TRUTH)


@pytest.mark.parametrize("tau1, tau2, duration", [(30.0, 8.0, 0.37), (8.0, 30.0, 1.0), (169.5, 45.0, 2.0),
                                                  (10.0, 10.0 * (1 + 1e-6), 0.8)])
def test_closed_form_pieces_match_the_matrix_exponential(tau1, tau2, duration):
    from scipy.linalg import expm

    from benchmarks.baselines import _zoh_pieces

    a, b = 1 / tau1, 1 / tau2
    e = expm(np.array([[-a, 0, a], [b, -b, 0], [0, 0, 0]]) * duration)  # Van Loan's augmented exponential
    phi, gamma = _zoh_pieces(tau1, tau2, duration)
    # closed form vs scipy's Pade expm: both accurate to round-off (entries are O(1))
    np.testing.assert_allclose(phi, e[:2, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(gamma, e[:2, 2], rtol=0, atol=1e-12)
