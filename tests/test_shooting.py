"""The multiple-shooting fit (hotrod_nlp.ident.shooting) against independent truths.

Truths used here: the issue's Hot Rod targets, the independent least-squares
reference fit of problems.sopdt (plant's exact simulator, shares no code with
shooting), the exact matrix-exponential plant simulator, and the ground truth of
generated problems.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hotrod_nlp.ident import shooting
from hotrod_nlp.io import log_from_arrays
from hotrod_nlp.errors import HotrodError
from hotrod_nlp.ident.models import FOPDT, SOPDT, SOPDT3
from problems.plant import VirtualHotRod, simulate_plant, staircase
from problems.sopdt import sopdt_suite

PARAMS = ("gain", "tau1", "tau2", "dead_time", "ambient")


@pytest.fixture(scope="module")
def hotrod_fit(hotrod_log):
    return shooting.fit(hotrod_log)


def test_hotrod_meets_issue_target(hotrod_fit):
    r = hotrod_fit
    assert r.success, r.solver
    # issue 3 target: MSE <= 0.195 °F² over all 1318 samples, dead time in [19.5, 21.5] s
    assert r.n == 1318
    assert r.mse <= 0.195
    assert 19.5 <= r.params["dead_time"] <= 21.5
    assert r.params["tau1"] >= r.params["tau2"]


@pytest.mark.slow
def test_hotrod_matches_independent_reference_fit(hotrod_log, hotrod_fit):
    from problems.sopdt import reference_fit

    ref = reference_fit(hotrod_log, start=hotrod_fit.params)
    assert ref["success"]
    # the reference minimises the same simulation error with scipy least_squares on the plant's
    # exact simulator: the optima must coincide up to RK4's O(h^5) error
    assert hotrod_fit.mse == pytest.approx(ref["mse"], rel=1e-4)
    for k in PARAMS:
        assert hotrod_fit.params[k] == pytest.approx(ref["params"][k], rel=2e-3), k


def test_hotrod_optimum_value(hotrod_fit):
    # the independent reference fit (problems.sopdt.reference_fit, exact expm simulator + scipy
    # least_squares, tolerances 1e-12) reaches MSE 0.193648 °F², dead time 20.0942 s on Hotrod.txt
    # (docs/problems.md); the shooting optimum must be the same point
    assert hotrod_fit.mse == pytest.approx(0.193648, rel=2e-5)
    assert hotrod_fit.params["dead_time"] == pytest.approx(20.0942, abs=2e-3)
    assert hotrod_fit.params["gain"] == pytest.approx(3.77551, rel=1e-5)


def test_a_start_at_the_optimum_is_solved_warm_to_the_same_optimum(hotrod_log, hotrod_fit, monkeypatch):
    # Truth: the same fit with its first solve cold (IPOPT's own start, mu_init 0.1), from the same
    # SRIVC start: the same optimum within IPOPT's tolerance (tol 1e-9 on the scaled NLP; measured
    # 1.2e-9 relative at most), reached in fewer iterations (measured 3 against 7)
    monkeypatch.setattr(shooting, "_start_is_optimum", lambda *args: False)
    cold = shooting.fit(hotrod_log)
    assert cold.success and hotrod_fit.success
    for k in PARAMS:
        assert hotrod_fit.params[k] == pytest.approx(cold.params[k], rel=1e-7), k
    assert hotrod_fit.mse == pytest.approx(cold.mse, rel=1e-10)
    assert hotrod_fit.solver.iterations < cold.solver.iterations


def _newey_west_by_lags(J, r, JtJ_inv, dof, n_fit, bandwidth):
    """Newey & West (1987) as written: the Bartlett-weighted sum of the lag covariances, lag by lag."""
    G = J * r[:, None]
    B = G.T @ G
    for lag in range(1, bandwidth + 1):
        gamma = G[lag:].T @ G[:-lag]
        B += (1.0 - lag / (bandwidth + 1.0)) * (gamma + gamma.T)
    return JtJ_inv @ B @ JtJ_inv * (n_fit / dof)


@pytest.mark.parametrize("n, phi", [(300, 0.0), (1318, 0.9), (5000, 0.99), (20000, 0.999)])
def test_robust_covariance_is_the_lag_by_lag_sum(n, phi):
    # Truth: the Newey-West sum lag by lag (_newey_west_by_lags), on AR(1) residuals whose bandwidth
    # runs from a few lags to over a thousand; the FFT's rounding is relative to the scores' size, so
    # each entry is compared relative to sqrt(C_ii C_jj) (tolerance 1e-12; measured 1.7e-14 at most)
    rng = np.random.default_rng(n)
    e = rng.normal(size=n)
    r = np.empty(n)
    r[0] = e[0]
    for t in range(1, n):
        r[t] = phi * r[t - 1] + e[t]
    J = rng.normal(size=(n, 5)) * np.array([1.0, 1e3, 1e-3, 1.0, 10.0])
    JtJ_inv = np.linalg.inv(J.T @ J)
    bandwidth = shooting.residual_autocorrelation(r, shooting.ACF_CUTOFF)[1]
    assert bandwidth >= (1 if phi == 0.0 else 10)
    got = shooting._autocorrelation_robust_covariance(J, r, JtJ_inv, n - 5, n)
    want = _newey_west_by_lags(J, r, JtJ_inv, n - 5, n, bandwidth)
    scale = np.sqrt(np.outer(np.diag(want), np.diag(want)))
    assert np.max(np.abs(got - want) / scale) < 1e-12


def test_transcription_matches_exact_simulator():
    """The interval map (two RK4 pieces split at the delayed switch) against the exact plant."""
    plant = VirtualHotRod(dead_time=17.37, noise_sd=0.0, resolution=0.0)
    n = 2400
    cv = staircase(n, [10, 60, 30, 80, 45], 450, lead=100)
    time = np.arange(n) * 1.0
    pv_true, _ = simulate_plant(plant, time, cv)
    prob = shooting.get_problem(SOPDT, n)
    p = np.array([plant.gain, plant.tau1, plant.tau2, plant.ambient])
    m = int(plant.dead_time)
    x0 = np.full(2, plant.gain * cv[0] + plant.ambient)
    X = prob.simulate_states(x0, p, plant.dead_time - m, cv, m, 1.0)
    y = prob.output(X, p)
    # RK4 local error ~ (h/tau2)^5 / 120 per step: far below 1e-4 °F over the record
    np.testing.assert_allclose(y, pv_true, atol=1e-4)


def test_response_continuous_across_integer_delay():
    """(m, fraction 1) and (m + 1, fraction 0) are the same dead time: the same response."""
    n = 400
    cv = staircase(n, [10, 70, 20], 120, lead=30)
    prob = shooting.get_problem(SOPDT, n)
    p = np.array([3.0, 100.0, 20.0, 70.0])
    x0 = np.full(2, 3.0 * 10 + 70.0)
    a = prob.output(prob.simulate_states(x0, p, 1.0, cv, 7, 1.0), p)
    b = prob.output(prob.simulate_states(x0, p, 0.0, cv, 8, 1.0), p)
    np.testing.assert_allclose(a, b, atol=1e-10)  # identical transcription, rounding only


@pytest.mark.parametrize("dead_time", [14.0, 17.37, 21.0, 21.999])
def test_window_and_node_spacing_reproduce_the_sample_by_sample_map(dead_time):
    """The NLP's states between its nodes (every 8th sample), with the dead time anywhere in an 8-sample
    window (window from 14 samples; its whole samples picked inside the NLP), against the one-sample
    interval map run over the record with the integer delay and fraction split outside (the map that
    test_transcription_matches_exact_simulator checks against the exact plant)."""
    n = 400
    cv = staircase(n, [10, 70, 20, 55], 90, lead=30)
    p = np.array([3.0, 100.0, 20.0, 70.0])
    x0 = np.full(2, 3.0 * 10 + 70.0)
    plain = shooting.get_problem(SOPDT, n)
    m = int(dead_time)
    X = plain.simulate_states(x0, p, dead_time - m, cv, m, 1.0)
    prob = shooting.get_problem(SOPDT, n, node_spacing=8, delay_window=8)
    log = log_from_arrays(np.arange(n) * 1.0, cv, plain.output(X, p))
    data = shooting._prepare(log, None)
    P = prob.parameter_vector(data, 14, np.ones(4))
    w = prob.decision_vector(p, dead_time - 14, (X - data.x_offset) / data.x_scale)
    states = data.x_offset + data.x_scale * prob.states_of(w, P)
    # the same arithmetic in another order: rounding only (states ~100-300 °F)
    np.testing.assert_allclose(states, X, atol=1e-9)


def test_low_noise_recovery_meets_targets():
    from problems.sopdt import sopdt_problem

    prob = sopdt_problem(5, noise_sd=0.1, resolution=0.0, sample_period=1.0)
    r = shooting.fit(prob.log)
    t = prob.truth
    assert r.success
    # issue 3 targets: gain within 1 %, time constants within 5 %, dead time within 0.1 sample
    assert r.params["gain"] == pytest.approx(t["gain"], rel=0.01)
    assert r.params["tau1"] == pytest.approx(t["tau1"], rel=0.05)
    assert r.params["tau2"] == pytest.approx(t["tau2"], rel=0.05)
    assert r.params["dead_time"] == pytest.approx(t["dead_time"], abs=0.1 * prob.log.sample_period)


def _calibration(count):
    """Fraction of the parameters of ``sopdt_suite(count)`` whose truth lies within ±3 reported standard
    errors; the issue-3 accuracy targets are asserted on every problem on the way."""
    inside = total = 0
    for prob in sopdt_suite(count):
        r = shooting.fit(prob.log)
        assert r.success, prob.name
        t = prob.truth
        for k in PARAMS:
            total += 1
            inside += abs(r.params[k] - t[k]) <= 3 * r.stderr[k]
        # accuracy targets on every problem (noise 0.1-0.4, sample period 1-2 s)
        assert r.params["gain"] == pytest.approx(t["gain"], rel=0.01), prob.name
        assert r.params["tau1"] == pytest.approx(t["tau1"], rel=0.05), prob.name
        assert r.params["tau2"] == pytest.approx(t["tau2"], rel=0.05), prob.name
        assert r.params["dead_time"] == pytest.approx(t["dead_time"], abs=0.5 * prob.log.sample_period), prob.name
    assert total == count * len(PARAMS)
    return inside / total


@pytest.mark.slow
def test_calibration_over_twenty_problems():
    """Issue 3: the truth inside ±3 reported standard errors for >= 95 % of parameters (>= 20 problems).

    About 65 s, so it runs with ``-m slow`` (issue 13); the default run keeps the four-problem version below.
    """
    assert _calibration(20) >= 0.95


def test_calibration_over_four_problems():
    # the first four problems of the same suite (20 parameters, ~4 s): the issue-3 accuracy targets on each,
    # and calibration bounded as 20 draws allow: at the 97 % coverage measured on the 20-problem suite,
    # more than 2 of 20 outside ±3 SE has probability ~2 %
    assert _calibration(4) >= 0.9


def test_fopdt_on_first_order_plant():
    # a plant whose sensor lag is tiny is first order: the FOPDT fit must recover gain, lag, delay
    plant = VirtualHotRod(tau1=120.0, tau2=0.05, dead_time=9.6, noise_sd=0.1, resolution=0.0)
    n = 3000
    cv = staircase(n, [15, 65, 35, 85, 25], 560, lead=200)
    _, pv = simulate_plant(plant, np.arange(n) * 1.0, cv, rng=3)
    log = log_from_arrays(np.arange(n) * 1.0, cv, pv)
    r = shooting.fit(log, FOPDT)
    assert r.success
    assert r.params["gain"] == pytest.approx(plant.gain, rel=0.01)
    assert r.params["tau1"] == pytest.approx(plant.tau1, rel=0.02)
    # the 0.05 s second lag looks like 0.05 s of extra dead time
    assert r.params["dead_time"] == pytest.approx(plant.dead_time + plant.tau2, abs=0.15)


def test_third_order_model_on_extra_lag_plant():
    from problems.hidden import hidden_problem

    prob = hidden_problem("extra_lag", 0)
    r = shooting.fit(prob.log, SOPDT3)
    assert r.success
    t = prob.truth
    got = sorted([r.params["tau1"], r.params["tau2"], r.params["tau3"]], reverse=True)
    want = sorted([t["tau1"], t["tau2"], t["tau3"]], reverse=True)
    # assert only what the data determine: the sorted lags (nfoursid's rule), 10 %
    np.testing.assert_allclose(got, want, rtol=0.10)
    assert r.params["gain"] == pytest.approx(t["gain"], rel=0.01)


@pytest.mark.parametrize("hold,ic", [("zoh", "free"), ("zoh", "rest"), ("linear", "steady")])
def test_options_fit_the_hot_rod(hotrod_log, hold, ic):
    r = shooting.fit(hotrod_log, hold=hold, ic=ic)
    assert r.success
    assert (r.hold, r.ic) == (hold, ic)
    # every variant explains the Hot Rod step far better than the worksheet's 1 s simulation (4.12 °F²)
    assert r.mse < 0.25
    assert 17.0 < r.params["dead_time"] < 24.0


def test_failed_solve_is_reported_as_failed(hotrod_log, hotrod_fit):
    shooting.problem_cache.get(hotrod_fit.problem_key)
    built = shooting.cached_problems()
    r = shooting.fit(hotrod_log, max_iter=2)
    assert shooting.cached_problems() == built  # another iteration limit re-uses the NLP (new solvers only)
    assert not r.success
    assert r.warnings[0][0] == "not_converged"
    assert "NOT a fit" in r.summary() or "FAILED" in r.summary()
    assert r.to_dict()["solver"]["success"] is False


def test_nlp_built_once_and_resolved_with_new_data(hotrod_log, hotrod_fit):
    prob = hotrod_fit.problem
    built = shooting.cached_problems()
    weights = np.ones(hotrod_log.n)
    weights[hotrod_log.n // 2:] = 0.0
    half = shooting.fit(hotrod_log, weights=weights)
    assert half.problem is prob and shooting.cached_problems() == built  # the same NLP object, not rebuilt
    assert half.success
    # MSE is over the fitted (weight > 0) samples only
    fitted = half.residuals[: hotrod_log.n // 2]
    assert half.mse == pytest.approx(float(np.mean(fitted**2)), rel=1e-9)


def test_result_names_its_nlp_by_key(hotrod_log, hotrod_fit):
    import dataclasses

    # the result holds no live NLP, only the key to find it again in the cache
    assert not any(isinstance(getattr(hotrod_fit, f.name), shooting.ShootingProblem)
                   for f in dataclasses.fields(hotrod_fit))
    key = hotrod_fit.problem_key
    assert key == shooting.ProblemKey(SOPDT, hotrod_log.n, "zoh", "steady", 1, node_spacing=key.node_spacing,
                                      delay_window=shooting.DELAY_WINDOW)
    # the node-spacing rule (docs/fit.md): the largest power of two within half the shortest lag, at
    # most MAX_NODE_SPACING -- the Hot Rod's sensor lag of ~41 s at 1 s gives 16 (exactly)
    assert key.node_spacing == 16
    assert hotrod_fit.problem is shooting.get_problem(SOPDT, hotrod_log.n, node_spacing=16,
                                                      delay_window=shooting.DELAY_WINDOW)


def test_problem_cache_is_bounded_and_clearable():
    cache = shooting.ProblemCache(max_size=2)
    keys = [shooting.ProblemKey(FOPDT, n) for n in (10, 11, 12)]
    first = cache.get(keys[0])
    assert cache.get(keys[0]) is first and cache.built == 1
    cache.get(keys[1])
    cache.get(keys[0])           # used last: keys[1] is now the least recently used
    cache.get(keys[2])
    assert len(cache) == 2 and keys[1] not in cache and keys[0] in cache and cache.built == 3
    cache.clear()
    assert len(cache) == 0 and cache.get(keys[0]) is not first and cache.built == 4
    with pytest.raises(ValueError):
        shooting.ProblemCache(max_size=0)


def test_problem_cache_makes_room_by_samples_before_it_builds():
    # at most 25 samples held: the 12-sample NLP needs the 10-sample one dropped first (10 + 11 + 12 > 25),
    # and an NLP bigger than the budget is still built, alone
    cache = shooting.ProblemCache(max_size=8, max_samples=25)
    keys = [shooting.ProblemKey(FOPDT, n) for n in (10, 11, 12, 30)]
    for key in keys[:3]:
        cache.get(key)
    assert keys[0] not in cache and keys[1] in cache and keys[2] in cache and len(cache) == 2
    cache.get(keys[3])
    assert len(cache) == 1 and keys[3] in cache and cache.built == 4


def test_warning_registry():
    from hotrod_nlp.ident import fit_warnings

    ids = [w.id for w in fit_warnings.WARNINGS]
    assert len(ids) == len(set(ids)) and ids[0] == "not_converged"
    assert fit_warnings.severity("not_converged") == "error"
    assert {fit_warnings.severity(i) for i in ids[1:]} == {"warning"}


def test_simulate_reproduces_fitted_trajectory(hotrod_log, hotrod_fit):
    y = hotrod_fit.simulate(hotrod_log.cv)
    # same model, same input, steady initial state: the continuity constraints hold to IPOPT's tol
    np.testing.assert_allclose(y, hotrod_fit.fitted, atol=1e-5)


def test_tau_equal_warning():
    plant = VirtualHotRod(tau1=80.0, tau2=80.0, noise_sd=0.2, resolution=0.0)
    n = 3000
    cv = staircase(n, [20, 70, 40], 900, lead=200)
    _, pv = simulate_plant(plant, np.arange(n) * 1.0, cv, rng=1)
    r = shooting.fit(log_from_arrays(np.arange(n) * 1.0, cv, pv))
    ids = [w for w, _ in r.warnings]
    assert "tau_equal" in ids
    # the product and sum of the lags are still determined: tau1 + tau2 = 160 s within 2 %
    assert r.params["tau1"] + r.params["tau2"] == pytest.approx(160.0, rel=0.02)


def test_record_short_warning(hotrod_log):
    short = hotrod_log.slice(0, 300) if hasattr(hotrod_log, "slice") else None
    if short is None:
        pytest.skip("Log.slice not available")
    r = shooting.fit(short)
    assert "record_short" in [w for w, _ in r.warnings]


def test_constant_cv_is_refused():
    n = 200
    log = log_from_arrays(np.arange(n) * 1.0, np.full(n, 40.0), 100 + np.arange(n) * 0.0)
    with pytest.raises(HotrodError, match="CV never changes"):
        shooting.fit(log)


def test_cli_fit_json(hotrod_path, capsys):
    from hotrod_nlp.cli import main

    assert main(["fit", str(hotrod_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"model", "params", "stderr", "mse", "n", "solver", "warnings"}
    assert set(out["params"]) == {"gain", "tau1", "tau2", "dead_time", "ambient"}
    assert set(out["stderr"]) == set(out["params"])
    assert set(out["solver"]) >= {"status", "success", "iterations", "seconds"}
    assert out["mse"] <= 0.195 and out["n"] == 1318  # issue 3 target


# ---- issue 15: too few samples, extreme PV offset / scale, a reverse-acting PV, a singular fit --------------

def _short_plant_log(n):
    # a 30 s + 8 s plant, a staircase from 40 s: the first n samples
    plant = VirtualHotRod(gain=3.0, tau1=30.0, tau2=8.0, dead_time=4.3, ambient=70.0, noise_sd=0.2, resolution=0.0)
    t = np.arange(500) * 1.0
    cv = staircase(500, [15.0, 70.0, 35.0, 85.0], 140, lead=40)
    _, pv = simulate_plant(plant, t, cv, rng=1)
    return t[:n], cv[:n], np.asarray(pv, float)[:n]


def test_minimum_samples_is_ten_per_estimated_parameter():
    # SOPDT: gain, tau1, tau2, ambient + dead time = 5 parameters -> 50 samples; ic=free adds its 2 states
    assert shooting.MIN_SAMPLES_PER_PARAMETER == 10
    assert shooting.min_samples(SOPDT) == 50 and shooting.min_samples(FOPDT) == 40
    assert shooting.min_samples(SOPDT, "free") == 70
    # more than the seed worksheet's 12-row minimum, for every model (issue 15)
    assert min(shooting.min_samples(m) for m in (FOPDT, SOPDT, SOPDT3)) > 12


@pytest.mark.parametrize("n", [2, 3, 49])
def test_too_few_samples_are_refused_with_file_and_fix(n):
    t, cv, pv = _short_plant_log(n)
    cv = cv.copy()
    cv[-1] = cv[0] + 10.0   # the CV moves, so only the sample count can refuse it
    log = log_from_arrays(t, cv, pv, source="short.txt")
    with pytest.raises(HotrodError) as info:
        shooting.fit(log)
    text = str(info.value)
    assert text.startswith("short.txt: ") and "needs at least 50 samples" in text and f"the log has {n}" in text
    assert "fix: use a record of at least 50 samples" in text
    # the NLP's own guard never reaches the user
    assert "need at least 3 samples" not in text


def test_weighted_samples_count_towards_the_minimum():
    t, cv, pv = _short_plant_log(200)
    weights = np.zeros(200)
    weights[:49] = 1.0
    with pytest.raises(HotrodError, match="needs at least 50 samples .* 49 weighted samples"):
        shooting.fit(log_from_arrays(t, cv, pv), weights=weights)


def test_cli_three_row_log_exits_2_in_one_line(tmp_path, capsys):
    from hotrod_nlp.cli import main

    path = tmp_path / "three.txt"
    path.write_text('"time"\t"CO"\t"PV"\n0\t10\t114\n500\t80\t300\n1000\t80\t340\n')
    assert main(["fit", str(path)]) == 2
    captured = capsys.readouterr()
    # before issue 15 this printed "gain = 3.82879 ± 0.0002039": five parameters from three points
    assert captured.out == "" and "Traceback" not in captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "three.txt" in lines[0] and "needs at least 50 samples" in lines[0]


def _hotrod_with_pv(hotrod_log, pv):
    return log_from_arrays(hotrod_log.time, hotrod_log.cv, pv)


#: The Hot Rod fit moved by an exact symmetry agrees with the Hot Rod fit to the solver's tolerance: IPOPT
#: stops at a scaled KKT error of 1e-9; the transformed PV is exact (whole degrees + 1e12 and x 2^-k are
#: exact in float64); measured agreement 3e-9 relative or better.  1e-6 is a thousandfold margin.
SYMMETRY_RTOL = 1e-6


def test_pv_plus_1e12_gives_the_hotrod_uncertainty(hotrod_log, hotrod_fit):
    moved = shooting.fit(_hotrod_with_pv(hotrod_log, hotrod_log.pv + 1e12))
    assert moved.success
    # before issue 15: gain ± 6.9e-23 and every pair of parameters correlated ±1 (not_identifiable)
    assert moved.stderr["gain"] == pytest.approx(hotrod_fit.stderr["gain"], rel=SYMMETRY_RTOL)
    for name in ("gain", "tau1", "tau2", "dead_time"):
        assert moved.params[name] == pytest.approx(hotrod_fit.params[name], rel=SYMMETRY_RTOL), name
        assert moved.stderr[name] == pytest.approx(hotrod_fit.stderr[name], rel=SYMMETRY_RTOL), name
    # ambient + 1e12 is stored to 1.2e-4 (one ulp at 1e12)
    assert moved.params["ambient"] - 1e12 == pytest.approx(hotrod_fit.params["ambient"], abs=2.5e-4)
    assert moved.mse == pytest.approx(hotrod_fit.mse, rel=SYMMETRY_RTOL)
    assert "not_identifiable" not in [w for w, _ in moved.warnings]
    assert "1000000000076.39 ± 0.1195" in moved.summary()   # the printed ambient resolves its error


def test_pv_times_1e_minus_300_gives_the_hotrod_fit(hotrod_log, hotrod_fit):
    tiny = shooting.fit(_hotrod_with_pv(hotrod_log, hotrod_log.pv * 1e-300))
    assert tiny.success
    # before issue 15: tau1 223.8 (truth 170.9), every standard error 0, MSE 0
    for name in ("tau1", "tau2", "dead_time"):
        assert tiny.params[name] == pytest.approx(hotrod_fit.params[name], rel=SYMMETRY_RTOL), name
        assert tiny.stderr[name] == pytest.approx(hotrod_fit.stderr[name], rel=SYMMETRY_RTOL), name
    for name in ("gain", "ambient"):
        # x 1e-300 is one rounding (1 ulp relative) of each sample: the solver's tolerance still rules
        assert tiny.params[name] == pytest.approx(1e-300 * hotrod_fit.params[name], rel=SYMMETRY_RTOL), name
        assert tiny.stderr[name] == pytest.approx(1e-300 * hotrod_fit.stderr[name], rel=SYMMETRY_RTOL), name
    assert tiny.sigma == pytest.approx(1e-300 * hotrod_fit.sigma, rel=SYMMETRY_RTOL)
    # the MSE, 0.19e-600, is below float64's range: 0, and the summary says so
    assert tiny.mse == 0.0 and "MSE = 0 underflows float64" in tiny.summary()


def test_mirrored_hotrod_fits_a_negative_gain(hotrod_log, hotrod_fit):
    mirrored = shooting.fit(_hotrod_with_pv(hotrod_log, 228.0 - hotrod_log.pv))
    assert mirrored.success
    # before issue 15: gain -1.64, both lags at their 0.5 s bound, dead time 616 s, MSE 4810
    assert mirrored.params["gain"] == pytest.approx(-hotrod_fit.params["gain"], rel=SYMMETRY_RTOL)
    assert mirrored.params["ambient"] == pytest.approx(228.0 - hotrod_fit.params["ambient"], rel=SYMMETRY_RTOL)
    for name in ("tau1", "tau2", "dead_time"):
        assert mirrored.params[name] == pytest.approx(hotrod_fit.params[name], rel=SYMMETRY_RTOL), name
    for name in PARAMS:
        assert mirrored.stderr[name] == pytest.approx(hotrod_fit.stderr[name], rel=SYMMETRY_RTOL), name
    assert mirrored.mse == pytest.approx(hotrod_fit.mse, rel=SYMMETRY_RTOL)


def test_gain_sign_is_detected_from_the_data(hotrod_log):
    from hotrod_nlp.ident.arx_search import detect_gain_sign

    assert detect_gain_sign(hotrod_log) == 1.0
    assert detect_gain_sign(_hotrod_with_pv(hotrod_log, 228.0 - hotrod_log.pv)) == -1.0


def test_hotrod_is_fitted_without_normalisation(hotrod_log):
    # the Hot Rod (spread 132 °F, mean 2.4 spreads) is inside the limits: solved as it is, bit for bit
    assert shooting.PvMap.of(SOPDT, hotrod_log.pv) is None
    pv_map = shooting.PvMap.of(SOPDT, hotrod_log.pv + 1e12)
    assert pv_map is not None and pv_map.scale == 128.0   # a power of two near the spread: exact scaling


def test_singular_fit_prints_not_determined_never_pinv_numbers():
    from hotrod_nlp.io import to_jsonable

    # 50 samples (the SOPDT's minimum), one step 10 s before the end against a 30 s lag: gain and
    # tau1 trade off (at 60 samples the SRIVC-chosen start now reaches a non-singular optimum)
    r = shooting.fit(log_from_arrays(*_short_plant_log(50)))
    assert "not_identifiable" in [w for w, _ in r.warnings]
    assert all(np.isnan(r.stderr[k]) and np.isnan(r.stderr_white[k]) for k in PARAMS)
    document = to_jsonable(r.to_dict())
    assert all(document["stderr"][k] is None and document["stderr_gauss_newton"][k] is None for k in PARAMS)
    assert r.summary().count("± (not determined)") == len(PARAMS)


def test_normalised_fit_takes_a_warm_start_and_weights_in_the_logs_units(hotrod_log, hotrod_fit):
    # the diagnosis' validation refits one half warm from the whole record's fit: a PV + 1e12 log goes through
    # the same path in normalised units, with the warm start's parameters and states mapped there
    half = np.zeros(hotrod_log.n)
    half[: hotrod_log.n // 2] = 1.0
    moved_log = _hotrod_with_pv(hotrod_log, hotrod_log.pv + 1e12)
    moved = shooting.fit(moved_log, warm=shooting.fit(moved_log), weights=half)
    base = shooting.fit(hotrod_log, warm=hotrod_fit, weights=half)
    # exact symmetry, exact data (whole degrees + 1e12): SYMMETRY_RTOL, the ambient to 2 ulp at 1e12
    for name in ("gain", "tau1", "tau2", "dead_time"):
        assert moved.params[name] == pytest.approx(base.params[name], rel=SYMMETRY_RTOL), name
        assert moved.stderr[name] == pytest.approx(base.stderr[name], rel=SYMMETRY_RTOL), name
    assert moved.params["ambient"] - 1e12 == pytest.approx(base.params["ambient"], abs=2.5e-4)
    assert moved.mse == pytest.approx(base.mse, rel=SYMMETRY_RTOL)


# -- the initial state: a record that starts in a transient (issue 11 item 3) ---------------------------

def _transient_log(cut):
    """A staircase on a fast SOPDT plant (problems.plant, exact simulator, steady at the first CV), with
    the first ``cut`` samples dropped: cut = 75 starts the record 15 s after the 10 -> 45 % step at 60 s,
    in the middle of the response (truth: the plant; it shares no code with the fit)."""
    plant = VirtualHotRod(gain=2.0, tau1=40.0, tau2=10.0, dead_time=5.3, ambient=70.0, noise_sd=0.2,
                          resolution=1.0)
    n = 900
    cv = staircase(n, hold=200, lead=60)
    t = np.arange(n) * 1.0
    _, pv = simulate_plant(plant, t, cv, rng=3)
    return plant, log_from_arrays(t[cut:] - t[cut], cv[cut:], pv[cut:])


def test_auto_initial_state_estimates_a_transient_start():
    plant, log = _transient_log(75)
    r = shooting.fit(log, ic="auto")
    assert r.ic == "free" and "steady_start_contradicted" in [w for w, _ in r.warnings]
    for name in ("gain", "tau1", "tau2", "dead_time", "ambient"):
        # truth: the plant; tolerance: 3 of the free fit's standard errors
        assert abs(r.params[name] - getattr(plant, name)) < 3 * r.stderr[name], name
    # the free fit's residuals are the measurement: noise and whole-degree rounding give about
    # 0.2^2 + 1/12 = 0.123 °F² (the steady fit of this record reaches 95 °F²)
    assert r.mse == pytest.approx(0.04 + 1 / 12, rel=0.2)


@pytest.mark.slow
def test_auto_initial_state_keeps_a_steady_start():
    # the same plant from its steady start: auto keeps the steady fit and raises nothing (the Hot Rod's
    # F statistic is 0.64 against the limit 25; benchmarks.json_identity checks its output is unchanged)
    _, log = _transient_log(0)
    r = shooting.fit(log, ic="auto")
    assert r.ic == "steady" and "steady_start_contradicted" not in [w for w, _ in r.warnings]


def test_auto_initial_state_solves_no_free_fit_its_prediction_rules_out(hotrod_log, hotrod_fit):
    """The Hot Rod's steady start stands (solved F = 0.64 against 25; predicted 0.59, below
    FREE_FIT_SCREEN_F): no free NLP is built or solved, and the answer is the plain steady fit's."""
    shooting.problem_cache.clear()   # NLPs of its own: another test's free fit may have built them
    r = shooting.fit(hotrod_log, ic="auto")
    assert r.ic == "steady"
    built = shooting.problem_cache.built
    shooting.problem_cache.get(replace(r.problem_key, ic="free"))
    assert shooting.problem_cache.built == built + 1   # the free fit's NLP was not in the cache
    # truth: the steady fit (hotrod_fit, ic="steady"), the same NLP and start: the same numbers
    assert r.params == hotrod_fit.params and r.stderr == hotrod_fit.stderr


@pytest.mark.parametrize("step, seed", [(0.2, 4), (0.3, 3), (0.5, 4)])
def test_free_start_prediction_is_the_solved_f_statistic(step, seed):
    """The steady fit's one-step prediction of the free fit's F statistic (_FreeStartPrediction) against
    the F of the two fits IPOPT solved, on records whose first 15 s follow a small CV step (a start
    just off steady state): F 13.5, 22 and 77 near the limit 25, where the prediction decides."""
    from hotrod_nlp.ident.fit_warnings import correlation_time, initial_state_f_test

    plant = VirtualHotRod(gain=2.0, tau1=40.0, tau2=10.0, dead_time=5.3, ambient=70.0, noise_sd=0.2,
                          resolution=1.0)
    n = 900
    cv = staircase(n, hold=200, lead=60).copy()
    cv[:60] = cv[60] - step
    t = np.arange(n) * 1.0
    _, pv = simulate_plant(plant, t, cv, rng=seed)
    log = log_from_arrays(t[75:] - t[75], cv[75:], pv[75:])
    kwargs = dict(start=None, hold="zoh", weights=None, substeps=None, max_delay_steps=12,
                  max_iter=shooting.DEFAULT_MAX_ITER, search_delay=True, warm=None, progress=None, load=None,
                  node_spacing=None, delay_window=None, hessian="exact")
    steady, predicted = shooting._fit_fixed_ic(log, SOPDT, ic="steady", screen=True, **kwargs)
    free = shooting.fit(log, SOPDT, ic="free")
    dof = steady.n - (len(SOPDT.parameters) + 1 + len(SOPDT.states))
    solved = initial_state_f_test(float(np.sum(steady.residuals ** 2)), float(np.sum(free.residuals ** 2)),
                                  free.residuals, len(SOPDT.states), dof)
    f = initial_state_f_test(predicted.sse_steady, predicted.sse_free, predicted.residuals_free,
                             len(SOPDT.states), dof)
    # truth: the solved free fit (IPOPT on the free NLP); 2 %: measured within 0.6 % on these records,
    # far inside the screen's factor 4 (FREE_FIT_SCREEN_F = STEADY_START_F / 4)
    assert f == pytest.approx(solved, rel=0.02)
    assert 10 < solved < 100   # the records are near the limit, where the prediction matters
    # the share of the steady SSE the free states remove, linearised against solved (units cancel)
    sse_steady = float(np.sum(steady.residuals ** 2))
    share = 1 - float(np.sum(free.residuals ** 2)) / sse_steady
    assert 1 - predicted.sse_free / predicted.sse_steady == pytest.approx(share, rel=0.02)
    assert correlation_time(predicted.residuals_free) == pytest.approx(correlation_time(free.residuals), rel=0.02)


def test_early_residual_test_sees_a_one_signed_start():
    from hotrod_nlp.ident.fit_warnings import STEADY_START_Z, early_residual_test

    rng = np.random.default_rng(5)
    r = 0.2 * rng.standard_normal(2000)
    # white residuals: z is |N(0, 1)|-distributed, far below the limit 5
    assert early_residual_test(r, np.ones(2000), 0.2, 50.0, 1.0)[0] < STEADY_START_Z
    # an early transient of 0.5 decaying over 40 samples: mean over the 50-sample window 0.5 * 40/50 * (1 - e^-1.25)
    # = 0.285, i.e. 0.285 / (0.2 / sqrt(50)) = 10 standard errors
    r[:50] += 0.5 * np.exp(-np.arange(50) / 40.0)
    z, window, mean = early_residual_test(r, np.ones(2000), 0.2, 50.0, 1.0)
    assert window == 50 and z > STEADY_START_Z


def _facts(model, params, time, cv):
    from hotrod_nlp.ident.fit_warnings import FitFacts

    return FitFacts(model=model, params=params, stderr={k: 0.0 for k in params}, correlation=np.zeros((0, 0)),
                    estimated=(), converged=True, solver_status="Solve_Succeeded", bound_parameters=(),
                    integer_delay=1, fraction=0.5, dead_time_at_zero=False, solved_delays=frozenset({0, 1, 2}),
                    condition=1.0, covariance_error=None, time=time, cv=cv)


def test_record_short_and_integrating_like_follow_their_definitions():
    from hotrod_nlp.ident.fit_warnings import LAG_BEYOND_RECORD, SETTLE_FACTOR, fit_warnings

    t = np.arange(1000.0)
    moving = 50 + 5 * np.sin(t / 30.0)            # a CV that moves on every sample (a loop in automatic)
    ids = lambda p, cv=moving: [w for w, _ in fit_warnings(_facts(SOPDT, p, t, cv))]
    base = {"gain": 1.0, "ambient": 0.0, "dead_time": 10.0}
    # truth: the definitions in docs/fit.md.  Continuous CV: short iff span - dead time (989 s) <
    # 3 x the lags; lags 300 s -> 900 s is within, 340 s -> 1020 s is not
    assert "record_short" not in ids({**base, "tau1": 200.0, "tau2": 100.0})
    assert "record_short" in ids({**base, "tau1": 240.0, "tau2": 100.0})
    # a step test (one step at t = 500) keeps the old meaning: 489 s after the response to the step
    step = np.where(t < 500, 20.0, 60.0)
    assert "record_short" in ids({**base, "tau1": 150.0, "tau2": 20.0}, step)       # 3 x 170 = 510 > 489
    assert "record_short" not in ids({**base, "tau1": 140.0, "tau2": 20.0}, step)   # 480 < 489
    # integrating_like: slowest lag beyond LAG_BEYOND_RECORD x the 999 s record
    assert "integrating_like" in ids({**base, "tau1": 1.01 * LAG_BEYOND_RECORD * 999, "tau2": 5.0})
    assert "integrating_like" not in ids({**base, "tau1": 0.99 * LAG_BEYOND_RECORD * 999, "tau2": 5.0})
    assert SETTLE_FACTOR == 3.0


@pytest.mark.parametrize("a", [1e-3, 0.5, 0.99, 0.99999])
def test_first_order_lag_is_the_recursion(a):
    # the blocked closed form of the starts' first-order lag against the recursion itself, run sample
    # by sample (y_k = a y_k-1 + (1 - a) x_k from rest at x_0); tolerance: round-off over 3000 samples
    x = 50 + np.cumsum(np.random.default_rng(3).normal(size=3000))
    y, level = np.empty_like(x), x[0]
    for k, xk in enumerate(x):
        level = a * level + (1 - a) * xk
        y[k] = level
    assert np.max(np.abs(shooting._first_order_lag(x, a) - y)) <= 1e-12 * np.max(np.abs(y))
