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
    "SIGNIFICANT_STDERRS", "CV_CHANGE_TOLERANCE",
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
    changes = np.flatnonzero(np.abs(np.diff(f.cv)) > CV_CHANGE_TOLERANCE)
    if not (changes.size and lags > 0):
        return []
    after = f.time[-1] - f.time[changes[-1] + 1] - p[DEAD_TIME]
    return _once(after < SETTLE_FACTOR * lags, after=max(after, 0.0), factor=SETTLE_FACTOR, lags=lags)


def _high_correlation(f: FitFacts):
    corr, names = f.correlation, f.estimated
    if not corr.size:
        return []
    return [{"a": names[a], "b": names[b], "corr": corr[a, b]}
            for a in range(len(names)) for b in range(a + 1, len(names)) if abs(corr[a, b]) > HIGH_CORRELATION]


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
               "the record ends {after:.4g} time units after the response to the last CV change, less than "
               "{factor:g} x the sum of the lags ({lags:.4g}): gain and time constants are extrapolated"),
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
