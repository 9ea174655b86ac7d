r"""Fits of one diagnosis kept by the problem they solve, so that no problem is solved twice.

A diagnosis solves many NLPs on one record, and some are the same problem: the outer search of a
CV-transform cause (:func:`hotrod_nlp.diagnosis.causes.base.fit_cv_transform`) evaluates the effect
at its lower bound, where the transformed CV *is* the CV (a play or a stickband of width 0), so that
fit is the baseline's; stiction's coordinate search runs the outer search twice at the same ratio
:math:`J/S`, re-solving the widths the first run solved already.  :class:`FitMemo` keeps every
full fit (integer-delay search on, no load) under its *problem*

.. math::

    \bigl(\text{model},\ t,\ u,\ y,\ w,\ \text{hold},\ \text{ic},\ \text{RK4 substeps}\bigr),

the data by a digest of their bytes, and hands back the solution of an identical problem instead
of solving it again from another start.  The substeps are what :func:`hotrod_nlp.ident.shooting.fit`
derives from the start's fastest lag (:func:`hotrod_nlp.ident.integrate.substeps_for`), so two fits
share a key only when they solve the same discretised NLP; a result whose NLP was built with other
substeps than predicted is not kept.  Only converged fits are kept.

What this changes: an identical problem is answered by the solution found first (for the lower
bound of a CV transform, the baseline fit itself, which searched the delay from the ARX start)
instead of a second solve from a warm start; both are IPOPT optima of the same NLP and agree to the
solver tolerance where the problem has one optimum (docs/diagnose.md, "Speed").
"""

from __future__ import annotations

import hashlib

import numpy as np

from hotrod_nlp.ident.integrate import substeps_for
from hotrod_nlp.ident.shooting import DEFAULT_LAG_SAMPLES, fit

__all__ = ["FitMemo", "memo_fit", "problem_digest"]

#: The fit's defaults that a kept problem assumes (a call that sets any other option is not kept).
_KEYED_OPTIONS = ("ic", "hold")


def problem_digest(*arrays) -> str:
    """A digest of the bytes of ``arrays`` (float64, C order; None as the empty marker)."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        if a is None:
            h.update(b"none|")
        else:
            h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
            h.update(b"|")
    return h.hexdigest()


def _substeps(model, start, h: float) -> int:
    values = model.start_values(start)
    lags = [values[k] for k in model.lag_names] or [DEFAULT_LAG_SAMPLES * h]   # as the fit does for a model without lags
    return substeps_for(lags, h)


class FitMemo:
    """The converged full fits of one diagnosis, by problem (module docstring).

    ``hits`` counts the fits answered from the memo, ``solved`` those it had to solve.
    """

    def __init__(self):
        self._fits: dict[tuple, object] = {}
        self.hits = 0
        self.solved = 0

    @staticmethod
    def key(log, model, weights, hold: str, ic: str, substeps: int) -> tuple:
        """The problem a fit of ``model`` on ``log`` solves (module docstring)."""
        data = problem_digest(log.time, log.cv, log.pv, None if weights is None else np.asarray(weights, float))
        return (id(model), model.name, data, hold, ic, int(substeps))

    def seed(self, log, result) -> None:
        """Keep ``result``, a converged fit of ``log`` without a load and without weights (the baseline)."""
        key_of = getattr(result, "problem_key", None)
        if (result is None or not result.success or getattr(result, "load", None) is not None
                or getattr(result, "weights", None) is not None or key_of is None):
            return
        self._fits[self.key(log, result.model, None, result.hold, result.ic, key_of.substeps)] = result

    def fit(self, log, model, *, start, weights=None, warm=None, **options):
        """:func:`hotrod_nlp.ident.shooting.fit` of ``model`` on ``log`` from ``start`` (integer-delay search
        on), or the kept solution of the same problem."""
        if set(options) - set(_KEYED_OPTIONS) or options.get("ic") == "auto":
            return fit(log, model, start=start, weights=weights, warm=warm, **options)
        substeps = _substeps(model, start, float(log.sample_period))
        key = self.key(log, model, weights, options.get("hold", "zoh"), options.get("ic", "steady"), substeps)
        kept = self._fits.get(key)
        if kept is not None:
            self.hits += 1
            return kept
        result = fit(log, model, start=start, weights=weights, warm=warm, **options)
        self.solved += 1
        if result.success and getattr(getattr(result, "problem_key", None), "substeps", None) == substeps:
            self._fits[key] = result
        return result


def memo_fit(memo: FitMemo | None, log, model, *, start, weights=None, warm=None, **options):
    """``memo.fit(...)``, or the plain fit when there is no memo."""
    if memo is None:
        return fit(log, model, start=start, weights=weights, warm=warm, **options)
    return memo.fit(log, model, start=start, weights=weights, warm=warm, **options)
