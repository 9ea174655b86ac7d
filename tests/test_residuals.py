"""Residual tests against analytic truths (white noise, AR(1), rounding, a linear trend)."""

from __future__ import annotations

import numpy as np
import pytest

from hotrod_nlp.diagnosis.residuals import Finding, noise_floor, noise_variance, pv_resolution, residual_findings


def _by_test(findings):
    return {f.test: f for f in findings}


def _record(rng, n=4000, error=None, q=0.0):
    time = np.arange(n, dtype=float)
    cv = np.where((time // 500) % 2 == 0, 20.0, 60.0)
    fitted = 100.0 + 0.01 * time
    pv = fitted + (error if error is not None else 0.3 * rng.standard_normal(n))
    if q:
        pv = q * np.floor(pv / q + 0.5)
    return time, cv, pv, fitted


def test_resolution_detected(rng):
    # a PV logged in half degrees: q = 0.5 exactly; continuous data: 0
    pv = 0.5 * np.round(200 + 20 * rng.standard_normal(3000) / 0.5)
    assert pv_resolution(pv) == pytest.approx(0.5, abs=0)
    assert pv_resolution(200 + rng.standard_normal(3000)) == 0.0


def test_noise_variance_of_white_noise(rng):
    # var(diff(e))/2 = sigma^2 for white e; 20000 samples: relative sd of the estimate ~1.5 %
    e = 0.4 * rng.standard_normal(20000)
    assert noise_variance(e) == pytest.approx(0.16, rel=0.06)


def test_floor_is_quantisation_for_whole_degrees(rng):
    # noise 0.05 °F rounded to whole degrees: the rounding dominates, floor = q^2/12 = 1/12 (Widrow & Kollar)
    time, cv, pv, fitted = _record(rng, error=0.05 * rng.standard_normal(4000), q=1.0)
    floor, q, sigma2 = noise_floor(pv, pv - fitted)
    assert q == 1.0
    assert floor >= 1.0 / 12.0 - 1e-12


def test_white_error_passes(rng):
    time, cv, pv, fitted = _record(rng)
    f = _by_test(residual_findings(time, cv, pv, fitted, lag=50.0))
    assert all(isinstance(x, Finding) for x in f.values())
    # white noise: MSE = floor within sampling error, autocorrelation inside the 99 % bound
    assert f["noise_floor"].verdict == "pass"
    assert f["noise_floor"].statistic == pytest.approx(1.0, rel=0.1)
    assert f["autocorrelation"].verdict == "pass"
    assert f["trend"].verdict == "pass"


def test_ar1_error_fails_autocorrelation(rng):
    # AR(1) with a = 0.98: lag-1 autocorrelation 0.98 (analytic), far above 2.58/sqrt(n)
    n = 4000
    e = np.zeros(n)
    w = 0.3 * rng.standard_normal(n)
    for k in range(1, n):
        e[k] = 0.98 * e[k - 1] + w[k]
    time, cv, pv, fitted = _record(rng, error=e + 0.1 * rng.standard_normal(n))
    f = _by_test(residual_findings(time, cv, pv, fitted, lag=50.0))
    assert f["autocorrelation"].verdict == "fail"
    assert f["autocorrelation"].statistic == pytest.approx(0.98 * e.var() / (e.var() + 0.01), abs=0.05)
    assert f["noise_floor"].verdict == "fail"


def test_linear_drift_is_a_trend(rng):
    # error = 5 °F over the record, linear: R^2 of the time bins ~ 1 - noise share (> 0.9)
    n = 4000
    time = np.arange(n, dtype=float)
    e = 5.0 * (time / n - 0.5) + 0.2 * rng.standard_normal(n)
    t, cv, pv, fitted = _record(rng, error=e)
    f = _by_test(residual_findings(t, cv, pv, fitted, lag=50.0))
    assert f["trend"].verdict == "fail"
    assert f["trend"].statistic > 0.9
