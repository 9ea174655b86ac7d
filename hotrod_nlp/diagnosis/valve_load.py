r"""A valve fault searched jointly with the unmeasured load of a closed-loop record (linearised profile).

Under feedback, a valve play (``backlash``) or a sticky valve (``stiction``) offsets the plant input by
about half its band at every reversal; a piecewise-constant load is flexible enough to mimic such
offsets, so a valve searched with the baseline's load held finds no valve (the load took its steps),
and a valve searched with no load at all is thrown off by the real load step.  The effect must be
searched *with* a load re-estimated beside it -- and a load fit per evaluation of the outer search is
too slow.  This module profiles the effect on a linearisation instead:

for a trial effect :math:`b` the SOPDT at the baseline's parameters :math:`\hat\theta` is simulated on
the valve position :math:`v_b = V(u; b)`, and the error is regressed on the SOPDT's sensitivities
:math:`J` (refitting :math:`\theta` to first order, unpenalised) and on the responses :math:`R_j` of the
SOPDT to a unit load step at each segment boundary :math:`j` of the baseline's load, with the load's
own L1 penalty (:func:`hotrod_nlp.ident.load.penalty_weight`, :math:`\kappa` = ``LOAD_KAPPA``):

.. math::

    c(b) = \min_{\beta, d} \lVert \mathrm{PV} - y(v_b; \hat\theta) - J\beta - R d \rVert^2
           + \lambda \lVert d \rVert_1 ,

solved by coordinate descent on :math:`d` after projecting out :math:`J` (Friedman, Hastie &
Tibshirani, "Regularization paths for generalized linear models via coordinate descent", J. Stat.
Softw. 33 (2010)).  :math:`b` minimises :math:`c` (bounded 1-D search; for stiction a coordinate search
on S and J/S); the candidate is then fitted once jointly with its own load at that effect by the NLP
(:func:`hotrod_nlp.ident.shooting.fit` with ``load=`` the baseline's segment length), unless the
profile found no effect (:math:`b = 0`): that valve is the baseline, whose fit it keeps.
"""

from __future__ import annotations

import math

import numpy as np

from hotrod_nlp.diagnosis.bounded import bounded_minimum
from hotrod_nlp.diagnosis.causes.base import CV_TRANSFORM_MAX_FRACTION, CV_TRANSFORM_XATOL, with_cv
from hotrod_nlp.ident.integrate import simulate_output, substeps_for
from hotrod_nlp.ident.load import LOAD_KAPPA, noise_sd, penalty_weight
from hotrod_nlp.ident.models import DEAD_TIME, SOPDT
from hotrod_nlp.ident.shooting import fit

__all__ = ["lasso", "lasso_gram", "valve_with_load", "LASSO_SWEEPS", "LASSO_TOLERANCE", "RATIO_XATOL"]

#: Most coordinate-descent sweeps of the lasso, and its stopping rule (largest change of a load level
#: in a sweep, CV units).
LASSO_SWEEPS = 200
LASSO_TOLERANCE = 1e-6
#: Tolerance of the search on stiction's ratio J/S.
RATIO_XATOL = 0.05
#: Relative step of the baseline sensitivities (as the ranking's).
_SENSITIVITY_STEP = 1e-3


def lasso(y, R, lam: float):
    r"""``(d, cost)``: :math:`\min_d \lVert y - R d\rVert^2 + \lambda \lVert d \rVert_1` by coordinate descent."""
    y, R = np.asarray(y, float), np.asarray(R, float)
    return lasso_gram(R.T @ R, R.T @ y, float(y @ y), lam)


def lasso_gram(G, c, yy: float, lam: float):
    r"""The lasso of :func:`lasso` from its Gram form: ``G`` :math:`= R^T R`, ``c`` :math:`= R^T y`,
    ``yy`` :math:`= y^T y`.

    The same cyclic coordinate descent (same updates, same stopping rule) on the gradient
    :math:`g = c - G d`, kept up to date column by column, so a sweep costs :math:`O(k^2)` instead of
    :math:`O(nk)` (Friedman, Hastie & Tibshirani 2010, section 2.2, "covariance updates"); the cost is
    :math:`y^Ty - 2c^Td + d^TGd + \lambda\lVert d\rVert_1`."""
    G, c = np.asarray(G, float), np.asarray(c, float)
    k = c.size
    norms = np.diag(G).tolist()
    d = [0.0] * k
    g = c.copy()
    rows = list(G)  # G is symmetric: its row j is its column j, and contiguous
    active = [(j, norms[j], rows[j]) for j in range(k) if norms[j] > 0]
    half = 0.5 * lam
    copysign = math.copysign
    for _ in range(LASSO_SWEEPS):
        largest = 0.0
        for j, norm, row in active:
            dj = d[j]
            rho = g.item(j) + norm * dj
            shrunk = abs(rho) - half
            new = copysign(shrunk, rho) / norm if shrunk > 0.0 else 0.0
            if new != dj:
                delta = new - dj
                g -= row * delta
                largest = max(largest, abs(delta))
                d[j] = new
        if largest < LASSO_TOLERANCE:
            break
    d = np.asarray(d, float)
    return d, float(yy - 2.0 * (c @ d) + d @ (G @ d)) + lam * float(np.sum(np.abs(d)))


class _Profile:
    """The pieces of :math:`c(b)` that do not depend on the effect: the load responses and the penalty."""

    def __init__(self, log, baseline, segment_s: float):
        self.cv, self.pv = np.asarray(log.cv, float), np.asarray(log.pv, float)
        self.h = float(log.sample_period)
        self.params = {k: float(baseline.params[k]) for k in SOPDT.parameter_names + (DEAD_TIME,)}
        self.substeps = substeps_for([self.params[k] for k in SOPDT.lag_names], self.h)
        n = self.cv.size
        segment = max(int(round(segment_s / self.h)), 1)
        m = int(math.floor(self.params[DEAD_TIME] / self.h + 1e-12))
        zero = self._simulate(np.zeros(n))
        columns = []
        first = None
        for boundary in range(segment, n - 1, segment):
            start = max(boundary - m, 0)  # the load enters after the dead time: the CV offset m earlier
            if start > 0 and first is not None:
                # the SOPDT is time-invariant and at rest before a step: a later step's response is the
                # first one's, delayed
                lag = start - first[0]
                columns.append(np.concatenate([np.zeros(lag), first[1][:n - lag]]))
                continue
            step = np.zeros(n)
            step[start:] = 1.0
            columns.append(self._simulate(step) - zero)
            if start > 0:
                first = (start, columns[-1])
        self.R = np.column_stack(columns) if columns else np.zeros((n, 0))
        self.RtR = self.R.T @ self.R
        middle = np.zeros(n)
        middle[n // 2:] = 1.0
        sigma = min(float(baseline.sigma), noise_sd(self.pv))
        self.lam = penalty_weight(LOAD_KAPPA, sigma, float(np.linalg.norm(self._simulate(middle) - zero)))

    def _simulate(self, u, params=None):
        return simulate_output(SOPDT, params or self.params, u, self.h, self.substeps)

    def _responses(self):
        """The SOPDT at the baseline and at each perturbed parameter set of the sensitivities, as
        linear responses (:class:`_LinearResponse`), built once for every trial effect."""
        if getattr(self, "_linear", None) is None:
            sets = [self.params]
            for name in SOPDT.parameter_names + (DEAD_TIME,):
                step = max(abs(self.params[name]) * _SENSITIVITY_STEP, _SENSITIVITY_STEP * self.h)
                up, down = dict(self.params), dict(self.params)
                up[name] += step
                down[name] -= step
                sets += [up, down]
            self._linear = [_LinearResponse(lambda u, p=p: self._simulate(u, p), self.cv.size) for p in sets]
        return self._linear

    def cost(self, valve_cv) -> float:
        """:math:`c(b)` for the valve position ``valve_cv``."""
        nominal, *perturbed = self._responses()
        y = nominal(valve_cv)
        columns = []
        for i, name in enumerate(SOPDT.parameter_names + (DEAD_TIME,)):
            step = max(abs(self.params[name]) * _SENSITIVITY_STEP, _SENSITIVITY_STEP * self.h)
            columns.append((perturbed[2 * i](valve_cv) - perturbed[2 * i + 1](valve_cv)) / (2 * step))
        Q, _ = np.linalg.qr(np.column_stack(columns))
        e = self.pv - y
        e_perp = e - Q @ (Q.T @ e)
        # the Gram form of the lasso on the load responses with J projected out:
        # R_perp^T R_perp = R^T R - (Q^T R)^T (Q^T R), and R_perp^T e_perp = R^T e_perp
        QtR = Q.T @ self.R
        return lasso_gram(self.RtR - QtR.T @ QtR, self.R.T @ e_perp, float(e_perp @ e_perp), self.lam)[1]


class _LinearResponse:
    r"""The SOPDT's simulated PV for any input by superposition, from three simulations.

    The model is linear and time-invariant and starts at the steady state of the first input
    (:func:`~hotrod_nlp.ident.integrate.simulate_output`), so with :math:`y_0` its response to a zero
    input, :math:`y_1` to a constant 1 and :math:`s` to a unit step at sample 1 (all minus :math:`y_0`
    for the last two),

    .. math::  y(u)_k = y_{0,k} + u_0\,(y_1 - y_0)_k + \sum_{j=1}^{k} (u_j - u_{j-1})\, s_{k-j+1},

    the convolution computed by FFT: one simulation's worth of work per trial effect becomes two
    FFTs (the profile's cost calls it 11 times per trial).  Equal to the direct simulation to
    rounding (about 1e-13 of the PV)."""

    def __init__(self, simulate, n: int):
        self.n = n
        self.zero = simulate(np.zeros(n))
        self.slope = simulate(np.ones(n)) - self.zero
        unit = np.ones(n)
        unit[0] = 0.0
        step = simulate(unit) - self.zero
        self.size = 1 << int(math.ceil(math.log2(max(2 * n, 2))))
        self.kernel = np.fft.rfft(step[1:], self.size)

    def __call__(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        y = self.zero + u[0] * self.slope
        moves = np.diff(u)
        y[1:] += np.fft.irfft(np.fft.rfft(moves, self.size) * self.kernel, self.size)[:self.n - 1]
        return y


def _search(cost, span: float) -> float:
    """The effect in [0, CV_TRANSFORM_MAX_FRACTION span] that minimises ``cost`` (0 included)."""
    best = bounded_minimum(cost, 0.0, CV_TRANSFORM_MAX_FRACTION * span, CV_TRANSFORM_XATOL * span)
    return best if cost(best) < cost(0.0) else 0.0


def valve_with_load(cause, log, baseline, segment_s: float, options, progress=None):
    """``(fit_result, params, stderr)`` of a valve cause on a closed-loop record (module docstring).

    ``baseline`` is the baseline fit with its load (same frame as ``log``); ``options`` the diagnosis'
    :class:`~hotrod_nlp.diagnosis.causes.base.FitOptions` (its ``ic``).
    """
    profile = _Profile(log, baseline, segment_s)
    cv = np.asarray(log.cv, float)
    span = float(np.ptp(cv)) or 1.0
    extras = cause.extra_effects
    ratio = 0.5 if extras else None

    costs = {}

    def at(effect, r=None):
        args = (effect,) if not extras else (effect, (ratio if r is None else r) * effect)
        # the searches come back to points they have costed (the search's end and 0): each once
        if args not in costs:
            costs[args] = profile.cost(cause.cv_transform(cv, *args))
        return costs[args]

    if progress:
        progress(f"fitting {cause.id}: profile of {cause.effect_name} with the load (linearised)")
    effect = _search(at, span)
    if extras and effect > 0:
        ratio = bounded_minimum(lambda r: at(effect, r), 0.0, 1.0, RATIO_XATOL)
        effect = _search(at, span)
    values = {cause.effect_name: effect}
    if extras:
        values[extras[0].name] = ratio * effect
    if effect == 0.0:
        # no valve band lowers the profile: the valve at zero is the baseline itself (its CV untouched, its
        # load the baseline's), so the baseline is the candidate's fit -- no joint refit (it could only
        # re-estimate the baseline's load at another penalty and pass that off as a valve)
        return baseline, {**baseline.params, **values}, {**baseline.stderr, **{name: math.nan for name in values}}
    transformed = cause.transform_cv(cv, values)
    if progress:
        progress(f"fitting {cause.id}: {cause.effect_name} {effect:.3g} jointly with its load")
    r = fit(with_cv(log, transformed), cause.model, start=dict(baseline.params), warm=baseline, search_delay=False,
            load=segment_s, progress=progress, **options.kwargs())
    stderr = {**r.stderr, **{name: math.nan for name in values}}
    return r, {**r.params, **values}, stderr
