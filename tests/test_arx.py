"""The seed worksheet's ARX method, its automation and its constrained variant.

Expected numbers come from the seed worksheet (``../shared/seed/hotrod_sysid_worksheet.txt``,
"worksheet prints ..."), from analytic results, or from the ground truth of generated data.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hotrod_nlp.ident import arx, arx_search
from hotrod_nlp.io import log_from_arrays
from hotrod_nlp.errors import LogError, OptionError
from hotrod_nlp.workflows import worksheet as ws

WS = 1e-6  # relative agreement for quantities the worksheet does not print directly


def printed(text: str):
    """A number as the worksheet prints it: equal to within half a unit of its last digit."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return pytest.approx(float(text), rel=0, abs=0.5 * 10.0 ** -decimals * (1 + 1e-9))


def all_printed(values, texts):
    assert len(values) == len(texts)
    for v, t in zip(values, texts):
        assert v == printed(t)


@pytest.fixture(scope="module")
def worksheet(hotrod_log):
    return ws.seed_worksheet(hotrod_log)


def test_theta_ise_poles_gain(worksheet):
    a = worksheet.arx
    # worksheet prints Theta = (1.549, -0.586, 0.1, 0.038, 2.786); issue 2 gives the 7-digit values
    all_printed(a.theta, ["1.549408", "-0.585951", "0.100000", "0.038010", "2.785780"])
    assert a.ise == printed("0.261285")            # worksheet prints ISE = 0.261285
    assert a.n_points == 69                                     # floor((1319 - 2 - 12)/19) + 1 samples
    all_printed(a.z_poles, ["0.655475", "0.893933"])            # worksheet prints zPoles
    all_printed(a.s_poles, ["-0.022231", "-0.005901"])          # worksheet prints sPoles
    all_printed(a.tau, ["44.981614", "169.454239"])              # worksheet prints tau, seconds
    assert a.gain == printed("3.77666")             # worksheet prints G = 3.77666
    assert a.ambient == printed("76.233399")        # worksheet prints Ta = 76.233399
    assert a.physical and a.method == "lstsq" and not a.fallback


def test_pid_and_bounds(worksheet):
    all_printed(worksheet.tau_min, ["0.749694", "2.824237"])     # worksheet prints tau0, tau1 (minutes)
    p = worksheet.pid
    assert p.k == printed("1.417109")               # worksheet prints K = 1.417109
    assert p.ti == printed("2.527703")              # worksheet prints tau_i = 2.527703
    assert p.td == printed("0.519066")              # worksheet prints tau_d = 0.519066
    assert p.lambda_max == printed("1.777297")      # worksheet prints 3 t0 t1/(t0+t1) = 1.777297
    assert worksheet.to_dict()["lambda_k_positive_max_min"] == pytest.approx(
        math.sqrt(3 * 0.749694 * 2.824237), rel=WS)             # K > 0 needs lambda^2 < 3 t0 t1 (issue item 6)


def test_discrete_coefficients(worksheet):
    w = worksheet
    assert w.Q == printed("0.978014")               # worksheet prints Q = 0.978014
    assert w.R == printed("0.994116")               # worksheet prints R = 0.994116
    assert w.A == printed("0.495339")               # worksheet prints A = 0.495339
    assert w.B == printed("0.490715")               # worksheet prints B = 0.490715
    assert w.B1 == printed("0.000245427")           # worksheet prints B1*G = 0.000245427
    assert w.B2 == printed("0.000243136")           # worksheet prints B2*G = 0.000243136
    assert w.B1_unit == printed("0.000065")                     # worksheet prints B1 = 0.000065
    assert w.B2_unit == printed("0.000064")                     # worksheet prints B2 = 0.000064
    assert w.A1 == printed("-1.97213")              # worksheet prints A1 = -1.97213
    assert w.A2 == printed("0.972259")              # worksheet prints A2 = 0.972259
    assert w.C == printed("0.009861852")            # worksheet prints C = 0.009861852
    # the unit-gain ZOH numerator sums to (1-Q)(1-R): unit static gain (analytic)
    assert w.B1_unit + w.B2_unit == pytest.approx((1 - w.Q) * (1 - w.R), rel=1e-12)


def test_one_second_simulation(worksheet, hotrod_log):
    w = worksheet
    assert w.n_1s == 1306                                       # rows(Data) - 2 - d + 1 = 1319 - 2 - 12 + 1
    assert w.ise_1s == printed("4.124598")          # worksheet prints ISE = 4.124598
    assert w.best_delay_1s == 18                                # brief: the 1 s simulation needs 18, not 12
    # an independent plain loop of the worksheet's difference equation (its Est_{n+2} formula)
    cv, pv, n = hotrod_log.cv, hotrod_log.pv, 1306
    est = pv[:n].astype(float).copy()
    for k in range(12, n - 2):
        est[k + 2] = -w.A1 * est[k + 1] - w.A2 * est[k] + w.B1 * cv[k + 1 - 12] + w.B2 * cv[k - 12] + w.C
    assert w.ise_1s == pytest.approx(np.sum((pv[:n] - est) ** 2) / n, rel=1e-10)


def test_rs500(worksheet):
    assert worksheet.rs500_kc == printed("7.085543")  # worksheet prints Kc = 7.085543


def test_phi_and_y_first_rows(hotrod_log):
    Phi, y, _, PV = arx.arx_regression(hotrod_log, 19, 12)
    # worksheet prints rows 0..15 of Phi and y
    pv_prev = [114, 114, 114, 114, 114, 121, 134, 150, 169, 187, 205, 222, 238, 252, 265, 277]
    pv_prev2 = [114, 114, 114, 114, 114, 114, 121, 134, 150, 169, 187, 205, 222, 238, 252, 265]
    cv_prev = [10, 10, 10, 10, 80] + [80] * 11
    cv_prev2 = [10, 10, 10, 10, 10] + [80] * 11
    printed = np.column_stack([pv_prev, pv_prev2, cv_prev, cv_prev2, np.ones(16)])
    np.testing.assert_array_equal(Phi[:16], printed)
    np.testing.assert_array_equal(y[:16], [114, 114, 114, 114, 121, 134, 150, 169, 187, 205, 222, 238, 252,
                                           265, 277, 288])
    assert Phi.shape == (67, 5) and PV.size == 69              # rows(PV) - 2 regression rows


def test_continuous_start(worksheet):
    start = worksheet.arx.continuous_start()
    # worksheet tau, G, Ta; tau1 is the larger
    assert start["tau1"] == pytest.approx(169.454239, rel=WS)
    assert start["tau2"] == pytest.approx(44.981614, rel=WS)
    assert start["gain"] == pytest.approx(3.77666, rel=WS)
    assert start["ambient"] == pytest.approx(76.233399, rel=WS)
    # the 1 s simulation needed an integer dead time of 18 (test above): the implied one is within 1 s
    assert abs(start["dead_time"] - 18) < 1.0


# ------------------------------------------------------------------ generated data, known truth

def _step_log(theta, *, n=1200, step_at=100, gain=3.8, tau1=170.0, tau2=45.0, ambient=76.0, noise=0.0, rng=None):
    t = np.arange(n, dtype=float)
    cv = np.where(t >= step_at, 80.0, 10.0)
    pv = arx.simulate_sopdt(cv, gain, tau1, tau2, theta, ambient, 1.0)
    if noise:
        pv = pv + rng.normal(0.0, noise, n)
    return log_from_arrays(t, cv, pv, names=("time", "CO", "PV"), source="generated")


def test_simulate_sopdt_matches_analytic_step_response():
    # analytic step response of G e^{-theta s}/((t1 s+1)(t2 s+1)): G(1 - (t1 e^{-t/t1} - t2 e^{-t/t2})/(t1-t2))
    g, t1, t2, theta, j = 2.5, 60.0, 15.0, 7.3, 20
    cv = np.zeros(300)
    cv[j:] = 1.0
    pv = arx.simulate_sopdt(cv, g, t1, t2, theta, 5.0, 1.0)
    t = np.arange(300) - j - theta
    s = np.where(t > 0, g * (1 - (t1 * np.exp(-t / t1) - t2 * np.exp(-t / t2)) / (t1 - t2)), 0.0)
    np.testing.assert_allclose(pv, 5.0 + s, rtol=0, atol=1e-12)


def test_exact_recovery_when_the_arx_model_is_exact():
    # step on a multiple of T and d = true dead time: the ZOH-sampled SOPDT is exactly this ARX model
    log = _step_log(12.0, step_at=100)
    r = arx.fit_arx(log, 20, 12)
    np.testing.assert_allclose(r.tau, [45.0, 170.0], rtol=1e-8)   # ground truth
    assert r.gain == pytest.approx(3.8, rel=1e-9)
    assert r.ambient == pytest.approx(76.0, rel=1e-9)
    assert r.dead_time == pytest.approx(12.0, abs=1e-6)           # implied dead time rule, exact case
    assert r.mse_1s < 1e-15


def test_seconds_per_unit_from_the_one_unit_table():
    # the log's time unit converts through hotrod_nlp.io.units; none or an unknown unit counts as seconds
    t = np.arange(1200, dtype=float)
    cv = np.where(t >= 100, 80.0, 10.0)
    pv = arx.simulate_sopdt(cv, 3.8, 170.0, 45.0, 12.0, 76.0, 1.0)
    for unit, seconds in ((None, 1.0), ("s", 1.0), ("min", 60.0), ("hours", 3600.0), ("ms", 1e-3),
                          ("furlongs", 1.0)):
        log = log_from_arrays(t, cv, pv, units={"time": unit}, source="generated")
        assert arx.fit_arx(log, 20, 12).seconds_per_unit == seconds, unit


def test_implied_dead_time_fractional():
    # true dead time 17.3 s, fitted with d = 12 at T = 20: 5.3 s must come from the B coefficients.
    # The exact ZOH numerator then has 3 terms, the ARX 2, so the rule is approximate: measured 16.58 s.
    log = _step_log(17.3, step_at=100)
    r = arx.fit_arx(log, 20, 12)
    assert abs(r.dead_time - 17.3) < 1.0
    assert r.dead_time > 12.0 + 2.5                                # most of the fraction is recovered


def test_decimation_lag_is_added():
    # step at 86 with T = 19 shows in the decimated CV at 95: 9 samples late (the Hot Rod case)
    cv = np.r_[np.full(86, 10.0), np.full(500, 80.0)]
    assert arx._decimation_lag(cv, 19, 30) == 9.0


# ------------------------------------------------------------------ the search

def test_search_on_hotrod(hotrod_log, worksheet):
    s = arx_search.search_arx(hotrod_log)
    assert s.criterion == "mse_1s"
    # issue 2: minimising the worksheet's ISE picks the degenerate T = 35, d = 3
    assert (s.ise_minimiser.T, s.ise_minimiser.d) == (35, 3)
    assert s.ise_minimiser.ise == pytest.approx(0.114126, rel=1e-5)
    # the chosen model beats the worksheet's 1 s simulation (4.124598) by far, and even the best
    # integer-delay 1 s simulation of the worksheet's model (0.267843 at delay 18)
    assert s.best.mse_1s < 4.124598 / 4
    assert s.best.mse_1s < worksheet.ise_1s_by_delay[18]
    assert s.best.mse_1s < s.ise_minimiser.mse_1s / 10           # the ISE choice is 13x worse at 1 s
    # independent truth: one fit_arx (lstsq + simulate_sopdt) per candidate, best by mse_1s
    brute = {}
    for c in s.candidates:
        r = arx.fit_arx(hotrod_log, c.T, c.d, fallback=False)
        brute[(c.T, c.d)] = r.mse_1s if r.physical else np.inf
        if r.physical:
            assert c.mse_1s == pytest.approx(r.mse_1s, rel=1e-7)
            assert c.ise == pytest.approx(r.ise, rel=1e-7)
        else:
            assert not c.physical
    assert min(brute, key=brute.get) == (s.best.T, s.best.d)


def test_search_ranges_from_data(hotrod_log):
    T_values, d_values, _ = arx_search.default_search_ranges(hotrod_log)
    f = arx_search.step_features(hotrod_log)
    # Hotrod.txt: CO steps at row 87 (t = 86 s), PV first leaves 114 at t = 108 s (the worksheet's
    # "about 22 seconds"); PV passes 10 % (140.4) at 154 s and 90 % (351.6) at 547 s
    assert f["dead_time"] == 22 and f["rise_10_90"] == 547 - 154
    assert T_values == list(range(1, 40)) and d_values == list(range(0, 23))


# ------------------------------------------------------------------ constrained ARX

@pytest.fixture(scope="module")
def noisy_log():
    # nearly first-order process (second lag 2 s, sampled at T = 5) in heavy noise, short record:
    # least squares puts the small pole negative (measured: -0.4 to -0.5 over seeds)
    rng = np.random.default_rng(20041002)
    n = 300
    t = np.arange(n, dtype=float)
    cv = np.where(t >= 30, 60.0, 20.0)
    pv = arx.simulate_sopdt(cv, 2.0, 40.0, 2.0, 5.0, 50.0, 1.0) + rng.normal(0.0, 1.5, n)
    return log_from_arrays(t, cv, pv, names=("time", "CO", "PV"), source="noisy")


def test_constrained_fixes_nonphysical_ls(noisy_log):
    ls = arx.fit_arx(noisy_log, 5, 3, fallback=False)
    assert not ls.physical and "not both in (0, 1)" in ls.problem
    assert math.isnan(ls.gain) and math.isnan(ls.tau[0])         # reported as not physical, no crash
    con = arx.fit_arx_constrained(noisy_log, 5, 3)
    assert con.solver["success"] and con.physical
    p1, p2 = con.z_poles
    assert 0 < p1 <= p2 < 1
    assert con.theta[0] ** 2 + 4 * con.theta[1] >= 0             # real poles
    assert con.gain > 0
    assert con.gain == pytest.approx(2.0, rel=0.10)               # ground truth G = 2
    assert con.tau[1] == pytest.approx(40.0, rel=0.15)           # ground truth slow lag 40 s
    # the QP never does worse than ... the least-squares residual is a lower bound
    Phi, y, _, _ = arx.arx_regression(noisy_log, 5, 3)
    assert np.sum((Phi @ con.theta - y) ** 2) >= np.sum((Phi @ np.array(ls.theta) - y) ** 2)
    fb = arx.fit_arx(noisy_log, 5, 3)
    assert fb.fallback and fb.method == "constrained" and fb.physical
    np.testing.assert_allclose(fb.theta, con.theta, rtol=1e-9)
    assert fb.ls_problem == ls.problem


def test_constrained_fixes_oscillatory_ls():
    # SOPDT step (G = 3, lags 120 s and 30 s, dead time 10 s) plus a 5 degF, 120 s sinusoidal
    # disturbance: least squares at T = 10, d = 8 returns complex poles (an oscillatory model)
    t = np.arange(900, dtype=float)
    cv = np.where(t >= 60, 70.0, 20.0)
    pv = arx.simulate_sopdt(cv, 3.0, 120.0, 30.0, 10.0, 60.0, 1.0) + 5.0 * np.sin(2 * np.pi * t / 120.0)
    log = log_from_arrays(t, cv, pv, names=("time", "CO", "PV"), source="disturbed")
    ls = arx.fit_arx(log, 10, 8, fallback=False)
    assert not ls.physical and "complex" in ls.problem
    con = arx.fit_arx_constrained(log, 10, 8)
    assert con.solver["success"] and con.physical
    a1, a2 = con.theta[:2]
    assert a1 * a1 + 4 * a2 >= 0                                 # real poles (the tangent cut is active)
    assert abs(a2) < 1 and abs(a1) < 1 - a2                      # stability triangle
    assert 0 < con.z_poles[0] <= con.z_poles[1] < 1
    # positive gain; the disturbance biases it (measured 3.70 against the true 3.0)
    assert con.gain == pytest.approx(3.0, rel=0.3)


def test_constrained_equals_ls_when_physical(hotrod_log, worksheet):
    con = arx.fit_arx_constrained(hotrod_log, 19, 12)
    # no constraint active: the QP solution is the least-squares one (worksheet Theta)
    np.testing.assert_allclose(con.theta, worksheet.arx.theta, rtol=1e-7, atol=1e-9)
    assert con.gain == pytest.approx(3.77666, rel=WS)


def test_constrained_ambient_bounds(hotrod_log):
    con = arx.fit_arx_constrained(hotrod_log, 19, 12, ambient_bounds=(80.0, 90.0))
    # least squares gives Ta = 76.23 (worksheet); the bound 80 must be active
    assert con.physical
    assert con.ambient == pytest.approx(80.0, abs=1e-5)


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize("T, d, option", [(0, 12, "--T"), (2000, 12, "--T"), (19, -1, "--d"),
                                          (19, 5000, "--d"), (1.5, 12, "--T")])
def test_bad_T_d(hotrod_log, T, d, option):
    with pytest.raises(OptionError, match=option):
        arx.fit_arx(hotrod_log, T, d)


def test_T_range_in_message(hotrod_log):
    # rows of Phi = floor((1318 - 1 - 12)/T) - 1 >= 10  <=>  T <= 1305 // 11 = 118
    with pytest.raises(OptionError, match=r"1\.\.118"):
        arx.fit_arx(hotrod_log, 119, 12)
    Phi, _, _, PV = arx.arx_regression(hotrod_log, 118, 12)   # the largest valid T
    assert Phi.shape[0] == 10 and PV.size == 12


def test_constant_cv():
    t = np.arange(100.0)
    log = log_from_arrays(t, np.full(100, 30.0), 50 + 0.01 * t, source="flat.csv")
    with pytest.raises(LogError, match="CV never changes: there is nothing to identify"):
        arx.fit_arx(log, 2, 0)


def test_too_few_rows():
    t = np.arange(8.0)
    log = log_from_arrays(t, np.r_[np.zeros(4), np.ones(4)], np.arange(8.0), source="short.csv")
    with pytest.raises(LogError, match="short.csv"):
        arx.fit_arx(log, 1, 0)


def test_continuous_start_falls_back_when_not_physical(noisy_log):
    ls = arx.fit_arx(noisy_log, 5, 3, fallback=False)
    assert not ls.physical
    start = ls.continuous_start()                                 # refits with the constrained QP
    con = arx.fit_arx_constrained(noisy_log, 5, 3)
    assert start["tau1"] >= start["tau2"] > 0 and math.isfinite(start["dead_time"])
    assert start["tau1"] == pytest.approx(con.tau[1], rel=1e-9)
    assert start["gain"] == pytest.approx(2.0, rel=0.10)          # ground truth G = 2


def test_search_falls_back_to_constrained(noisy_log):
    # no least-squares candidate of the default grid is physical on this record
    s = arx_search.search_arx(noisy_log)
    assert not any(c.physical for c in s.candidates if c.method == "lstsq")
    assert s.best.physical and s.best.fallback and s.best.method == "constrained"
    # ground truth: the generating model's own mse_1s is the noise's sample variance (1.89 here);
    # the chosen constrained model comes within a factor 2 of it (measured 2.36)
    true_mse = np.mean((noisy_log.pv - arx.simulate_sopdt(noisy_log.cv, 2.0, 40.0, 2.0, 5.0, 50.0)) ** 2)
    assert true_mse <= s.best.mse_1s < 2 * true_mse


def test_search_finds_a_reverse_acting_process(hotrod_log):
    # Truth: PV -> 228 - PV maps every least-squares ARX fit's gain G to -G and keeps its poles, so the
    # mirrored log's search must pick the same (T, d) with the negated gain and the same mse_1s
    # (1e-9: float rounding of the mirrored regression)
    plain = arx_search.search_arx(hotrod_log)
    mirrored = arx_search.search_arx(hotrod_log.with_arrays(pv=228.0 - hotrod_log.pv))
    assert (mirrored.best.T, mirrored.best.d) == (plain.best.T, plain.best.d)
    assert mirrored.best.gain == pytest.approx(-plain.best.gain, rel=1e-9)
    assert mirrored.best.mse_1s == pytest.approx(plain.best.mse_1s, rel=1e-9)


def test_fixed_fit_detects_the_sign_when_none_is_stated(hotrod_log, worksheet):
    # Truth: PV -> 228 - PV negates the regression's B and C and keeps its A (the worksheet's theta
    # mirrored), so with the sign left free (gain_sign=None) the mirrored Hot Rod at T=19, d=12 gives
    # the worksheet's gain negated (worksheet prints G = 3.77666) with the same poles; the
    # unmirrored log is unchanged by the free sign (identical theta and gain)
    mirrored = arx.fit_arx(hotrod_log.with_arrays(pv=228.0 - hotrod_log.pv), 19, 12, gain_sign=None)
    assert mirrored.physical and mirrored.method == "lstsq" and mirrored.gain_sign == -1.0
    assert mirrored.gain == printed("-3.77666")
    all_printed(mirrored.tau, ["44.981614", "169.454239"])            # worksheet prints tau, seconds
    free = arx.fit_arx(hotrod_log, 19, 12, gain_sign=None)
    assert free.theta == worksheet.arx.theta and free.gain == worksheet.arx.gain


def test_stated_sign_is_kept_by_the_constrained_refit(noisy_log):
    # the constrained refit of a non-physical fit keeps the sign the fit required: on the mirrored
    # noisy record (ground truth G = -2) the start's gain is -2 within 10 %, as test
    # test_continuous_start_falls_back_when_not_physical finds +2 on the record itself
    mirrored = noisy_log.with_arrays(pv=100.0 - noisy_log.pv)
    ls = arx.fit_arx(mirrored, 5, 3, fallback=False, gain_sign=-1.0)
    assert not ls.physical
    start = ls.continuous_start()
    assert start["gain"] == pytest.approx(-2.0, rel=0.10)
    assert arx.ls_gain_sign((1.5, -0.6, 0.1, 0.04, 2.8)) == 1.0          # (0.14)/(0.1) > 0
    assert arx.ls_gain_sign((1.5, -0.6, -0.1, -0.04, 2.8)) == -1.0


# ------------------------------------------------------------------ the search's compiled kernels
# Each kernel (arx_search._C_SOURCE) is checked against a plain Python loop written here from the
# definitions, in both paths: compiled (skipped without a compiler) and the numpy fallback (forced by
# marking the library absent, as without cc, with HOTROD_NO_NATIVE=1 or after a failed compile).

KERNEL_T, KERNEL_D = [1, 2, 3, 7], [0, 4, 9]      # bands of different lengths, shifts with and without d


def _step_response(t, gain, tau1, tau2):
    """Analytic unit-step response of gain / ((tau1 s + 1)(tau2 s + 1)) at time t >= 0 (0 before)."""
    if t <= 0.0:
        return 0.0
    return gain * (1.0 - (tau1 * math.exp(-t / tau1) - tau2 * math.exp(-t / tau2)) / (tau1 - tau2))


def _sopdt_sampled(cv, h, gain, tau1, tau2, dead, ambient):
    """The SOPDT's output at the samples for the ZOH input cv (held over [i h, (i + 1) h)), delayed by
    ``dead`` seconds: a sum of analytic step responses, one per CV move (no recursion)."""
    moves = [(j * h, cv[j] - cv[j - 1]) for j in range(1, len(cv)) if cv[j] != cv[j - 1]]
    base = ambient + gain * cv[0]
    return [base + sum(du * _step_response(k * h - tj - dead, gain, tau1, tau2) for tj, du in moves)
            for k in range(len(cv))]


@pytest.fixture(scope="module")
def kernel_log():
    # 700 samples of a two-lag process (G 1.8, 60 s and 15 s, 6 s delay) under a staircase with
    # reversals, in noise: realistic data for the kernels (their truth is the plain loops below)
    rng = np.random.default_rng(1302)
    n = 700
    cv = np.repeat([20.0, 55.0, 35.0, 70.0, 40.0], [40, 170, 160, 170, 160])
    pv = np.array(_sopdt_sampled(cv, 1.0, 1.8, 60.0, 15.0, 6.0, 40.0)) + rng.normal(0.0, 0.3, n)
    return log_from_arrays(np.arange(n, dtype=float), cv, pv, names=("time", "CO", "PV"), source="kernels")


@pytest.fixture(params=[True, False], ids=["compiled", "numpy"])
def kernel_path(request, monkeypatch):
    if request.param and not arx_search.native_available():
        pytest.skip("no C compiler (or HOTROD_NO_NATIVE=1): the numpy path is tested alone")
    if not request.param:
        monkeypatch.setattr(arx_search, "_NATIVE", [None])
    return request.param


def _arrays(log):
    return np.ascontiguousarray(log.cv, dtype=float), np.ascontiguousarray(log.pv, dtype=float)


def test_design_kernel_is_the_regression_rows(kernel_path, kernel_log):
    # truth: the regression rows [y(j+1), y(j), u(j+1), u(j), 1 | y(j+2)], y(k) = PV[kT + d],
    # u(k) = CV[kT], built one by one, each column divided by its largest magnitude.  The kernel does
    # the same IEEE operations (a copy, a product by 1.0, a division by the same scale): tolerance 0
    cv, pv = _arrays(kernel_log)
    n = pv.size
    for T in KERNEL_T:
        ds = np.array(KERNEL_D)
        npts = (n - 1 - ds) // T + 1
        rows = int(npts.max()) - 2
        M, scale = arx_search._design(cv, pv, T, ds, npts, rows)
        assert M.shape == (ds.size, rows, 6)
        for i, d in enumerate(KERNEL_D):
            m = (n - 1 - d) // T + 1
            plain = [[pv[(j + 1) * T + d], pv[j * T + d], cv[(j + 1) * T], cv[j * T], 1.0, pv[(j + 2) * T + d]]
                     for j in range(m - 2)]
            s = [max(abs(r[c]) for r in plain) or 1.0 for c in range(5)]
            assert scale[i, 0].tolist() == s
            assert M[i, :m - 2].tolist() == [[r[c] / s[c] for c in range(5)] + [r[5]] for r in plain]
            assert not M[i, m - 2:].any()                       # padding rows are zero


def test_free_run_kernel_is_the_worksheet_ise(kernel_path, kernel_log):
    # truth: the worksheet's free run est(k) = a1 est(k-1) + a2 est(k-2) + b1 u(k-1) + b2 u(k-2) + c
    # from the first two PV points, ISE = mean squared error over the m points, a plain loop.  The
    # recursion is the same operations in the same order; only the sum's order differs (numpy's): m
    # <= 700 positive terms, so rel 1e-12 bounds the round-off (m eps = 1.6e-13)
    cv, pv = _arrays(kernel_log)
    theta, ok, Ts, ds, npts = arx_search._grid_regressions(cv, pv, KERNEL_T, KERNEL_D)
    ise = arx_search._grid_free_run_ise(cv, pv, theta, Ts, ds, npts)
    cvs, pvs = cv.tolist(), pv.tolist()
    for i in range(Ts.size):
        a1, a2, b1, b2, c = theta[i].tolist()
        T, d, m = int(Ts[i]), int(ds[i]), int(npts[i])
        y = [pvs[k * T + d] for k in range(m)]
        u = [cvs[k * T] for k in range(m)]
        est = y[:2]
        for k in range(2, m):
            est.append(a1 * est[k - 1] + a2 * est[k - 2] + (b1 * u[k - 1] + b2 * u[k - 2] + c))
        truth = sum((yk - ek) * (yk - ek) for yk, ek in zip(y, est)) / m
        assert math.isfinite(truth) and ise[i] == pytest.approx(truth, rel=1e-12)


def test_mode_kernels_are_the_analytic_response(kernel_path, kernel_log):
    # truth: each physical candidate's SOPDT (gain, tau1, tau2, dead time, ambient) simulated as a sum
    # of analytic step responses of the ZOH CV moves (no recursion), mse_1s its mean squared error.
    # The kernels' exact ZOH recursion differs by round-off only: relative 1e-13 per sample on an
    # output of ~100 against errors of ~0.3 (measured: 4e-14 at most), so rel 1e-11 on the MSE
    cv, pv = _arrays(kernel_log)
    grid = arx_search._grid_regressions(cv, pv, KERNEL_T, KERNEL_D)
    physical, gain, tau1, tau2, dead, ambient, mse = arx_search._grid_continuous(cv, pv, 1.0, grid, 1.0)
    assert physical.sum() >= 4                                   # the check covers several shifts
    for i in np.flatnonzero(physical):
        t1, t2 = float(tau1[i]), float(tau2[i])
        if t1 - t2 <= arx.REPEATED_POLE_SPLIT * t1:           # the search's split of a repeated pole
            t2 = t1 * (1 - arx.REPEATED_POLE_SPLIT)
        model = _sopdt_sampled(cv.tolist(), 1.0, float(gain[i]), t1, t2, float(dead[i]), float(ambient[i]))
        truth = sum((p - y) ** 2 for p, y in zip(pv.tolist(), model)) / pv.size
        assert mse[i] == pytest.approx(truth, rel=1e-11)


@pytest.mark.parametrize("off", ["HOTROD_NO_NATIVE", "failed compile"])
def test_compiled_and_numpy_searches_agree_bit_for_bit(hotrod_log, monkeypatch, off):
    # the compiled kernels do the numpy path's double operations in the same order (flags
    # -fno-fast-math -ffp-contract=off), and the sums stay numpy's: every candidate of the default
    # Hot Rod search (897) is the same to the bit in both paths, and so is the chosen fit.  The numpy
    # path runs with HOTROD_NO_NATIVE=1, or when the library cannot be built (compiled.library None)
    if not arx_search.native_available():
        pytest.skip("no C compiler (or HOTROD_NO_NATIVE=1): only the numpy path runs")
    compiled = arx_search.search_arx(hotrod_log).to_dict()
    if off == "HOTROD_NO_NATIVE":
        monkeypatch.setenv("HOTROD_NO_NATIVE", "1")
    else:
        monkeypatch.setattr(arx_search.compiled, "library", lambda *args, **kwargs: None)
    monkeypatch.setattr(arx_search, "_NATIVE", [])              # looked up again
    assert arx_search.native_available() is False
    fallback = arx_search.search_arx(hotrod_log).to_dict()
    assert json.dumps(fallback) == json.dumps(compiled)         # floats written to the last bit (repr)
    assert (fallback["T"], fallback["d"]) == (compiled["T"], compiled["d"])
