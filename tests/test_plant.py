"""The virtual hot rod against closed-form results.

Every expected number comes from an analytic formula stated in the test (lags
in series: partial fractions of 1/prod(tau_i s + 1); steady states from setting
the derivatives to zero), never from the simulator itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from problems.plant import (EFFECT_PARAMETER, EFFECTS, VirtualHotRod, actuator_output, demo_log, demo_plant,
                              plant_truth, prbs, simulate_log, simulate_plant, staircase, steady_state, step)

EXACT = dict(noise_sd=0.0, resolution=0.0)


def lags_step(t, taus):
    """Unit step response of 1/prod(tau_i s + 1) for distinct taus (partial fractions):
    1 - sum_i tau_i^(n-1) exp(-t/tau_i) / prod_{j != i} (tau_i - tau_j), zero for t < 0."""
    t = np.asarray(t, dtype=float)
    n = len(taus)
    y = np.ones_like(t)
    for i, ti in enumerate(taus):
        den = np.prod([ti - tj for j, tj in enumerate(taus) if j != i])
        y -= ti ** (n - 1) * np.exp(-np.clip(t, 0, None) / ti) / den
    return np.where(t > 0, y, 0.0)


def step_case(plant, n=3000, at=100, low=10.0, high=80.0, period=1.0):
    time = np.arange(n) * period
    cv = step(n, low, high, at)
    pv_true, _ = simulate_plant(plant, time, cv)
    return time, pv_true


def test_steady_state_gain():
    # final PV = G u + Ta (derivatives zero); 30 tau1 after the step the transient is e^-30
    plant = VirtualHotRod(**EXACT)
    _, y = step_case(plant, n=6000)
    assert y[0] == pytest.approx(3.78 * 10 + 76.2, abs=1e-9)
    assert y[-1] == pytest.approx(3.78 * 80 + 76.2, abs=1e-6)


def test_sopdt_step_matches_two_lag_formula_with_fractional_dead_time():
    # y = Ta + G u0 + G du [1 - (tau1 e^{-t'/tau1} - tau2 e^{-t'/tau2})/(tau1 - tau2)], t' = t - t_step - theta
    plant = VirtualHotRod(dead_time=20.3, **EXACT)
    time, y = step_case(plant)
    expected = 76.2 + 3.78 * 10 + 3.78 * 70 * lags_step(time - 100 - 20.3, [169.5, 45.0])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)


def test_first_order_step_response():
    # tau2 = 1e-6 s: the sensor lag is negligible, y(t) = Ta + G u0 + G du (1 - exp(-t'/tau1));
    # the two-lag formula differs from that by at most G du tau2/(tau1 - tau2) = 1.6e-6 °F
    plant = VirtualHotRod(tau2=1e-6, dead_time=7.5, **EXACT)
    time, y = step_case(plant, n=1000)
    tp = np.clip(time - 100 - 7.5, 0, None)
    expected = 76.2 + 3.78 * 10 + 3.78 * 70 * (1 - np.exp(-tp / 169.5))
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-5)
    # e.g. one tau1 after the response starts: 63.2 % of the rise
    k = 100 + 7 + 170  # t' = 169.5 s
    assert y[k] == pytest.approx(76.2 + 37.8 + 264.6 * (1 - math.exp(-1)), abs=1e-5)


def test_dead_time_shift_is_exact_and_fractional():
    # the response must start exactly theta after the step: unchanged at t <= t_step + theta
    for theta in (0.0, 3.0, 12.25, 20.3):
        plant = VirtualHotRod(dead_time=theta, **EXACT)
        time, y = step_case(plant, n=400)
        start = 100 + theta
        before = time <= start + 1e-12
        assert np.all(y[before] == pytest.approx(114.0, abs=1e-9))
        # just after the start the two-lag response is ~ G du t'^2/(2 tau1 tau2) (Taylor), positive
        first = np.flatnonzero(~before)[0]
        tp = time[first] - start
        assert y[first] - y[0] == pytest.approx(3.78 * 70 * tp**2 / (2 * 169.5 * 45.0), rel=0.02)


def test_three_lag_response_extra_lag():
    # extra_lag: PV = x3, step response of 1/((tau1 s+1)(tau2 s+1)(tau3 s+1)) (partial fractions)
    plant = VirtualHotRod(effect="extra_lag", tau3=30.0, dead_time=15.6, **EXACT)
    time, y = step_case(plant)
    expected = 114.0 + 264.6 * lags_step(time - 115.6, [169.5, 45.0, 30.0])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)


def test_quantisation_to_resolution():
    # measured = q * round(true + noise); with no noise |measured - true| <= q/2 and on the grid
    for q in (1.0, 0.5, 0.1):
        plant = VirtualHotRod(noise_sd=0.0, resolution=q)
        time = np.arange(2000.0)
        true, meas = simulate_plant(plant, time, staircase(2000, hold=400))
        np.testing.assert_allclose(meas / q, np.round(meas / q), atol=1e-9)
        assert np.max(np.abs(meas - true)) <= q / 2 + 1e-9
    plant = VirtualHotRod(noise_sd=0.3, resolution=0.0)
    true, meas = simulate_plant(plant, time, staircase(2000, hold=400), rng=1)
    # sample sd of 2000 N(0, 0.3^2) draws: within 5 % (standard error ~1.6 %)
    assert np.std(meas - true) == pytest.approx(0.3, rel=0.05)


def test_determinism_by_seed():
    log_a, truth_a = demo_log(seed=0)
    log_b, truth_b = demo_log(seed=0)
    log_c, _ = demo_log(seed=1)
    np.testing.assert_array_equal(log_a.pv, log_b.pv)
    assert truth_a == truth_b
    assert np.any(log_a.pv != log_c.pv)
    plant = VirtualHotRod()
    time, cv = np.arange(500.0), step(500)
    assert np.array_equal(simulate_plant(plant, time, cv)[1], simulate_plant(plant, time, cv, rng=0)[1])


@pytest.mark.parametrize("effect,magnitude", [("extra_lag", 30.0), ("input_nonlinearity", 0.7),
                                              ("backlash", 5.0), ("saturation", 65.0),
                                              ("ambient_drift", 12.0 / 3600), ("asymmetric_dynamics", 320.0),
                                              (None, None)])
def test_matrix_exponential_agrees_with_solve_ivp(effect, magnitude):
    # two independent integrators (exact expm per segment vs DOP853 at rtol 1e-11) on a staircase
    plant = VirtualHotRod.with_effect(effect, magnitude, dead_time=17.4, **EXACT)
    time = np.arange(0.0, 6000.0, 1.5)
    cv = staircase(time.size, hold=450)
    exact, _ = simulate_plant(plant, time, cv, method="expm")
    ode, _ = simulate_plant(plant, time, cv, method="ode")
    np.testing.assert_allclose(exact, ode, rtol=0, atol=1e-6)


def test_nonlinear_loss_lowers_final_temperature_by_the_steady_state_equation():
    # steady state: G u + Ta - x - k (x - Ta)^2 = 0 -> rise d is the positive root of k d^2 + d - G u = 0
    k = 8e-4
    plant = VirtualHotRod(effect="nonlinear_loss", loss_quadratic=k, **EXACT)
    _, y = step_case(plant, n=8000)
    roots = np.roots([k, 1.0, -3.78 * 80])
    rise = roots[roots > 0][0]
    assert y[-1] == pytest.approx(76.2 + rise, abs=1e-6)
    assert (3.78 * 80 + 76.2) - y[-1] == pytest.approx(3.78 * 80 - rise, abs=1e-6)  # lowered by G u - d
    assert 3.78 * 80 - rise > 40  # 48.9 °F lower than the linear rod at 80 %
    r0 = np.roots([k, 1.0, -3.78 * 10])
    assert y[0] == pytest.approx(76.2 + r0[r0 > 0][0], abs=1e-9)


def test_input_nonlinearity_and_saturation_final_values():
    # A(u) = 100 (u/100)^alpha -> final = G A(80) + Ta; saturation A(u) = min(u, s)
    plant = VirtualHotRod(effect="input_nonlinearity", cv_exponent=0.7, **EXACT)
    _, y = step_case(plant, n=8000)
    assert y[-1] == pytest.approx(3.78 * 100 * 0.8**0.7 + 76.2, abs=1e-6)
    plant = VirtualHotRod(effect="saturation", cv_saturation=65.0, **EXACT)
    _, y = step_case(plant, n=8000)
    assert y[-1] == pytest.approx(3.78 * 65 + 76.2, abs=1e-6)
    _, y_low = step_case(plant, n=8000, high=60.0)  # below the saturation: the linear rod
    assert y_low[-1] == pytest.approx(3.78 * 60 + 76.2, abs=1e-6)


def test_backlash_direction_dependent_offset():
    # play operator of width b: after rising to 80 the actuator sits at 80 - b/2; after falling
    # to 40 it sits at 40 + b/2; a reversal smaller than b moves nothing
    b = 6.0
    plant = VirtualHotRod(effect="backlash", backlash_width=b, **EXACT)
    cv = np.concatenate([np.full(100, 10.0), np.full(4000, 80.0), np.full(4000, 40.0), np.full(2000, 45.0)])
    np.testing.assert_allclose(actuator_output(plant, cv)[[50, 200, 5000, 9000]], [10.0, 77.0, 43.0, 43.0])
    y, _ = simulate_plant(plant, np.arange(cv.size, dtype=float), cv)
    assert y[4099] == pytest.approx(3.78 * 77 + 76.2, abs=1e-6)
    assert y[8099] == pytest.approx(3.78 * 43 + 76.2, abs=1e-6)
    assert np.ptp(y[8099:]) < 1e-6  # the 5 % move up after the reversal is swallowed by the play


def test_ambient_drift_ramp_lag():
    # Ta(t) = Ta + r t through two lags: y -> G u + Ta + r (t - tau1 - tau2) once the transient decays
    r = 15.0 / 3600
    plant = VirtualHotRod(effect="ambient_drift", ambient_rate=r, **EXACT)
    time = np.arange(8000.0)
    y, _ = simulate_plant(plant, time, np.full(time.size, 50.0))
    expected = 3.78 * 50 + 76.2 + r * (time - 169.5 - 45.0)
    # exact transient: r [ (t - tau1 - tau2) + (tau1^2 e^{-t/tau1} - tau2^2 e^{-t/tau2})/(tau1 - tau2) ]
    transient = r * (169.5**2 * np.exp(-time / 169.5) - 45.0**2 * np.exp(-time / 45.0)) / (169.5 - 45.0)
    np.testing.assert_allclose(y, expected + transient, rtol=0, atol=1e-8)


def test_asymmetric_dynamics_heats_with_tau1_cools_with_tau1_cool():
    # heating step: two lags (tau1, tau2); cooling step from steady state: two lags (tau1_cool, tau2)
    plant = VirtualHotRod(effect="asymmetric_dynamics", tau1_cool=340.0, **EXACT)
    _, up = step_case(plant, n=3000, low=10.0, high=80.0)
    _, down = step_case(plant, n=3000, low=80.0, high=10.0)
    time = np.arange(3000.0)
    np.testing.assert_allclose(up, 114.0 + 264.6 * lags_step(time - 120.3, [169.5, 45.0]), atol=1e-9)
    np.testing.assert_allclose(down, 378.6 - 264.6 * lags_step(time - 120.3, [340.0, 45.0]), atol=1e-9)


def test_steady_state_function_and_truth_keys():
    plant = demo_plant()
    # by construction the demo rod settles at the real rod's 378 °F at 80 %
    assert steady_state(plant, 80.0) == pytest.approx(378.0, abs=1e-9)
    truth = plant_truth(plant)
    assert set(truth) == {"gain", "tau1", "tau2", "dead_time", "ambient", "effect", "noise_sd", "resolution",
                          "sample_period", "loss_quadratic"}
    assert truth["effect"] == "nonlinear_loss" and truth["loss_quadratic"] == 6e-4
    assert plant_truth(VirtualHotRod())["effect"] == "none"
    for effect in EFFECTS:
        p = VirtualHotRod.with_effect(effect, 1.0)
        assert EFFECT_PARAMETER[effect] in p.truth() and p.clean().effect is None


def test_demo_log_shape():
    log, truth = demo_log()
    assert log.n == 5400 and log.sample_period == 1.0
    assert log.units == {"time": "s", "cv": "%", "pv": "°F"}
    np.testing.assert_array_equal(log.pv, np.round(log.pv))  # whole degrees
    assert truth["effect"] == "nonlinear_loss"
    # the CV reverses: both up and down moves
    moves = np.diff(log.cv)[np.diff(log.cv) != 0]
    assert (moves > 0).sum() >= 3 and (moves < 0).sum() >= 3


def test_simulate_log_returns_log_and_truth():
    plant = VirtualHotRod(sample_period=2.0)
    log, truth = simulate_log(plant, staircase(1000, hold=300))
    assert log.time[1] == 2.0 and truth["sample_period"] == 2.0
    assert log.names == ("time", "CO", "PV")


def test_excitation_designs():
    cv = step(200, 10, 80, 86)
    assert cv[85] == 10 and cv[86] == 80 and np.unique(cv).tolist() == [10, 80]
    cv = staircase(1000, levels=(10, 50, 30), hold=300, lead=100)
    assert cv[:100].tolist() == [10] * 100
    assert cv[100:400].tolist() == [50] * 300 and cv[400:700].tolist() == [30] * 300
    assert cv[700:1000].tolist() == [50] * 300  # cycles through levels[1:]
    cv = prbs(5000, 20, 70, 60, seed=3, lead=120)
    assert set(np.unique(cv)) == {20.0, 70.0}
    changes = np.flatnonzero(np.diff(cv)) + 1
    runs = np.diff(np.concatenate(([120], changes[changes > 120], [5000])))
    assert np.all(runs[:-1] % 60 == 0) and np.all(runs[:-1] >= 60)
    np.testing.assert_array_equal(prbs(5000, 20, 70, 60, seed=3), cv)
    assert not np.array_equal(prbs(5000, 20, 70, 60, seed=4), cv)


def test_bad_plant_definitions():
    with pytest.raises(ValueError, match="needs its magnitude"):
        VirtualHotRod(effect="backlash")
    with pytest.raises(ValueError, match="belongs to effect"):
        VirtualHotRod(tau3=20.0)
    with pytest.raises(ValueError, match="unknown effect"):
        VirtualHotRod(effect="friction", tau3=1.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        simulate_plant(VirtualHotRod(), [0, 1, 1], [1, 2, 3])


def test_prbs_is_maximal_length():
    # a maximal-length LFSR sequence of order m has period 2^m - 1 with 2^(m-1) ones per period;
    # 31 bits need order 5: 16 high bits and 15 low
    cv = prbs(31, 0.0, 1.0, 1, seed=7, lead=0)
    assert cv.sum() == 16
    cv = prbs(1023, 0.0, 1.0, 1, seed=2, lead=0)  # order 10
    assert cv.sum() == 512


def test_irregular_time_grid_matches_two_lag_formula():
    # ZOH on an irregular grid: the step at a sample instant, the response from the closed form
    rng = np.random.default_rng(3)
    time = np.cumsum(rng.uniform(0.3, 2.5, 1500))
    cv = np.where(time >= time[60], 80.0, 10.0)
    plant = VirtualHotRod(dead_time=13.7, **EXACT)
    y, _ = simulate_plant(plant, time, cv)
    expected = 114.0 + 264.6 * lags_step(time - time[60] - 13.7, [169.5, 45.0])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-8)
