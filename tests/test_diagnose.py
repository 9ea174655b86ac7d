"""The diagnosis must find the effect hidden in virtual-plant logs (problems.hidden) and name none on clean ones.

Truth: the generating plant (problems.plant, SciPy integration, no code shared with the fit) and its
effect parameter.  Targets of issue 4: the right cause, the effect within 20 % of the truth.
The default suite runs one short problem per cause plus a clean one; the full suite (>= 3 per cause,
``-m slow``) reports the hit rate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hotrod_nlp.diagnosis.causes import cause_ids, effect_parameter
from hotrod_nlp.diagnosis.diagnose import (AIC_MARGIN, EXPLAINED_FRACTION, INDISTINGUISHABLE_RATIO, NOT_NEEDED,
                                           diagnose)
from problems.hidden import CAUSES, hidden_problem

EFFECT_RTOL = 0.2  # issue 4 target: effect magnitude within 20 % of the truth

_CACHE: dict = {}
#: Tests reading one cached diagnosis run on one pytest-xdist worker (tests/conftest.py), so it is computed once.
SATURATION_GROUP = pytest.mark.xdist_group("test_diagnose_saturation")
HOTROD_GROUP = pytest.mark.xdist_group("test_diagnose_hotrod")


def _diagnosis(problem, **kw):
    key = (problem.name, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = diagnose(problem.log, **kw)
    return _CACHE[key]


def _effect_error(diagnosis, problem):
    """Relative error of the fitted effect parameter against the plant's truth."""
    cause = problem.cause
    name = effect_parameter(cause)
    cand = diagnosis.candidate(cause)
    truth = problem.truth[name]
    if cause == "extra_lag":
        # lags in series commute: the fit labels the faster sensor-side lag tau3; compare the pair
        fitted = sorted([cand.params["tau2"], cand.params["tau3"]])
        true = sorted([problem.truth["tau2"], truth])
        return max(abs(f - t) / t for f, t in zip(fitted, true))
    return abs(cand.params[name] - truth) / abs(truth)


def _short_problem(cause, seed=0):
    # 1 h at 2 s (1800 samples): random staircase for the static and direction effects, PRBS for the
    # extra lag (a staircase hides it below the noise, see problems.hidden)
    excitation = "prbs" if cause in ("extra_lag",) else "random_staircase"
    return hidden_problem(cause, seed, excitation=excitation, sample_period=2.0, duration=3600.0)


@pytest.mark.parametrize("cause", [pytest.param(c, marks=SATURATION_GROUP) if c == "saturation" else c
                                   for c in CAUSES if c != "none"])
def test_names_the_hidden_cause(cause):
    problem = _short_problem(cause)
    d = _diagnosis(problem, max_fits=2)
    assert d.cause == cause, d.summary()
    # the effect's magnitude, fitted on the shooting machinery, against the plant's truth
    assert _effect_error(d, problem) <= EFFECT_RTOL, d.summary()
    # the gain is measured out of sample and is real: the extension beats the baseline on held-out halves
    assert d.gain["validation_mse_ratio"] < 0.8


def test_clean_sopdt_gives_none():
    problem = _short_problem("none")
    d = _diagnosis(problem, max_fits=2)
    assert d.cause == "none", d.summary()
    # a clean plant's SOPDT error sits at the floor: noise 0.1-0.3 °F plus rounding 1/12 °F^2
    floor = d.noise_floor["floor"]
    assert d.baseline["mse"] < 1.5 * floor
    assert floor == pytest.approx(problem.truth["noise_sd"] ** 2 + 1 / 12, rel=0.35)


@SATURATION_GROUP
def test_json_keys_are_the_issue_interface():
    d = _diagnosis(_short_problem("saturation"), max_fits=2)
    out = json.loads(json.dumps(d.to_dict()))
    assert {"model", "mse"} <= set(out["baseline"])
    assert all(set(f) >= {"test", "statistic", "threshold", "verdict", "text"} for f in out["findings"])
    assert all(set(c) >= {"cause", "mse", "validation_mse", "aic", "params", "stderr"} for c in out["candidates"])
    assert out["cause"] in cause_ids() + ("none",)
    assert set(out["gain"]) >= {"mse_ratio", "validation_mse_ratio", "aic_delta"}
    assert isinstance(out["explanation"], str) and out["explanation"]


@SATURATION_GROUP
def test_validation_stops_at_the_named_cause():
    # truth: the decision names the significant candidate with the lowest AIC (diagnose._decide), so a
    # candidate whose AIC is above a validated significant one's cannot be named whatever its own validation;
    # it is left unvalidated (docs/diagnose.md, "Speed") and says so, unless the data cannot tell it from the
    # named one (MSE within INDISTINGUISHABLE_RATIO).  On this record ambient_drift passes the in-sample gate
    # behind saturation (the thresholds are diagnose's constants, exact comparisons)
    d = _diagnosis(_short_problem("saturation"), max_fits=2)
    named = d.candidate(d.cause)
    skipped = [c for c in d.candidates if c.reason == NOT_NEEDED.format(named=d.cause)]
    assert named is not None and named.validation_mse is not None and skipped
    excess = d.baseline["mse"] - d.noise_floor["floor"]
    for c in skipped:
        assert c.aic > named.aic and c.validation_mse is None and not c.significant
        assert c.mse > INDISTINGUISHABLE_RATIO * named.mse and c.cause not in d.indistinguishable
        assert d.baseline["mse"] - c.mse >= EXPLAINED_FRACTION * excess and c.aic - d.baseline["aic"] < AIC_MARGIN


@pytest.mark.slow
def test_validating_every_candidate_names_the_same_cause():
    # truth: the full validation (every candidate that passes the in-sample gate, the behaviour before issue 13);
    # the named cause, its gain and its validation MSE are the same fits, so they agree to round-off (1e-9)
    problem = _short_problem("saturation")
    lazy = _diagnosis(problem, max_fits=2)
    full = diagnose(problem.log, max_fits=2, validate_all=True)
    assert full.cause == lazy.cause
    for key in ("mse_ratio", "validation_mse_ratio", "aic_delta"):
        assert full.gain[key] == pytest.approx(lazy.gain[key], rel=1e-9)
    assert full.candidate(lazy.cause).validation_mse == pytest.approx(lazy.candidate(lazy.cause).validation_mse,
                                                                       rel=1e-9)
    assert all(c.validation_mse is not None for c in full.candidates if c.reason == "significant")


def _hotrod_diagnosis(log):
    if "hotrod" not in _CACHE:
        _CACHE["hotrod"] = diagnose(log)
    return _CACHE["hotrod"]


@HOTROD_GROUP
def test_real_hotrod_log(hotrod_log):
    d = _hotrod_diagnosis(hotrod_log)
    f = {x.test: x for x in d.findings}
    # the log is whole degrees: q = 1 °F, floor at least q^2/12 = 1/12 °F^2 (issue 4, item 7)
    assert f["resolution"].statistic == 1.0
    assert d.noise_floor["quantisation_variance"] == pytest.approx(1 / 12, rel=1e-12)
    # the SOPDT error is well above that floor and correlated: structure, not noise
    assert f["noise_floor"].verdict == "fail"
    assert d.baseline["mse"] > 1.5 / 12
    assert f["autocorrelation"].verdict == "fail"
    # the best extension nests the SOPDT, so it can only be as good or better; report its gain
    best = min(d.candidates, key=lambda c: c.aic)
    assert best.mse <= d.baseline["mse"] * (1 + 1e-6)
    assert d.gain["mse_ratio"] == pytest.approx(best.mse / d.baseline["mse"], rel=1e-12)
    # one step, no reversals: the diagnosis says what it cannot separate
    assert f["reversals"].verdict == "info"
    assert "single step" in d.explanation.lower()


@HOTROD_GROUP
def test_mirrored_hotrod_gives_the_mirrored_diagnosis(hotrod_log):
    # truth: PV -> 228 - PV is the same process with the gain's sign flipped (issue 11, item 1); the
    # diagnosis runs in the gain-aligned frame (diagnosis.mirror), so it must name the same cause with the
    # same MSE ratio (1e-4: the SOPDT fits of the two logs agree to the IPOPT tolerance, not bit for bit)
    plain = _hotrod_diagnosis(hotrod_log)
    mirrored = diagnose(hotrod_log.with_arrays(pv=228.0 - hotrod_log.pv))
    assert mirrored.cause == plain.cause
    assert mirrored.gain["mse_ratio"] == pytest.approx(plain.gain["mse_ratio"], abs=1e-4)
    assert [c for c, _ in mirrored.ranking] == [c for c, _ in plain.ranking]
    for a, b in zip(mirrored.candidates, plain.candidates):
        assert a.cause == b.cause
        assert a.mse == pytest.approx(b.mse, rel=1e-4)
        # parameters map by unit: gain and drift change sign, ambient mirrors about 228, lags stay (1e-4 rel)
        assert a.params["gain"] == pytest.approx(-b.params["gain"], rel=1e-4)
        assert a.params["ambient"] == pytest.approx(228.0 - b.params["ambient"], rel=1e-4)
        assert a.params["tau1"] == pytest.approx(b.params["tau1"], rel=1e-4)
    drift = mirrored.candidate("ambient_drift")
    if drift is not None:
        assert drift.effect == pytest.approx(-plain.candidate("ambient_drift").effect, rel=1e-3)


def test_load_offset_moves_the_load_by_the_dead_time():
    # by hand: segments of 4 samples at 1 s, levels (0, 2, -1); the fit adds level j to interval k when
    # k // 4 == j; with an integer dead time of 2 samples the CV offset is the interval's load 2 samples on
    from types import SimpleNamespace

    from hotrod_nlp.diagnosis.diagnose import load_offset
    from hotrod_nlp.ident.load import LoadEstimate

    estimate = LoadEstimate(segment_s=4.0, unit="%", steps=(), chosen_by="user", levels=np.array([0.0, 2.0, -1.0]))
    fake = SimpleNamespace(load=estimate, n=12, sample_period=1.0, params={"dead_time": 2.5})
    # per interval k = 0..10: 0 0 0 0 2 2 2 2 -1 -1 -1, the last sample repeats interval 10
    expected = [0, 0, 2, 2, 2, 2, -1, -1, -1, -1, -1, -1]
    np.testing.assert_array_equal(load_offset(fake), expected)
    assert load_offset(SimpleNamespace(load=None)) is None


def test_experiment_levels_in_the_loops_own_cv_range():
    # issue 11 item 8: a valve running at 0-9 % gets no "60-70-80-90 %"; truth: the linear map of 0-100 %
    # onto [0, 9] by hand (60 -> 5.4, 90 -> 8.1); a wide CV range (the Hot Rod's 10-80 %) keeps the text
    from hotrod_nlp.diagnosis.diagnose import SINGLE_STEP_EXPERIMENT, in_loop_range

    text = "steps that end above and below it (e.g. 60-70-80-90 %) and 30->60->30 % moves"
    assert in_loop_range(text, [0.0, 9.0]) == "steps that end above and below it (e.g. 5.4-6.3-7.2-8.1 %) and 2.7->5.4->2.7 % moves"
    assert in_loop_range(SINGLE_STEP_EXPERIMENT, [10.0, 80.0]) == SINGLE_STEP_EXPERIMENT


@pytest.mark.slow
def test_full_hidden_suite_hit_rate():
    from problems.hidden import hidden_suite

    problems = hidden_suite(per_cause=3)
    hits, clean_hits, clean, effect_ok, effects = 0, 0, 0, 0, 0
    lines = []
    for problem in problems:
        d = diagnose(problem.log)
        ok = d.cause == problem.cause
        if problem.cause == "none":
            clean += 1
            clean_hits += ok
        else:
            hits += ok
            if d.candidate(problem.cause) is not None:
                effects += 1
                effect_ok += _effect_error(d, problem) <= EFFECT_RTOL
        lines.append(f"{problem.name}: {d.cause} ({'ok' if ok else 'WRONG'}) {d.seconds:.1f} s")
    n_effect = len(problems) - clean
    print("\n".join(lines))
    print(f"hit rate {hits}/{n_effect}, clean {clean_hits}/{clean}, effect within 20 % {effect_ok}/{effects}")
    assert hits >= 0.9 * n_effect
    assert clean_hits >= 0.9 * clean
    assert effect_ok >= 0.9 * effects


# ----------------------------------------------------------------------------- closed-loop records (issue 11)

def _closed_loop(effect, seed):
    from problems.closed_loop import closed_loop_problem

    key = ("closed_loop", effect, seed)
    if key not in _CACHE:
        problem = closed_loop_problem(effect, seed)
        _CACHE[key] = (problem, diagnose(problem.log))
    return _CACHE[key]


@pytest.mark.slow
def test_closed_loop_load_step_is_not_a_cause():
    # truth: problems.closed_loop (a SIMC PI in automatic, SP staircase, one load step at the plant input,
    # no process defect); issue 11 "Done when": cause none, gain within 5 %, tau1 within 15 %, dead time
    # within 2 samples, and the load reported as its own result
    problem, d = _closed_loop("none", 0)
    truth = problem.truth
    assert d.cause == "none", d.summary()
    p = d.baseline["params"]
    assert abs(p["gain"] - truth["gain"]) <= 0.05 * abs(truth["gain"])
    assert abs(p["tau1"] - truth["tau1"]) <= 0.15 * truth["tau1"]
    assert abs(p["dead_time"] - truth["dead_time"]) <= 2 * truth["sample_period"]
    out = d.to_dict()
    assert out["load"]["steps"], "the load step is reported"
    step = max(out["load"]["steps"], key=lambda s: abs(s["size"]))
    load = truth["loads"][0]
    # the step's time within one load segment of the truth (the fit resolves it inside a segment) and its
    # size within 10 % (the loop's noise through the controller; the fit's own stderr is 2 %)
    assert abs(step["time_s"] - load["time_s"]) <= out["load"]["segment_s"]
    assert step["size"] == pytest.approx(load["size_cv"], rel=0.10)
    # and no extension passes for it: the load is not a cause
    assert not any(c["significant"] for c in out["candidates"])


@pytest.mark.slow
def test_closed_loop_backlash_found_from_the_hunting_loop():
    # truth: problems.closed_loop with a valve play of 3-6 % CV under the PI (the loop hunts); issue 11:
    # diagnose names backlash; the width within 20 % (the issue-4 target for an effect)
    problem, d = _closed_loop("backlash", 0)
    assert d.cause == "backlash", d.summary()
    width = d.candidate("backlash").effect
    assert width == pytest.approx(problem.truth["backlash_width"], rel=EFFECT_RTOL)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_closed_loop_third_lag_is_extra_lag(seed):
    # truth: problems.closed_loop with a third lag of tau2's size under the PI in automatic; issue 11: diagnose
    # names extra_lag; the fitted tau3 (the model labels it the faster sensor-side lag: lags in series
    # commute) within 20 % of the truth's faster one (measured: 8.5 % and 10 % for seeds 0 and 1)
    problem, d = _closed_loop("extra_lag", seed)
    assert d.cause == "extra_lag", d.summary()
    faster = min(problem.truth["tau2"], problem.truth["tau3"])
    assert d.candidate("extra_lag").params["tau3"] == pytest.approx(faster, rel=EFFECT_RTOL)


def test_valve_profile_superposition_is_the_analytic_sopdt_response():
    # truth: the SOPDT's analytic response to a ZOH staircase, ambient + gain (u0 + sum_j du_j S(t - t_j - theta)),
    # S(t) = 1 - (tau1 e^{-t/tau1} - tau2 e^{-t/tau2}) / (tau1 - tau2) (Seborg et al., Process Dynamics and
    # Control, eq. 5-48); the superposition of diagnosis.valve_load must reproduce it for any input.
    # tolerance: 1e-4 of the PV, against the 7.4e-6 the ZOH integrator itself (one RK4 substep of h/tau2 =
    # 0.2) makes here -- superposition adds only rounding (about 1e-13)
    from hotrod_nlp.diagnosis.valve_load import _LinearResponse
    from hotrod_nlp.ident.integrate import simulate_output, substeps_for
    from hotrod_nlp.ident.models import SOPDT

    p = {"gain": 1.5, "tau1": 20.0, "tau2": 5.0, "ambient": 10.0, "dead_time": 3.4}
    h, u = 1.0, np.repeat([40.0, 55.0, 47.0, 47.0, 60.0, 30.0, 35.0, 50.0], 25)
    t = np.arange(u.size) * h
    response = _LinearResponse(lambda x: simulate_output(SOPDT, p, x, h, substeps_for([20.0, 5.0], h)), u.size)

    def unit_step(tau):
        tau = np.maximum(tau, 0.0)
        return 1 - (20.0 * np.exp(-tau / 20.0) - 5.0 * np.exp(-tau / 5.0)) / 15.0

    truth = 10.0 + 1.5 * (u[0] + sum((u[j] - u[j - 1]) * unit_step(t - t[j] - 3.4) for j in range(1, u.size)))
    assert np.max(np.abs(response(u) - truth)) < 1e-4
