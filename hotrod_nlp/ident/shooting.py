r"""Multiple-shooting transcription of a delayed continuous-time model, solved by IPOPT.

The fit minimises the simulation error of a :class:`hotrod_nlp.ident.models.Model`
against every logged sample:

.. math::

    \min_{p,\,\phi,\,x_0..x_{N-1}} \sum_k w_k\,(y(x_k, p) - \mathrm{PV}_k)^2
    \quad\text{s.t.}\quad x_{k+1} = F(x_k, p, \phi;\ u_{k-m-1}, u_{k-m}, u_{k-m+1}),

with the state at every sample a decision variable (continuity constraints
between nodes), the initial condition as a constraint, and bounds on the
parameters.  CasADi supplies exact first and second derivatives.

Fractional dead time
--------------------
The dead time is :math:`\theta = (m + \phi)\,h` with :math:`h` the sample period,
an integer part :math:`m` and a fraction :math:`\phi \in [0, 1]`.  Under a
zero-order hold the delayed input :math:`u(t-\theta)` on the interval
:math:`[t_k, t_{k+1})` equals :math:`u_{k-m-1}` for the first :math:`\phi h`
and :math:`u_{k-m}` for the remaining :math:`(1-\phi) h`, so each interval is
integrated in two pieces split at that switch (fixed-step RK4 in each piece,
whose step lengths are proportional to :math:`\phi` and :math:`1-\phi`).  The
response is then exact up to the integrator's :math:`O(h^5)` error and smooth in
:math:`\phi`.  The fraction is a decision variable of the NLP; for a model with
``continuous_delay`` it spans :data:`DELAY_WINDOW` whole samples inside one solve
(:mod:`hotrod_nlp.ident.transcription`, "One NLP over the delay"), and the window's
first integer delay is chosen by an outer bracketing search -- the safeguard for an
optimum outside the first window -- that changes only the NLP's *parameters* (the
shifted input array), so the NLP is built once per model and data length.  The
nodes of the multiple shooting are every :func:`node_spacing_for` samples.
With linear interpolation between samples the delayed input is piecewise linear
with its breakpoint at the same place, so the same split applies.

At :math:`\phi = 1` with :math:`m` and :math:`\phi = 0` with :math:`m+1` the
transcriptions coincide, so the cost is continuous across the integer steps and
the bracketing search is a one-dimensional descent over :math:`m`.

Uncertainty
-----------
Standard errors come from the Gauss-Newton approximation
:math:`\mathrm{Cov} = \hat\sigma^2 (J^\top J)^{-1}` with :math:`J` the sensitivity
of the simulated output to the free parameters.  :math:`J` is obtained from the
NLP's own constraint Jacobian by the implicit-function theorem: with
:math:`c(q, x) = 0` the continuity and initial-condition constraints,
:math:`\mathrm{d}x/\mathrm{d}q = -(\partial c/\partial x)^{-1}\partial c/\partial q`
(one sparse, banded solve).  Reference: Bard, *Nonlinear Parameter Estimation*
(1974), ch. 7; Bock, "Recent advances in parameter identification techniques
for ODE" (1983) for multiple shooting in parameter estimation.

Building and caching
--------------------
An NLP (:class:`ShootingProblem`, in :mod:`hotrod_nlp.ident.transcription`) depends only on a :class:`ProblemKey` -- model, number
of samples, hold, initial condition, RK4 steps -- and is kept in a bounded cache
(:class:`ProblemCache`, :func:`get_problem`); the data of a fit are NLP parameters, so
another log of the same length, another integer delay or other weights re-solve the
same NLP.  A :class:`FitResult` keeps only the key of its NLP and finds it again in the
cache when it simulates.  The plain-words warnings of a fit are declared in
:mod:`hotrod_nlp.ident.fit_warnings`.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from hotrod_nlp.errors import HotrodError, LogError, OptionError
from hotrod_nlp.ident import arx_search, srivc
from hotrod_nlp.ident.fit_warnings import (FREE_FIT_SCREEN_F, PHI_AT_BOUND, SINGULAR_CONDITION, STEADY_START_F, FitFacts,
                                           early_residual_test, fit_warnings, initial_state_f_test,
                                           residual_autocorrelation, severity, steady_start_warning, with_warning)
from hotrod_nlp.ident import load as load_model
from hotrod_nlp.ident.integrate import substeps_for
from hotrod_nlp.ident.load import LoadEstimate
from hotrod_nlp.ident.models import DEAD_TIME, PV_UNIT_POWERS, SOPDT, Model
from hotrod_nlp.ident.transcription import (DEFAULT_MAX_ITER, HOLDS, INITIAL_CONDITIONS, PROBLEM_CACHE_SIZE,
                                            ProblemCache, ProblemKey, ShootingProblem, cached_problems, get_problem,
                                            problem_cache)
from hotrod_nlp.io import require_excitation, unique

__all__ = [
    "cached_problems",
    "ShootingProblem",
    "ProblemKey",
    "ProblemCache",
    "problem_cache",
    "SolverInfo",
    "FitResult",
    "fit",
    "get_problem",
    "HOLDS",
    "INITIAL_CONDITIONS",
    "IC_CHOICES",
    "DEFAULT_MAX_ITER",
    "PROBLEM_CACHE_SIZE",
    "FRACTION_START_MARGIN",
    "MIN_SAMPLES_PER_PARAMETER",
    "min_samples",
    "PvMap",
    "PV_SPREAD_LIMITS",
    "PV_OFFSET_RATIO_LIMIT",
    "node_spacing_for",
    "NODES_PER_LAG",
    "MAX_NODE_SPACING",
    "DELAY_WINDOW",
    "default_delay_window",
]


#: A start of the dead-time fraction is kept this far inside [0, 1]: an interior-point solve
#: started on the bound of the fraction would first have to push it off.
FRACTION_START_MARGIN = 0.02
#: The restart when IPOPT fails, as :class:`SolverInfo` names it.
RESTART_FALLBACK = "restart from data-initialised states"
#: A scaled parameter this close to a bound (relative, at least absolute) is at the bound.
BOUND_RTOL = 1e-6
#: With integer delay 0, a fraction below this puts the dead time on its lower bound 0.
ZERO_DEAD_TIME_FRACTION = 1e-6
#: Relative cut-off of the pseudo-inverse of the Gauss-Newton matrix.
PINV_RCOND = 1e-12
#: The Newey-West bandwidth is the lag where the residual autocorrelation first drops below this.
ACF_CUTOFF = 0.05
#: Start values are lifted this much (relative) above a lower bound, off the bound.
START_ABOVE_BOUND = 1e-9
#: A time constant of a model without lags, and the scale of a time parameter starting at 0, in
#: sample periods.
DEFAULT_LAG_SAMPLES = 10
#: Relative round-off allowance when the dead time is split into whole samples and a fraction.
DELAY_ROUNDING = 1e-12
#: A start smaller than this in magnitude does not scale its parameter (the unit's scale is used).
SCALE_FLOOR = 1e-8
#: Floors of the CV span and of the PV scale used in the scaling.
CV_SPAN_FLOOR = 1e-9
PV_SCALE_FLOOR = 1e-6
#: A fit needs at least this many fitted samples (weight > 0) per estimated parameter (the
#: model's parameters, the dead time and, with ``ic="free"``, the initial states): the
#: noise variance then has 9 degrees of freedom per parameter, so sigma (and every standard
#: error) is known to about 1/sqrt(2 dof) = 10 % for the SOPDT's 5 parameters (45 dof), and the
#: Newey-West bandwidth (at most n/4) still spans several lags.  docs/fit.md says why.
MIN_SAMPLES_PER_PARAMETER = 10
#: The initial conditions of ``fit(ic=...)``: the transcription's, and ``"auto"`` (steady unless
#: the data contradict it, then free).
IC_CHOICES = INITIAL_CONDITIONS + ("auto",)
#: A ``pv_affine`` model is fitted in normalised PV units (:class:`PvMap`) when the PV's spread
#: (the larger of half its range and its standard deviation) is outside these limits, or its mean
#: is more than PV_OFFSET_RATIO_LIMIT spreads away from 0.  Inside them the float64 NLP and its
#: covariance are accurate as they are (measured, docs/fit.md: standard errors within 3e-9 for
#: spreads 3e-5 to 3e13 and within 3e-11 for offsets up to 35 spreads; wrong below a spread of
#: 1e-6, PV_SCALE_FLOOR, and by 1-99 % at 3e4 spreads), and the fit is left untouched, bit for
#: bit (the Hot Rod: spread 132 degF, mean 2.4 spreads).
PV_SPREAD_LIMITS = (1e-3, 1e6)
PV_OFFSET_RATIO_LIMIT = 1e2
#: Shooting nodes per shortest lag (:func:`node_spacing_for`): an interval spans at most half the
#: fastest time constant, so a node's state still steers the response it starts (the reason for
#: multiple shooting: a poor start cannot blow up over one interval).
NODES_PER_LAG = 2.0
#: Most samples per shooting interval: past it the NLP is small already, and each interval's
#: element (its steps unrolled, differentiated twice) only grows.
MAX_NODE_SPACING = 32
#: Whole samples the dead time spans within one solve (``fit(delay_window=...)``): the start's dead
#: time is usually within a few samples of the optimum (docs/fit.md, "One NLP over the delay").
DELAY_WINDOW = 8
#: Records from which a fit drops its IPOPT solvers before its covariance
#: (:meth:`~hotrod_nlp.ident.transcription.ShootingProblem.release_solvers`): at 10^6 samples their
#: memory is 436 MB and the process's peak fell from 1951 to 1718 MB; a later re-solve of the same NLP
#: (the diagnosis' refits) rebuilds them, about 2 % of a fit at this length.
RELEASE_SOLVERS_SAMPLES = 200_000


def _start_fraction(phi, window: int = 1):
    """A start of the dead-time fraction, kept :data:`FRACTION_START_MARGIN` inside [0, window]."""
    return min(max(phi, FRACTION_START_MARGIN), window - FRACTION_START_MARGIN)


@dataclass(frozen=True)
class SolverInfo:
    """What IPOPT reported.

    Attributes
    ----------
    status : str
        IPOPT's return status of the solve the result comes from.
    success : bool
    iterations : int
        IPOPT iterations over every solve of the fit.
    seconds : float
        Wall time of the solves.
    attempts : int
        IPOPT solves (integer delays and restarts).
    fallback : str or None
        :data:`RESTART_FALLBACK` when a failed solve was restarted.
    """

    status: str
    success: bool
    iterations: int
    seconds: float
    attempts: int = 1
    fallback: str | None = None

    def to_dict(self):
        """The JSON ``solver`` object."""
        return {"status": self.status, "success": self.success, "iterations": self.iterations,
                "seconds": self.seconds, "attempts": self.attempts, "fallback": self.fallback}


# ---------------------------------------------------------------------------------------------------
# Data and results

@dataclass(frozen=True)
class _Data:
    """A log as the NLP sees it: arrays, weights, sample period and the state scaling."""

    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    weight: np.ndarray
    h: float
    t_start: np.ndarray
    x_offset: float
    x_scale: float
    ic_scale: float


@dataclass(frozen=True)
class PvMap:
    """PV = offset + scale * PV': the normalised PV units a fit is solved in (see :func:`fit`).

    ``scale`` is a power of two, so that the scaling itself is exact.  A parameter of unit
    code ``u`` maps as :data:`hotrod_nlp.ident.models.PV_UNIT_POWERS` says: ``"pv"``:
    p = offset + scale p'; ``"pv/cv"``, ``"pv/time"``: p = scale p'; ``"1/pv"``: p = p' / scale;
    ``"time"``, ``"cv"``, ``"1"``: unchanged.  Standard errors scale without the offset.
    """

    offset: float
    scale: float

    @classmethod
    def of(cls, model: Model, pv) -> "PvMap | None":
        """The map for ``pv`` when ``model`` is ``pv_affine`` and the PV's spread or offset is beyond
        :data:`PV_SPREAD_LIMITS` / :data:`PV_OFFSET_RATIO_LIMIT`; else None (fit as it is)."""
        if not model.pv_affine:
            return None
        pv = np.asarray(pv, float)
        with np.errstate(over="ignore", under="ignore"):
            offset, spread = float(np.mean(pv)), float(max(np.ptp(pv) / 2, np.std(pv)))
        if not (math.isfinite(offset) and math.isfinite(spread) and spread > 0):
            return None
        low, high = PV_SPREAD_LIMITS
        if low <= spread <= high and abs(offset) <= PV_OFFSET_RATIO_LIMIT * spread:
            return None
        return cls(offset, 2.0 ** round(math.log2(spread)))

    def normalise(self, pv) -> np.ndarray:
        """PV' of ``pv`` (any array in PV units)."""
        return (np.asarray(pv, float) - self.offset) / self.scale

    def value(self, unit: str, normalised: float) -> float:
        """A parameter of unit code ``unit`` in the log's units from its normalised value."""
        value = normalised * self.scale ** PV_UNIT_POWERS[unit]
        return value + self.offset if unit == "pv" else value

    def normalised_value(self, unit: str, value: float) -> float:
        """The inverse of :meth:`value`."""
        return (value - (self.offset if unit == "pv" else 0.0)) / self.scale ** PV_UNIT_POWERS[unit]

    def spread(self, unit: str, normalised_stderr: float) -> float:
        """A standard error of unit code ``unit`` in the log's units."""
        return normalised_stderr * self.scale ** PV_UNIT_POWERS[unit]

    def normalised_params(self, model: Model, params: Mapping[str, float]) -> dict:
        """``params`` (the model's, by name; others such as the dead time kept) in normalised units."""
        names = set(model.parameter_names)
        return {k: self.normalised_value(model.parameter(k).unit, v) if k in names else v for k, v in params.items()}

    def physical_covariance(self, model: Model, cov: "_Covariance") -> "_Covariance":
        """The standard errors and sigma of ``cov`` in the log's units (correlations do not move)."""
        def units(stderr):
            return {k: self.spread(model.parameter(k).unit, v) if k in model.parameter_names else v
                    for k, v in stderr.items()}
        return replace(cov, stderr=units(cov.stderr), stderr_white=units(cov.stderr_white),
                       sigma=cov.sigma * self.scale)


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted model.

    Attributes
    ----------
    model : Model
    params : dict
        Physical parameters, ``dead_time`` included, in the log's units.
    stderr : dict
        Autocorrelation-robust standard errors (``nan`` where not determined, e.g. at a bound);
        ``stderr_white`` the plain Gauss-Newton ones.
    correlation : ndarray
        Correlation matrix of the estimated parameters, in ``estimated`` order.
    estimated : tuple of str
        Names of the parameters the covariance covers.
    mse : float
        Mean squared simulation error over the fitted samples (weight > 0).
    n : int
        Number of samples.
    residuals, fitted : ndarray
        PV minus simulated PV, and the simulated PV, over the whole record.
    time, cv, pv : ndarray
        The record.
    solver : SolverInfo
    warnings : tuple of (id, text)
        In the order of :data:`hotrod_nlp.ident.fit_warnings.WARNINGS`.
    hold, ic : str
        The options used.
    sample_period : float
    integer_delay : int
        Integer part of the dead time, samples.
    delay_search : tuple of (integer delay, cost, fraction)
        Every integer delay solved.
    x0 : ndarray
        Initial state.
    sigma : float
        Noise standard deviation estimated from the residuals.
    weights : ndarray or None
        Per-sample weights, None when all were 1.
    states : ndarray
        State trajectory (states x samples).
    units : dict
        The log's units.
    problem_key : ProblemKey
        The NLP the fit was solved on, found again in :data:`problem_cache` by :attr:`problem`.
    load : LoadEstimate or None
        The unmeasured load estimated with the model (``fit(load=...)``); ``fitted`` and
        ``residuals`` include it, :meth:`simulate` does not (it is the process model alone).
    delay_window : int
        Whole samples the dead time could move within the final solve.
    compiled_kernels : int
        How many of the NLP's element kernels ran compiled to C (:mod:`hotrod_nlp.ident.kernels`;
        0: all in CasADi's virtual machine).
    """

    model: Model
    params: dict
    stderr: dict
    correlation: np.ndarray
    estimated: tuple
    mse: float
    n: int
    residuals: np.ndarray
    fitted: np.ndarray
    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    solver: SolverInfo
    warnings: tuple
    hold: str
    ic: str
    sample_period: float
    integer_delay: int
    delay_search: tuple
    x0: np.ndarray
    sigma: float
    weights: np.ndarray | None = None
    stderr_white: dict = field(default_factory=dict)
    states: np.ndarray | None = field(default=None, repr=False)
    units: dict = field(default_factory=dict)
    problem_key: ProblemKey | None = field(default=None, repr=False)
    load: LoadEstimate | None = None
    delay_window: int = 1
    compiled_kernels: int = 0

    @property
    def success(self) -> bool:
        """Whether IPOPT converged."""
        return self.solver.success

    @property
    def problem(self) -> ShootingProblem:
        """The NLP of this fit, from :data:`problem_cache` (rebuilt if the cache dropped it)."""
        if self.problem_key is None:
            raise ValueError("this result does not name the NLP it was solved on")
        return problem_cache.get(self.problem_key)

    def simulate(self, cv, x0=None, t0=0.0) -> np.ndarray:
        """Simulated PV for a new CV sequence at the fitted sample period.

        The initial state is the steady state at ``cv[0]`` unless ``x0`` is given.
        """
        cv = np.asarray(cv, dtype=float)
        prob = self.problem
        pvec = np.array([self.params[k] for k in self.model.parameter_names])
        h = self.sample_period
        m = int(math.floor(self.params[DEAD_TIME] / h + DELAY_ROUNDING))
        phi = self.params[DEAD_TIME] / h - m
        if x0 is None:
            x0 = prob.steady_state(cv[0], pvec, self.x0)
        X = prob.simulate_states(np.asarray(x0, float), pvec, phi, cv, m, h, t0)
        return prob.output(X, pvec)

    def to_dict(self):
        """The JSON document of ``hotrod fit --json`` (keys: docs/fit.md); ``load`` only when a load
        was estimated."""
        names = list(self.model.parameter_names) + [DEAD_TIME]
        doc = {
            "model": self.model.name,
            "params": {k: self.params[k] for k in names},
            "stderr": {k: self.stderr.get(k, float("nan")) for k in names},
            "stderr_gauss_newton": {k: self.stderr_white.get(k, float("nan")) for k in names},
            "mse": self.mse,
            "n": self.n,
            "solver": self.solver.to_dict(),
            "warnings": [{"id": i, "severity": severity(i), "text": t} for i, t in self.warnings],
            "hold": self.hold,
            "ic": self.ic,
            "sample_period": self.sample_period,
            "correlation": {"params": list(self.estimated), "matrix": self.correlation},
            "delay_search": [{"integer_delay": m, "cost": c, "fraction": f} for m, c, f in self.delay_search],
        }
        if self.problem_key is not None:
            key = self.problem_key
            doc["transcription"] = {"node_spacing": key.node_spacing, "delay_window": self.delay_window,
                                    "nodes": -(-(self.n - 1) // key.node_spacing) + 1,
                                    "compiled_kernels": self.compiled_kernels}
        if self.load is not None:
            doc["load"] = self.load.to_dict()
        return doc

    def summary(self) -> str:
        """The text of ``hotrod fit``."""
        lines = [f"{self.model.name} fit ({self.model.description}), {self.n} samples, hold={self.hold}, ic={self.ic}"]
        status = "converged" if self.success else "FAILED"
        fallback = f", fallback: {self.solver.fallback}" if self.solver.fallback else ""
        lines.append(f"  solver: {self.solver.status} ({status}), {self.solver.iterations} iterations, "
                     f"{self.solver.seconds:.3f} s" + fallback)
        for name in list(self.model.parameter_names) + [DEAD_TIME]:
            se = self.stderr.get(name, float("nan"))
            se_txt = f"± {se:.4g}" if math.isfinite(se) else "± (not determined)"
            lines.append(f"  {name:>16} = {self.params[name]:.{_significant_digits(self.params[name], se)}g} {se_txt}")
        underflow = " underflows float64" if self.mse == 0 and self.sigma > 0 else ""
        lines.append(f"  MSE = {self.mse:.6g}{underflow} (noise sigma ≈ {self.sigma:.4g})")
        if self.load is not None:
            lines.append(self.load.summary())
        for wid, text in self.warnings:
            lines.append(f"  warning [{wid}]: {text}")
        return "\n".join(lines)


#: Significant digits of a parameter in the text summary, at least; more when its standard error is
#: smaller still (an ambient of 1e12 + 76.39 ± 0.12), so the printed value always resolves it.
SUMMARY_DIGITS = 6
#: Digits shown beyond the standard error's first, and the most float64 carries.
_DIGITS_PAST_STDERR, _FLOAT64_DIGITS = 2, 17


def _significant_digits(value: float, stderr: float) -> int:
    """Digits of ``value`` in the text summary: :data:`SUMMARY_DIGITS`, or enough to resolve ``stderr``."""
    if not (math.isfinite(value) and math.isfinite(stderr) and value != 0 and stderr > 0):
        return SUMMARY_DIGITS
    needed = math.floor(math.log10(abs(value))) - math.floor(math.log10(stderr)) + _DIGITS_PAST_STDERR
    return int(min(max(SUMMARY_DIGITS, needed), _FLOAT64_DIGITS))


# ---------------------------------------------------------------------------------------------------
# Start values

# When no ARX model is physical, the crude start's lag sum is this fraction of the record (at
# least CRUDE_MIN_LAG_SAMPLES samples), split CRUDE_SLOW_SHARE : 1 - CRUDE_SLOW_SHARE between the
# lags, with a dead time of CRUDE_DEAD_TIME_SAMPLES samples.
_CRUDE_LAG_FRACTION = 0.05
_CRUDE_MIN_LAG_SAMPLES = 5
_CRUDE_SLOW_SHARE = 0.8
_CRUDE_DEAD_TIME_SAMPLES = 2
# Points per axis of the coarse (T, d) grid of the ARX start.
_START_GRID_POINTS = 8


def _default_scale(par, start, data: _Data, cv_span):
    """Scale of a decision variable: the parameter's own, else its start, else one by its unit."""
    if par.scale:
        return float(par.scale)
    if abs(start) > SCALE_FLOOR:
        return abs(start)
    by_unit = {"pv": data.x_scale, "pv/cv": data.x_scale / max(cv_span, CV_SPAN_FLOOR),
               "time": DEFAULT_LAG_SAMPLES * data.h}
    return by_unit.get(par.unit, 1.0)


def _prepare(log, weights) -> _Data:
    """The log's arrays and scaling for the NLP; :class:`OptionError` for unusable weights."""
    time_ = np.asarray(log.time, float)
    cv, pv = np.asarray(log.cv, float), np.asarray(log.pv, float)
    n = len(time_)
    h = float(log.sample_period)
    weight = np.ones(n) if weights is None else np.asarray(weights, float)
    if weight.shape != (n,) or np.any(weight < 0) or not np.any(weight > 0):
        raise OptionError("weights must be one non-negative number per sample, not all zero")
    x_offset = float(np.mean(pv))
    x_scale = float(max(np.ptp(pv) / 2, np.std(pv), PV_SCALE_FLOOR))
    return _Data(time_, cv, pv, weight, h, time_[:-1] - time_[0], x_offset, x_scale, 1.0)


def _arx_start(log, model: Model, *, ic: str = "steady", load=None) -> tuple:
    """``(start, source)``: start values from the automated ARX fit (the worksheet method, T and d
    searched; ``source`` "arx"), or from SRIVC (:func:`hotrod_nlp.ident.srivc.choose_start`;
    "srivc") when its simulated MSE is lower ("integrating" and "crude" for the others).

    ``log`` has been checked by :func:`fit` (``require_excitation``).  An integrating model
    starts from :func:`_integrating_start` instead (an ARX model of a lag process says nothing
    about an integrator).  ``ic`` and ``load`` are the fit's: SRIVC then estimates the initial
    state and the load too, so that its start is a fair rival of the ARX one on a closed loop
    or a record that starts in a transient (docs/arx.md, "SRIVC").
    """
    if model.integrating:
        return _integrating_start(log), "integrating"
    # A coarse (T, d) grid is enough for a start (the full search is `hotrod arx --auto`):
    # about 8 x 8 candidates instead of every pair, which matters on long records.
    T_all, d_all, _ = arx_search.default_search_ranges(log)
    T_values = sorted({int(round(v)) for v in np.geomspace(T_all[0], T_all[-1], _START_GRID_POINTS)})
    d_values = sorted({int(round(v)) for v in np.linspace(d_all[0], d_all[-1], _START_GRID_POINTS)})
    # the search takes the gain's sign from the data: a reverse-acting process (the PV falls when
    # the CV rises) starts from a negative gain
    arx_mse, source = math.inf, "arx"
    try:
        best = _searched_arx(log, T_values, d_values)
        start, arx_mse = dict(best.continuous_start()), float(best.mse_1s)
    except HotrodError:
        # no physical ARX model on any (T, d): a crude start from the record itself
        start = _crude_start(log, arx_search.detect_gain_sign(log, T_values, d_values))
        source = "crude"
    start = _arx_shape_for(model, start)
    # SRIVC is sound on PRBS, closed-loop and short-move data, where the ARX search is not; the
    # start of lower simulated MSE is taken (srivc.START_PREFERENCE_RATIO), and a converged SRIVC start
    # of the model itself is its optimum already, from which the first solve starts warm
    segment = load if load is None or isinstance(load, str) else float(load)
    chosen, picked, _res = srivc.choose_start(log, model, start, arx_mse, load_segment=segment,
                                              ic="free" if ic == "free" else "steady")
    return chosen, picked if picked == "srivc" else source


# The last ARX search's (log, grid, best): the steady and free fits of ``ic="auto"`` and the
# diagnosis' refits start on the same log, and the search is a pure function of the log's arrays
# (immutable) and the grid -- 1.1 s of a 86 400-sample fit, done once instead of twice.
_LAST_ARX_SEARCH: list = []


def _searched_arx(log, T_values, d_values):
    """``search_arx_checked(log, T_values, d_values).best``, the last search's when it was on this log
    object with this grid (:data:`_LAST_ARX_SEARCH`)."""
    grid = (tuple(T_values), tuple(d_values))
    if _LAST_ARX_SEARCH and _LAST_ARX_SEARCH[0] is log and _LAST_ARX_SEARCH[1] == grid:
        return _LAST_ARX_SEARCH[2]
    best = arx_search.search_arx_checked(log, T_values, d_values).best
    _LAST_ARX_SEARCH[:] = [log, grid, best]
    return best


def _arx_shape_for(model: Model, start: dict) -> dict:
    """The ARX start (gain, tau1, tau2, ambient) reshaped for ``model``'s lags."""
    start = dict(start)
    if "tau3" in model.parameter_names and "tau3" not in start:
        # a third lag starts as a quarter of the ARX's faster lag, which keeps the other three quarters
        start["tau3"] = start["tau2"] / 4
        start["tau2"] = start["tau2"] * 0.75
    if model.name == "fopdt":
        # one lag for both: their sum (the mean lag of the response)
        start["tau1"] = start["tau1"] + start.get("tau2", 0.0)
    return start


def _first_order_lag(x, a: float) -> np.ndarray:
    r"""The discrete first-order lag :math:`y_k = a\,y_{k-1} + (1-a)\,x_k` from rest at the first
    input (:math:`y_{-1} = x_0`): the deviation from :math:`x_0` is :func:`srivc.state_scan`'s
    recursion (numpy only: scipy.signal's lfilter costs a second of start-up to import)."""
    x = np.asarray(x, float)
    return x[0] + srivc.state_scan(np.array([[a]]), ((1 - a) * (x - x[0]))[None, :])[0]


def _crude_start(log, gain_sign: float = 1.0) -> dict:
    """A start when the ARX search finds nothing physical: lags from the record length, gain and
    ambient by least squares on the CV passed through those lags (a gain of the wrong sign
    ``gain_sign`` starts at ``gain_sign``)."""
    time_, cv, pv = np.asarray(log.time, float), np.asarray(log.cv, float), np.asarray(log.pv, float)
    h = float(log.sample_period)
    tau_sum = max(_CRUDE_LAG_FRACTION * (time_[-1] - time_[0]), _CRUDE_MIN_LAG_SAMPLES * h)
    tau1, tau2 = _CRUDE_SLOW_SHARE * tau_sum, (1 - _CRUDE_SLOW_SHARE) * tau_sum
    filtered = cv
    for tau in (tau1, tau2):
        filtered = _first_order_lag(filtered, math.exp(-h / tau))
    A = np.column_stack([filtered, np.ones_like(filtered)])
    gain, ambient = np.linalg.lstsq(A, pv, rcond=None)[0]
    return {"gain": float(gain) if gain * gain_sign > 0 else gain_sign, "tau1": tau1, "tau2": tau2,
            "dead_time": _CRUDE_DEAD_TIME_SAMPLES * h, "ambient": float(ambient)}


# The integrating model's start: a grid of this many lags (geometric, one sample period to an
# eighth of the record) times this many integer delays (0 to the search's cap).
_INTEGRATING_START_LAGS = 8
_INTEGRATING_START_DELAYS = 12
_INTEGRATING_START_LONGEST_LAG = 1 / 8


def _integrating_start(log) -> dict:
    r"""A start for :data:`~hotrod_nlp.ident.models.INTEGRATING` by linear least squares on a grid.

    For a lag :math:`\tau` and an integer delay :math:`d` fixed, the model's PV from the steady
    drift at the first CV is linear in its other parameters:

    .. math::  \mathrm{PV}_k = \mathrm{PV}_0 + K h \sum_{i<k} u^f_{i-d} - K u_b\, t_k,

    with :math:`u^f` the CV through the lag (started at rest at the first CV).  Every grid point is
    one three-column least-squares fit of the PV *levels* (no differencing of a noisy PV); the
    best one's (K, tau, u_b, d h) is the start.  This is the simulation error of the model
    itself, on a grid, so it needs no ARX model and works for either sign of K.
    """
    time_, cv, pv = np.asarray(log.time, float), np.asarray(log.cv, float), np.asarray(log.pv, float)
    n, h = len(pv), float(log.sample_period)
    t = time_ - time_[0]
    taus = np.geomspace(h, max(_INTEGRATING_START_LONGEST_LAG * t[-1], 2 * h), _INTEGRATING_START_LAGS)
    delays = unique(np.round(np.linspace(0, _integer_delay_cap(cv, n), _INTEGRATING_START_DELAYS)).astype(int))
    best = None
    for tau in taus:
        lagged = _first_order_lag(cv, math.exp(-h / tau))
        for d in delays:
            delayed = np.concatenate([np.full(d, cv[0]), lagged[:n - d]])
            integral = h * np.concatenate([[0.0], np.cumsum(delayed[:-1])])
            A = np.column_stack([np.ones(n), integral, t])
            coef, *_ = np.linalg.lstsq(A, pv, rcond=None)
            sse = float(np.sum((A @ coef - pv) ** 2))
            if best is None or sse < best[0]:
                best = (sse, tau, int(d), coef)
    _, tau, d, (_, gain, drift) = best
    balance = -drift / gain if gain != 0 else math.nan
    if not (math.isfinite(balance) and math.isfinite(gain) and gain != 0):
        gain, balance = SCALE_FLOOR, float(np.mean(cv))
    return {"gain": float(gain), "tau1": float(tau), "cv_balance": float(balance), DEAD_TIME: d * h}


@dataclass(frozen=True, eq=False)
class _StartPoint:
    """Start, scales and bounds of the parameters, and the start of the dead time (m, phi)."""

    p_start: np.ndarray      # physical
    p_scale: np.ndarray
    lower: np.ndarray        # scaled bounds
    upper: np.ndarray
    integer_delay: int
    fraction: float

    @classmethod
    def of(cls, model: Model, values: Mapping[str, float], data: _Data, substeps: int,
           window: int = 1) -> "_StartPoint":
        """The start of ``values``; the delay window (whole samples the fraction spans) starts
        ``(window - 1) // 2`` samples below the start's integer delay, so the start is central."""
        n, h = len(data.pv), data.h
        cv_span = float(np.ptp(data.cv)) or 1.0
        p_start = np.array([values[k] for k in model.parameter_names])
        p_scale = np.array([_default_scale(par, values[par.name], data, cv_span) for par in model.parameters])
        # Lags shorter than about half an RK4 step make the fixed-step transcription unstable; such a
        # lag is indistinguishable from dead time anyway, so the transcription bounds it there.
        lag_floor = h / (2.0 * substeps)
        lower = np.array([max(par.lower, lag_floor) if par.name in model.lag_names else par.lower
                          for par in model.parameters]) / p_scale
        p_start = np.maximum(p_start, lower * p_scale * (1 + START_ABOVE_BOUND))
        upper = np.array([par.upper for par in model.parameters]) / p_scale
        delay = values[DEAD_TIME] / h
        m = int(min(max(math.floor(delay) - (window - 1) // 2, 0), n - 3))
        return cls(p_start, p_scale, lower, upper, m, float(_start_fraction(delay - m, window)))

    def scaled(self, prob: ShootingProblem, phi, X, data: _Data, load_tilde=None) -> np.ndarray:
        """The decision vector of ``prob``: scaled parameters, the fraction ``phi``, scaled states
        ``X`` (and the scaled load levels, for a problem with a load)."""
        X_tilde = (X - data.x_offset) / data.x_scale
        return prob.decision_vector(self.p_start / self.p_scale, phi, X_tilde, load_tilde)


def _initial_guess(prob, data, start: _StartPoint, phi, m, from_data=False):
    """Decision vector at the start: states simulated from the start (or, ``from_data`` or when the
    simulation is not finite, every state at the measured PV)."""
    x0 = prob.steady_state(data.cv[0], start.p_start, np.full(prob.nx, data.pv[0]))
    if from_data:
        X = np.tile(data.pv, (prob.nx, 1))
    else:
        X = prob.simulate_states(x0, start.p_start, phi, data.cv, m, data.h)
        if not np.all(np.isfinite(X)):
            X = np.tile(data.pv, (prob.nx, 1))
    return start.scaled(prob, phi, X, data)


def node_spacing_for(lags, h: float, substeps: int = 1) -> int:
    """Samples per shooting interval for lags ``lags`` at sample period ``h``: the largest power of
    two within NODES_PER_LAG of the shortest lag, at most MAX_NODE_SPACING, and 1 when the lag
    needs several RK4 steps per sample (docs/fit.md, "The transcription chosen")."""
    if substeps > 1:
        return 1
    samples = min(lags) / (NODES_PER_LAG * h)
    if not samples >= 2:
        return 1
    return int(min(MAX_NODE_SPACING, 2 ** int(math.floor(math.log2(samples)))))


def default_delay_window(model: Model) -> int:
    """Whole samples one solve's dead time may span for ``model``: :data:`DELAY_WINDOW` for a
    model with ``continuous_delay``, else 1 (docs/fit.md, "One NLP over the delay")."""
    return DELAY_WINDOW if model.continuous_delay else 1


def _split_delay(phi: float, window: int) -> tuple:
    """``(whole samples, fraction)`` of a delay window's ``phi`` in [0, window]: the fraction in
    [0, 1], at 1 only on the window's top."""
    whole = int(min(max(math.floor(float(phi)), 0), window - 1))
    return whole, float(phi) - whole


def _integer_delay_cap(cv, n) -> int:
    """Largest integer delay searched: half the record after the first CV move (a longer dead time
    would leave nothing to see the response in; this also bounds the search on hopeless data)."""
    moved = np.flatnonzero(np.abs(np.diff(cv)) > 0)
    return int(max(1, min(n - 4, (n - (int(moved[0]) + 1 if moved.size else 0)) // 2)))


# ---------------------------------------------------------------------------------------------------
# Solving: one integer delay, with the restart fallback, and the search over integer delays

@dataclass(frozen=True, eq=False)
class _Solution:
    """One IPOPT solve at an integer delay."""

    w: np.ndarray        # decision vector
    cost: float
    stats: dict          # IPOPT's statistics
    duals: tuple         # (lam_x, lam_g), for a warm start from here
    P: np.ndarray        # NLP parameters

    @property
    def success(self) -> bool:
        return self.stats["success"]


class _Solver:
    """IPOPT solves of one fit: data, scales and bounds fixed; integer delay and start point vary."""

    def __init__(self, prob: ShootingProblem, data: _Data, start: _StartPoint, max_iter: int,
                 stage: "_LoadStage | None" = None, window: int = 1, at_optimum: bool = False):
        # the solves' delay window: at most the NLP's (whose data hold that many samples more)
        self.prob, self.data, self.start, self.stage, self.window = prob, data, start, stage, int(window)
        self.max_iter = max_iter
        # the start is already the optimum (_start_is_optimum): the first solve starts warm, once
        self._warm_first = bool(at_optimum)
        if stage is None:
            states = prob.nx * prob.n_nodes
            self.bounds = dict(lbx=np.concatenate([start.lower, [0.0], np.full(states, -np.inf)]),
                               ubx=np.concatenate([start.upper, [float(self.window)], np.full(states, np.inf)]),
                               lbg=np.concatenate([np.zeros(prob.n_eq), np.zeros(prob.n_ineq)]),
                               ubg=np.concatenate([np.zeros(prob.n_eq), np.full(prob.n_ineq, np.inf)]))
        else:
            self.bounds = stage.bounds(prob, start)

    def solve(self, m: int, w_init, duals=None) -> _Solution:
        """Solve at integer delay ``m`` from ``w_init`` (warm from ``duals`` when given; a warm start
        that fails is retried cold before anyone calls it a failure).

        The first solve from a start that is already the optimum (``at_optimum``) starts warm too,
        with zero multipliers: IPOPT's small barrier parameter then confirms the optimum instead of
        walking the central path to it from ``mu_init`` 0.1 (the Hot Rod: 3 iterations instead of 7,
        the same optimum to 9 digits; docs/fit.md)."""
        if duals is None and self._warm_first:
            self._warm_first = False
            duals = (np.zeros(self.bounds["lbx"].size), np.zeros(self.bounds["lbg"].size))
        if self.stage is None:
            P = self.prob.parameter_vector(self.data, m, self.start.p_scale)
        else:
            P = self.prob.parameter_vector(self.data, m, self.start.p_scale, self.stage.load_scale, self.stage.penalty)
        if duals is None:
            sol, stats = self.prob.solve(self.max_iter, x0=w_init, p=P, **self.bounds)
        else:
            sol, stats = self.prob.solve(self.max_iter, warm=True, x0=w_init, lam_x0=duals[0], lam_g0=duals[1],
                                         p=P, **self.bounds)
        if duals is not None and not stats["success"]:
            return self.solve(m, w_init)
        return _Solution(sol["x"], float(sol["f"][0]), stats, (sol["lam_x"], sol["lam_g"]), P)

    def solve_or_restart(self, m: int, w_init, duals, phi_start) -> tuple:
        """``(solution, solves)``: a solve at ``m``; when IPOPT fails, once more from the start
        point with the states initialised on the data (every state at the measured PV, which
        often rescues a poor start), keeping that one if it converged or costs less."""
        sol = self.solve(m, w_init, duals)
        if sol.success:
            return sol, 1
        retry = self.solve(m, _initial_guess(self.prob, self.data, self.start, phi_start, m, from_data=True))
        return (retry if retry.success or retry.cost < sol.cost else sol), 2


def _search_integer_delay(solver: _Solver, m: int, w0, phi_start, m_cap: int, rounds: int, progress) -> tuple:
    """``(solutions by integer delay, solves)``: the bracketing search over the integer delay.

    The solve at m tells where the optimum lies: fraction at its upper bound -> optimum at
    m+1 or beyond; at its lower bound -> at m or before; inside -> found.  Steps grow until
    the optimum is bracketed, then bisect.  At most ``rounds`` delays are solved.  With a delay
    window of W samples (the fraction spans [0, W]) the solve at m covers the dead times m .. m+W
    and the steps are W samples: the search is then the safeguard for an optimum outside the
    first window.
    """
    i_phi, width = solver.prob.np, solver.window
    tried: dict[int, _Solution] = {}
    solves = 0
    lo, hi = 0, m_cap       # the optimum's integer part lies in [lo, hi]
    current, step, moves = m, 1, 0
    w_current, duals = w0, None
    for _ in range(rounds):
        if progress:
            progress(f"fitting {solver.prob.model.name}: integer delay {current} samples"
                     + (f" (to {current + width})" if width > 1 else ""))
        sol, count = solver.solve_or_restart(current, w_current, duals, phi_start)
        solves += count
        tried[current] = sol
        phi = sol.w[i_phi]
        if phi > width - PHI_AT_BOUND:
            lo = max(lo, current + width)
            nxt = current + step * width if hi == m_cap else (lo + hi) // 2 - (width - 1) // 2
        elif phi < PHI_AT_BOUND and current > 0:
            hi = min(hi, current)
            nxt = current - step * width if lo == 0 else (lo + hi) // 2 - (width - 1) // 2
        else:
            break
        # the ARX start is usually within a few samples: the first two moves are single steps,
        # then the step doubles (a long way off is still reached in O(log) solves)
        moves += 1
        if moves >= 2:
            step *= 2
        nxt = int(min(max(nxt, lo), hi))
        if lo > hi or nxt in tried:
            break
        # warm start from the nearest solved delay, at the same total dead time where possible
        # (then the states of that solution are consistent with the new integer part)
        nearest = min(tried, key=lambda k: abs(k - nxt))
        w_current = tried[nearest].w.copy()
        w_current[i_phi] = _start_fraction(w_current[i_phi] + nearest - nxt, width)
        duals = tried[nearest].duals if abs(nearest - nxt) == width else None
        current = nxt
    return tried, solves


# ---------------------------------------------------------------------------------------------------
# The fit

def fit(log, model: Model = SOPDT, *, start: Mapping[str, float] | None = None, hold: str = "zoh",
        ic: str = "steady", weights=None, substeps: int | None = None, max_delay_steps: int = 12,
        max_iter: int = DEFAULT_MAX_ITER, search_delay: bool = True, warm: "FitResult | None" = None,
        progress: Callable[[str], None] | None = None, load=None, node_spacing: int | None = None,
        delay_window: int | None = None, hessian: str = "exact") -> FitResult:
    # long because its docstring documents every option; the body is about 45 lines
    """Fit ``model`` to a log by multiple shooting with a fractional dead time.

    Parameters
    ----------
    log : hotrod_nlp.io.Log
    model : Model
        Declarative model (default SOPDT).
    start : mapping, optional
        Start values by parameter name (``dead_time`` included); default the
        automated ARX fit's continuous-time equivalent.
    hold : {"zoh", "linear"}
    ic : {"steady", "free", "rest", "auto"}
        ``"auto"``: steady, unless the fit raises ``steady_start_contradicted``; then refitted
        with the initial state estimated (``"free"``), which the result's ``ic`` says.
    weights : array, optional
        Per-sample weights of the squared error (0 leaves a sample out of the
        fit, e.g. for validation on another part of the record).
    substeps : int, optional
        RK4 steps per interval piece; default from the fastest start time constant.
    max_delay_steps : int
        Most integer-delay moves the bracketing search may make.
    max_iter : int
        IPOPT iteration limit per solve.
    search_delay : bool
        Search the integer part of the dead time (default).  False keeps the start's integer
        part; the fraction is still fitted.
    warm : FitResult, optional
        A previous fit of the same model on a log of the same length (e.g. the full record
        before a fit on one half): its parameters, dead time and state trajectory start IPOPT.
    load : None, float or "auto"
        An unmeasured load estimated with the model (:mod:`hotrod_nlp.ident.load`): None (default)
        for none; a number, the length in seconds (the log's time unit) of the segments of a
        piecewise-constant load added to the plant input after the dead time, with the penalty
        :data:`~hotrod_nlp.ident.load.LOAD_KAPPA`; ``"auto"``, segment length and penalty chosen
        by validation on held-out blocks.  The result's ``load`` is then a
        :class:`~hotrod_nlp.ident.load.LoadEstimate`.
    node_spacing : int, optional
        Samples per shooting interval; default :func:`node_spacing_for` the start's lags (a node
        at every sample with a load).  Every sample is fitted whatever the spacing.
    delay_window : int, optional
        Whole samples the dead time may move within one IPOPT solve (default
        :func:`default_delay_window`; 1 with a load or ``search_delay=False``); the search over windows
        is the safeguard when the optimum lies outside the first.
    hessian : {"exact", "gauss-newton"}
        The Hessian IPOPT is given (docs/fit.md, "The transcription chosen"); the optimum is the
        same, the path to it differs.

    Returns
    -------
    FitResult
        ``result.success`` is False when IPOPT did not converge even after the
        fallback; the parameters are then the last iterate, flagged as such.
    """
    if ic == "auto":
        return _fit_auto_ic(log, model, dict(start=start, hold=hold, weights=weights, substeps=substeps,
                                             max_delay_steps=max_delay_steps, max_iter=max_iter,
                                             search_delay=search_delay, warm=warm, progress=progress,
                                             node_spacing=node_spacing, delay_window=delay_window,
                                             hessian=hessian), load)
    return _fit_fixed_ic(log, model, start=start, hold=hold, ic=ic, weights=weights, substeps=substeps,
                         max_delay_steps=max_delay_steps, max_iter=max_iter, search_delay=search_delay, warm=warm,
                         progress=progress, load=load, node_spacing=node_spacing, delay_window=delay_window,
                         hessian=hessian)


def _fit_fixed_ic(log, model, *, start, hold, ic, weights, substeps, max_delay_steps, max_iter, search_delay, warm,
                  progress, load, node_spacing, delay_window, hessian, deferred: bool = False,
                  screen: bool = False):
    """:func:`fit` with an initial condition other than "auto".  With ``deferred`` (no load) a
    :class:`_PendingFit`: the solve done, its result (covariance, warnings) made only when asked for.
    With ``screen`` (steady, no load) ``(result, _FreeStartPrediction or None)``."""
    if ic not in IC_CHOICES:
        raise OptionError(f"unknown initial condition {ic!r}; choose one of {', '.join(IC_CHOICES)}")
    if load is not None and not (isinstance(load, str) and load == "auto"):
        _segment_samples(load, float(log.sample_period), len(log.time))   # refuse a bad load before fitting
    require_excitation(log)
    data = _prepare(log, weights)
    _require_samples(log, model, ic, int(np.count_nonzero(data.weight > 0)), weights is not None)
    n, h = len(data.pv), data.h
    if warm is not None and (warm.model is not model or warm.n != n):
        raise OptionError("warm start needs a fit of the same model on a log of the same length")
    pv_map, pv_log = PvMap.of(model, data.pv), data.pv
    if pv_map is not None:
        log, data, start, warm = _normalised(pv_map, log, model, weights, start, warm)
    source = "given"
    if start is None:
        start, source = (warm.params, "warm") if warm is not None else _arx_start(log, model, ic=ic, load=load)
    values = model.start_values(start)
    lags = [values[k] for k in model.lag_names] or [DEFAULT_LAG_SAMPLES * h]
    if substeps is None:
        substeps = substeps_for(lags, h)
    data = replace(data, ic_scale=float(max(lags)))
    if load is not None:
        return _fit_load(log, model, load, pv_map, pv_log, data, values, warm,
                         _Options(hold, ic, substeps, max_iter, max_delay_steps + 1 if search_delay else 1, progress))
    window = int(default_delay_window(model) if delay_window is None else delay_window) if search_delay else 1
    if warm is not None and node_spacing is None and warm.problem_key is not None:
        node_spacing = warm.problem_key.node_spacing    # the warm fit's NLP shape: no new build
    # the NLP holds the model's whole window unless the caller names one: a fit with a smaller
    # window (a validation fold, search_delay=False) re-solves the same NLP, the fraction bounded
    capacity = window if delay_window is not None else max(window, default_delay_window(model))
    key = replace(_problem_key(model, n, hold, ic, substeps, lags, h, node_spacing, capacity), hessian=hessian)
    prob = problem_cache.get(key)
    start_point = _StartPoint.of(model, values, data, substeps, window)

    t_solve = _time.perf_counter()
    m, phi_start = start_point.integer_delay, start_point.fraction
    if warm is not None:
        m = int(min(max(warm.integer_delay - (window - 1) // 2, 0), n - 3))
        phi_start = float(min(max(warm.params[DEAD_TIME] / h - m, 0.0), window))
        w0 = start_point.scaled(prob, phi_start, warm.states, data)
    else:
        w0 = _initial_guess(prob, data, start_point, phi_start, m)
    best, best_m, info, tried = _solve(prob, data, start_point, max_iter, m, w0, phi_start,
                                       max_delay_steps + 1 if search_delay else 1, progress, t_solve, window=window,
                                       at_optimum=_start_is_optimum(source, model, hold, ic, weights))
    def result():
        return _make_result(prob, key, data, log, best, best_m, start_point, info, tried, pv_map, pv_log,
                            window=window, screen=screen)

    if not deferred:
        return result()
    return _PendingFit(info.success, _residuals(prob, data, best, start_point, pv_map), result)


@dataclass(frozen=True, eq=False)
class _PendingFit:
    """A solved fit whose :class:`FitResult` is made on request (``ic="auto"``'s free fit: the F test
    needs only its residuals, and its covariance -- the largest memory of a long record's fit, and a
    fifth of its time at 86 400 samples -- is wanted only when the free start is chosen)."""

    success: bool
    residuals: np.ndarray       # in the log's PV units, as FitResult.residuals
    result: Callable[[], "FitResult"]


def _normalised(pv_map: PvMap, log, model, weights, start, warm) -> tuple:
    """``(log, data, start, warm)`` in normalised PV units: a fit with an extreme PV offset or scale
    is solved in them and reported in the log's (:class:`PvMap`)."""
    log = log.with_arrays(pv=pv_map.normalise(np.asarray(log.pv, float)))
    data = _prepare(log, weights)
    start = None if start is None else pv_map.normalised_params(model, start)
    if warm is not None:
        warm = replace(warm, params=pv_map.normalised_params(model, warm.params), states=pv_map.normalise(warm.states))
    return log, data, start, warm


def _problem_key(model, n, hold, ic, substeps, lags, h, node_spacing, delay_window: int) -> ProblemKey:
    """The NLP of a fit without a load: its node spacing (default from the lags) and the delay window
    its data hold."""
    if node_spacing is None:
        node_spacing = node_spacing_for(lags, h, substeps)
    return ProblemKey(model, n, hold, ic, substeps, node_spacing=int(node_spacing), delay_window=int(delay_window))


def _start_is_optimum(source: str, model: Model, hold: str, ic: str, weights) -> bool:
    """Whether a start from ``source`` is already this fit's optimum, to SRIVC's tolerance: SRIVC's
    converged estimate of the model itself (:data:`~hotrod_nlp.ident.srivc.OWN_OPTIMUM_MODELS`), on the
    problem SRIVC solves -- ZOH input, every sample weighted alike, the initial state steady or free
    (as the fit's), no load (a load fit does not come here)."""
    return (source == "srivc" and model.name in srivc.OWN_OPTIMUM_MODELS and hold == "zoh"
            and ic in ("steady", "free") and weights is None)


def _solve(prob, data, start_point, max_iter, m, w0, phi_start, rounds, progress, t_solve, stage=None, window=1,
           at_optimum: bool = False):
    """``(best solution, its window's first integer delay, SolverInfo, every solution by that delay)``:
    the integer-delay search from ``w0`` at ``m`` over delay windows of ``window`` samples (with a load
    ``stage``: that stage's weight and bounds).  ``at_optimum`` (:func:`_start_is_optimum`): the first
    solve starts warm (:meth:`_Solver.solve`)."""
    solver = _Solver(prob, data, start_point, max_iter, stage, window, at_optimum)
    m_cap = _integer_delay_cap(data.cv, prob.n)
    tried, solves = _search_integer_delay(solver, min(m, m_cap), w0, phi_start, m_cap, rounds, progress)
    # best over everything tried (the cost is continuous across integer steps)
    best_m = min(tried, key=lambda k: (not tried[k].success, tried[k].cost))
    best = tried[best_m]
    info = SolverInfo(status=str(best.stats["return_status"]), success=bool(best.success),
                      iterations=int(sum(t.stats["iter_count"] for t in tried.values())),
                      seconds=_time.perf_counter() - t_solve, attempts=solves,
                      fallback=RESTART_FALLBACK if solves > len(tried) else None)
    return best, best_m, info, tried


# ---------------------------------------------------------------------------------------------------
# The unmeasured load (hotrod_nlp.ident.load): selection, relaxed refit, pruning, validation

@dataclass(frozen=True)
class _Options:
    """The fit options every stage of a load fit shares."""

    hold: str
    ic: str
    substeps: int | None
    max_iter: int
    rounds: int
    progress: Callable[[str], None] | None


@dataclass(frozen=True, eq=False)
class _LoadStage:
    """One solve of a load fit: the penalty weight and which increments are free.

    ``free`` is None in the penalised (selection) stage: every increment d_j - d_j-1 (j >= 1) is
    split into Delta+ - Delta-, both >= 0 and penalised by ``penalty``.  In the relaxed refit it is a
    boolean per segment: a free increment is Delta+ without bounds (Delta- fixed at 0, no penalty),
    every other one is fixed at 0.
    """

    segment: int
    load_scale: float
    penalty: float
    free: np.ndarray | None = None

    def bounds(self, prob: ShootingProblem, start: _StartPoint) -> dict:
        """IPOPT's bounds on the variables and constraints of this stage."""
        lbx = np.full(prob.n_w, -np.inf)
        ubx = np.full(prob.n_w, np.inf)
        lbx[:prob.np], ubx[:prob.np] = start.lower, start.upper
        lbx[prob.np], ubx[prob.np] = 0.0, 1.0
        d, plus, minus = prob.load_columns()
        lbx[d[0]] = ubx[d[0]] = 0.0          # the first segment carries no load (the ambient does)
        if self.free is None:
            lbx[plus], lbx[minus] = 0.0, 0.0
        else:
            lbx[plus] = np.where(self.free, -np.inf, 0.0)
            ubx[plus] = np.where(self.free, np.inf, 0.0)
            lbx[minus] = ubx[minus] = 0.0
        lbx[plus[0]] = ubx[plus[0]] = lbx[minus[0]] = ubx[minus[0]] = 0.0
        n_eq = prob.n_eq + prob.n_load_eq
        return dict(lbx=lbx, ubx=ubx, lbg=np.zeros(n_eq + prob.n_ineq),
                    ubg=np.concatenate([np.zeros(n_eq), np.full(prob.n_ineq, np.inf)]))

    def estimate(self, prob: ShootingProblem, w, data: _Data, load_cov, units) -> LoadEstimate:
        """The :class:`LoadEstimate` of the relaxed solution ``w`` (steps merged and tested)."""
        d = prob.load_columns()[0]
        levels = self.load_scale * np.asarray(w)[d]
        boundaries = np.flatnonzero(self.free)
        sizes = levels[boundaries] - levels[boundaries - 1]
        times = data.time[boundaries * self.segment]
        cov = load_cov if load_cov is not None else np.full((sizes.size, sizes.size), np.nan)
        steps, _ = load_model.merge_steps(boundaries, times, sizes, cov)
        steps = tuple(st for st in steps if load_model.significant(st))
        return LoadEstimate(segment_s=self.segment * data.h, unit=(units or {}).get("cv") or "", steps=steps,
                            chosen_by="user", levels=levels)


def _segment_samples(load, h: float, n: int) -> int:
    """The segment length in samples of ``load`` seconds; :class:`OptionError` when unusable."""
    try:
        seconds = float(load)
    except (TypeError, ValueError):
        raise OptionError(f"load must be None, 'auto' or a segment length in seconds, not {load!r}") from None
    samples = int(round(seconds / h)) if math.isfinite(seconds) else 0
    if seconds <= 0 or samples < load_model.MIN_SEGMENT_SAMPLES or samples > (n - 1) // 2:
        raise OptionError(f"a load segment of {load!r} s is {samples} samples; it must be between "
                          f"{load_model.MIN_SEGMENT_SAMPLES} samples ({load_model.MIN_SEGMENT_SAMPLES * h:g} s) and "
                          f"half the record ({(n - 1) // 2} samples)")
    return samples


def _cv_spread(cv) -> float:
    """The scale of the load's decision variables: the CV's spread (CV units)."""
    cv = np.asarray(cv, float)
    return float(max(np.ptp(cv) / 2, np.std(cv), CV_SPAN_FLOOR))


def _fit_load(log, model, load, pv_map, pv_log, data, values, warm, opts: _Options) -> FitResult:
    """``fit(load=...)``: the baseline fit without a load, then the load fit (or ``"auto"``'s choice)."""
    weights = None if np.all(data.weight == 1) else data.weight
    physical = log if pv_map is None else log.with_arrays(pv=pv_log)
    start = values if warm is None else None
    base_warm = None if warm is None else _physical_warm(warm, pv_map, model)
    base = fit(physical, model, start=None if start is None else _physical_params(start, pv_map, model),
               hold=opts.hold, ic=opts.ic, weights=weights, substeps=opts.substeps, max_iter=opts.max_iter,
               max_delay_steps=max(opts.rounds - 1, 0), search_delay=opts.rounds > 1, warm=base_warm,
               progress=opts.progress)
    n, h = len(data.pv), data.h
    if isinstance(load, str) and load == "auto":
        return _auto_load(physical, model, base, weights, opts)
    return _load_fit(physical, model, base, _segment_samples(load, h, n), load_model.LOAD_KAPPA, weights, opts)


def _physical_params(params, pv_map, model):
    if pv_map is None:
        return dict(params)
    names = set(model.parameter_names)
    return {k: pv_map.value(model.parameter(k).unit, v) if k in names else v for k, v in params.items()}


def _physical_warm(warm, pv_map, model):
    if pv_map is None:
        return warm
    return replace(warm, params=_physical_params(warm.params, pv_map, model),
                   states=pv_map.offset + pv_map.scale * warm.states)


def _load_penalty(base: FitResult, kappa: float, weight, pv_map: PvMap | None, data: _Data,
                  load_scale: float) -> float:
    """The penalty weight in the scaled objective: :func:`~hotrod_nlp.ident.load.penalty_weight` with
    the noise the smaller of the baseline fit's sigma and the PV's first differences', and the
    weighted norm of the baseline model's response to a unit load step at the record's middle."""
    step = np.where(np.arange(base.n) >= base.n // 2, 1.0, 0.0)
    response = base.simulate(base.cv + step) - base.simulate(base.cv)
    norm = float(np.sqrt(np.sum(weight * response**2)))
    sigma = min(base.sigma, load_model.noise_sd(base.pv))
    lam = load_model.penalty_weight(kappa, sigma, norm)
    if pv_map is not None:
        lam /= pv_map.scale**2
    return lam * load_scale / data.x_scale**2


def _load_fit(log, model, base: FitResult, segment: int, kappa: float, weights, opts: _Options,
              warm_load: FitResult | None = None, relax: bool = True, support=None) -> FitResult:
    """The load fit at one segment length and penalty: selection, then the relaxed refit (module
    ``load``).  ``base`` is a fit without load of the same log (it sets the penalty); the solves
    start from ``warm_load`` (a load fit of the same log, its load mapped onto this segment grid)
    when given, else from ``base``.  ``relax=False`` stops after the penalised stage (the
    validation of ``load="auto"`` compares penalised fits, as the lasso's cross-validation does);
    a ``support`` (which increments are free, one per segment) skips it: the relaxed refit of the
    boundaries that stage of ``warm_load`` selected."""
    t_solve = _time.perf_counter()
    data = _prepare(log, weights)
    pv_map, pv_log = PvMap.of(model, data.pv), data.pv
    warm = base if warm_load is None else warm_load
    if pv_map is not None:
        log = log.with_arrays(pv=pv_map.normalise(data.pv))
        data = _prepare(log, weights)
        warm = replace(warm, params=pv_map.normalised_params(model, warm.params), states=pv_map.normalise(warm.states))
    values = model.start_values(warm.params)
    substeps = base.problem_key.substeps
    lags = [values[k] for k in model.lag_names] or [DEFAULT_LAG_SAMPLES * data.h]
    data = replace(data, ic_scale=float(max(lags)))
    key = ProblemKey(model, len(data.pv), opts.hold, opts.ic, substeps, segment)
    prob = problem_cache.get(key)
    start_point = _StartPoint.of(model, values, data, substeps)
    load_scale = _cv_spread(data.cv)
    penalty = _load_penalty(base, kappa, data.weight, pv_map, data, load_scale)
    m = warm.integer_delay
    phi = float(min(max(warm.params[DEAD_TIME] / data.h - m, 0.0), 1.0))
    levels = np.zeros(prob.n_load) if warm_load is None else _regrid_load(warm_load, prob) / load_scale
    w0 = start_point.scaled(prob, phi, warm.states, data, levels)
    d, plus, minus = prob.load_columns()
    if support is not None:
        return _relaxed_load_fit(prob, key, data, log, start_point, opts, t_solve, segment, load_scale, kappa,
                                 np.asarray(support, bool), w0, m, pv_map, pv_log)
    best, m, info, tried = _solve(prob, data, start_point, opts.max_iter, m, w0, phi, opts.rounds,
                                  opts.progress, t_solve, _LoadStage(segment, load_scale, penalty))
    if not relax:
        every = np.arange(prob.n_load) > 0
        result = _make_result(prob, key, data, log, best, m, start_point, info, tried, pv_map, pv_log,
                              _LoadStage(segment, load_scale, penalty, every))
        return replace(result, load=replace(result.load, kappa=kappa))
    free = load_model.selected_increments(best.w[plus] - best.w[minus])
    free[0] = False
    return _relaxed_load_fit(prob, key, data, log, start_point, opts, t_solve, segment, load_scale, kappa, free,
                             best.w, m, pv_map, pv_log)


def _relaxed_load_fit(prob, key, data, log, start_point, opts, t_solve, segment, load_scale, kappa, free, w, m,
                      pv_map, pv_log) -> FitResult:
    """The relaxed refit from decision vector ``w`` at integer delay ``m``: the increments ``free``
    unpenalised, every other one 0 (module ``load``)."""
    d, plus, minus = prob.load_columns()
    stage = _LoadStage(segment, load_scale, 0.0, free)
    w_start = w.copy()
    w_start[plus] = np.where(free, w[plus] - w[minus], 0.0)
    w_start[minus] = 0.0
    w_start[d] = np.cumsum(w_start[plus])
    best, m, info, tried = _solve(prob, data, start_point, opts.max_iter, m, w_start, float(w[prob.np]),
                                  opts.rounds, opts.progress, t_solve, stage)
    result = _make_result(prob, key, data, log, best, m, start_point, info, tried, pv_map, pv_log, stage)
    return replace(result, load=replace(result.load, kappa=kappa))


def _regrid_load(result: FitResult, prob: ShootingProblem) -> np.ndarray:
    """The load levels of ``result`` (CV units) averaged onto the segments of ``prob`` (the first 0)."""
    old = int(round(result.load.segment_s / result.sample_period))
    k = np.arange(prob.n - 1)
    per_interval = result.load.levels[np.minimum(k // old, result.load.levels.size - 1)]
    seg = prob.segment_of_interval()
    levels = np.bincount(seg, per_interval, prob.n_load) / np.maximum(np.bincount(seg, minlength=prob.n_load), 1)
    levels[0] = 0.0
    return levels


def _fit_auto_ic(log, model, kwargs, load) -> FitResult:
    """``fit(ic="auto")``: the steady start, and the free initial state when the data contradict it
    (and the record has samples enough for the free fit).

    The free fit is made too and compared by the extra-sum-of-squares F test
    (:func:`~hotrod_nlp.ident.fit_warnings.initial_state_f_test`): a steady start far from the record's
    can wreck the whole steady fit, and then its early residuals are no worse than the rest.  With
    a load the free fit is the load fit at the steady one's segment length and penalty, started
    from it (no second validation).

    Without a load the free fit is solved only when it could change the answer: when the early
    residuals already contradict the steady start, or when the steady fit's one-step prediction of
    the F statistic (:class:`_FreeStartPrediction`) reaches
    :data:`~hotrod_nlp.ident.fit_warnings.FREE_FIT_SCREEN_F`."""
    if load is None:
        steady, predicted = _fit_fixed_ic(log, model, ic="steady", load=None, **kwargs, screen=True)
    else:
        steady, predicted = fit(log, model, ic="steady", load=load, **kwargs), None
    contradicted = [w for w in steady.warnings if w[0] == "steady_start_contradicted"]
    n_fit = steady.n if steady.weights is None else int(np.count_nonzero(steady.weights > 0))
    if n_fit < min_samples(model, "free"):
        return steady
    # the free parameters: the model's, the dead time and every initial state (and the load's steps)
    dof = n_fit - (len(model.parameters) + 1 + len(model.states))
    # the states the free start adds: all of them, but an integrating model's steady-drift start
    # already estimates its PV level (docs/fit.md, "The integrating model")
    added = len(model.states) - (1 if model.integrating else 0)
    if not contradicted and predicted is not None:
        f_predicted = initial_state_f_test(predicted.sse_steady, predicted.sse_free, predicted.residuals_free,
                                           added, dof)
        if f_predicted < FREE_FIT_SCREEN_F:   # False for a NaN: then the free fit is solved
            return steady
    if load is None:
        free = _fit_fixed_ic(log, model, ic="free", load=None, **{**kwargs, "warm": None}, deferred=True)
    else:
        opts = _Options(kwargs["hold"], "free", kwargs["substeps"], kwargs["max_iter"],
                        kwargs["max_delay_steps"] + 1 if kwargs["search_delay"] else 1, kwargs["progress"])
        segment = int(round(steady.load.segment_s / steady.sample_period))
        free = _load_fit(log, model, steady, segment, steady.load.kappa, kwargs["weights"], opts, steady)
        free = replace(free, load=replace(free.load, chosen_by=steady.load.chosen_by,
                                          validation=steady.load.validation))
    mask = np.ones(steady.n, bool) if steady.weights is None else steady.weights > 0
    wts = np.ones(steady.n) if steady.weights is None else steady.weights
    # the F statistic is a ratio: residuals in units of their largest magnitude keep it finite on a
    # PV so small (1e-300) that its squared errors underflow
    scale = max(float(np.max(np.abs(steady.residuals[mask]), initial=0.0)),
                float(np.max(np.abs(free.residuals[mask]), initial=0.0))) or 1.0
    sse_steady = float(np.sum(wts[mask] * (steady.residuals[mask] / scale) ** 2))
    sse_free = float(np.sum(wts[mask] * (free.residuals[mask] / scale) ** 2))
    steps = 0 if load is None else len(free.load.steps)   # free is a _PendingFit without a load
    f_stat = initial_state_f_test(sse_steady, sse_free, free.residuals[mask] / scale * np.sqrt(wts[mask]),
                                  added, dof - steps)
    if not contradicted and f_stat > STEADY_START_F and free.success:
        contradicted = [steady_start_warning(f_stat)]
    if not contradicted or not free.success:
        return steady
    if isinstance(free, _PendingFit):
        free = free.result()
    return replace(free, warnings=with_warning(free.warnings, contradicted))


def _response_time(fit_: FitResult) -> float:
    """Dead time plus the sum of the lags of a fit: the time scale of its response."""
    return fit_.params[DEAD_TIME] + sum(fit_.params[k] for k in fit_.model.lag_names)


def _auto_load(log, model, base: FitResult, weights, opts: _Options) -> FitResult:
    """``load="auto"``: every segment length of :func:`~hotrod_nlp.ident.load.segment_candidates`
    times every penalty of :data:`~hotrod_nlp.ident.load.AUTO_KAPPAS`, and no load at all, fitted on
    the even blocks of :func:`~hotrod_nlp.ident.load.validation_weights`; the one whose trajectory
    is closest to the held-out blocks (MSE) is refitted on the whole record."""
    n, h = base.n, base.sample_period
    user = np.ones(n) if weights is None else np.asarray(weights, float)
    train = load_model.validation_weights(n) * user
    held = (train == 0) & (user > 0)
    if not np.any(train > 0) or not np.any(held):
        raise OptionError("load='auto' needs fitted samples in both the training and the held-out blocks")

    def held_out_mse(result):
        return float(np.mean(result.residuals[held] ** 2)) if result.success else math.inf

    candidates = []
    previous = None
    # each candidate starts from the one before (same record and weights): only the first pays
    # for the integer-delay search from the biased fit without a load.  No load at all is not a
    # separate candidate: with no step worth its penalty the penalised fit is the fit without one.
    for segment in load_model.segment_candidates(_response_time(base), h, n):
        for kappa in load_model.AUTO_KAPPAS:
            trial = _load_fit(log, model, base, segment, kappa, train, opts, previous, relax=False)
            candidates.append((segment, kappa, held_out_mse(trial), trial))
            previous = trial if trial.success else previous
    segment, kappa, _, chosen = min(candidates, key=lambda c: c[2])
    table = tuple((s * h, k, e) for s, k, e, _ in candidates)
    # the boundaries the chosen candidate selected, relaxed on the whole record (a second penalised
    # fit on it would select again what the held-out blocks already confirmed)
    support = load_model.selected_increments(np.diff(chosen.load.levels, prepend=0.0) / _cv_spread(chosen.cv))
    support[0] = False
    final = _load_fit(log, model, base, segment, kappa, weights, opts, chosen, support=support)
    return replace(final, load=replace(final.load, chosen_by="validation", validation=table))


def min_samples(model: Model, ic: str = "steady") -> int:
    """Fewest fitted samples a fit of ``model`` accepts: :data:`MIN_SAMPLES_PER_PARAMETER` per
    estimated parameter (the model's, the dead time, and the initial states when ``ic="free"``, or
    the PV level of an integrating model with ``ic="steady"``)."""
    free_states = {"free": len(model.states), "steady": 1 if model.integrating else 0}.get(ic, 0)
    estimated = len(model.parameters) + 1 + free_states
    return MIN_SAMPLES_PER_PARAMETER * estimated


def _require_samples(log, model: Model, ic: str, n_fit: int, weighted: bool) -> None:
    """Refuse (:class:`LogError`, naming the file and the fix) a fit with too few samples."""
    need = min_samples(model, ic)
    if n_fit < need:
        have = f"{n_fit} weighted samples" if weighted else f"the log has {n_fit}"
        raise LogError(f"a {model.name} fit estimates {need // MIN_SAMPLES_PER_PARAMETER} parameters and needs "
                       f"at least {need} samples ({MIN_SAMPLES_PER_PARAMETER} per parameter), {have}",
                       path=getattr(log, "source", None),
                       fix=f"use a record of at least {need} samples, or a model with fewer parameters")


# ---------------------------------------------------------------------------------------------------
# The result: trajectory, covariance, warnings

def _autocorrelation_robust_covariance(J, r, JtJ_inv, dof, n_fit):
    r"""Covariance of the least-squares estimate with autocorrelated residuals (Newey-West).

    .. math::  \mathrm{Cov} = (J^\top J)^{-1} \Big(\sum_{|l| \le L} w_l \Gamma_l\Big) (J^\top J)^{-1},
               \quad \Gamma_l = \sum_t g_t g_{t-l}^\top,\ g_t = J_t r_t,\ w_l = 1 - \frac{|l|}{L+1}

    For white residuals (L = 0) this is the Gauss-Newton :math:`\hat\sigma^2 (J^\top J)^{-1}`.
    Quantised PV (whole degrees) and slow unmodelled effects make the simulation error
    correlated over many samples; ignoring that makes standard errors too small by the square
    root of the correlation length.  The bandwidth L is the lag where the residual
    autocorrelation first falls below :data:`ACF_CUTOFF` (at most n/4).  Newey & West,
    Econometrica 55 (1987) 703-708.
    """
    r = np.asarray(r, float)
    acf, bandwidth = residual_autocorrelation(r, ACF_CUTOFF)
    G = J * r[:, None]
    B = G.T @ G
    if bandwidth:
        # sum_l w_l Gamma_l = G^T H, H the Bartlett-weighted sum of the lagged scores: one product
        # instead of one per lag (L products of N rows cost O(N L): 0.9 s at N = 86 400 with L = 1745)
        cross = G.T @ _bartlett_lagged_sum(G, bandwidth)
        B += cross + cross.T
    return JtJ_inv @ B @ JtJ_inv * (n_fit / dof)


def _bartlett_lagged_sum(G: np.ndarray, bandwidth: int) -> np.ndarray:
    r"""``H[t] = sum_{l=1..L} (1 - l/(L+1)) G[t-l]`` (rows; ``G`` zero before the record), so that
    :math:`G^\top H = \sum_{l=1}^{L} w_l \Gamma_l` of :func:`_autocorrelation_robust_covariance`:
    each column convolved with the Bartlett taps by FFT, O(N log N) whatever the bandwidth."""
    n = G.shape[0]
    taps = np.zeros(bandwidth + 1)
    taps[1:] = 1.0 - np.arange(1, bandwidth + 1) / (bandwidth + 1.0)
    size = 1 << (n + bandwidth).bit_length()           # at least the linear convolution's n + L
    spectrum = np.fft.rfft(G, size, axis=0) * np.fft.rfft(taps, size)[:, None]
    return np.fft.irfft(spectrum, size, axis=0)[:n]


def _at_bound(p_tilde, lower, upper) -> list:
    """Indices of the scaled parameters that ended at a bound."""
    def near(bound, gap):
        return math.isfinite(bound) and gap < BOUND_RTOL * max(1, abs(bound))

    return [i for i in range(p_tilde.size)
            if near(lower[i], p_tilde[i] - lower[i]) or near(upper[i], upper[i] - p_tilde[i])]


@dataclass(frozen=True, eq=False)
class _Covariance:
    """Standard errors and correlations of the free parameters, and how their computation went."""

    stderr: dict
    stderr_white: dict
    estimated: tuple
    correlation: np.ndarray
    sigma: float
    condition: float | None     # of J'J; None when not reached
    error: str | None           # exception type when the computation failed
    load_cov: np.ndarray | None = None   # of the load's selected increments (CV units)
    free_start: "_FreeStartPrediction | None" = None   # asked for by ic="auto" (_covariance's screen)


@dataclass(frozen=True, eq=False)
class _FreeStartPrediction:
    r"""What the free-initial-state fit would reach from a steady fit, by one Gauss-Newton step.

    At the steady solution the residuals' sensitivities :math:`J` to every quantity the free fit
    estimates (the parameters, the dead time and every initial state) give the linearised free fit:
    its residuals :math:`r - Q Q^\top r` (:math:`J = QR`), and their sum of squares
    :math:`\mathrm{SSE}_\mathrm{steady} - \lVert Q^\top r \rVert^2`.  This is the
    Lagrange-multiplier (score) form of the extra-sum-of-squares test (Seber & Wild,
    *Nonlinear Regression*, 1989, ch. 5): it needs the restricted fit alone.  Weighted residuals of
    the fitted samples, in the solve's PV units (the F statistic is a ratio of them)."""

    sse_steady: float
    sse_free: float
    residuals_free: np.ndarray


def _free_start_prediction(J: np.ndarray, r: np.ndarray) -> _FreeStartPrediction | None:
    """The :class:`_FreeStartPrediction` of sensitivities ``J`` and weighted residuals ``r`` (fitted rows
    only); None when they are not finite, and the free fit must then be solved to know."""
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        return None
    # Householder QR: Q spans at least J's columns even when J is rank deficient, so the predicted
    # gain is never smaller than the linearised one (the screen then errs towards solving)
    q = np.linalg.qr(J, mode="reduced")[0]
    gain = q @ (q.T @ r)
    sse = float(r @ r)
    return _FreeStartPrediction(sse, sse - float(gain @ gain), r - gain)


def _covariance(prob, data, w, P, p_scale, at_bound, phi_at_bound, resid, mask, stage=None,
                screen: bool = False) -> _Covariance:
    """Gauss-Newton covariance via the implicit-function theorem (module docstring), robust to
    autocorrelated residuals; a singular sensitivity system is reported, never raised.

    With ``screen`` (a steady fit without a load) the same sensitivity solve also gives the
    :class:`_FreeStartPrediction` of ``ic="auto"``: its right-hand side gains the columns the free
    fit adds, which leaves the covariance's own columns the same to the last bit (every column is
    solved on its own).

    With a load ``stage`` (the relaxed refit) the load levels d_1.. are free too, and their
    sensitivities are mapped onto the selected increments (d = B a, B[j, s] = 1 where segment j
    is at or after the s-th selected boundary): the covariance then covers the model's parameters
    and the load's steps jointly."""
    n, nx, npar, names = prob.n, prob.nx, prob.np, prob.model.parameter_names
    free_q = [i for i in range(npar) if i not in at_bound] + ([] if phi_at_bound else [npar])
    x_cols = prob.state_columns().ravel()
    # the initial states the initial condition leaves free are estimated: every one with
    # ic="free", the PV level of an integrating model with ic="steady"
    n_x0 = nx - prob.n_ic if prob.ic != "rest" else 0
    free_q += list(x_cols[nx - n_x0:nx])
    dep = np.concatenate([x_cols[:nx - n_x0], x_cols[nx:]])
    boundaries = np.flatnonzero(stage.free) if stage is not None else np.zeros(0, int)
    if stage is not None:
        d_cols = prob.load_columns()[0][1:]
        free_q += [int(c) for c in d_cols]
        basis = (np.arange(1, prob.n_load)[:, None] >= boundaries[None, :]).astype(float)
    load_cov = np.full((boundaries.size, boundaries.size), np.nan)
    stderr = {k: float("nan") for k in list(names) + [DEAD_TIME]}
    stderr_white = dict(stderr)
    estimated, corr = (), np.zeros((0, 0))
    n_fit = int(mask.sum())
    dof = max(n_fit - len(free_q), 1)
    sigma = math.sqrt(float(np.sum(data.weight[mask] * resid[mask] ** 2)) / dof)
    condition = error = free_start = None
    try:
        # (CasADi's sparse QR: the banded solve costs O(N), and the CLI does not import scipy.sparse)
        Jg = prob.equality_jacobian(w, P)
        dep_list, free_list = [int(i) for i in dep], [int(i) for i in free_q]
        screened = screen and stage is None and prob.ic == "steady"
        # the free fit's extra columns: the parameters (and dead time) held at a bound here, which it
        # may move, and the initial states the steady rows pin -- as a shift of those rows' right-hand
        # side, which moves the states as a shift of the pinned states does (the same span)
        held = [i for i in range(npar + 1) if i not in free_q] if screened else []
        rhs = ca.densify(Jg[:, free_list + held])
        if screened:
            rhs = ca.horzcat(rhs, ca.DM(np.eye(prob.n_eq, prob.n_ic)))
        S = -ca.solve(Jg[:, dep_list], rhs, "qr")
        # J = Jr V, V the free columns' unit vectors and the dependent ones' sensitivities S, made
        # element by element without Jr itself (the sparse residual Jacobian, seven numbers a sample)
        V = np.zeros((prob.n_w, S.shape[1]))
        V[free_list + held, np.arange(len(free_list) + len(held))] = 1.0
        V[dep_list, :] = np.array(S)
        J = prob.residual_sensitivities(w, P, V)
        if screened:
            free_start = _free_start_prediction(J[mask], (resid * np.sqrt(data.weight))[mask])
            J = np.ascontiguousarray(J[:, :len(free_list)])   # the covariance's columns, laid out as alone
        # physical units: p = p_tilde * p_scale, dead_time = (m + phi) * h, x0 = offset + scale * x0_tilde
        unit = np.array([p_scale[i] if i < npar else (data.h if i == npar else data.x_scale) for i in free_q])
        if stage is not None:
            n_d = prob.n_load - 1
            J = np.hstack([J[:, :J.shape[1] - n_d], J[:, J.shape[1] - n_d:] @ basis])
            unit = np.concatenate([unit[:unit.size - n_d], np.full(boundaries.size, stage.load_scale)])
            free_q = free_q[:len(free_q) - n_d] + [-1 - i for i in range(boundaries.size)]
        with np.errstate(over="ignore", invalid="ignore"):
            JtJ = J.T @ J
        if not np.all(np.isfinite(JtJ)):
            raise FloatingPointError("non-finite sensitivities")
        condition = np.linalg.cond(JtJ)
        # singular (warning not_identifiable): the pseudo-inverse's diagonal is no standard error,
        # so every one stays "not determined"; its correlations still name the parameters that trade
        singular = not condition <= SINGULAR_CONDITION
        JtJ_inv = np.linalg.pinv(JtJ, rcond=PINV_RCOND, hermitian=True)
        # plain Gauss-Newton: sigma^2 (J'J)^-1, right for white residuals
        cov_white = JtJ_inv * sigma**2 * np.outer(unit, unit)
        # reported: the same with the residuals' autocorrelation (quantisation, unmodelled slow
        # effects) accounted for -- see _autocorrelation_robust_covariance
        cov = _autocorrelation_robust_covariance(J, resid * np.sqrt(data.weight), JtJ_inv, dof, n_fit)
        cov = cov * np.outer(unit, unit)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
        se_white = np.sqrt(np.clip(np.diag(cov_white), 0, None))
        label = [("load" if i < 0 else names[i]) if i < npar else (DEAD_TIME if i == npar else f"x0_{i - npar - 1}")
                 for i in free_q]
        for lab, s_robust, s_white in zip(label, se, se_white):
            if lab in stderr and not singular:
                stderr[lab] = float(s_robust)
                stderr_white[lab] = float(s_white)
        if boundaries.size and not singular:
            load_cov = cov[-boundaries.size:, -boundaries.size:]
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(se, se)
        keep = [j for j, lab in enumerate(label) if not (lab.startswith("x0_") or lab == "load")]
        corr = corr[np.ix_(keep, keep)]
        estimated = tuple(label[j] for j in keep)
    except Exception as exc:  # a singular sensitivity system: report, never crash
        error = type(exc).__name__
    return _Covariance(stderr, stderr_white, estimated, corr, sigma, condition, error, load_cov, free_start)


def _trajectory(prob, data, best: _Solution, start: _StartPoint) -> tuple:
    """``(X, fitted, residuals)`` of the solution ``best``, in the solve's PV units."""
    X = data.x_offset + data.x_scale * prob.states_of(best.w, best.P)
    fitted = prob.output(X, best.w[:prob.np] * start.p_scale)
    return X, fitted, data.pv - fitted


def _residuals(prob, data, best: _Solution, start: _StartPoint, pv_map: PvMap | None) -> np.ndarray:
    """The residuals of ``best`` in the log's PV units (those of :func:`_make_result`)."""
    resid = _trajectory(prob, data, best, start)[2]
    return resid if pv_map is None else pv_map.scale * resid


def _make_result(prob, key, data, log, best: _Solution, m, start: _StartPoint, info, tried,
                 pv_map: PvMap | None = None, pv_log=None, stage=None, window: int = 1,
                 screen: bool = False) -> FitResult:
    """The :class:`FitResult` of the solution ``best`` of the delay window of ``window`` samples from
    integer delay ``m``; with ``pv_map`` the solution is in normalised PV units, and the result in
    the log's (its PV ``pv_log``).  With ``screen``, ``(result, _FreeStartPrediction or None)``."""
    model, n, nx, npar = prob.model, prob.n, prob.nx, prob.np
    names = model.parameter_names
    w = best.w
    p_tilde, phi = w[:npar], float(w[npar])
    pvec = p_tilde * start.p_scale
    # the solve's window starts at m; its whole samples of phi are integer delay, the rest fraction
    whole, fraction = _split_delay(phi, window)
    covered = frozenset(k + j for k in tried for j in range(window))
    X, fitted, resid = _trajectory(prob, data, best, start)
    mask = data.weight > 0
    mse = float(np.sum(data.weight[mask] * resid[mask] ** 2) / np.sum(data.weight[mask]))
    at_bound = _at_bound(p_tilde, start.lower, start.upper)
    phi_at_bound = m == 0 and phi < ZERO_DEAD_TIME_FRACTION
    if prob.n >= RELEASE_SOLVERS_SAMPLES:
        prob.release_solvers()   # IPOPT's memory goes before the covariance's comes (a long record's peak)
    cov = _covariance(prob, data, w, best.P, start.p_scale, at_bound, phi_at_bound, resid, mask, stage, screen)
    pv = data.pv
    if pv_map is not None:
        # back to the log's units; the MSE may underflow for a tiny PV scale (the summary says so)
        pvec = np.array([pv_map.value(par.unit, v) for par, v in zip(model.parameters, pvec)])
        X, fitted = pv_map.offset + pv_map.scale * X, pv_map.offset + pv_map.scale * fitted
        resid, mse, pv = pv_map.scale * resid, mse * pv_map.scale**2, pv_log
        cov = pv_map.physical_covariance(model, cov)
    params = {k: float(v) for k, v in zip(names, pvec)}
    params[DEAD_TIME] = (m + phi) * data.h
    warnings = fit_warnings(FitFacts(
        model=model, params=params, stderr=cov.stderr, correlation=cov.correlation, estimated=cov.estimated,
        converged=info.success, solver_status=info.status,
        bound_parameters=tuple((names[i], pvec[i]) for i in at_bound), integer_delay=m + whole, fraction=fraction,
        dead_time_at_zero=phi_at_bound, solved_delays=covered, condition=cov.condition,
        covariance_error=cov.error, time=data.time, cv=data.cv,
        early=(early_residual_test(resid, data.weight, cov.sigma,
                                   params[DEAD_TIME] + sum(params[k] for k in model.lag_names), data.h)
               if prob.ic == "steady" else None)))
    search = tuple(sorted((k + _split_delay(v.w[npar], window)[0], v.cost, _split_delay(v.w[npar], window)[1])
                          for k, v in tried.items()))
    result = FitResult(
        model=model, params=params, stderr=cov.stderr, correlation=cov.correlation, estimated=cov.estimated,
        mse=mse, n=n, residuals=resid, fitted=fitted, time=data.time, cv=data.cv, pv=pv, solver=info,
        warnings=warnings, hold=prob.hold, ic=prob.ic, sample_period=data.h, integer_delay=m + whole,
        delay_search=search, x0=X[:, 0].copy(), sigma=cov.sigma,
        weights=None if np.all(data.weight == 1) else data.weight, stderr_white=cov.stderr_white, states=X,
        units=dict(getattr(log, "units", {}) or {}), problem_key=key,
        load=None if stage is None else stage.estimate(prob, w, data, cov.load_cov, getattr(log, "units", None)),
        delay_window=window, compiled_kernels=prob.compiled_kernels,
    )
    return (result, cov.free_start) if screen else result
