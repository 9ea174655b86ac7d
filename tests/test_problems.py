"""The problem factories: their truth, their excitation, and that hidden effects are visible.

Expected values come from the factories' documented design (ranges, counts,
names) and from the plant's physics (the clean counterpart of each hidden
problem, simulated with the effect removed); the noise floor is
sqrt(noise_sd^2 + q^2/12) (Gaussian noise plus uniform rounding error).
"""

from __future__ import annotations

import numpy as np
import pytest

from problems.plant import EFFECT_PARAMETER, simulate_plant
from problems.hidden import CAUSES, EXCITATIONS, hidden_problem, hidden_suite
from problems.sopdt import sopdt_problem, sopdt_problem_of_length, sopdt_suite

TRUTH_KEYS = {"gain", "tau1", "tau2", "dead_time", "ambient", "effect", "noise_sd", "resolution", "sample_period"}


@pytest.fixture(scope="module")
def sopdt_set():
    return sopdt_suite(20)


@pytest.fixture(scope="module")
def hidden_set():
    return hidden_suite(per_cause=3)


def noise_floor(plant):
    return float(np.sqrt(plant.noise_sd**2 + plant.resolution**2 / 12.0))


def test_sopdt_suite_covers_the_calibration_design(sopdt_set):
    # issue 3: >= 20 problems, noise 0.1-0.4, with and without whole-unit quantisation, period 1-2 s
    assert len(sopdt_set) == 20 and len({p.name for p in sopdt_set}) == 20
    noise = [p.truth["noise_sd"] for p in sopdt_set]
    assert min(noise) == pytest.approx(0.1) and max(noise) == pytest.approx(0.4)
    assert {p.truth["resolution"] for p in sopdt_set} == {0.0, 1.0}
    assert {p.log.sample_period for p in sopdt_set} == {1.0, 1.5, 2.0}
    for p in sopdt_set:
        t = p.truth
        assert set(t) == TRUTH_KEYS and t["effect"] == "none" and p.cause == "none"
        assert t["sample_period"] == p.log.sample_period
        assert 1.5 <= t["gain"] <= 5.0 and 100 <= t["tau1"] <= 300 and 5 <= t["dead_time"] <= 30
        assert 2.5 <= t["tau1"] / t["tau2"] <= 6.0  # a clear ratio: the lags are identifiable
        assert t["dead_time"] % t["sample_period"] != 0  # fractional dead time
        if t["resolution"] == 1.0:
            np.testing.assert_array_equal(p.log.pv, np.round(p.log.pv))


def test_sopdt_staircase_holds_and_reversals(sopdt_set):
    for p in sopdt_set:
        cv, period, tau1 = p.log.cv, p.log.sample_period, p.truth["tau1"]
        change = np.flatnonzero(np.diff(cv)) + 1
        holds = np.diff(change) * period
        # holds of ~4 tau1 (design: 3-5x the dominant time constant), to the sample
        np.testing.assert_allclose(holds, 4.0 * tau1, atol=period)
        moves = np.diff(cv)[change - 1]
        assert np.abs(moves).min() >= 11.9  # at least 12 % moves (levels rounded to 0.1 %)
        assert (moves > 0).any() and (moves < 0).any()
        assert np.count_nonzero(np.diff(np.sign(moves))) >= 2  # reversals at several levels


def test_noise_matches_truth_on_unquantised_problems(sopdt_set):
    # PV - PV_true is the N(0, noise_sd^2) noise; its sample sd over >= 1500 samples within 10 %
    for p in sopdt_set:
        if p.truth["resolution"] == 0.0:
            assert np.std(p.log.pv - p.pv_true) == pytest.approx(p.truth["noise_sd"], rel=0.1)


def test_sopdt_problem_is_deterministic_and_seeded():
    a, b, c = sopdt_problem(5), sopdt_problem(5), sopdt_problem(6)
    np.testing.assert_array_equal(a.log.pv, b.log.pv)
    assert a.truth == b.truth and a.truth != c.truth


@pytest.mark.parametrize("n", [1000, 10000])
def test_problem_of_length(n):
    p = sopdt_problem_of_length(n)
    assert p.log.n == n
    # the Hot Rod defaults as truth, and the record contains moves up and down (or the first step)
    assert p.truth["gain"] == 3.78 and p.truth["tau1"] == 169.5 and p.truth["dead_time"] == 20.3
    moves = np.diff(p.log.cv)[np.diff(p.log.cv) != 0]
    assert (moves > 0).sum() >= 1 and (moves < 0).sum() >= (1 if n >= 10000 else 0)


def test_hidden_suite_has_three_problems_per_cause_with_varied_design(hidden_set):
    assert len({p.name for p in hidden_set}) == len(hidden_set)
    for cause in CAUSES:
        group = [p for p in hidden_set if p.cause == cause]
        assert len(group) >= 3
        # different base plants and, where the cause has them, different excitation designs
        assert len({p.truth["tau1"] for p in group}) == 3
        assert {p.excitation for p in group} == set(EXCITATIONS[cause])
        if cause != "none":
            name = EFFECT_PARAMETER[cause]
            assert set(group[0].truth) == TRUTH_KEYS | {name}
            assert len({p.truth[name] for p in group}) == 3  # different magnitudes
        for p in group:
            duration = p.log.n * p.log.sample_period
            assert 3600 <= duration <= 7300 and p.log.sample_period in (1.0, 2.0)  # 1-2 h at 1-2 s
            np.testing.assert_array_equal(p.log.pv, np.round(p.log.pv))  # whole degrees


def test_hidden_magnitudes_in_documented_ranges(hidden_set):
    ranges = {"extra_lag": (30, 50), "nonlinear_loss": (4e-4, 1e-3), "backlash": (3, 8), "saturation": (55, 70)}
    for p in hidden_set:
        c, t = p.cause, p.truth
        if c in ranges:
            lo, hi = ranges[c]
            assert lo <= t[EFFECT_PARAMETER[c]] <= hi
        elif c == "input_nonlinearity":
            assert 0.6 <= t["cv_exponent"] <= 0.8 or 1.3 <= t["cv_exponent"] <= 1.6
        elif c == "ambient_drift":
            assert 8 <= abs(t["ambient_rate"]) * 3600 <= 20
        elif c == "asymmetric_dynamics":
            assert 1.5 <= t["tau1_cool"] / t["tau1"] <= 2.5
        if c == "saturation":  # the excitation goes above the saturation level
            assert p.log.cv.max() > t["cv_saturation"] + 5


def test_hidden_effects_are_visible_above_the_noise_floor(hidden_set):
    # the effect changes the noise-free PV, against the same plant without it, by clearly
    # more than the noise floor somewhere in the record (here: > 5x the floor)
    for p in hidden_set:
        clean, _ = simulate_plant(p.plant.clean(), p.log.time, p.log.cv)
        change = np.max(np.abs(p.pv_true - clean))
        if p.cause == "none":
            assert change == 0.0
        else:
            assert change > 5 * noise_floor(p.plant), p.name


def test_rescaled_gain_keeps_the_final_temperature_plausible():
    # nonlinear_loss / input_nonlinearity: the gain is rescaled so the steady rise at 80 % is the
    # linear base rod's G_base * 80 with G_base = 3.78 * (0.85 .. 1.15) -- i.e. 257 .. 348 °F
    from problems.plant import actuator_output

    for cause in ("nonlinear_loss", "input_nonlinearity"):
        for seed in range(3):
            p = hidden_problem(cause, seed)
            t = p.truth
            w = float(actuator_output(p.plant, np.array([80.0]))[0])
            if cause == "nonlinear_loss":
                # rise d from k d^2 + d = G w (positive root, computed here with numpy)
                roots = np.roots([t["loss_quadratic"], 1.0, -t["gain"] * w])
                rise = roots[roots > 0][0]
            else:
                rise = t["gain"] * 100 * 0.8 ** t["cv_exponent"]
            assert 3.78 * 0.85 * 80 - 1e-9 <= rise <= 3.78 * 1.15 * 80 + 1e-9
            # lags in series do not overshoot: the PV never exceeds the steady state at the
            # highest CV of the record (+1 °F for noise and rounding)
            from problems.plant import steady_state

            top = steady_state(p.plant, float(actuator_output(p.plant, np.array([p.log.cv.max()]))[0]))
            assert p.log.pv.max() <= top + 1.0 and top < 460


def test_hidden_problem_options_and_errors():
    p = hidden_problem("backlash", 11, magnitude=5.0, excitation="prbs", noise_sd=0.1, resolution=0.0,
                       sample_period=1.0, duration=3600.0)
    assert p.truth["backlash_width"] == 5.0 and p.excitation == "prbs" and p.log.n == 3600
    assert p.truth["noise_sd"] == 0.1 and p.truth["resolution"] == 0.0
    with pytest.raises(ValueError, match="unknown cause"):
        hidden_problem("friction", 0)
    with pytest.raises(ValueError, match="unknown excitation"):
        hidden_problem("backlash", 0, excitation="chirp")


def test_hotrod_problem_reads_the_shared_log(hotrod_path):
    from problems.hotrod import hotrod_problem

    p = hotrod_problem(hotrod_path.parents[1])
    # the shared log: 1318 rows at 1 s, CO 10 -> 80 % at t = 86 s, PV 114 -> 378 °F (it peaks at 379)
    assert p.log.n == 1318 and p.log.sample_period == 1.0
    assert p.log.cv[85] == 10 and p.log.cv[86] == 80 and p.log.pv[0] == 114 and p.log.pv[-1] == 378
    # the worksheet's printed numbers
    assert p.truth["theta"] == [1.549408, -0.585951, 0.100000, 0.038010, 2.785780]
    assert p.truth["ise"] == 0.261285 and p.truth["ise_1s"] == 4.124598 and p.truth["rs500_kc"] == 7.085543
    assert p.truth["pid"] == {"k": 1.417109, "ti_min": 2.527703, "td_min": 0.519066}
    assert set(p.truth["discrete"]) == {"Q", "R", "A", "B", "B1", "B2", "A1", "A2", "C"}
    # independent consistency of the printed numbers: Kc = 5 K (500/16384 * 16384/100)
    assert p.truth["rs500_kc"] == pytest.approx(5 * p.truth["pid"]["k"], rel=1e-6)
    # tau = -1/s_pole, printed to 6 significant digits of the pole
    np.testing.assert_allclose(p.truth["tau_s"], [-1 / s for s in p.truth["s_poles"]], rtol=1e-4)


def test_hotrod_problem_missing_names_the_path(tmp_path):
    from hotrod_nlp.errors import HotrodError
    from problems.hotrod import hotrod_problem

    with pytest.raises(HotrodError) as info:
        hotrod_problem(tmp_path)
    message = str(info.value)
    assert str(tmp_path / "hotrod" / "Hotrod.txt") in message and "\n" not in message


@pytest.mark.slow
def test_hidden_effects_survive_a_best_sopdt_refit(hidden_set):
    # stronger visibility: even the best clean SOPDT (least squares on the plant's exact simulator)
    # leaves a misfit whose variance exceeds twice the noise floor's (measured: 2.9 .. 3300)
    from problems.hidden import sopdt_misfit

    for p in hidden_set:
        if p.cause != "none":
            assert sopdt_misfit(p)["ratio"] > 2.0, p.name


def test_reference_fit_recovers_a_noise_free_truth():
    # noise-free, unquantised data of a generated plant: the reference fit must return its truth
    from problems.sopdt import reference_fit

    p = sopdt_problem(2, noise_sd=0.0, resolution=0.0)
    start = {k: v * 1.1 for k, v in p.truth.items() if k in ("gain", "tau1", "tau2", "dead_time", "ambient")}
    fit = reference_fit(p.log, start)
    for key, value in fit["params"].items():
        assert value == pytest.approx(p.truth[key], rel=1e-6), key
    assert fit["mse"] < 1e-12


def test_reference_fit_of_the_real_log_meets_the_issue_target(hotrod_path):
    # issue 3: the SOPDT (ZOH) fit of Hotrod.txt reaches MSE <= 0.195 with dead time in 19.5-21.5 s
    # (measured by this independent fit: 0.193648 at dead time 20.094 s)
    from hotrod_nlp.io import read_log
    from problems.sopdt import reference_fit

    fit = reference_fit(read_log(hotrod_path))
    assert fit["mse"] <= 0.195
    assert 19.5 <= fit["params"]["dead_time"] <= 21.5
