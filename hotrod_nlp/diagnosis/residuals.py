r"""Tests on the simulation error of a fitted model: what does it get wrong?

Every test works on the *simulation* error :math:`e_k = \mathrm{PV}_k - \hat y_k`
(the model driven by the CV alone, never by past PV), because a one-step
predictor hides slow model error behind its PV feedback.  Each returns a
:class:`Finding` with its statistic, its threshold, a verdict and one line in
words.

Noise floor.  A PV logged in steps of ``q`` carries rounding error uniform on
:math:`[-q/2, q/2]`, variance :math:`q^2/12` (Widrow & Kollár, *Quantization
Noise*, 2008, ch. 4); no model can get below it.  The white part of the error
is estimated from first differences, :math:`\hat\sigma^2 = \mathrm{var}(\Delta e)/2`,
which removes the slow model error (it is smooth at the sample rate) and keeps
the white measurement noise and rounding.  The floor used by the diagnosis is
:math:`\max(\hat\sigma^2, q^2/12)`.

Correlation bounds.  Under the null of a white error the sample autocorrelation
at a lag has standard deviation :math:`1/\sqrt n`.  The cross-correlation of the
error with the CV moves uses Bartlett's formula
:math:`\mathrm{var}\,\hat r_{eu}(k) \approx \frac1n \sum_j \rho_{ee}(j)\rho_{uu}(j)`,
i.e. an effective sample count :math:`n_\mathrm{eff} = n / \sum_j \rho_{ee}(j)\rho_{uu}(j)`
(Box & Jenkins, *Time Series Analysis*, 1976, sec. 11.1; Ljung, *System
Identification*, 2nd ed., sec. 16.6).  The statistic is the largest value over
``L`` lags, so the bound is Bonferroni-corrected: the two-sided
:math:`1 - 0.01/L` normal quantile (99 % for the whole test, not per lag).

Structure against a variable (PV level, CV level, heating/cooling, time) is
measured as the fraction :math:`R^2` of the error's variance explained by the
means of the error in bins of that variable; a model that is right has bin means
at zero (:math:`R^2 \approx 0`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Finding",
    "pv_resolution",
    "noise_variance",
    "noise_floor",
    "residual_findings",
    "STRUCTURE_FACTOR",
    "R2_THRESHOLD",
    "Z99",
]

#: MSE above this multiple of the noise floor: the error has structure the model misses.
STRUCTURE_FACTOR = 1.5
#: Fraction of the error variance explained by a variable above which it is reported as structure.
R2_THRESHOLD = 0.2
#: Two-sided 99 % normal quantile used for the correlation bounds.
Z99 = 2.576
_BINS = 6


@dataclass(frozen=True)
class Finding:
    """One residual test: ``test`` id, ``statistic``, ``threshold``, ``verdict`` ("pass", "fail" or "info"), ``text``."""

    test: str
    statistic: float
    threshold: float
    verdict: str
    text: str

    def to_dict(self):
        return {"test": self.test, "statistic": self.statistic, "threshold": self.threshold,
                "verdict": self.verdict, "text": self.text}

    def summary(self) -> str:
        return f"[{self.verdict:>4}] {self.test}: {self.text}"


def pv_resolution(pv) -> float:
    """The PV's logging resolution q, detected from the data (0 when it looks continuous).

    q is the smallest spacing between distinct PV values, accepted when (almost)
    every value is an integer multiple of it (a PLC logging whole degrees gives q = 1).
    """
    values = np.unique(np.asarray(pv, float))
    if values.size < 3:
        return 0.0
    gaps = np.diff(values)
    q = float(np.min(gaps[gaps > 1e-12])) if np.any(gaps > 1e-12) else 0.0
    if q <= 0:
        return 0.0
    ratio = values / q
    on_grid = np.abs(ratio - np.round(ratio)) < 1e-6 * np.maximum(1.0, np.abs(ratio))
    # continuous data have few distinct values on any grid of their smallest gap
    return q if on_grid.mean() > 0.99 and values.size < 0.5 * len(pv) else 0.0


def noise_variance(residuals) -> float:
    """White-noise variance of the error, var(diff(e)) / 2 (robust: from the median absolute deviation)."""
    d = np.diff(np.asarray(residuals, float))
    if d.size < 2:
        return float("nan")
    # the MAD is blind to the few large jumps where the model error moves fast
    mad = float(np.median(np.abs(d - np.median(d))))
    robust = (1.4826 * mad) ** 2 / 2.0
    plain = float(np.var(d)) / 2.0
    # rounding noise on a whole-degree PV makes diff(e) take few values, so the MAD can be 0: use the plain estimate
    return plain if robust == 0.0 else min(robust, plain)


def noise_floor(pv, residuals) -> tuple[float, float, float]:
    """``(floor, q, sigma2)``: the floor max(sigma2, q^2/12), the resolution q and the noise estimate sigma2."""
    q = pv_resolution(pv)
    sigma2 = noise_variance(residuals)
    return max(sigma2, q * q / 12.0), q, sigma2


def _max_bound(lags: int) -> float:
    """Normal quantile for the largest of ``lags`` correlations at 99 % overall (Bonferroni)."""
    from statistics import NormalDist

    return NormalDist().inv_cdf(1.0 - 0.01 / (2.0 * max(lags, 1)))


def _acf(x, max_lag):
    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    denom = float(np.dot(x, x)) or 1.0
    return np.array([float(np.dot(x[: n - k], x[k:])) / denom for k in range(max_lag + 1)])


def _binned_r2(e, variable, bins=_BINS):
    """Fraction of var(e) explained by bin means of e over quantile bins of ``variable``, and the bin means."""
    v = np.asarray(variable, float)
    edges = np.unique(np.quantile(v, np.linspace(0, 1, bins + 1)))
    if edges.size < 3:
        return 0.0, np.zeros(0), np.zeros(0)
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, edges.size - 2)
    means = np.array([e[idx == b].mean() if np.any(idx == b) else 0.0 for b in range(edges.size - 1)])
    centres = np.array([v[idx == b].mean() if np.any(idx == b) else 0.0 for b in range(edges.size - 1)])
    total = float(np.sum(e**2)) or 1.0
    explained = float(sum(np.sum(idx == b) * means[b] ** 2 for b in range(means.size)))
    return explained / total, centres, means


def residual_findings(time, cv, pv, fitted, *, dead_time=0.0, lag=None, units=None) -> list[Finding]:
    r"""All residual tests on the simulation error ``pv - fitted``.

    Parameters
    ----------
    time, cv, pv, fitted : array_like
        The record and the model's simulated PV.
    dead_time : float
        The fitted dead time (the CV is shifted by it before comparing with the error).
    lag : float, optional
        The dominant time constant (sets the correlation horizon); default 1/20 of the record.
    units : dict, optional
        ``{"pv": "°F", "cv": "%", "time": "s"}`` for the texts.

    Returns
    -------
    list of Finding
        Test ids: ``resolution``, ``noise``, ``noise_floor``, ``autocorrelation``,
        ``cross_correlation``, ``pv_level``, ``cv_level``, ``direction``,
        ``reversals``, ``trend``.
    """
    time, cv, pv, fitted = (np.asarray(a, float) for a in (time, cv, pv, fitted))
    # a unit the log does not state (None) prints as nothing
    units = {k: (units or {}).get(k) or "" for k in ("pv", "cv", "time")}
    pu, cu, tu = units["pv"], units["cv"], units["time"]
    e = pv - fitted
    n = e.size
    h = float(np.median(np.diff(time))) if n > 1 else 1.0
    mse = float(np.mean(e**2))
    floor, q, sigma2 = noise_floor(pv, e)
    out: list[Finding] = []

    q_floor = q * q / 12.0
    out.append(Finding("resolution", q, 0.0, "info",
                       f"PV logged in steps of {q:g} {pu}: rounding alone adds variance q²/12 = {q_floor:.4g} {pu}²"
                       if q > 0 else "PV looks continuous (no logging resolution detected)"))
    out.append(Finding("noise", sigma2, q_floor, "info",
                       f"white measurement noise (from first differences of the error) ≈ {sigma2:.4g} {pu}² "
                       f"(sd {math.sqrt(max(sigma2, 0)):.3g} {pu}); the floor no model can beat is {floor:.4g} {pu}²"))
    ratio = mse / floor if floor > 0 else float("inf")
    structured = ratio > STRUCTURE_FACTOR
    out.append(Finding("noise_floor", ratio, STRUCTURE_FACTOR, "fail" if structured else "pass",
                       f"simulation MSE {mse:.4g} {pu}² is {ratio:.3g} x the noise floor {floor:.4g} {pu}²: "
                       + ("the error has structure the model does not explain" if structured
                          else "the model explains the data down to the noise")))

    horizon = lag if lag and lag > 0 else (time[-1] - time[0]) / 20.0
    max_lag = int(min(max(3, round(horizon / h)), n // 4))
    rho = _acf(e, max_lag)
    bound = _max_bound(max_lag) / math.sqrt(n)
    stat = float(np.max(np.abs(rho[1:]))) if max_lag >= 1 else 0.0
    # correlation time of the error: the lag where the autocorrelation first drops below 1/e
    below = np.flatnonzero(rho < math.exp(-1))
    corr_time = (below[0] if below.size else max_lag) * h
    out.append(Finding("autocorrelation", stat, bound, "fail" if stat > bound else "pass",
                       f"largest error autocorrelation over lags 1-{max_lag} is {stat:.3f} (99 % white bound "
                       f"{bound:.3f}, Bonferroni over the lags); the error stays correlated for ~{corr_time:.4g} {tu}"
                       + (": slow, systematic model error" if stat > bound else "")))

    # cross-correlation with past CV moves (delayed by the dead time)
    shift = int(round(dead_time / h))
    du = np.diff(cv, prepend=cv[0])
    du = np.concatenate([np.zeros(min(shift, n)), du[: n - min(shift, n)]])
    if np.any(du != 0):
        ec, uc = e - e.mean(), du - du.mean()
        scale = math.sqrt(float(np.dot(ec, ec)) * float(np.dot(uc, uc))) or 1.0
        ccf = np.array([float(np.dot(ec[k:], uc[: n - k])) / scale for k in range(max_lag + 1)])
        rho_u = _acf(du, max_lag)
        bartlett = 1.0 + 2.0 * float(np.sum(rho[1:] * rho_u[1:]))
        n_eff = n / max(bartlett, 1e-9)
        bound_u = _max_bound(max_lag + 1) / math.sqrt(max(n_eff, 1.0))
        kmax = int(np.argmax(np.abs(ccf)))
        stat_u = float(abs(ccf[kmax]))
        out.append(Finding("cross_correlation", stat_u, bound_u, "fail" if stat_u > bound_u else "pass",
                           f"error vs past CV moves: largest cross-correlation {stat_u:.3f} at {kmax * h:.4g} {tu} "
                           f"after the delayed move (99 % bound {bound_u:.3f}, effective n {n_eff:.0f})"
                           + (": the response to CV moves has the wrong shape (unmodelled dynamics or gain)"
                              if stat_u > bound_u else "")))

    def level_test(test, variable, what, unit):
        r2, centres, means = _binned_r2(e, variable)
        fail = r2 > R2_THRESHOLD and structured
        if means.size:
            lo, hi = int(np.argmin(means)), int(np.argmax(means))
            detail = (f"mean error from {means[lo]:+.3g} {pu} (near {centres[lo]:.4g} {unit}) to "
                      f"{means[hi]:+.3g} {pu} (near {centres[hi]:.4g} {unit})")
        else:
            detail = "the variable does not vary"
        out.append(Finding(test, r2, R2_THRESHOLD, "fail" if fail else "pass",
                           f"error vs {what}: {r2:.0%} of its variance follows the level; {detail}"
                           + ("; the gain or losses depend on the operating point" if fail and test != "trend" else "")))

    level_test("pv_level", fitted, "PV level", pu)
    cv_delayed = np.concatenate([np.full(min(shift, n), cv[0]), cv[: n - min(shift, n)]])
    level_test("cv_level", cv_delayed, "CV level", cu)

    # heating vs cooling, from the direction of the simulated PV
    slope = np.gradient(fitted, time)
    moving = np.abs(slope) > 1e-3 * (np.ptp(fitted) / max(time[-1] - time[0], h))
    direction = np.sign(slope) * moving
    heat, cool = direction > 0, direction < 0
    if heat.any() and cool.any():
        m_h, m_c = float(e[heat].mean()), float(e[cool].mean())
        r2 = float((heat.sum() * m_h**2 + cool.sum() * m_c**2) / (np.sum(e**2) or 1.0))
        fail = r2 > R2_THRESHOLD and structured
        out.append(Finding("direction", r2, R2_THRESHOLD, "fail" if fail else "pass",
                           f"error while heating {m_h:+.3g} {pu}, while cooling {m_c:+.3g} {pu} "
                           f"({r2:.0%} of the error variance)"
                           + ("; the response differs with direction (asymmetric dynamics)" if fail else "")))
    else:
        out.append(Finding("direction", 0.0, R2_THRESHOLD, "info",
                           "the record only heats (or only cools): direction-dependent dynamics cannot be tested"))

    # after CV reversals vs after moves that continue in the same direction: error signed by the move
    moves = np.flatnonzero(np.abs(np.diff(cv)) > 1e-9) + 1
    window = max(1, int(round((horizon if horizon else 60.0) / h)))
    if moves.size >= 3:
        signs = np.sign(cv[moves] - cv[moves - 1])
        signed = []
        for j in range(1, moves.size):
            a = moves[j] + shift
            b = min(a + window, n, (moves[j + 1] + shift) if j + 1 < moves.size else n)
            if b > a:
                signed.append((signs[j] != signs[j - 1], float(np.mean(e[a:b]) * signs[j])))
        rev = [s for r, s in signed if r]
        cont = [s for r, s in signed if not r]
        if rev:
            m_r = float(np.mean(rev))
            m_n = float(np.mean(cont)) if cont else 0.0
            rms = math.sqrt(mse) or 1.0
            stat = (m_n - m_r) / rms
            fail = stat > 0.5 and structured
            out.append(Finding("reversals", stat, 0.5, "fail" if fail else "pass",
                               f"after {len(rev)} CV reversals the error (signed by the move) averages {m_r:+.3g} {pu}, "
                               f"after {len(cont)} same-direction moves {m_n:+.3g} {pu}"
                               + ("; moves after a reversal fall short: backlash / deadband in the actuator" if fail else "")))
        else:
            out.append(Finding("reversals", 0.0, 0.5, "info", "no CV reversals in the record: backlash cannot be tested"))
    else:
        out.append(Finding("reversals", 0.0, 0.5, "info",
                           f"{moves.size} CV move(s) only: no reversals, so backlash and hysteresis cannot be tested"))

    level_test("trend", time, "time", tu)
    return out
