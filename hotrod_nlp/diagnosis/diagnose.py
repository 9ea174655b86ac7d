r"""Diagnosis: what the SOPDT gets wrong, the named physical cause, the extended model and its gain.

Steps (``diagnose``):

1. **Baseline.** The SOPDT fit by multiple shooting (:func:`hotrod_nlp.ident.shooting.fit`)
   unless one is given; residual tests on its simulation error
   (:func:`hotrod_nlp.diagnosis.residuals.residual_findings`) and the noise floor
   :math:`\max(\hat\sigma^2, q^2/12)`.
2. **Cheap ranking** (no NLP, :mod:`hotrod_nlp.diagnosis.ranking`): every registered cause
   (:mod:`hotrod_nlp.diagnosis.causes`) is scored by a linearised profile of its extension
   around the baseline -- one Gauss-Newton step, so it costs a few simulations, not a fit.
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

import inspect
import math
import re
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hotrod_nlp.diagnosis.causes import NO_OPTIONS, FitOptions, cause_ids, get
from hotrod_nlp.diagnosis.checks import check_log
from hotrod_nlp.diagnosis.mirror import gain_sign, mirror_fit, mirror_log, mirror_params
from hotrod_nlp.diagnosis.noise import noise_floor
from hotrod_nlp.diagnosis.ranking import rank_candidates
from hotrod_nlp.diagnosis.residuals import STRUCTURE_FACTOR, fit_findings
from hotrod_nlp.diagnosis.reuse import FitMemo
from hotrod_nlp.diagnosis.validation import validate_baseline, validate_cause
from hotrod_nlp.diagnosis.valve_load import valve_with_load
from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident.models import DEAD_TIME, SOPDT
from hotrod_nlp.ident.shooting import fit

__all__ = [
    "CauseCandidate",
    "Diagnosis",
    "diagnose",
    "rank_candidates",
    "fit_candidate",
    "load_offset",
    "in_loop_range",
    "WIDE_CV_SPAN",
    "EXPLAINED_FRACTION",
    "VALIDATION_RATIO",
    "STATISTICAL_STRUCTURE_FACTOR",
    "AIC_MARGIN",
    "INDISTINGUISHABLE_RATIO",
    "MAX_FITS",
    "SINGLE_STEP_EXPERIMENT",
    "NOT_NEEDED",
]

#: A candidate must explain at least this fraction of the baseline's MSE above the noise floor.
EXPLAINED_FRACTION = 0.5
#: ... and its validation MSE must be at most this fraction of the baseline's.
VALIDATION_RATIO = 0.8
#: ... and its AIC must be at least this much below the baseline's.
AIC_MARGIN = -10.0
#: A baseline whose error is correlated (the autocorrelation test fails) is structured from this multiple
#: of the noise floor on (STRUCTURE_FACTOR otherwise): a third lag under a loop in automatic leaves 1.2 x
#: the floor on 3900 samples with a correlated error and an AIC gain of 790 (closed_loop_problem extra_lag 0).
STATISTICAL_STRUCTURE_FACTOR = 1.1
#: Closed loop: a candidate whose fit with the baseline's load held explains less than this share of the
#: baseline's excess error is not refitted jointly with its own load (the refit cannot bring it to the
#: EXPLAINED_FRACTION it would need; it saves a load fit per hopeless candidate).
JOINT_REFIT_FRACTION = 0.1
#: Other candidates whose MSE is within this factor of the winner's cannot be told apart.
INDISTINGUISHABLE_RATIO = 1.25
#: Default number of ranked candidates fitted fully.
MAX_FITS = 3
#: A CV difference larger than this is a move.
MOVE_TOLERANCE = 1e-9
#: The reason of a candidate that passed the in-sample gate but was not validated: a candidate with a
#: lower AIC passed validation, so it is the named cause whatever this one's validation would say, and this
#: one's MSE is not within INDISTINGUISHABLE_RATIO of it (``diagnose(validate_all=True)`` validates it anyway).
NOT_NEEDED = "not validated: {named} passes with a lower AIC and is named"
#: A CV that spans at least this (% of output) keeps the experiment texts' 0-100 % levels; a narrower one gets
#: them mapped onto its own range (:func:`in_loop_range`).
WIDE_CV_SPAN = 50.0
#: A run of CV levels in an experiment text: "20-40-60-80 %", "30->60->30 %", "60-70-80-90 %".
_LEVEL_RUN = re.compile(r"\d+(?:\.\d+)?(?:\s*-+>?\s*\d+(?:\.\d+)?)+\s*%")
#: What to do when the record is a single step: it shows one gain and one transient.
SINGLE_STEP_EXPERIMENT = ("steps at several CV levels (e.g. 20-40-60-80 % and back), each held 4 tau1: one step "
                          "shows a single gain; a temperature-dependent loss also makes the response faster when hot, "
                          "an actuator curve only changes the gain per level; and reversals for backlash / asymmetry")


# ----------------------------------------------------------------------------- result types


@dataclass(frozen=True, eq=False)
class CauseCandidate:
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
    def effect_name(self) -> str:
        return get(self.cause).effect_name

    @property
    def effect(self) -> float:
        return self.params[self.effect_name]

    def to_dict(self):
        return {"cause": self.cause, "mse": self.mse, "validation_mse": self.validation_mse, "aic": self.aic,
                "params": dict(self.params), "stderr": dict(self.stderr), "success": self.success,
                "rank_score": self.score, "significant": self.significant, "reason": self.reason,
                "seconds": self.seconds}

    def summary(self) -> str:
        name = self.effect_name
        se = self.stderr.get(name, float("nan"))
        return (f"{self.cause:<20} MSE {self.mse:.4g}  validation {_fmt(self.validation_mse)}  AIC {self.aic:.1f}  "
                f"{name} = {self.params[name]:.4g} ± {_fmt(se)}  {'SIGNIFICANT' if self.significant else ''} "
                f"{self.reason}")


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The diagnosis of one log; see :func:`diagnose`.

    JSON keys (:meth:`to_dict`): ``baseline`` {``model``, ``mse``, ...},
    ``findings``, ``candidates``, ``cause``, ``gain`` {``mse_ratio``,
    ``validation_mse_ratio``, ``aic_delta``}, ``explanation``, plus
    ``indistinguishable``, ``suggested_experiment``, ``noise_floor``,
    ``ranking``, ``seconds``, and ``load`` (the baseline's unmeasured load,
    :meth:`hotrod_nlp.ident.load.LoadEstimate.to_dict`) only when one was estimated.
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
    #: the unmeasured load the baseline estimated (a LoadEstimate), or None
    load: object = field(default=None, repr=False)

    def candidate(self, cause: str) -> CauseCandidate | None:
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
        } | ({"load": self.load.to_dict()} if self.load is not None else {})

    def summary(self) -> str:
        lines = [f"diagnosis: cause = {self.cause}"
                 + (f" ({get(self.cause).explanation})" if self.cause in cause_ids() else "")]
        b = self.baseline
        lines.append(f"  baseline {b['model']}: MSE {b['mse']:.4g}, validation MSE {_fmt(b.get('validation_mse'))}, "
                     f"noise floor {self.noise_floor.get('floor', float('nan')):.4g}")
        lines.append("  findings:")
        lines += [f"    {f.summary()}" + _points_to(f) for f in self.findings]
        lines.append("  candidates (fitted):")
        lines += [f"    {c.summary()}" for c in self.candidates]
        g = self.gain
        if g:
            lines.append(f"  gain: MSE ratio {_fmt(g.get('mse_ratio'))}, validation MSE ratio "
                         f"{_fmt(g.get('validation_mse_ratio'))}, AIC delta {_fmt(g.get('aic_delta'))}")
        if self.indistinguishable:
            lines.append(f"  cannot tell apart: {', '.join(self.indistinguishable)}")
        if self.suggested_experiment:
            lines.append(f"  experiment: {self.suggested_experiment}")
        if self.load is not None:
            lines.append("  the baseline and every extension carry this load (not a cause):")
            lines.append(self.load.summary())
        lines.append("  " + self.explanation)
        return "\n".join(lines)


def _fmt(x):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.4g}"


def _points_to(finding) -> str:
    """`` -> points to: <causes>`` for a failed residual test that is in some cause's signature."""
    if finding.verdict != "fail":
        return ""
    suspects = [c for c in cause_ids() if finding.test in get(c).signature]
    return f"  -> points to: {', '.join(suspects)}" if suspects else ""


def _aic(mse, n, k):
    return float(n * math.log(max(mse, 1e-300)) + 2 * k)


# ----------------------------------------------------------------------------- the steps


@dataclass(frozen=True, eq=False)
class _Baseline:
    """The baseline fit and what the decision compares every candidate with."""

    fit: object
    params: dict
    mse: float
    aic: float
    parameter_count: int
    floor: float
    resolution: float
    noise: float
    findings: tuple

    @property
    def structured(self) -> bool:
        """MSE above ``STRUCTURE_FACTOR`` x the floor; or above ``STATISTICAL_STRUCTURE_FACTOR`` x the floor
        with a correlated error (the ``autocorrelation`` test fails): a long record shows a small
        systematic error that the materiality threshold alone would call noise."""
        if self.mse > STRUCTURE_FACTOR * self.floor:
            return True
        correlated = any(f.test == "autocorrelation" and f.verdict == "fail" for f in self.findings)
        return correlated and self.mse > STATISTICAL_STRUCTURE_FACTOR * self.floor

    @property
    def excess(self) -> float:
        return self.mse - self.floor

    @classmethod
    def of(cls, log, baseline, findings=None) -> "_Baseline":
        bp = dict(baseline.params)
        findings = tuple(fit_findings(log, baseline)) if findings is None else tuple(findings)
        floor, q, sigma2 = noise_floor(log.pv, baseline.residuals)
        k = len(SOPDT.parameters) + 1 + _load_steps(baseline)
        mse = float(baseline.mse)
        return cls(fit=baseline, params=bp, mse=mse, aic=_aic(mse, log.n, k), parameter_count=k, floor=floor,
                   resolution=q, noise=sigma2, findings=findings)


def fit_candidate(log, cause, baseline_params, *, weights=None, progress=None, options=None):
    """Fit one extension, started from the baseline parameters; returns ``(fit_result, params, stderr)``."""
    return get(cause).fit(log, baseline_params, weights=weights, progress=progress, options=options)


def _load_steps(fit_result) -> int:
    """How many load steps a fit estimated (each is a parameter of its AIC)."""
    estimate = getattr(fit_result, "load", None)
    return 0 if estimate is None else len(estimate.steps)


def _with_own_load(log, cause_id, r, params, stderr, base: _Baseline, options: FitOptions, progress):
    """A candidate refitted jointly with its own load, on the baseline's segments (closed loop).

    The extension's search ran with the baseline's load held; this one fit, warm from the search's
    solution with the effect held, re-estimates the load beside the extension (a valve is searched
    beside a load already: :mod:`hotrod_nlp.diagnosis.valve_load`).
    Returns the fit, its parameters and standard errors, and the options its validation uses (its
    own load held)."""
    cause = get(cause_id)
    segment = base.fit.load.segment_s
    shifted = cause.transform_cv(log.cv, params) if cause.cv_transform is not None else None
    joint = fit(FitOptions(ic=options.ic).log_for(log, shifted), cause.model, start=params,
                warm=r if r.success else None, search_delay=False, load=segment, progress=progress,
                **options.kwargs())
    if not joint.success:
        return r, params, stderr, options
    extra = {k: v for k, v in params.items() if k not in joint.params}
    return (joint, {**joint.params, **extra}, {**joint.stderr, **{k: stderr.get(k, math.nan) for k in extra}},
            FitOptions(ic=options.ic, cv_offset=load_offset(joint)))


def _fit_ranked(log, base: _Baseline, to_fit, say, progress, options=NO_OPTIONS) -> list[dict]:
    """Full fits of the best-ranked causes, each with the in-sample gate's reasons against it."""
    fitted = []
    for cause in to_fit:
        say(f"fitting candidate {cause}")
        t_c = _time.perf_counter()
        loaded = options.cv_offset is not None and getattr(base.fit, "load", None) is not None
        if loaded and get(cause).cv_transform is not None:
            # a valve's steps at reversals would be taken by the baseline's load: profile it beside a load
            r, params, stderr = valve_with_load(get(cause), log, base.fit, base.fit.load.segment_s, options,
                                                progress)
            own = FitOptions(ic=options.ic, cv_offset=load_offset(r))
        else:
            r, params, stderr = fit_candidate(log, cause, base.params, progress=progress, options=options)
            own = options
            # the joint refit only where it can change the verdict: the held-load fit already explains a
            # share of the excess error (a load step in a clean loop leaves nothing to explain)
            if loaded and base.structured and base.mse - float(r.mse) >= JOINT_REFIT_FRACTION * base.excess:
                say(f"refitting candidate {cause} with its own load")
                r, params, stderr, own = _with_own_load(log, cause, r, params, stderr, base, options, progress)
        mse = float(r.mse)
        # the load steps are parameters: the candidate's own, or the baseline's when it ran with those held
        steps = _load_steps(r) if getattr(r, "load", None) is not None else (_load_steps(base.fit) if loaded else 0)
        k = base.parameter_count - _load_steps(base.fit) + 1 + len(get(cause).extra_effects) + steps
        fitted.append(dict(cause=cause, fit=r, params=params, stderr=stderr, mse=mse,
                           aic=_aic(mse, log.n, k), success=bool(r.success), options=own,
                           seconds=_time.perf_counter() - t_c))
    for c in fitted:
        reasons = []
        if not c["success"]:
            reasons.append("fit did not converge")
        if not base.structured:
            reasons.append("baseline already at the noise floor")
        elif base.mse - c["mse"] < EXPLAINED_FRACTION * base.excess:
            reasons.append(f"explains {(base.mse - c['mse']) / base.excess:.0%} of the excess error "
                           f"(< {EXPLAINED_FRACTION:.0%})")
        if c["aic"] - base.aic >= AIC_MARGIN:
            reasons.append(f"AIC delta {c['aic'] - base.aic:.1f} not below {AIC_MARGIN:g}")
        c["reasons"] = reasons
    return fitted


def _validate(log, base: _Baseline, fitted, progress, options=NO_OPTIONS, validate_all: bool = False):
    """Validate the baseline and the candidates that passed the in-sample gate; adds their reasons.

    The candidates are validated in the order of their AIC, lowest first.  The first that passes is the
    named cause whatever the others' validation (the decision names the significant candidate with the
    lowest AIC), so the ones after it are validated only when the data cannot tell them from it (MSE within
    ``INDISTINGUISHABLE_RATIO`` of its, the verdict's ``indistinguishable``) or ``validate_all``; the others
    keep the reason :data:`NOT_NEEDED` and no validation MSE (docs/diagnose.md, "Speed").

    Returns the baseline's ``(validation_mse, first_fold_fit)``.
    """
    full_fit = base.fit if base.fit.model is SOPDT else None
    val_b, val_fit_b = validate_baseline(log, base.params, progress, full_fit=full_fit, options=options)
    named = None
    for c in sorted((c for c in fitted if not c["reasons"]), key=lambda c: c["aic"]):
        if named is not None and not validate_all and c["mse"] > INDISTINGUISHABLE_RATIO * named["mse"]:
            c["reasons"].append(NOT_NEEDED.format(named=named["cause"]))
            continue
        c["validation_mse"], c["validation_fit"] = (
            validate_cause(log, c["cause"], c["params"], progress, full_fit=c["fit"], options=c["options"])
            if val_b is not None else (None, None))
        if val_b is None or c["validation_mse"] is None:
            c["reasons"].append("not validated: neither half of the record has a CV move to fit on")
        elif not (c["validation_mse"] <= VALIDATION_RATIO * val_b
                  or _explains_held_out(c["validation_mse"], val_b, base.floor)):
            c["reasons"].append(f"validation MSE ratio {c['validation_mse'] / val_b:.3g} > {VALIDATION_RATIO:g}")
        if not c["reasons"] and named is None:
            named = c
    return val_b, val_fit_b


def _explains_held_out(val_c: float, val_b: float, floor: float) -> bool:
    """Out of sample the candidate removes at least ``EXPLAINED_FRACTION`` of the baseline's excess over the
    floor, which is at least ``STATISTICAL_STRUCTURE_FACTOR`` x the floor: the ratio rule cannot be met
    by a baseline that is itself within 1 / VALIDATION_RATIO of the floor."""
    return val_b > STATISTICAL_STRUCTURE_FACTOR * floor and val_b - val_c >= EXPLAINED_FRACTION * (val_b - floor)


def _candidates(fitted, scores, validate) -> tuple:
    return tuple(CauseCandidate(
        cause=c["cause"], mse=c["mse"], validation_mse=c.get("validation_mse"), aic=c["aic"],
        params=c["params"], stderr=c["stderr"], success=c["success"], score=scores[c["cause"]],
        significant=not c["reasons"] and validate,
        reason="; ".join(c["reasons"]) if c["reasons"] else "significant",
        fitted=np.asarray(c["fit"].fitted), seconds=c["seconds"], validation_fit=c.get("validation_fit"))
        for c in fitted)


@dataclass(frozen=True)
class _Verdict:
    cause: str
    winner: CauseCandidate | None
    gain: dict
    indistinguishable: tuple
    experiment: str
    single_step: bool


def _decide(log, base: _Baseline, candidates, val_b, causes) -> _Verdict:
    """The named cause, the candidate that measures the gain, what cannot be told apart, the experiment."""
    significant = sorted((c for c in candidates if c.significant), key=lambda c: c.aic)
    best_any = min(candidates, key=lambda c: c.aic) if candidates else None
    cause = significant[0].cause if significant else "none"
    winner = significant[0] if significant else best_any
    gain = {}
    if winner is not None:
        gain = {"mse_ratio": winner.mse / base.mse if base.mse > 0 else float("nan"),
                "validation_mse_ratio": (winner.validation_mse / val_b
                                         if winner.validation_mse is not None and val_b else None),
                "aic_delta": winner.aic - base.aic, "of": winner.cause}
    indist = ()
    if winner is not None and base.structured:
        indist = tuple(c.cause for c in sorted(candidates, key=lambda c: c.aic)
                       if c is not winner and c.success and c.mse <= INDISTINGUISHABLE_RATIO * winner.mse)
    experiment = ""
    if indist:
        # the experiment that separates the best candidate (named or not) from its closest rival
        experiment = " / ".join(get(c).experiment for c in (winner.cause,) + indist[:1])
    moves = int(np.count_nonzero(np.abs(np.diff(np.asarray(log.cv, float))) > MOVE_TOLERANCE))
    single_step = moves <= 1
    if single_step and winner is not None:
        # one step shows one steady-state gain and one transient: static curves and losses look alike
        static = [c for c in causes if get(c).static_curve]
        if winner.cause in static:
            indist = tuple(dict.fromkeys(indist + tuple(c for c in static if c != winner.cause)))
        experiment = SINGLE_STEP_EXPERIMENT
    return _Verdict(cause, winner, gain, indist, in_loop_range(experiment, log.cv), single_step)


def in_loop_range(text: str, cv) -> str:
    """The experiment ``text`` with its CV levels in the loop's own CV range.

    The texts give levels on a 0-100 % output ("20-40-60-80 %", "30->60->30 %").  A loop whose CV spans
    at least :data:`WIDE_CV_SPAN` keeps them; for a narrower one (a valve that runs at 0-9 %) every such
    run of levels is mapped linearly from 0-100 % onto the CV's own range [min, max] of the record.
    """
    cv = np.asarray(cv, float)
    lo, hi = float(np.min(cv)), float(np.max(cv))
    if hi - lo >= WIDE_CV_SPAN or hi <= lo:
        return text

    def level(value: str) -> str:
        return f"{lo + float(value) / 100.0 * (hi - lo):.3g}"

    def levels(match) -> str:
        return re.sub(r"\d+(?:\.\d+)?", lambda m: level(m.group(0)), match.group(0))

    return _LEVEL_RUN.sub(levels, text)


def diagnose(log, *, baseline=None, causes=None, progress: Callable[[str], None] | None = None,
             max_fits: int = MAX_FITS, validate: bool = True, ic: str | None = None,
             load="auto", validate_all: bool = False) -> Diagnosis:
    """Diagnose a log: residual findings, ranked and fitted extensions, the named cause and its gain.

    Parameters
    ----------
    log : hotrod_nlp.io.Log
    baseline : FitResult, optional
        The SOPDT fit of ``log``; fitted here when not given.
    causes : iterable of str, optional
        Cause ids to consider (default every registered one, :func:`hotrod_nlp.diagnosis.causes.cause_ids`).
    progress : callable, optional
        Called with one line of text per step (the CLI prints it on stderr).
    max_fits : int
        How many of the best-ranked candidates are fitted fully.
    validate : bool
        Run the two-fold time validation (without it no cause can be named).
    ic : str, optional
        The initial state of every fit (``"steady"``, ``"free"``, ``"rest"``); None: the fit's default.
    load : "auto", float or None
        The unmeasured load of a closed-loop record: ``"auto"`` (default) estimates it with the
        baseline (segment chosen by validation) when the data checks find the loop closed; a number,
        always, on segments of that many seconds; None, never.  A baseline given with a load estimate
        brings its own.  Every extension, the ranking and the validation then run with the baseline's
        load (:class:`~hotrod_nlp.diagnosis.causes.base.FitOptions`), so a load step is not a cause.
    validate_all : bool
        Validate every candidate that passes the in-sample gate.  By default the validation stops at the
        first one (lowest AIC first) that passes: it is the named cause whatever the others' validation;
        the others are validated only when they are indistinguishable from it, else their reason says
        why not (:data:`NOT_NEEDED`).

    Returns
    -------
    Diagnosis
    """
    t0 = _time.perf_counter()
    known = cause_ids()
    causes = known if causes is None else tuple(causes)
    unknown = [c for c in causes if c not in known]
    if unknown:
        raise OptionError(f"unknown cause id(s) {', '.join(unknown)}; choose from {', '.join(known)}")
    # only the causes this record can show (Cause.applies: stiction needs many reversals)
    causes = tuple(c for c in causes if get(c).considered(log))
    say = progress or (lambda msg: None)
    ic_options = {} if ic is None else {"ic": ic}
    if baseline is None:
        segment = _load_request(log, load)
        say("fitting the baseline SOPDT" + ("" if segment is None else " with an unmeasured load (closed loop)"))
        baseline = fit(log, SOPDT, progress=progress, **ic_options, **({} if segment is None else {"load": segment}))
    # the gain-aligned frame (diagnosis.mirror): a negative gain is diagnosed on the negated PV, the
    # findings are tested on the log itself (they sign by the gain), the results mapped back below
    sign = gain_sign(baseline.params)
    work_log, work_fit = (log, baseline) if sign > 0 else (mirror_log(log), mirror_fit(baseline))
    # every problem this diagnosis solves is kept (diagnosis.reuse), the baseline's first
    memo = FitMemo()
    memo.seed(work_log, work_fit)
    options = FitOptions(ic=ic, cv_offset=load_offset(baseline), memo=memo)
    base = _Baseline.of(work_log, work_fit, findings=fit_findings(log, baseline) if sign < 0 else None)

    say("ranking candidate extensions (linearised, no fit)")
    ranking = tuple(rank_candidates(work_log, work_fit, causes, options)) if causes else ()
    fitted = _fit_ranked(work_log, base, _to_fit(ranking, max_fits, base.findings, options.cv_offset is not None), say, progress, options)
    val_b = val_fit_b = None
    if validate and any(not c["reasons"] for c in fitted):
        val_b, val_fit_b = _validate(work_log, base, fitted, progress, options, validate_all)
    if sign < 0:
        fitted, val_fit_b = [_mirrored_back(c) for c in fitted], mirror_fit(val_fit_b)
    candidates = _candidates(fitted, dict(ranking), validate)
    verdict = _decide(log, base, candidates, val_b, causes)
    # what a record without reversals cannot show: the registered causes only reversals reveal that apply here
    reversal_only = tuple(c for c in known if get(c).needs_reversals and get(c).considered(log))
    explanation = _explain(verdict, base, val_b, dict(getattr(log, "units", {}) or {}), reversal_only)
    baseline_d = {"model": baseline.model.name, "mse": base.mse, "validation_mse": val_b, "aic": base.aic,
                  "params": dict(baseline.params), "stderr": dict(baseline.stderr), "success": bool(baseline.success)}
    return Diagnosis(
        baseline=baseline_d, findings=base.findings, candidates=candidates, cause=verdict.cause, gain=verdict.gain,
        explanation=explanation, indistinguishable=verdict.indistinguishable,
        suggested_experiment=verdict.experiment,
        noise_floor={"floor": base.floor, "resolution": base.resolution,
                     "quantisation_variance": base.resolution * base.resolution / 12.0, "noise_variance": base.noise,
                     "mse_over_floor": base.mse / base.floor if base.floor > 0 else None},
        ranking=ranking, seconds=_time.perf_counter() - t0, baseline_fit=baseline,
        baseline_validation_fit=val_fit_b, load=getattr(baseline, "load", None))


def _load_request(log, load):
    """The ``load=`` of the baseline fit: None for none (open loop, or the fit cannot take one)."""
    if load is None or "load" not in inspect.signature(fit).parameters:
        return None
    if isinstance(load, str):
        if load != "auto":
            raise OptionError(f"load must be 'auto', a segment length in seconds or None, not {load!r}")
        closed = any(c.id == "closed_loop" for c in check_log(log))
        return "auto" if closed else None
    return float(load)


def load_offset(fit_result) -> np.ndarray | None:
    r"""The load a fit estimated, as an offset of the CV (one value per sample), or None.

    The fit adds the load :math:`d_j` of segment :math:`j` to the delayed CV on every interval of
    the segment (:mod:`hotrod_nlp.ident.load`).  Added to the CV itself it must come the integer dead
    time :math:`m` earlier: :math:`o_k = d(k + m)`; the fractional part of the dead time then smears
    each load step over one sample (documented in docs/diagnose.md).
    """
    estimate = getattr(fit_result, "load", None)
    if estimate is None or not len(estimate.levels):
        return None
    n = int(fit_result.n)
    h = float(fit_result.sample_period)
    segment = max(int(round(estimate.segment_s / h)), 1)
    levels = np.asarray(estimate.levels, float)
    per_interval = levels[np.minimum(np.arange(n - 1) // segment, levels.size - 1)]
    per_sample = np.append(per_interval, per_interval[-1] if per_interval.size else 0.0)
    m = int(math.floor(float(fit_result.params[DEAD_TIME]) / h + 1e-12))
    return per_sample[np.minimum(np.arange(n) + m, n - 1)]


def _to_fit(ranking, max_fits: int, findings, closed_loop: bool = False) -> list:
    """The causes fitted fully: the ``max_fits`` best-ranked, and -- when the loop hunts (the ``hunting``
    test fails) or the record is closed loop (the baseline carries a load) -- every cause whose signature
    holds ``hunting`` (the valve faults), wherever it ranked: under feedback the linearised ranking of a
    valve model is unreliable (the CV itself answers the valve), and a limit cycle is their signature."""
    chosen = [c for c, _ in ranking[:max_fits]]
    if closed_loop or any(f.test == "hunting" and f.verdict == "fail" for f in findings):
        chosen += [c for c, _ in ranking[max_fits:] if "hunting" in get(c).signature]
    return chosen


def _mirrored_back(candidate: dict) -> dict:
    """A fitted candidate of the gain-aligned frame in the log's own (see :mod:`hotrod_nlp.diagnosis.mirror`)."""
    cause = get(candidate["cause"])
    invariant = (cause.effect_name,) if cause.mirror_invariant else ()
    return {**candidate, "fit": mirror_fit(candidate["fit"], invariant),
            "params": mirror_params(cause.model, candidate["params"], invariant),
            "validation_fit": mirror_fit(candidate.get("validation_fit"), invariant)}


def _explain(verdict: _Verdict, base: _Baseline, val_b, units, reversal_causes=()) -> str:
    """The diagnosis in words: the error against the floor, the cause and its gain, the limits."""
    cause, winner, indist = verdict.cause, verdict.winner, verdict.indistinguishable
    mse_b, floor, q = base.mse, base.floor, base.resolution
    pu = units.get("pv") or ""
    pu2 = f"{pu}²" if pu else ""  # squared unit, or nothing when the log states none
    failed = [f.test for f in base.findings if f.verdict == "fail"]
    parts = []
    if not base.structured:
        parts.append(f"The SOPDT explains the data down to the noise floor (MSE {mse_b:.3g} {pu2} vs floor "
                     f"{floor:.3g} {pu2}): no cause is named.")
    else:
        parts.append(f"The SOPDT's simulation error is {mse_b / floor:.3g} x the noise floor "
                     f"({mse_b:.3g} vs {floor:.3g} {pu2}"
                     + (f", q = {q:g} {pu} gives q²/12 = {q * q / 12:.3g}" if q > 0 else "") + ")"
                     + (f"; residual tests failing: {', '.join(failed)}." if failed else "."))
    if cause != "none" and winner is not None:
        name = winner.effect_name
        se = winner.stderr.get(name, float("nan"))
        parts.append(f"Cause: {cause} ({name} = {winner.params[name]:.4g}"
                     + (f" ± {se:.2g}" if np.isfinite(se) else "") + f"); it cuts the MSE to {winner.mse:.3g} "
                     f"({winner.mse / mse_b:.1%} of the baseline) and the validation MSE on held-out halves "
                     f"from {val_b:.3g} to {winner.validation_mse:.3g}.")
    elif base.structured and winner is not None:
        parts.append(f"The best extension, {winner.cause}, does not pass the significance rule "
                     f"({winner.reason}), so the cause is none of the modelled ones.")
    if indist:
        parts.append(f"The data cannot tell {cause if cause != 'none' else winner.cause} apart from "
                     f"{', '.join(indist)}.")
    if verdict.single_step:
        # what a step cannot show: every registered cause that only reversals reveal
        reversal_only = " or ".join(c.replace("_", " ") for c in reversal_causes)
        parts.append("A single step shows one gain and one transient: it cannot separate an actuator curve from "
                     "a temperature-dependent loss or saturation"
                     + (f", nor show {reversal_only} (no reversals)." if reversal_only else "."))
    return " ".join(parts)
