"""Data checks: each id fires on a log built to show it, and none fires on a clean step test.

The synthetic logs are analytic second-order-plus-dead-time step responses
(the Hot Rod's worksheet time constants 45 s and 169 s, gain 3.78 °F/%), so the
ground truth of every case -- where the step is, how long the record runs, what
is clipped or frozen -- is known exactly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hotrod_nlp.diagnosis.checks import CHECK_IDS, SETTLE_TAUS, Check, _smooth, check_log, controller_law
from hotrod_nlp.diagnosis.checks import CLOSED_LOOP_R2
from hotrod_nlp.io import log_from_arrays

TAU = (45.0, 169.5)   # worksheet time constants, s
GAIN = 3.78           # worksheet gain, °F/%


def step_response(t, t_step, cv0, cv1, dead=20.0, pv0=114.0, tau=TAU, gain=GAIN):
    """Analytic SOPDT step response: pv0 + K dcv (1 - (a e^{-s/a} - b e^{-s/b}) / (a - b)), s = t - t_step - dead."""
    s = np.clip(t - t_step - dead, 0.0, None)
    a, b = tau
    return pv0 + gain * (cv1 - cv0) * (1.0 - (a * np.exp(-s / a) - b * np.exp(-s / b)) / (a - b))


def ids(checks):
    return sorted({c.id for c in checks})


def clean_step(n=1318, rounded=True, noise=0.0, seed=0):
    t = np.arange(float(n))
    cv = np.where(t >= 86, 80.0, 10.0)
    pv = step_response(t, 86, 10, 80)
    if noise:
        pv = pv + np.random.default_rng(seed).normal(0, noise, n)
    return log_from_arrays(t, cv, np.round(pv) if rounded else pv, units={"cv": "%", "pv": "°F"})


@pytest.mark.parametrize("log", [clean_step(), clean_step(rounded=False), clean_step(rounded=False, noise=0.3)],
                         ids=["whole_degrees", "exact", "noisy"])
def test_clean_step_test_passes(log):
    assert check_log(log) == ()


def test_hotrod_passes(hotrod_log):
    # the real step test is clean: one 10 -> 80 % step, 1231 s of settling, whole-degree PV
    assert check_log(hotrod_log) == ()


def test_no_excitation():
    t = np.arange(500.0)
    checks = check_log(log_from_arrays(t, np.full(500, 40.0), 114 + 0.1 * np.sin(t / 7)))
    assert ids(checks) == ["no_excitation"]
    assert checks[0].severity == "error"
    assert "nothing to identify" in checks[0].text


def test_step_too_small():
    # a 0.5 % step moves the PV by 3.78 * 0.5 = 1.9 °F: two whole-degree steps, ratio < 10
    t = np.arange(1318.0)
    log = log_from_arrays(t, np.where(t >= 86, 10.5, 10.0), np.round(step_response(t, 86, 10, 10.5)))
    assert ids(check_log(log)) == ["step_too_small"]


def test_step_too_small_not_raised_on_a_long_record_of_short_holds():
    # Truth: the analytic response of a CV square wave (30 <-> 60 % about the starting 45 %, held 300 s) over
    # 60 000 samples swings the PV by ~90 °F, 90 whole-degree steps, far above STEP_NOISE_RATIO = 10.  The
    # old n/50 = 1200-sample smoothing window was two whole periods of the wave and averaged the response
    # away (a false warning on long logs, issue 13); the window is now at most STEP_SMOOTH_MAX_SAMPLES = 200,
    # shorter than the 300-sample holds.
    n, hold = 60_000, 300
    t = np.arange(float(n))
    level = np.where((t // hold) % 2 == 1, 30.0, 60.0)
    cv = np.where(t < hold, 45.0, level)
    pv = np.full(n, 114.0)
    settled = 3000  # samples after a switch beyond which its response is final to e^(-2980/169.5) ~ 2e-8
    for at in range(hold, n, hold):
        move = cv[at] - cv[at - 1]
        pv[at:at + settled] += step_response(t[at:at + settled], float(at), 0.0, move, pv0=0.0)
        pv[at + settled:] += GAIN * move
    assert float(np.ptp(pv[n // 2:])) > 5 * 10.0  # the truth: a response far above 10 whole degrees (5x margin)
    log = log_from_arrays(t, cv, np.round(pv))
    assert "step_too_small" not in ids(check_log(log))


def test_record_too_short_estimated():
    # 200 s after the step is ~1 time constant of the slow pole: far from settled
    t = np.arange(300.0)
    log = log_from_arrays(t, np.where(t >= 100, 80.0, 10.0), np.round(step_response(t, 100, 10, 80)))
    assert ids(check_log(log)) == ["record_too_short"]


def test_record_too_short_with_tau():
    log = clean_step()  # 1231 s after the step
    assert check_log(log, tau=1231.0 / SETTLE_TAUS - 1.0) == ()          # just long enough
    assert ids(check_log(log, tau=1231.0 / SETTLE_TAUS + 1.0)) == ["record_too_short"]


def test_cv_at_limits():
    t = np.arange(1318.0)
    log = log_from_arrays(t, np.where(t >= 86, 100.0, 10.0), np.round(step_response(t, 86, 10, 100)))
    checks = check_log(log)
    assert ids(checks) == ["cv_at_limits"]
    assert "limit 100" in checks[0].text


def test_pv_frozen_partly():
    # the sensor freezes at t = 400 s; a second CV step at t = 700 s gets no response
    t = np.arange(1318.0)
    cv = np.where(t >= 86, 80.0, 10.0) - np.where(t >= 700, 30.0, 0.0)
    pv = np.round(step_response(t, 86, 10, 80))
    pv[400:] = pv[400]
    checks = check_log(log_from_arrays(t, cv, pv))
    assert ids(checks) == ["pv_frozen"]
    assert checks[0].severity == "warning" and "t = 700" in checks[0].text


def test_pv_frozen_whole_record():
    t = np.arange(600.0)
    checks = check_log(log_from_arrays(t, np.where(t >= 86, 80.0, 10.0), np.full(600, 114.0)))
    assert "pv_frozen" in ids(checks)
    assert next(c for c in checks if c.id == "pv_frozen").severity == "error"


@pytest.mark.parametrize("decimals", [2, 0])
def test_compression_steps(decimals):
    # a historian with a 3 °F deadband stores a new value only when the PV has moved more than 3 °F
    t = np.arange(1318.0)
    exact = step_response(t, 86, 10, 80)
    held = np.empty_like(exact)
    last = exact[0]
    for i, value in enumerate(exact):
        if abs(value - last) > 3.0:
            last = value
        held[i] = last
    log = log_from_arrays(t, np.where(t >= 86, 80.0, 10.0), np.round(held, decimals))
    assert ids(check_log(log)) == ["compression_steps"]


def _pi_loop(n=1500, noise=0.5, seed=1, measured_before=False):
    """A discrete PI loop on a first-order heater (gain 3.8, tau 100 s); setpoint 150 -> 250 at t = 200 s."""
    rng = np.random.default_rng(seed)
    pv = np.zeros(n)
    cv = np.zeros(n)
    x, integral, previous = 114.0, 0.0, 114.0
    for i in range(n):
        measured = x + rng.normal(0, noise)
        pv[i] = measured
        error = (250.0 if i > 200 else 150.0) - (previous if measured_before else measured)
        integral += error / 100.0
        cv[i] = np.clip(0.5 * (error + integral), 0, 100)
        previous = measured
        x += (3.8 * cv[i] + 76.0 - x) / 100.0
    return log_from_arrays(np.arange(float(n)), cv, pv)


@pytest.mark.parametrize("measured_before", [False, True], ids=["same_scan", "previous_scan"])
def test_closed_loop(measured_before):
    checks = check_log(_pi_loop(measured_before=measured_before))
    assert "closed_loop" in ids(checks)


def test_open_loop_prbs_not_closed_loop():
    # open-loop random binary CV with measurement noise: the CV never follows the PV
    rng = np.random.default_rng(7)
    n = 1500
    cv = np.where(rng.random(n // 20).repeat(20) > 0.5, 60.0, 40.0)
    cv[-200:] = cv[-201]  # hold the last level so the record settles
    pv = np.empty(n)
    x = 3.8 * 50 + 76.0
    for i in range(n):
        x += (3.8 * cv[max(i - 3, 0)] + 76.0 - x) / 50.0
        pv[i] = x
    log = log_from_arrays(np.arange(float(n)), cv, pv + rng.normal(0, 0.5, n))
    assert check_log(log) == ()


def _slow_cooling_loop(n=2853, h=30.0, seed=3, sp_steps=False, quantum=0.01):
    """A direct-acting PI on a slow cooler sampled at 30 s (the issue's jacket loop, simulated here).

    Plant: PV = 12 + (-0.4 %CV^-1) * (CV - 3.6) through two lags of 40 and 10 min, plus a slow random-walk
    load; PI Kc = -2 %/°C, Ti = 60 min in velocity form, CV clamped to 0..9 %; PV quantised to 0.01 °C.
    Integral action on a 1 h time scale: the CV follows the PV about an hour later.
    """
    rng = np.random.default_rng(seed)
    gain, t1, t2, kc, ti = -0.4, 2400.0, 600.0, -2.0, 3600.0
    sp = np.full(n, 12.0)
    if sp_steps:
        sp[n // 3:] = 12.3
        sp[2 * n // 3:] = 11.9
    x1 = x2 = 12.0
    u, load = 3.6, 0.0
    cv, pv = np.zeros(n), np.zeros(n)
    previous_error = 0.0
    for k in range(n):
        measured = np.round((x2 + rng.normal(0, 0.004)) / quantum) * quantum
        error = sp[k] - measured
        u = float(np.clip(u + kc * (error - previous_error + h / ti * error), 0.0, 9.0))
        previous_error = error
        cv[k], pv[k] = u, measured
        load += rng.normal(0, 0.01)
        x1 += h * (gain * (u - 3.6 + load) + 12.0 - x1) / t1
        x2 += h * (x1 - x2) / t2
    return np.arange(n) * h, cv, pv, sp


@pytest.mark.parametrize("with_sp", [False, True], ids=["no_sp", "sp_column"])
def test_closed_loop_slow_direct_acting_loop(with_sp):
    # truth: the loop is closed by construction (_slow_cooling_loop); the controller law (docs in
    # checks.py) must see it with or without the SP column, and name the action the simulation used
    t, cv, pv, sp = _slow_cooling_loop(sp_steps=with_sp)
    log = log_from_arrays(t, cv, pv, sp=sp if with_sp else None)
    found = [c for c in check_log(log, cv_limits=(0.0, 100.0)) if c.id == "closed_loop"]
    assert len(found) == 1
    assert "direct acting" in found[0].text
    r2, coef, _ = controller_law(cv, pv, sp if with_sp else None)
    # the simulated law is exact up to the clamp and the CV's float rounding: R² > 0.99 (tolerance: the
    # moves at the clamp are left out, the rest is exact to 1e-12)
    assert r2 > 0.99
    # the coefficient of the current error is the simulated PI's a0 = Kc (1 + h/Ti) (1e-6 relative: least
    # squares on an exact law; the later ones are not unique, the CV's own past repeats them)
    assert coef[1] == pytest.approx(-2.0 * (1 + 30.0 / 3600.0), rel=1e-6)


def _pide_logged_slower(seed=3):
    """A direct-acting PID (Kc -2 %/°C, Ti 8 min, Td 1.5 min) updating every 45 s, logged every 30 s (the
    issue's PIDE): simulated on a 15 s grid, the controller every 3 steps, the log every 2."""
    rng = np.random.default_rng(seed)
    n, h = 2 * 2853, 15.0
    x1 = x2 = 12.0
    u, load, e1, e2 = 3.6, 0.0, 0.0, 0.0
    cv, pv = np.zeros(n), np.zeros(n)
    for k in range(n):
        measured = np.round((x2 + rng.normal(0, 0.004)) / 0.01) * 0.01
        if k % 3 == 0:
            e = 12.0 - measured
            u = float(np.clip(u - 2.0 * (e - e1 + 45.0 / 480.0 * e + 90.0 / 45.0 * (e - 2 * e1 + e2)), 0.0, 9.0))
            e1, e2 = e, e1
        cv[k], pv[k] = u, measured
        load += rng.normal(0, 0.005)
        x1 += h * (-0.4 * (u - 3.6 + load) + 12.0 - x1) / 2400.0
        x2 += h * (x1 - x2) / 600.0
    return np.arange(0, n, 2) * h, cv[::2], pv[::2]


def test_closed_loop_controller_slower_than_the_log():
    # truth: closed by construction; the law is no longer exact (updates fall between log samples), its
    # partial R² still clears CLOSED_LOOP_R2 and names the simulated action
    t, cv, pv = _pide_logged_slower()
    r2 = controller_law(cv, pv)[0]
    assert r2 > CLOSED_LOOP_R2
    found = [c for c in check_log(log_from_arrays(t, cv, pv)) if c.id == "closed_loop"]
    assert len(found) == 1 and "direct acting" in found[0].text


def test_open_loop_sine_not_closed_loop():
    # open loop by construction: a sine CV is repeated by the PV's past, but the CV's own past already
    # predicts it, so the partial R² is at chance level ((J + 1) / n = 0.002; bound 0.03 with margin)
    rng = np.random.default_rng(0)
    t = np.arange(3000.0)
    cv = 50 + 20 * np.sin(2 * np.pi * t / 400)
    pv, x = np.zeros(t.size), 0.0
    for i in range(t.size):
        x += (3.8 * cv[max(i - 5, 0)] - x) / 60.0
        pv[i] = x + rng.normal(0, 0.3)
    assert controller_law(cv, pv)[0] < 0.03


def test_open_loop_dense_random_cv_not_closed_loop():
    # open loop: the CV is a random walk the PV never feeds back into (truth by construction); the law
    # explains about (J + 2) / n of the moves' variance, far below CLOSED_LOOP_R2
    rng = np.random.default_rng(11)
    n = 3000
    cv = np.clip(50 + np.cumsum(rng.normal(0, 0.5, n)), 0, 100)
    pv = np.empty(n)
    x = 3.8 * cv[0] + 76.0
    for i in range(n):
        x += (3.8 * cv[max(i - 5, 0)] + 76.0 - x) / 60.0
        pv[i] = x + rng.normal(0, 0.3)
    law = controller_law(cv, pv)
    assert law is not None and law[0] < 0.05   # chance level (J + 2) / n = 0.002, with margin
    assert "closed_loop" not in ids(check_log(log_from_arrays(np.arange(float(n)), cv, pv)))


@pytest.mark.parametrize("seed", [0, 1])
def test_hidden_problems_not_closed_loop(seed):
    # the open-loop hidden-effect problems (problems/hidden.py: staircases and PRBS programs, truth: open loop)
    from problems.hidden import CAUSES, hidden_problem
    for cause in CAUSES:
        assert "closed_loop" not in ids(check_log(hidden_problem(cause, seed).log)), cause


def test_pv_dropouts_check():
    # truth: the log says 5 samples were masked (Log.dropouts, set by the loader); the check counts them
    log = clean_step()
    assert "pv_dropouts" not in ids(check_log(log))
    masked = dataclasses.replace(log, dropouts=5)
    found = [c for c in check_log(masked) if c.id == "pv_dropouts"]
    assert len(found) == 1 and found[0].text.startswith("5 PV sample")


def test_units_implausible_counts():
    # CV logged in raw 12-bit counts (0..4095) instead of percent
    log = clean_step()
    counts = log.with_arrays(cv=log.cv * 40.95)
    checks = check_log(counts)
    assert ids(checks) == ["units_implausible"]
    assert check_log(counts, cv_limits=(0, 4095)) == ()  # with its true limits it is fine


def test_units_implausible_below_absolute_zero():
    log = clean_step()
    cold = log.with_arrays(pv=log.pv - 1000.0)  # units say °F: -886 °F is impossible
    assert ids(check_log(cold)) == ["units_implausible"]


def test_check_ids_and_json():
    check = Check("closed_loop", "warning", "text")
    assert check.to_dict() == {"id": "closed_loop", "severity": "warning", "text": "text"}
    assert check.summary() == "warning: closed_loop: text"
    assert CHECK_IDS == ("no_excitation", "step_too_small", "record_too_short", "cv_at_limits", "pv_frozen",
                         "compression_steps", "closed_loop", "units_implausible", "pv_dropouts")


@settings(max_examples=60, deadline=None)
@given(n=st.integers(3, 80), seed=st.integers(0, 2**16), constant=st.booleans())
def test_checks_never_raise(n, seed, constant):
    rng = np.random.default_rng(seed)
    cv = np.full(n, 5.0) if constant else np.round(rng.uniform(-10, 120, n))
    pv = np.round(rng.normal(100, 5, n), int(rng.integers(0, 3)))
    for check in check_log(log_from_arrays(np.arange(float(n)), cv, pv)):
        assert check.id in CHECK_IDS and check.severity in ("warning", "error")


@pytest.mark.parametrize("n, width", [(1318, 26), (5000, 3), (20000, 400), (50, 50), (10, 11)])
def test_smooth_is_the_moving_average_of_the_convolution(n, width):
    # Truth: np.convolve with a flat kernel of `width` samples, 'valid' part (the former implementation);
    # the cumulative-sum form agrees to rounding, relative 1e-12 of the PV's level
    rng = np.random.default_rng(n)
    pv = np.round(114.0 + np.cumsum(rng.normal(0.0, 0.5, n)))
    expected = pv if width <= 1 or n < width else np.convolve(pv, np.ones(width) / width, mode="valid")
    got = _smooth(pv, width)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.max(np.abs(pv)))
