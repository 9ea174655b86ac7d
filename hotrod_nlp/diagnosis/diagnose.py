r"""Diagnosis: what the SOPDT gets wrong, the named physical cause, the extended model and its gain.

Steps (``diagnose``):

1. **Baseline.** The SOPDT fit by multiple shooting (:func:`hotrod_nlp.ident.shooting.fit`)
   unless one is given; residual tests on its simulation error
   (:func:`hotrod_nlp.diagnosis.residuals.residual_findings`) and the noise floor
   :math:`\max(\hat\sigma^2, q^2/12)`.
2. **Cheap ranking** (no NLP): every candidate extension of
   :mod:`hotrod_nlp.diagnosis.extensions` is simulated at the baseline parameters for a few
   trial magnitudes of its effect; the baseline error :math:`e` is regressed
   on the baseline's own parameter sensitivities :math:`J` (finite differences)
   plus the effect's signature :math:`d_j = y_\mathrm{ext}(\theta_j) - y_\mathrm{base}`
   (coefficient :math:`\ge 0`, the effect in its physical direction).  The score
   is the smallest remaining fraction :math:`\min_j \|e - [J\,d_j]\beta\|^2/\|e - J\beta_0\|^2`:
   a linearised profile of each extension around the baseline -- one Gauss-Newton
   step, so it costs a few simulations, not a fit.
3. **Full fits** of the ``max_fits`` best-ranked candidates on the shooting
   machinery, started from the baseline (effect at its null value).  The
   backlash is fitted by an outer bounded 1-D search on its width over the
   play-transformed CV, re-solving the cached SOPDT NLP (no rebuild).
4. **Validation.** The record is split in time at its middle; the baseline and
   the candidates that pass the in-sample gate are fitted on one half (the other
   half weighted 0, the same NLP) and their simulation error is measured on the
   other half, and the reverse.  ``validation_mse`` is the mean over the two folds.
5. **Decision** (thresholds are module constants, documented in docs/diagnose.md).
   A candidate is *significant* when all hold:

   * the baseline error is structured: MSE > ``STRUCTURE_FACTOR`` x floor;
   * it converged and explains at least ``EXPLAINED_FRACTION`` of the baseline's
     excess MSE above the floor: :math:`\mathrm{MSE}_b - \mathrm{MSE}_c \ge f\,(\mathrm{MSE}_b - \mathrm{floor})`;
   * out of sample: ``validation_mse`` <= ``VALIDATION_RATIO`` x the baseline's;
   * :math:`\Delta\mathrm{AIC} <` ``AIC_MARGIN`` (AIC :math:`= n \ln(\mathrm{SSE}/n) + 2k`).

   The named cause is the significant candidate with the lowest AIC; ``none``
   when no candidate is significant.  Other converged candidates whose MSE is
   within a factor ``INDISTINGUISHABLE_RATIO`` of the winner's are reported as
   ``indistinguishable``, with the experiment that would separate them.

References: Ljung, *System Identification*, 2nd ed. (1999), ch. 16 (residual
analysis, cross-validation); Akaike (1974), "A new look at the statistical
model identification", IEEE TAC 19; Bates & Watts, *Nonlinear Regression
Analysis* (1988), ch. 2 (Gauss-Newton linearisation, profile curvature).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hotrod_nlp.diagnosis.extensions import EFFECT_PARAMETER, EXTENSIONS, effect_start, play_operator
from hotrod_nlp.ident.integrate import simulate_output, substeps_for
from hotrod_nlp.ident.models import DEAD_TIME, SOPDT
from hotrod_nlp.diagnosis.residuals import STRUCTURE_FACTOR, Finding, noise_floor, residual_findings

__all__ = [
    "ALL",
    "Candidate",
    "Diagnosis",
    "diagnose",
    "rank_candidates",
    "fit_candidate",
    "EXPLAINED_FRACTION",
    "VALIDATION_RATIO",
    "AIC_MARGIN",
    "INDISTINGUISHABLE_RATIO",
    "EXPERIMENTS",
]

#: Every cause id a diagnosis may consider (``none`` is the verdict when none is significant).
ALL = tuple(EFFECT_PARAMETER)
#: A candidate must explain at least this fraction of the baseline's MSE above the noise floor.
EXPLAINED_FRACTION = 0.5
#: ... and its validation MSE must be at most this fraction of the baseline's.
VALIDATION_RATIO = 0.8
#: ... and its AIC must be at least this much below the baseline's.
AIC_MARGIN = -10.0
#: Other candidates whose MSE is within this factor of the winner's cannot be told apart.
INDISTINGUISHABLE_RATIO = 1.25
#: Default number of ranked candidates fitted fully.
MAX_FITS = 3

#: What experiment separates a cause from the others (for ``suggested_experiment``).
EXPERIMENTS = {
    "extra_lag": "a PRBS (or short pulses) clocked near the sensor lag tau2, which shows the response's curvature "
                 "right after each move",
    "nonlinear_loss": "steps at several CV levels (e.g. 20-40-60-80 % and back), each held 4 tau1: a temperature-"
                      "dependent loss also makes the response faster when hot, an actuator curve only changes the "
                      "gain per level",
    "input_nonlinearity": "steps at several CV levels (e.g. 20-40-60-80 % and back), each held 4 tau1: a static "
                          "actuator curve changes the gain per CV level at an unchanged speed of response",
    "saturation": "steps that end above and below the suspected saturation level (e.g. 60-70-80-90 %): a saturated "
                  "actuator gives no PV change for the CV moves above it",
    "backlash": "small moves (3-5 % of CV) right after reversals of direction: a deadband swallows part of each "
                "move after a reversal and none after a move in the same direction",
    "ambient_drift": "a long hold at constant CV, or a return to the first CV level at the end of the record: "
                     "a drift moves the PV with no CV move",
    "asymmetric_dynamics": "up and down moves of the same size at the same levels (e.g. 30->60->30 %): the cooling "
                           "response then has a different time constant from the heating one",
}


# ----------------------------------------------------------------------------- result types


@dataclass(frozen=True, eq=False)
class Candidate:
    """One fitted extension.

    ``cause``, ``mse`` (full record), ``validation_mse`` (mean over the two
    time folds; None when not validated), ``aic``, ``params`` and ``stderr``
    (the effect's parameter included) go to JSON; ``score`` is the cheap
    ranking's remaining error fraction, ``significant`` the decision's verdict.
    """

    cause: str
    mse: float
    validation_mse: float | None
    aic: float
    params: dict
    stderr: dict
    success: bool
    score: float
    significant: bool = False
    reason: str = ""
    fitted: np.ndarray | None = field(default=None, repr=False)
    seconds: float = 0.0
    #: the first validation fold's fit (fitted on the first half only), for plots
    validation_fit: object = field(default=None, repr=False)

    @property
    def effect(self) -> float:
        return self.params[EFFECT_PARAMETER[self.cause]]

    def to_dict(self):
        return {"cause": self.cause, "mse": self.mse, "validation_mse": self.validation_mse, "aic": self.aic,
                "params": dict(self.params), "stderr": dict(self.stderr), "success": self.success,
                "rank_score": self.score, "significant": self.significant, "reason": self.reason,
                "seconds": self.seconds}


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The diagnosis of one log; see :func:`diagnose`.

    JSON keys (:meth:`to_dict`): ``baseline`` {``model``, ``mse``, ...},
    ``findings``, ``candidates``, ``cause``, ``gain`` {``mse_ratio``,
    ``validation_mse_ratio``, ``aic_delta``}, ``explanation``, plus
    ``indistinguishable``, ``suggested_experiment``, ``noise_floor``,
    ``ranking``, ``seconds``.
    """

    baseline: dict
    findings: tuple
    candidates: tuple
    cause: str
    gain: dict
    explanation: str
    indistinguishable: tuple = ()
    suggested_experiment: str = ""
    noise_floor: dict = field(default_factory=dict)
    ranking: tuple = ()
    seconds: float = 0.0
    baseline_fit: object = field(default=None, repr=False)
    #: the baseline fitted on the first half only (the first validation fold), for plots
    baseline_validation_fit: object = field(default=None, repr=False)

    def candidate(self, cause: str) -> Candidate | None:
        return next((c for c in self.candidates if c.cause == cause), None)

    def to_dict(self):
        return {
            "baseline": dict(self.baseline),
            "findings": [f.to_dict() for f in self.findings],
            "candidates": [c.to_dict() for c in self.candidates],
            "cause": self.cause,
            "gain": dict(self.gain),
            "explanation": self.explanation,
            "indistinguishable": list(self.indistinguishable),
            "suggested_experiment": self.suggested_experiment,
            "noise_floor": dict(self.noise_floor),
            "ranking": [{"cause": c, "score": s} for c, s in self.ranking],
            "seconds": self.seconds,
        }

    def summary(self) -> str:
        pu = ""
        lines = [f"diagnosis: cause = {self.cause}"]
        b = self.baseline
        lines.append(f"  baseline {b['model']}: MSE {b['mse']:.4g}, validation MSE {_fmt(b.get('validation_mse'))}, "
                     f"noise floor {self.noise_floor.get('floor', float('nan')):.4g}{pu}")
        lines.append("  findings:")
        lines += [f"    {f.summary()}" for f in self.findings]
        lines.append("  candidates (fitted):")
        for c in self.candidates:
            name = EFFECT_PARAMETER[c.cause]
            se = c.stderr.get(name, float("nan"))
            lines.append(f"    {c.cause:<20} MSE {c.mse:.4g}  validation {_fmt(c.validation_mse)}  AIC {c.aic:.1f}  "
                         f"{name} = {c.params[name]:.4g} ± {_fmt(se)}  {'SIGNIFICANT' if c.significant else ''} {c.reason}")
        g = self.gain
        if g:
            lines.append(f"  gain: MSE ratio {_fmt(g.get('mse_ratio'))}, validation MSE ratio "
                         f"{_fmt(g.get('validation_mse_ratio'))}, AIC delta {_fmt(g.get('aic_delta'))}")
        if self.indistinguishable:
            lines.append(f"  cannot tell apart: {', '.join(self.indistinguishable)}")
        if self.suggested_experiment:
            lines.append(f"  experiment: {self.suggested_experiment}")
        lines.append("  " + self.explanation)
        return "\n".join(lines)


def _fmt(x):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.4g}"


# ----------------------------------------------------------------------------- simulation (no NLP)

def _trials(cause, bp, cv, duration):
    """Trial magnitudes of the effect for the cheap ranking (physically plausible spans)."""
    lo, hi = float(np.min(cv)), float(np.max(cv))
    rise = max(abs(bp["gain"]) * hi, 1.0)
    if cause == "extra_lag":
        return [f * bp["tau2"] for f in (0.3, 0.6, 1.0)]
    if cause == "nonlinear_loss":
        return [f / rise for f in (0.1, 0.25, 0.5)]
    if cause == "input_nonlinearity":
        return [0.6, 0.8, 1.25, 1.6]
    if cause == "saturation":
        return list(np.linspace(lo + 0.3 * (hi - lo), hi - 1.0, 6))
    if cause == "ambient_drift":
        return [10.0 / duration, -10.0 / duration]
    if cause == "asymmetric_dynamics":
        return [f * bp["tau1"] for f in (0.5, 0.7, 1.5, 2.0)]
    if cause == "backlash":
        return [0.03 * (hi - lo) * f for f in (1.0, 2.0, 3.5, 5.0)] if hi > lo else []
    raise KeyError(cause)


def rank_candidates(log, baseline, causes=ALL):
    """Cheap ranking: ``[(cause, score), ...]`` best first; score = remaining error fraction (see module doc)."""
    cv, pv = np.asarray(log.cv, float), np.asarray(log.pv, float)
    h = float(log.sample_period)
    bp = dict(baseline.params)
    sub = substeps_for([bp[k] for k in SOPDT.lag_names], h)
    y0 = simulate_output(SOPDT, bp, cv, h, sub)
    e = pv - baseline.fitted
    # baseline sensitivities by central differences (a Gauss-Newton step absorbs what the SOPDT can refit)
    cols = []
    for name in ("gain", "tau1", "tau2", "ambient", DEAD_TIME):
        step = max(abs(bp[name]) * 1e-3, 1e-3 * h if name == DEAD_TIME else 1e-6)
        up, dn = dict(bp), dict(bp)
        up[name] += step
        dn[name] -= step
        cols.append((simulate_output(SOPDT, up, cv, h, sub) - simulate_output(SOPDT, dn, cv, h, sub)) / (2 * step))
    J = np.column_stack(cols)
    Q, _ = np.linalg.qr(J / np.maximum(np.linalg.norm(J, axis=0), 1e-300))
    e_perp = e - Q @ (Q.T @ e)
    base_sse = float(e_perp @ e_perp) or 1e-300
    duration = float(log.time[-1] - log.time[0]) or 1.0
    ranking = []
    for cause in causes:
        best = 1.0
        for theta in _trials(cause, bp, cv, duration):
            if cause == "backlash":
                y = simulate_output(SOPDT, bp, play_operator(cv, theta), h, sub)
            else:
                model = EXTENSIONS[cause]
                p = {**bp, EFFECT_PARAMETER[cause]: theta}
                y = simulate_output(model, p, cv, h, substeps_for([p[k] for k in model.lag_names if k in p], h))
            d = y - y0
            if not np.all(np.isfinite(d)):
                continue
            d_perp = d - Q @ (Q.T @ d)
            dd = float(d_perp @ d_perp)
            if dd <= 1e-12 * max(1.0, float(d @ d)):
                continue
            coef = float(d_perp @ e_perp) / dd
            if coef <= 0:
                continue
            best = min(best, 1.0 - coef * float(d_perp @ e_perp) / base_sse)
        ranking.append((cause, float(best)))
    ranking.sort(key=lambda cs: cs[1])
    return ranking


# ----------------------------------------------------------------------------- full fits


def _aic(mse, n, k):
    return float(n * math.log(max(mse, 1e-300)) + 2 * k)


def _shifted_log(log, cv):
    from hotrod_nlp.io import log_from_arrays

    return log_from_arrays(log.time, cv, log.pv, names=log.names, units=dict(log.units), source=log.source)


def _fit_backlash(log, start, weights, progress, bounds=None, stderr=True):
    """Outer bounded search on the backlash width; each evaluation re-solves the cached SOPDT NLP."""
    from scipy.optimize import minimize_scalar

    from hotrod_nlp.ident.shooting import fit

    cv = np.asarray(log.cv, float)
    span = float(np.ptp(cv)) or 1.0
    lo, hi = bounds if bounds else (0.0, 0.25 * span)
    cache: dict[float, object] = {}
    warm = {"params": dict(start), "fit": None}

    def evaluate(b):
        b = float(round(b, 6))
        if b not in cache:
            if progress:
                progress(f"fitting backlash: width {b:.3g}")
            # each width re-solves the cached SOPDT NLP warm-started from the previous width's
            # solution (parameters, dead time and states), so a step costs a few IPOPT iterations
            r = fit(_shifted_log(log, play_operator(cv, b)), SOPDT, start=warm["params"], weights=weights,
                    warm=warm["fit"])
            cache[b] = r
            if r.success:
                warm["params"], warm["fit"] = dict(r.params), r
        return cache[b].mse if cache[b].success else float("inf")

    res = minimize_scalar(evaluate, bounds=(lo, hi), method="bounded", options={"xatol": 0.005 * span})
    b_hat = float(round(res.x, 6))
    evaluate(b_hat)
    evaluate(lo)
    best_b = min(cache, key=lambda b: (not cache[b].success, cache[b].mse))
    r = cache[best_b]
    se = float("nan")
    if stderr and r.success:
        # profile curvature: var(b) ~ 2 sigma^2 / (d2 SSE / db2)  (Bates & Watts 1988, sec. 6.1)
        delta = max(0.05 * best_b, 0.05)
        n_fit = int(np.sum(weights > 0)) if weights is not None else log.n
        sse = [evaluate(max(best_b + s * delta, 0.0)) * n_fit for s in (-1, 0, 1)]
        curv = (sse[0] - 2 * sse[1] + sse[2]) / delta**2
        if curv > 0 and best_b - delta >= 0:
            se = math.sqrt(2 * r.sigma**2 / curv)
    params = {**r.params, "backlash_width": best_b}
    stderr_d = {**r.stderr, "backlash_width": se}
    return r, params, stderr_d


def fit_candidate(log, cause, baseline_params, *, weights=None, progress=None):
    """Fit one extension, started from the baseline parameters; returns ``(fit_result, params, stderr)``."""
    from hotrod_nlp.ident.shooting import fit

    if cause == "backlash":
        return _fit_backlash(log, baseline_params, weights, progress, stderr=weights is None)
    model = EXTENSIONS[cause]
    name = EFFECT_PARAMETER[cause]
    start = {**baseline_params, name: effect_start(cause, baseline_params, log.cv)}
    if cause == "extra_lag":
        # split the baseline's sensor lag between the two sensor-side lags (their sum is what the SOPDT saw)
        start["tau2"] = 0.85 * baseline_params["tau2"]
        start[name] = 0.25 * baseline_params["tau2"]
    r = fit(log, model, start=start, weights=weights, progress=progress)
    return r, dict(r.params), dict(r.stderr)


def _validation(log, cause, full_params, progress, full_fit=None):
    """Mean validation MSE over the two time folds (fit on one half, simulate the other).

    Each fold re-solves the full-record fit's NLP with the other half weighted 0, warm-started
    from the full-record solution (``full_fit``) with its integer delay kept (the fraction is
    refitted): the fold fits start next to their optimum instead of from scratch.
    """
    from hotrod_nlp.ident.shooting import fit

    n = log.n
    half = n // 2
    mses, first_fold = [], None
    cv = np.asarray(log.cv, float)
    for fold in (0, 1):
        w = np.zeros(n)
        if fold == 0:
            w[:half] = 1.0
        else:
            w[half:] = 1.0
        fit_part = cv[:half] if fold == 0 else cv[half - 1:]
        if not np.any(np.abs(np.diff(fit_part)) > 1e-9):
            # the half to fit on holds no CV move (e.g. the settled tail of a single step test):
            # nothing in it determines the model, so this fold cannot validate anything
            continue
        if progress:
            progress(f"validating {cause}: fold {fold + 1} of 2")
        warm = {"warm": full_fit, "search_delay": False} if full_fit is not None else {}
        if cause == "sopdt":
            r = fit(log, SOPDT, start=full_params, weights=w, **warm)
            resid, ok = r.residuals, r.success
        elif cause == "backlash":
            # the width is held at its full-record value and the SOPDT refitted per fold: one NLP solve per
            # fold instead of a whole outer search (a documented shortcut: 1 of 6 parameters not refitted)
            b = full_params["backlash_width"]
            r = fit(_shifted_log(log, play_operator(np.asarray(log.cv, float), b)), SOPDT, start=full_params,
                    weights=w, **warm)
            resid, ok = r.residuals, r.success
        else:
            r = fit(log, EXTENSIONS[cause], start=full_params, weights=w, **warm)
            resid, ok = r.residuals, r.success
        if not ok:
            return float("inf"), first_fold
        if fold == 0:
            first_fold = r
        mses.append(float(np.mean(resid[w == 0] ** 2)))
    return (float(np.mean(mses)) if mses else None), first_fold


# ----------------------------------------------------------------------------- the diagnosis


def diagnose(log, *, baseline=None, causes=ALL, progress: Callable[[str], None] | None = None,
             max_fits: int = MAX_FITS, validate: bool = True) -> Diagnosis:
    """Diagnose a log: residual findings, ranked and fitted extensions, the named cause and its gain.

    Parameters
    ----------
    log : hotrod_nlp.io.Log
    baseline : FitResult, optional
        The SOPDT fit of ``log``; fitted here when not given.
    causes : iterable of str
        Cause ids to consider (default every one in :data:`ALL`).
    progress : callable, optional
        Called with one line of text per step (the CLI prints it on stderr).
    max_fits : int
        How many of the best-ranked candidates are fitted fully.
    validate : bool
        Run the two-fold time validation (without it no cause can be named).

    Returns
    -------
    Diagnosis
    """
    from hotrod_nlp.errors import OptionError
    from hotrod_nlp.ident.shooting import fit

    t0 = _time.perf_counter()
    causes = tuple(causes)
    unknown = [c for c in causes if c not in EFFECT_PARAMETER]
    if unknown:
        raise OptionError(f"unknown cause id(s) {', '.join(unknown)}; choose from {', '.join(ALL)}")
    say = progress or (lambda msg: None)
    if baseline is None:
        say("fitting the baseline SOPDT")
        baseline = fit(log, SOPDT, progress=progress)
    n = log.n
    bp = dict(baseline.params)
    units = dict(getattr(log, "units", {}) or {})
    lag = bp.get("tau1", 0.0) + bp.get("tau2", 0.0)
    findings = tuple(residual_findings(log.time, log.cv, log.pv, baseline.fitted, dead_time=bp[DEAD_TIME],
                                       lag=lag, units=units))
    floor, q, sigma2 = noise_floor(log.pv, baseline.residuals)
    mse_b = float(baseline.mse)
    k_b = len(SOPDT.parameters) + 1
    aic_b = _aic(mse_b, n, k_b)
    structured = mse_b > STRUCTURE_FACTOR * floor
    excess = mse_b - floor

    say("ranking candidate extensions (linearised, no fit)")
    ranking = tuple(rank_candidates(log, baseline, causes)) if causes else ()
    to_fit = [c for c, _ in ranking[:max_fits]]
    scores = dict(ranking)

    fitted = []
    for cause in to_fit:
        say(f"fitting candidate {cause}")
        t_c = _time.perf_counter()
        r, params, stderr = fit_candidate(log, cause, bp, progress=progress)
        k = k_b + 1
        fitted.append(dict(cause=cause, fit=r, params=params, stderr=stderr, mse=float(r.mse),
                           aic=_aic(float(r.mse), n, k), success=bool(r.success),
                           seconds=_time.perf_counter() - t_c))

    # in-sample gate before the (costly) validation
    for c in fitted:
        reasons = []
        if not c["success"]:
            reasons.append("fit did not converge")
        if not structured:
            reasons.append("baseline already at the noise floor")
        elif mse_b - c["mse"] < EXPLAINED_FRACTION * excess:
            reasons.append(f"explains {(mse_b - c['mse']) / excess:.0%} of the excess error (< {EXPLAINED_FRACTION:.0%})")
        if c["aic"] - aic_b >= AIC_MARGIN:
            reasons.append(f"AIC delta {c['aic'] - aic_b:.1f} not below {AIC_MARGIN:g}")
        c["reasons"] = reasons

    val_b = val_fit_b = None
    if validate and any(not c["reasons"] for c in fitted):
        val_b, val_fit_b = _validation(log, "sopdt", bp, progress,
                                       full_fit=baseline if baseline.model is SOPDT else None)
        for c in fitted:
            if not c["reasons"]:
                c["validation_mse"], c["validation_fit"] = (
                    _validation(log, c["cause"], c["params"], progress, full_fit=c["fit"])
                    if val_b is not None else (None, None))
                if val_b is None or c["validation_mse"] is None:
                    c["reasons"].append("not validated: neither half of the record has a CV move to fit on")
                elif not c["validation_mse"] <= VALIDATION_RATIO * val_b:
                    c["reasons"].append(f"validation MSE ratio {c['validation_mse'] / val_b:.3g} "
                                        f"> {VALIDATION_RATIO:g}")
    candidates = []
    for c in fitted:
        significant = not c["reasons"] and validate
        candidates.append(Candidate(
            cause=c["cause"], mse=c["mse"], validation_mse=c.get("validation_mse"), aic=c["aic"],
            params=c["params"], stderr=c["stderr"], success=c["success"], score=scores[c["cause"]],
            significant=significant, reason="; ".join(c["reasons"]) if c["reasons"] else "significant",
            fitted=np.asarray(c["fit"].fitted), seconds=c["seconds"], validation_fit=c.get("validation_fit")))
    significant = sorted((c for c in candidates if c.significant), key=lambda c: c.aic)
    best_any = min(candidates, key=lambda c: c.aic) if candidates else None
    cause = significant[0].cause if significant else "none"
    winner = significant[0] if significant else best_any
    gain = {}
    if winner is not None:
        gain = {"mse_ratio": winner.mse / mse_b if mse_b > 0 else float("nan"),
                "validation_mse_ratio": (winner.validation_mse / val_b
                                         if winner.validation_mse is not None and val_b else None),
                "aic_delta": winner.aic - aic_b, "of": winner.cause}
    indist = ()
    if winner is not None and structured:
        indist = tuple(c.cause for c in sorted(candidates, key=lambda c: c.aic)
                       if c is not winner and c.success and c.mse <= INDISTINGUISHABLE_RATIO * winner.mse)
    experiment = ""
    if indist:
        # the experiment that separates the best candidate (named or not) from its closest rival
        experiment = " / ".join(EXPERIMENTS[c] for c in (winner.cause,) + indist[:1])
    elif not structured:
        experiment = ""
    moves = int(np.count_nonzero(np.abs(np.diff(np.asarray(log.cv, float))) > 1e-9))
    single_step = moves <= 1
    if single_step and winner is not None:
        # one step shows one steady-state gain and one transient: static curves and losses look alike
        static = [c for c in ("input_nonlinearity", "nonlinear_loss", "saturation") if c in causes]
        others = tuple(c for c in static if c != (winner.cause if winner else None))
        if winner.cause in static:
            indist = tuple(dict.fromkeys(indist + others))
        experiment = EXPERIMENTS["nonlinear_loss"].replace("a temperature-", "one step shows a single gain; a "
                                                           "temperature-") + "; and reversals for backlash / asymmetry"

    explanation = _explain(cause, winner, significant, structured, mse_b, floor, q, val_b, indist, single_step,
                           findings, units)
    baseline_d = {"model": baseline.model.name, "mse": mse_b, "validation_mse": val_b, "aic": aic_b,
                  "params": bp, "stderr": dict(baseline.stderr), "success": bool(baseline.success)}
    return Diagnosis(
        baseline=baseline_d, findings=findings, candidates=tuple(candidates), cause=cause, gain=gain,
        explanation=explanation, indistinguishable=indist, suggested_experiment=experiment,
        noise_floor={"floor": floor, "resolution": q, "quantisation_variance": q * q / 12.0, "noise_variance": sigma2,
                     "mse_over_floor": mse_b / floor if floor > 0 else None},
        ranking=ranking, seconds=_time.perf_counter() - t0, baseline_fit=baseline,
        baseline_validation_fit=val_fit_b)


def _explain(cause, winner, significant, structured, mse_b, floor, q, val_b, indist, single_step, findings, units):
    pu = units.get("pv") or ""
    pu2 = f"{pu}²" if pu else ""  # squared unit, or nothing when the log states none
    failed = [f.test for f in findings if f.verdict == "fail"]
    parts = []
    if not structured:
        parts.append(f"The SOPDT explains the data down to the noise floor (MSE {mse_b:.3g} {pu2} vs floor "
                     f"{floor:.3g} {pu2}): no cause is named.")
    else:
        parts.append(f"The SOPDT's simulation error is {mse_b / floor:.3g} x the noise floor "
                     f"({mse_b:.3g} vs {floor:.3g} {pu2}"
                     + (f", q = {q:g} {pu} gives q²/12 = {q * q / 12:.3g}" if q > 0 else "") + ")"
                     + (f"; residual tests failing: {', '.join(failed)}." if failed else "."))
    if cause != "none" and winner is not None:
        name = EFFECT_PARAMETER[cause]
        se = winner.stderr.get(name, float("nan"))
        parts.append(f"Cause: {cause} ({name} = {winner.params[name]:.4g}"
                     + (f" ± {se:.2g}" if np.isfinite(se) else "") + f"); it cuts the MSE to {winner.mse:.3g} "
                     f"({winner.mse / mse_b:.1%} of the baseline) and the validation MSE on held-out halves "
                     f"from {val_b:.3g} to {winner.validation_mse:.3g}.")
    elif structured and winner is not None:
        parts.append(f"The best extension, {winner.cause}, does not pass the significance rule "
                     f"({winner.reason}), so the cause is none of the modelled ones.")
    if indist:
        parts.append(f"The data cannot tell {cause if cause != 'none' else winner.cause} apart from "
                     f"{', '.join(indist)}.")
    if single_step:
        parts.append("A single step shows one gain and one transient: it cannot separate an actuator curve from "
                     "a temperature-dependent loss or saturation, nor show backlash or asymmetric dynamics "
                     "(no reversals).")
    return " ".join(parts)
