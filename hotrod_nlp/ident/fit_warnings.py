"""The multiple-shooting fit's plain-words warnings: one declaration each, in one registry.

A warning is a :class:`FitWarning`: its id (the JSON ``warnings[].id``), its severity, the
condition under which it is raised and its text.  :func:`fit_warnings` walks
:data:`WARNINGS` in order and asks each declaration for its occurrences in the
:class:`FitFacts` of a finished fit (most warnings occur once or not at all;
``param_at_bound`` once per parameter at a bound, ``high_correlation`` once per
correlated pair).  The order of the registry is the order of the reported list, so the
error ``not_converged`` always comes first.  The ids and thresholds are documented in
docs/fit.md.

Used by :func:`hotrod_nlp.ident.shooting.fit`; depends on nothing of the fit itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

import numpy as np

from hotrod_nlp.ident.models import DEAD_TIME, Model

__all__ = [
    "FitFacts", "FitWarning", "WARNINGS", "fit_warnings", "severity",
    "TAU_EQUAL_RTOL", "HIGH_CORRELATION", "SETTLE_FACTOR", "PHI_AT_BOUND", "SINGULAR_CONDITION",
    "SIGNIFICANT_STDERRS", "CV_CHANGE_TOLERANCE", "CONTINUOUS_CV_SHARE", "LAG_BEYOND_RECORD", "STEADY_START_Z", "EARLY_MIN_SAMPLES", "EARLY_MAX_FRACTION",
    "EARLY_ACF_CUTOFF", "STEADY_START_F", "FREE_FIT_SCREEN_F", "early_residual_test", "correlation_time", "residual_autocorrelation",
    "initial_state_f_test",
    "steady_start_warning", "with_warning",
]

#: |tau1 - tau2| / tau1 below this (or below SIGNIFICANT_STDERRS standard errors): the lags are not separable.
TAU_EQUAL_RTOL = 0.05
#: |correlation| above this: the two parameters trade off.
HIGH_CORRELATION = 0.95
#: The record after the response to the last CV change is shorter than this many times the sum of the lags.
SETTLE_FACTOR = 3.0
#: A dead-time fraction this close to 0 or 1 is at its bound (IPOPT is an interior-point method);
#: the integer-delay search of :mod:`hotrod_nlp.ident.shooting` moves on the same test.
PHI_AT_BOUND = 1e-4
#: Condition number of the Gauss-Newton matrix above which the data do not determine every parameter.
SINGULAR_CONDITION = 1e14
#: A gain within this many standard errors of zero, or lags closer than this many, are not distinguished.
SIGNIFICANT_STDERRS = 3
#: Smallest CV step that counts as a change of the CV (``record_short``).
CV_CHANGE_TOLERANCE = 1e-9
#: A CV that changes on more than this share of the sample intervals moves continuously (a loop
#: in automatic, a PRBS, a ramp): its "last CV change" is the record's end, so ``record_short``
#: asks instead whether the whole record spans SETTLE_FACTOR x the lags after the dead time
#: (half: a step test changes its CV on a few intervals, a PID's output on nearly all of them).
CONTINUOUS_CV_SHARE = 0.5
#: A self-regulating fit whose slowest lag is longer than this many record durations is an
#: integrator on the record's time scale: over the record its step response
#: :math:`1 - e^{-t/\tau}` differs from the ramp :math:`t/\tau` by at most :math:`t / (2\tau)`,
#: 5 % at ten records, so its gain and lag are not determined separately (``integrating_like``).
LAG_BEYOND_RECORD = 10.0

#: The steady start is contradicted when the mean residual over the early window is more than this
#: many of its standard errors from zero (the residuals' autocorrelation accounted for, see
#: :func:`early_residual_test`).  5: a false alarm on a well-fitted record is then a one-in-a-million
#: event even after allowing for the approximate error of the correlation time.
STEADY_START_Z = 5.0
#: The early window is the fit's response time (dead time plus the sum of its lags), at least this
#: many samples ...
EARLY_MIN_SAMPLES = 10
#: ... and at most this fraction of the record.
EARLY_MAX_FRACTION = 0.25
#: The residuals' correlation time sums their autocorrelation up to the lag where it first falls
#: below this (as the fit's Newey-West bandwidth).
EARLY_ACF_CUTOFF = 0.05
#: ``ic="auto"`` also compares the steady fit with the free-initial-state fit: the steady start is
#: contradicted when the F statistic of the free states (per state, over the free fit's noise
#: variance, both corrected for the residuals' correlation time) exceeds this -- 25, the square of
#: STEADY_START_Z, the same evidence in one degree of freedom.
STEADY_START_F = 25.0
#: ``ic="auto"`` solves the free fit only when the steady fit's one-step (Gauss-Newton) prediction
#: of that F statistic reaches this, a quarter of STEADY_START_F.  Measured on records that start
#: in a transient (docs/fit.md, "Which free fits are solved"): the prediction is within 1 % of the
#: solved F from F = 0.3 to 14 000 wherever the steady fit is not wrecked; where the steady start
#: wrecked it, the prediction falls short of the solved F (by up to 2400 times) but stays above 170.
#: A free fit whose F is past the limit is skipped only if its prediction is four times too small.
FREE_FIT_SCREEN_F = STEADY_START_F / 4

_ERROR, _WARNING = "error", "warning"


@dataclass(frozen=True, eq=False)
class FitFacts:
    """What the warnings look at: the numbers of a finished fit.

    Attributes
    ----------
    model : Model
    params, stderr : mapping
        Physical parameters and their (autocorrelation-robust) standard errors, ``dead_time`` included.
    correlation : ndarray
        Correlation matrix of the ``estimated`` parameters (empty when not computed).
    estimated : tuple of str
    converged : bool
        IPOPT's success flag; ``solver_status`` its return status.
    solver_status : str
    bound_parameters : tuple of (str, float)
        Parameters (name, value) that ended at a bound.
    integer_delay : int
        Integer part ``m`` of the dead time at the optimum; ``fraction`` its fraction ``phi``.
    fraction : float
    dead_time_at_zero : bool
        ``m = 0`` and the fraction at 0: the dead time is on its lower bound.
    solved_delays : frozenset of int
        Every integer delay the search solved.
    condition : float or None
        Condition number of the Gauss-Newton matrix; None when it was not computed.
    covariance_error : str or None
        Type name of the exception that stopped the covariance computation.
    time, cv : ndarray
        The record's time and CV.
    early : tuple or None
        ``(z, window, mean)`` of :func:`early_residual_test` on a steady-start fit (None for
        another initial condition).
    """

    model: Model
    params: Mapping[str, float]
    stderr: Mapping[str, float]
    correlation: np.ndarray
    estimated: tuple
    converged: bool
    solver_status: str
    bound_parameters: tuple
    integer_delay: int
    fraction: float
    dead_time_at_zero: bool
    solved_delays: frozenset
    condition: float | None
    covariance_error: str | None
    time: np.ndarray
    cv: np.ndarray
    early: tuple | None = None


def early_residual_test(residuals, weights, sigma: float, window_time: float, h: float) -> tuple:
    r"""``(z, window, mean)``: are the residuals just after a steady start one-signed beyond the noise?

    With a steady start that the record contradicts (it starts in a transient), the simulated PV
    leaves from the wrong state and the misfit decays with the process's lags: the residuals of
    the first ``window`` samples (the response time, :data:`EARLY_MIN_SAMPLES` to
    :data:`EARLY_MAX_FRACTION` of the record) share one sign.  Their mean :math:`\bar r` has the
    standard error :math:`\hat\sigma \sqrt{\tau_\mathrm{int} / W}` with the integrated correlation
    time :math:`\tau_\mathrm{int} = 1 + 2 \sum_{l \le L} (1 - l/(L+1)) \rho_l` of the whole
    record's residuals (Bartlett weights, L where :math:`\rho` first falls below
    :data:`EARLY_ACF_CUTOFF`), so slow misfit elsewhere in the record raises the bar too.
    ``z`` :math:`= |\bar r| / \mathrm{se}`.
    """
    r = np.asarray(residuals, float)[np.asarray(weights, float) > 0]
    n = r.size
    window = int(min(max(round(window_time / h), EARLY_MIN_SAMPLES), max(int(EARLY_MAX_FRACTION * n), 1)))
    if n < 2 * EARLY_MIN_SAMPLES or not sigma > 0:
        return 0.0, window, 0.0
    tau_int = correlation_time(r)
    mean = float(np.mean(r[:window]))
    z = abs(mean) / (sigma * math.sqrt(min(tau_int, window) / window))
    return float(z), window, mean


def residual_autocorrelation(r, cutoff: float) -> tuple:
    """``(acf, lag)``: the autocorrelation of the residuals ``r`` (by FFT, normalised to acf[0] = 1
    when r is not constant) and the first lag where it falls below ``cutoff``, at most n/4.  Shared
    by :func:`correlation_time` and the fit's Newey-West covariance (its bandwidth)."""
    r = np.asarray(r, float)
    n = r.size
    centred = r - r.mean()
    spectrum = np.fft.rfft(centred, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n]
    acf = acf / acf[0] if acf[0] > 0 else acf
    below = np.flatnonzero(acf < cutoff)
    return acf, int(min(below[0] if below.size else n // 4, n // 4))


def correlation_time(r) -> float:
    """The integrated correlation time (samples, at least 1) of the residuals ``r``: Bartlett-weighted
    autocorrelations up to the lag where they first fall below :data:`EARLY_ACF_CUTOFF` (at most n/4)."""
    r = np.asarray(r, float)
    peak = float(np.max(np.abs(r))) if r.size else 0.0
    if peak > 0:
        r = r / peak   # scale-free: residuals of a PV in 1e-300 units would underflow when squared
    acf, lags = residual_autocorrelation(r, EARLY_ACF_CUTOFF)
    return float(max(1.0 + 2.0 * sum((1.0 - l / (lags + 1.0)) * acf[l] for l in range(1, lags + 1)), 1.0))


def initial_state_f_test(sse_steady: float, sse_free: float, residuals_free, free_states: int, dof_free: int) -> float:
    r"""The F statistic of the free initial states against the steady start:

    .. math::  F = \frac{(\mathrm{SSE}_\mathrm{steady} - \mathrm{SSE}_\mathrm{free}) / n_x}
                        {\tau_\mathrm{int}\, \mathrm{SSE}_\mathrm{free} / \mathrm{dof}_\mathrm{free}}

    (Seber & Wild, *Nonlinear Regression*, 1989, sec. 5.3: the extra-sum-of-squares test; the
    noise variance is inflated by the free fit's residual correlation time, as the fit's
    Newey-West errors are).  Compared with :data:`STEADY_START_F`."""
    tau = correlation_time(residuals_free)
    noise = tau * sse_free / max(dof_free, 1)
    return float((sse_steady - sse_free) / max(free_states, 1) / noise) if noise > 0 else math.inf


def steady_start_warning(f_statistic: float) -> tuple:
    """The ``(id, text)`` of ``steady_start_contradicted`` raised by the F test of ``ic="auto"``."""
    return ("steady_start_contradicted", _STEADY_START_TEXT.format(
        evidence=f"estimating the initial state cuts the squared error by F = {f_statistic:.3g} "
                 f"(limit {STEADY_START_F:g})"))


def with_warning(warnings: tuple, raised: Iterable) -> tuple:
    """``warnings`` plus ``raised`` (``(id, text)`` pairs), in the order of :data:`WARNINGS`."""
    order = {w.id: i for i, w in enumerate(WARNINGS)}
    merged = list(warnings) + list(raised)
    return tuple(sorted(merged, key=lambda wt: order.get(wt[0], len(order))))


@dataclass(frozen=True)
class FitWarning:
    """One warning: id, severity, when it is raised (``occurrences``) and its text.

    Attributes
    ----------
    id : str
        The JSON ``warnings[].id``.
    occurrences : callable
        ``occurrences(facts) -> iterable of mapping``: the text fields of each occurrence
        in ``facts`` (nothing when the condition does not hold).
    text : str
        :meth:`str.format` template filled with an occurrence's fields.
    severity : {"warning", "error"}
    """

    id: str
    occurrences: Callable[[FitFacts], Iterable[Mapping]]
    text: str
    severity: str = _WARNING

    def raised(self, facts: FitFacts) -> list:
        """``(id, text)`` of every occurrence in ``facts``."""
        return [(self.id, self.text.format(**fields)) for fields in self.occurrences(facts)]


def _once(condition: bool, **fields) -> list:
    """One occurrence with ``fields`` when ``condition`` holds, else none."""
    return [fields] if condition else []


def _not_converged(f: FitFacts):
    return _once(not f.converged, status=f.solver_status)


def _not_identifiable(f: FitFacts):
    return _once(f.condition is not None and (not np.isfinite(f.condition) or f.condition > SINGULAR_CONDITION))


def _no_stderr(f: FitFacts):
    return _once(f.covariance_error is not None, error=f.covariance_error)


def _param_at_bound(f: FitFacts):
    return [{"name": name, "value": value} for name, value in f.bound_parameters]


def _delay_search_unfinished(f: FitFacts):
    m, phi, tried = f.integer_delay, f.fraction, f.solved_delays
    beyond = (phi > 1 - PHI_AT_BOUND and m + 1 not in tried) or (phi < PHI_AT_BOUND and m > 0 and m - 1 not in tried)
    return _once(not f.dead_time_at_zero and beyond, m=m)


def _no_response(f: FitFacts):
    p, se = f.params, f.stderr
    return _once("gain" in p and math.isfinite(se.get("gain", math.nan))
                 and abs(p["gain"]) < SIGNIFICANT_STDERRS * se["gain"], gain=p.get("gain"), stderrs=SIGNIFICANT_STDERRS)


def _tau_equal(f: FitFacts):
    p, se = f.params, f.stderr
    if "tau1" not in p or "tau2" not in p:
        return []
    spread = math.hypot(se["tau1"], se["tau2"])
    close = abs(p["tau1"] - p["tau2"]) < TAU_EQUAL_RTOL * p["tau1"]
    within_errors = math.isfinite(spread) and abs(p["tau1"] - p["tau2"]) < SIGNIFICANT_STDERRS * spread
    return _once(close or within_errors, tau1=p["tau1"], tau2=p["tau2"])


def _record_short(f: FitFacts):
    p, model = f.params, f.model
    lags = sum(p[k] for k in model.lag_names) if model.lag_names else 0.0
    moves = np.abs(np.diff(f.cv)) > CV_CHANGE_TOLERANCE
    changes = np.flatnonzero(moves)
    if not (changes.size and lags > 0):
        return []
    if changes.size > CONTINUOUS_CV_SHARE * moves.size:
        # a CV that moves all the time (closed loop, PRBS): no last change to settle after; the
        # record must span the settling time after the dead time
        after = f.time[-1] - f.time[0] - p[DEAD_TIME]
        since = "its start and the dead time (the CV moves on most samples, so there is no last CV change)"
    else:
        after = f.time[-1] - f.time[changes[-1] + 1] - p[DEAD_TIME]
        since = "the response to the last CV change"
    return _once(after < SETTLE_FACTOR * lags, after=max(after, 0.0), since=since, factor=SETTLE_FACTOR, lags=lags)


def _integrating_like(f: FitFacts):
    lags = [f.params[k] for k in f.model.lag_names]
    duration = float(f.time[-1] - f.time[0]) if f.time.size else 0.0
    if f.model.integrating or not lags or not duration > 0:
        return []
    return _once(max(lags) > LAG_BEYOND_RECORD * duration, ratio=max(lags) / duration)


def _steady_start_contradicted(f: FitFacts):
    if f.early is None:
        return []
    z, window, mean = f.early
    return _once(z > STEADY_START_Z, evidence=f"the residuals of the first {window} samples average {mean:+.3g}, "
                                              f"{z:.1f} standard errors from zero (limit {STEADY_START_Z:g})")


def _high_correlation(f: FitFacts):
    corr, names = f.correlation, f.estimated
    if not corr.size:
        return []
    return [{"a": names[a], "b": names[b], "corr": corr[a, b]}
            for a in range(len(names)) for b in range(a + 1, len(names)) if abs(corr[a, b]) > HIGH_CORRELATION]


_STEADY_START_TEXT = ("the data contradict the steady start ({evidence}): the record starts in a transient, not at "
                      "steady state; estimate the initial state (--ic free, or --ic auto, which does so when this fires)")

#: Every warning of the fit, in the order they are reported.
WARNINGS: tuple = (
    FitWarning("not_converged", _not_converged,
               "IPOPT did not converge ({status}); these numbers are NOT a fit", severity=_ERROR),
    FitWarning("not_identifiable", _not_identifiable,
               "the data do not determine all parameters (Gauss-Newton matrix is singular)"),
    FitWarning("no_stderr", _no_stderr, "standard errors could not be computed ({error})"),
    FitWarning("param_at_bound", _param_at_bound,
               "{name} = {value:.4g} is at its bound; its value is not determined by the data"),
    FitWarning("dead_time_at_bound", lambda f: _once(f.dead_time_at_zero), "dead time is at its lower bound 0"),
    FitWarning("delay_search_unfinished", _delay_search_unfinished,
               "the dead-time fraction ended at its bound with integer delay {m}: the best dead time may lie "
               "outside what was searched"),
    FitWarning("no_response", _no_response,
               "the gain {gain:.3g} is within {stderrs} standard errors of zero: the PV shows no response to the CV "
               "that the data can distinguish from noise"),
    FitWarning("tau_equal", _tau_equal,
               "tau1 ≈ tau2 ({tau1:.4g} vs {tau2:.4g}): the two lags are not separately determined, only their "
               "sum and product"),
    FitWarning("record_short", _record_short,
               "the record ends {after:.4g} time units after {since}, less than "
               "{factor:g} x the sum of the lags ({lags:.4g}): gain and time constants are extrapolated"),
    FitWarning("integrating_like", _integrating_like,
               "the slowest lag is {ratio:.3g} times the record: the process looks integrating (its gain and lag "
               "are not determined separately); try --model integrating or --model auto"),
    FitWarning("steady_start_contradicted", _steady_start_contradicted, _STEADY_START_TEXT),
    FitWarning("high_correlation", _high_correlation,
               "{a} and {b} are correlated {corr:+.3f}: the data trade one against the other"),
)

_SEVERITY = {w.id: w.severity for w in WARNINGS}


def fit_warnings(facts: FitFacts) -> tuple:
    """``(id, text)`` of every warning of :data:`WARNINGS` that ``facts`` raise, in registry order."""
    return tuple(raised for warning in WARNINGS for raised in warning.raised(facts))


def severity(warning_id: str) -> str:
    """``"error"`` or ``"warning"``: the severity declared for ``warning_id`` (unknown ids are warnings)."""
    return _SEVERITY.get(warning_id, _WARNING)
