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
:math:`\phi`.  The fraction is a decision variable of the NLP; the integer part
is chosen by an outer bracketing search that changes only the NLP's *parameters*
(the shifted input arrays), so the NLP is built once per model and data length.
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
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from hotrod_nlp.errors import FitError, OptionError
from hotrod_nlp.ident.integrate import rk4_piece, substeps_for
from hotrod_nlp.ident.models import DEAD_TIME, SOPDT, Model

__all__ = [
    "cached_problems",
    "ShootingProblem",
    "SolverInfo",
    "FitResult",
    "fit",
    "get_problem",
    "HOLDS",
    "INITIAL_CONDITIONS",
]

HOLDS = ("zoh", "linear")
INITIAL_CONDITIONS = ("steady", "free", "rest")

# Warning thresholds (documented in docs/fit.md).
TAU_EQUAL_RTOL = 0.05          # |tau1 - tau2| / tau1 below this (or below 3 standard errors): not separable
HIGH_CORRELATION = 0.95        # |corr| above this: parameters trade off
SETTLE_FACTOR = 3.0            # record after last CV change shorter than 3 x (sum of lags)
PHI_AT_BOUND = 1e-4            # a dead-time fraction this close to 0 or 1 is at its bound (interior point)


@dataclass(frozen=True)
class SolverInfo:
    """What IPOPT reported."""

    status: str
    success: bool
    iterations: int
    seconds: float
    attempts: int = 1
    fallback: str | None = None

    def to_dict(self):
        return {"status": self.status, "success": self.success, "iterations": self.iterations,
                "seconds": self.seconds, "attempts": self.attempts, "fallback": self.fallback}


class ShootingProblem:
    """The multiple-shooting NLP for one model, data length, hold and initial condition.

    Built once; :meth:`solve` re-solves it with new data passed as NLP
    parameters (PV, weights, the input shifted by the integer delay, scales).

    Parameters
    ----------
    model : Model
    n : int
        Number of samples.
    hold : {"zoh", "linear"}
        Input between samples.
    ic : {"steady", "free", "rest"}
        Initial condition: steady state at the first (delayed) CV, estimated,
        or every state at the first PV.
    substeps : int
        RK4 steps per piece of each interval.
    """

    def __init__(self, model: Model, n: int, *, hold: str = "zoh", ic: str = "steady", substeps: int = 1,
                 max_iter: int = 300):
        if hold not in HOLDS:
            raise OptionError(f"unknown hold {hold!r}; choose one of {', '.join(HOLDS)}")
        if ic not in INITIAL_CONDITIONS:
            raise OptionError(f"unknown initial condition {ic!r}; choose one of {', '.join(INITIAL_CONDITIONS)}")
        if n < 3:
            raise OptionError(f"need at least 3 samples to fit, got {n}")
        self.model, self.n, self.hold, self.ic, self.substeps = model, n, hold, ic, substeps
        self.max_iter = int(max_iter)
        self.nx = len(model.states)
        self.np = len(model.parameters)
        t_build = _time.perf_counter()
        self._build_interval()
        self._build_nlp()
        self.build_seconds = _time.perf_counter() - t_build
        self._sim_cache: dict[int, ca.Function] = {}

    # -- the interval map -------------------------------------------------------------------------
    def _build_interval(self):
        """F(x_k, p, phi, u_before, u_at, u_after, t_k, h) -> x_{k+1} in physical units."""
        model, nx = self.model, self.nx
        x = ca.SX.sym("x", nx)
        p = ca.SX.sym("p", self.np)
        phi = ca.SX.sym("phi")
        ua, ub, uc = ca.SX.sym("u_before"), ca.SX.sym("u_at"), ca.SX.sym("u_after")
        tk, h = ca.SX.sym("t_k"), ca.SX.sym("h")
        pd = {name: p[i] for i, name in enumerate(model.parameter_names)}
        first, second = phi * h, (1 - phi) * h
        if self.hold == "zoh":
            # piece 1: input of sample k-m-1 for phi*h, piece 2: sample k-m for the rest
            x_mid = rk4_piece(model.rhs, x, ua, ua, pd, tk, first, self.substeps)
            x_end = rk4_piece(model.rhs, x_mid, ub, ub, pd, tk + first, second, self.substeps)
        else:
            # linear interpolation: the delayed input is linear on each piece, breakpoint at sample k-m
            u_mid_a = ua + (1 - phi) * (ub - ua)
            u_mid_c = ub + (1 - phi) * (uc - ub)
            x_mid = rk4_piece(model.rhs, x, u_mid_a, ub, pd, tk, first, self.substeps)
            x_end = rk4_piece(model.rhs, x_mid, ub, u_mid_c, pd, tk + first, second, self.substeps)
        self.F = ca.Function("F", [x, p, phi, ua, ub, uc, tk, h], [x_end])
        u0 = ca.SX.sym("u0")
        self.rhs_fn = ca.Function("rhs", [x, u0, p, tk], [ca.vertcat(*model.rhs(ca.vertsplit(x), u0, pd, tk))])
        self.y_fn = ca.Function("y", [x, p], [model.y(ca.vertsplit(x), pd)])
        ineq = model.inequalities(pd) if model.inequalities else []
        self.ineq_fn = ca.Function("ineq", [p], [ca.vertcat(*ineq) if ineq else ca.SX(0, 1)])
        self.n_ineq = len(ineq)

    # -- the NLP ----------------------------------------------------------------------------------
    # NLP parameters (data and scales; changing them never rebuilds the NLP), in this order.
    # Entries marked per-sample / per-interval hold one value per sample / interval.
    _PARAMETER_LAYOUT = (("pv", "sample"), ("weight", "sample"), ("u_before", "interval"),
                         ("u_at", "interval"), ("u_after", "interval"), ("t_start", "interval"),
                         ("h", 1), ("p_scale", "npar"), ("x_offset", 1), ("x_scale", 1),
                         ("u_first", 1), ("pv_first", 1), ("ic_scale", 1))

    def _build_nlp(self):
        from hotrod_nlp.ident.separable import Element, SeparableNLP

        n, nx, npar = self.n, self.nx, self.np
        # Decision variables, in this order: scaled parameters, the dead-time fraction, then the
        # scaled state of node 0, node 1, ...  Ordering the states by time keeps the constraint
        # Jacobian block-banded (each continuity block touches nodes k and k+1 only) plus a dense
        # strip of parameter columns, which MUMPS factorises in O(N).
        self.n_w = npar + 1 + nx * n
        ip, i_phi = np.arange(npar), npar

        def node(k):
            return npar + 1 + np.asarray(k)[:, None] * nx + np.arange(nx)

        layout, pos = {}, 0
        for name, kind in self._PARAMETER_LAYOUT:
            size = {"sample": n, "interval": n - 1, "npar": npar}.get(kind, kind)
            layout[name] = (np.arange(pos, pos + size), kind)
            pos += size
        n_P = pos

        def data(count, *names):
            """Data index rows: per-sample / per-interval entries by instance, shared ones repeated."""
            cols = []
            for name in names:
                idx, kind = layout[name]
                cols.append(idx[:count, None] if kind in ("sample", "interval") else np.tile(idx, (count, 1)))
            return np.hstack(cols)

        def sym(k, name="z"):
            return ca.SX.sym(name, k)

        # squared-residual element: z = (p~, x~_k); d = (pv_k, weight_k, x_offset, x_scale, p_scale)
        z, d = sym(npar + nx), sym(4 + npar, "d")
        resid = (self.y_fn(d[2] + d[3] * z[npar:], z[:npar] * d[4:]) - d[0]) / d[3]
        k_all = np.arange(n)
        residual_vars = np.hstack([np.tile(ip, (n, 1)), node(k_all)])
        residual_data = np.hstack([data(n, "pv", "weight"), data(n, "x_offset", "x_scale", "p_scale")])
        objective = Element(ca.Function("residual2", [z, d], [d[1] * resid**2]), residual_vars, residual_data)
        # the weighted residual in PV units, for the Gauss-Newton covariance
        self._residual_element = Element(ca.Function("residual", [z, d], [ca.sqrt(d[1]) * resid * d[3]]),
                                         residual_vars, residual_data)

        # continuity element: z = (p~, phi, x~_k, x~_k+1); d = (u's, t_k, h, x_offset, x_scale, p_scale)
        z, d = sym(npar + 1 + 2 * nx), sym(7 + npar, "d")
        xk = d[5] + d[6] * z[npar + 1: npar + 1 + nx]
        xk1 = d[5] + d[6] * z[npar + 1 + nx:]
        x_end = self.F(xk, z[:npar] * d[7:], z[npar], d[0], d[1], d[2], d[3], d[4])
        k_int = np.arange(n - 1)
        continuity = Element(
            ca.Function("continuity", [z, d], [(x_end - xk1) / d[6]]),
            np.hstack([np.tile(ip, (n - 1, 1)), np.full((n - 1, 1), i_phi), node(k_int), node(k_int + 1)]),
            np.hstack([data(n - 1, "u_before", "u_at", "u_after", "t_start"),
                       data(n - 1, "h", "x_offset", "x_scale", "p_scale")]),
        )
        # constraint order: initial condition, continuity (node by node), model inequalities
        constraints = []
        if self.ic == "steady":
            # steady state at the first delayed input, scaled to state units by a time scale
            z, d = sym(npar + nx), sym(4 + npar, "d")
            ic = self.rhs_fn(d[2] + d[3] * z[npar:], d[0], z[:npar] * d[4:], 0) * d[1] / d[3]
            constraints.append(Element(ca.Function("ic", [z, d], [ic]), np.hstack([ip, node([0])[0]])[None, :],
                                       data(1, "u_first", "ic_scale", "x_offset", "x_scale", "p_scale")))
        elif self.ic == "rest":
            z, d = sym(nx), sym(3, "d")
            constraints.append(Element(ca.Function("ic", [z, d], [(d[1] + d[2] * z - d[0]) / d[2]]), node([0]),
                                       data(1, "pv_first", "x_offset", "x_scale")))
        self.n_ic = nx if self.ic in ("steady", "rest") else 0
        constraints.append(continuity)
        if self.n_ineq:
            z, d = sym(npar), sym(npar, "d")
            constraints.append(Element(ca.Function("inequalities", [z, d], [self.ineq_fn(z * d) / ca.mmax(d)]),
                                       ip[None, :], data(1, "p_scale")))
        self.n_eq = self.n_ic + nx * (n - 1)

        nlp = SeparableNLP(self.n_w, n_P, [objective], constraints)
        options = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-9,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.max_iter": self.max_iter,
            "ipopt.linear_solver": "mumps",
            # QAMD ordering treats the dense parameter rows of the KKT matrix as quasi-dense:
            # 1.6x faster than MUMPS's automatic choice at N = 16000
            "ipopt.mumps_pivot_order": 6,
            # a badly posed extension must end with a status, never hang the caller
            "ipopt.max_wall_time": float(60.0 + 0.01 * n),
        }
        self.solver = nlp.solver("multiple_shooting", options)
        # The same NLP for re-solves near a known solution (the next integer delay): start from
        # its primal-dual point with a small barrier parameter instead of IPOPT's cold start.
        self.warm_solver = nlp.solver("multiple_shooting_warm", {
            **options, "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-5,
            "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6})
        # For the Gauss-Newton covariance: Jacobians of the equality constraints and of the residuals.
        _, jac_r = nlp.stack_and_jacobian([self._residual_element], n)
        _, jac_eq = nlp.stack_and_jacobian(constraints[: (1 if self.n_ic else 0) + 1], self.n_eq)
        self._jac_fn = ca.Function("gauss_newton_jacobians", [nlp.w, nlp.P], [jac_eq, jac_r])

    # -- data -> NLP parameters ---------------------------------------------------------------------
    def shifted_inputs(self, cv: np.ndarray, m: int):
        """u_{k-m-1}, u_{k-m}, u_{k-m+1} for k = 0..n-2; before the record the input holds its first value."""
        n = self.n
        k = np.arange(n - 1)
        idx = lambda j: cv[np.clip(j, 0, n - 1)]  # noqa: E731 - index with pre-history held at cv[0]
        return idx(k - m - 1), idx(k - m), idx(k - m + 1)

    def parameter_vector(self, data: "_Data", m: int, p_scale: np.ndarray) -> np.ndarray:
        ub, ua, uc = self.shifted_inputs(data.cv, m)
        return np.concatenate([
            data.pv, data.weight, ub, ua, uc, data.t_start, [data.h], p_scale,
            [data.x_offset, data.x_scale, data.cv[0], data.pv[0], data.ic_scale],
        ])

    # -- simulation with numbers ----------------------------------------------------------------------
    def simulator(self, n: int) -> ca.Function:
        """X_1..X_{n-1} from x_0 (a mapaccum of the interval map), cached per length."""
        if n not in self._sim_cache:
            self._sim_cache[n] = self.F.mapaccum("sim", n - 1)
        return self._sim_cache[n]

    def simulate_states(self, x0, params_vec, phi, cv, m, h, t0=0.0):
        n = len(cv)
        k = np.arange(n - 1)
        idx = lambda j: cv[np.clip(j, 0, n - 1)]  # noqa: E731
        t_start = t0 + h * k
        sim = self.simulator(n)
        Xs = sim(x0, ca.repmat(params_vec, 1, n - 1), ca.repmat(phi, 1, n - 1),
                 idx(k - m - 1)[None, :], idx(k - m)[None, :], idx(k - m + 1)[None, :], t_start[None, :],
                 ca.repmat(h, 1, n - 1))
        return np.hstack([np.reshape(x0, (-1, 1)), np.array(Xs)])

    def output(self, X, params_vec):
        return np.array(self.y_fn.map(X.shape[1])(X, ca.repmat(params_vec, 1, X.shape[1]))).ravel()

    def steady_state(self, u, params_vec, guess):
        """Solve rhs(x, u, p) = 0 by Newton's method from ``guess`` (works for every model here)."""
        x = ca.SX.sym("x", self.nx)
        r = self.rhs_fn(x, u, params_vec, 0.0)
        newton = ca.Function("newton", [x], [r, ca.jacobian(r, x)])
        xk = np.array(guess, dtype=float).reshape(-1)
        for _ in range(50):
            res, jac = newton(xk)
            res, jac = np.array(res).ravel(), np.array(jac)
            try:
                step = np.linalg.solve(jac, -res)
            except np.linalg.LinAlgError:
                break
            xk = xk + step
            if np.max(np.abs(step)) < 1e-12 * (1 + np.max(np.abs(xk))):
                break
        return xk


_PROBLEMS: dict = {}


def get_problem(model: Model, n: int, *, hold="zoh", ic="steady", substeps=1, max_iter=300) -> ShootingProblem:
    """The cached :class:`ShootingProblem` for this model shape (built on first use)."""
    key = (model, n, hold, ic, substeps, max_iter)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = ShootingProblem(model, n, hold=hold, ic=ic, substeps=substeps, max_iter=max_iter)
    return _PROBLEMS[key]


def cached_problems() -> int:
    """How many NLPs this process has built (one per model shape; see :func:`get_problem`)."""
    return len(_PROBLEMS)


@dataclass(frozen=True)
class _Data:
    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    weight: np.ndarray
    h: float
    t_start: np.ndarray
    x_offset: float
    x_scale: float
    ic_scale: float


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted model.

    Attributes
    ----------
    model : Model
    params : dict
        Physical parameters, ``dead_time`` included, in the log's units.
    stderr : dict
        Gauss-Newton standard errors (``nan`` where not determined, e.g. at a bound).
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
    solver : SolverInfo
    warnings : tuple of (id, text)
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
    _problem: ShootingProblem | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        return self.solver.success

    def simulate(self, cv, x0=None, t0=0.0) -> np.ndarray:
        """Simulated PV for a new CV sequence at the fitted sample period.

        The initial state is the steady state at ``cv[0]`` unless ``x0`` is given.
        """
        cv = np.asarray(cv, dtype=float)
        prob = self._problem
        pvec = np.array([self.params[k] for k in self.model.parameter_names])
        h = self.sample_period
        m = int(math.floor(self.params[DEAD_TIME] / h + 1e-12))
        phi = self.params[DEAD_TIME] / h - m
        if x0 is None:
            x0 = prob.steady_state(cv[0], pvec, self.x0)
        X = prob.simulate_states(np.asarray(x0, float), pvec, phi, cv, m, h, t0)
        return prob.output(X, pvec)

    def to_dict(self):
        names = list(self.model.parameter_names) + [DEAD_TIME]
        return {
            "model": self.model.name,
            "params": {k: self.params[k] for k in names},
            "stderr": {k: self.stderr.get(k, float("nan")) for k in names},
            "stderr_gauss_newton": {k: self.stderr_white.get(k, float("nan")) for k in names},
            "mse": self.mse,
            "n": self.n,
            "solver": self.solver.to_dict(),
            "warnings": [{"id": i, "severity": "error" if i == "not_converged" else "warning", "text": t}
                         for i, t in self.warnings],
            "hold": self.hold,
            "ic": self.ic,
            "sample_period": self.sample_period,
            "correlation": {"params": list(self.estimated), "matrix": self.correlation},
            "delay_search": [{"integer_delay": m, "cost": c, "fraction": f} for m, c, f in self.delay_search],
        }

    def summary(self) -> str:
        lines = [f"{self.model.name} fit ({self.model.description}), {self.n} samples, hold={self.hold}, ic={self.ic}"]
        status = "converged" if self.success else "FAILED"
        lines.append(f"  solver: {self.solver.status} ({status}), {self.solver.iterations} iterations, "
                     f"{self.solver.seconds:.3f} s" + (f", fallback: {self.solver.fallback}" if self.solver.fallback else ""))
        for name in list(self.model.parameter_names) + [DEAD_TIME]:
            se = self.stderr.get(name, float("nan"))
            se_txt = f"± {se:.4g}" if math.isfinite(se) else "± (not determined)"
            lines.append(f"  {name:>16} = {self.params[name]:.6g} {se_txt}")
        lines.append(f"  MSE = {self.mse:.6g} (noise sigma ≈ {self.sigma:.4g})")
        for wid, text in self.warnings:
            lines.append(f"  warning [{wid}]: {text}")
        return "\n".join(lines)


def _default_scale(par, start, data: _Data, cv_span):
    if par.scale:
        return float(par.scale)
    if abs(start) > 1e-8:
        return abs(start)
    by_unit = {"pv": data.x_scale, "pv/cv": data.x_scale / max(cv_span, 1e-9), "time": 10 * data.h}
    return by_unit.get(par.unit, 1.0)


def _prepare(log, weights) -> _Data:
    time_ = np.asarray(log.time, float)
    cv, pv = np.asarray(log.cv, float), np.asarray(log.pv, float)
    n = len(time_)
    h = float(log.sample_period)
    weight = np.ones(n) if weights is None else np.asarray(weights, float)
    if weight.shape != (n,) or np.any(weight < 0) or not np.any(weight > 0):
        raise OptionError("weights must be one non-negative number per sample, not all zero")
    x_offset = float(np.mean(pv))
    x_scale = float(max(np.ptp(pv) / 2, np.std(pv), 1e-6))
    return _Data(time_, cv, pv, weight, h, time_[:-1] - time_[0], x_offset, x_scale, 1.0)


def _arx_start(log, model: Model) -> dict:
    """Start values from the automated ARX fit (the worksheet method, T and d searched)."""
    from hotrod_nlp.ident import arx

    from hotrod_nlp.errors import HotrodError

    # A coarse (T, d) grid is enough for a start (the full search is `hotrod arx --auto`):
    # about 8 x 8 candidates instead of every pair, which matters on long records.
    T_all, d_all, _ = arx.default_search_ranges(log)
    T_values = sorted({int(round(v)) for v in np.geomspace(T_all[0], T_all[-1], 8)})
    d_values = sorted({int(round(v)) for v in np.linspace(d_all[0], d_all[-1], 8)})
    try:
        start = dict(arx.search_arx(log, T_values, d_values).best.continuous_start())
    except HotrodError:
        # no physical ARX model on any (T, d): a crude start from the record itself
        start = _crude_start(log)
    if "tau3" in model.parameter_names and "tau3" not in start:
        start["tau3"] = start["tau2"] / 4
        start["tau2"] = start["tau2"] * 0.75
    if model.name == "fopdt":
        start["tau1"] = start["tau1"] + start.get("tau2", 0.0)
    return start


def _crude_start(log) -> dict:
    """A start when the ARX search finds nothing physical: lags from the record length, gain and
    ambient by least squares on the CV passed through those lags."""
    from scipy.signal import lfilter

    time_, cv, pv = np.asarray(log.time, float), np.asarray(log.cv, float), np.asarray(log.pv, float)
    h = float(log.sample_period)
    tau_sum = max(0.05 * (time_[-1] - time_[0]), 5 * h)
    tau1, tau2 = 0.8 * tau_sum, 0.2 * tau_sum
    filtered = cv
    for tau in (tau1, tau2):
        a = math.exp(-h / tau)
        filtered = lfilter([1 - a], [1, -a], filtered, zi=[a * filtered[0]])[0]
    A = np.column_stack([filtered, np.ones_like(filtered)])
    gain, ambient = np.linalg.lstsq(A, pv, rcond=None)[0]
    return {"gain": float(gain) if gain > 0 else 1.0, "tau1": tau1, "tau2": tau2, "dead_time": 2 * h,
            "ambient": float(ambient)}


def fit(log, model: Model = SOPDT, *, start: Mapping[str, float] | None = None, hold: str = "zoh",
        ic: str = "steady", weights=None, substeps: int | None = None, max_delay_steps: int = 12,
        max_iter: int = 300, search_delay: bool = True, warm: "FitResult | None" = None,
        progress: Callable[[str], None] | None = None) -> FitResult:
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
    ic : {"steady", "free", "rest"}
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

    Returns
    -------
    FitResult
        ``result.success`` is False when IPOPT did not converge even after the
        fallback; the parameters are then the last iterate, flagged as such.
    """
    from hotrod_nlp.io import require_excitation

    require_excitation(log)
    data = _prepare(log, weights)
    n, h = len(data.pv), data.h
    if warm is not None and (warm.model is not model or warm.n != n):
        raise OptionError("warm start needs a fit of the same model on a log of the same length")
    if start is None:
        start = warm.params if warm is not None else _arx_start(log, model)
    values = model.start_values(start)
    lags = [values[k] for k in model.lag_names] or [10 * h]
    if substeps is None:
        substeps = substeps_for(lags, h)
    data = _Data(**{**data.__dict__, "ic_scale": float(max(lags))})
    prob = get_problem(model, n, hold=hold, ic=ic, substeps=substeps, max_iter=max_iter)
    cv_span = float(np.ptp(data.cv)) or 1.0
    names = model.parameter_names
    p_start = np.array([values[k] for k in names])
    p_scale = np.array([_default_scale(par, values[par.name], data, cv_span) for par in model.parameters])
    # Lags shorter than about half an RK4 step make the fixed-step transcription unstable; such a
    # lag is indistinguishable from dead time anyway, so the transcription bounds it there.
    lag_floor = h / (2.0 * substeps)
    lbp = np.array([max(par.lower, lag_floor) if par.name in model.lag_names else par.lower
                    for par in model.parameters]) / p_scale
    p_start = np.maximum(p_start, lbp * p_scale * (1 + 1e-9))
    ubp = np.array([par.upper for par in model.parameters]) / p_scale
    delay = values[DEAD_TIME] / h
    m = int(min(max(math.floor(delay), 0), n - 3))
    phi0 = float(min(max(delay - m, 0.02), 0.98))

    t_solve = _time.perf_counter()
    if warm is not None:
        m, phi0 = warm.integer_delay, float(min(max(warm.params[DEAD_TIME] / h - warm.integer_delay, 0.0), 1.0))
        X_tilde = (warm.states - data.x_offset) / data.x_scale
        w0 = np.concatenate([p_start / p_scale, [phi0], X_tilde.ravel(order="F")])
    else:
        w0 = _initial_guess(prob, data, p_start, p_scale, phi0, m)
    lbx = np.concatenate([lbp, [0.0], np.full(prob.nx * n, -np.inf)])
    ubx = np.concatenate([ubp, [1.0], np.full(prob.nx * n, np.inf)])
    lbg = np.concatenate([np.zeros(prob.n_eq), np.zeros(prob.n_ineq)])
    ubg = np.concatenate([np.zeros(prob.n_eq), np.full(prob.n_ineq, np.inf)])

    def solve(m, w_init, duals=None):
        P = prob.parameter_vector(data, m, p_scale)
        if duals is None:
            solver = prob.solver
            sol = solver(x0=w_init, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=P)
        else:
            solver = prob.warm_solver
            sol = solver(x0=w_init, lam_x0=duals[0], lam_g0=duals[1], lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=P)
        stats = solver.stats()
        if duals is not None and not stats["success"]:
            # a warm start that fails is retried cold before anyone calls it a failure
            return solve(m, w_init)
        lam = (np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel())
        return np.array(sol["x"]).ravel(), float(sol["f"]), dict(stats, duals=lam), P

    tried: dict[int, tuple] = {}
    attempts = 0
    fallback = None
    # the dead time cannot exceed half the record after the first CV move (there would be
    # nothing left to see the response in); this also bounds the search on hopeless data
    moved = np.flatnonzero(np.abs(np.diff(data.cv)) > 0)
    m_cap = int(max(1, min(n - 4, (n - (int(moved[0]) + 1 if moved.size else 0)) // 2)))
    m = min(m, m_cap)
    # Bracketing search over the integer delay.  The solve at m tells where the optimum lies:
    # fraction at its upper bound -> optimum at m+1 or beyond; at its lower bound -> at m or
    # before; inside -> found.  Steps grow until the optimum is bracketed, then bisect.
    lo, hi = 0, m_cap       # the optimum's integer part lies in [lo, hi]
    current, step, moves = m, 1, 0
    w_current, duals = w0, None
    for _ in range(max_delay_steps + 1 if search_delay else 1):
        if progress:
            progress(f"fitting {model.name}: integer delay {current} samples")
        w_sol, cost, stats, P = solve(current, w_current, duals)
        attempts += 1
        if not stats["success"]:
            # Fallback: restart from the start point with the states initialised on the data
            # (every state at the measured PV), which often rescues a poor start.
            fallback = "restart from data-initialised states"
            w_retry = _initial_guess(prob, data, p_start, p_scale, phi0, current, from_data=True)
            w_sol2, cost2, stats2, P2 = solve(current, w_retry)
            attempts += 1
            if stats2["success"] or cost2 < cost:
                w_sol, cost, stats, P = w_sol2, cost2, stats2, P2
        tried[current] = (w_sol, cost, stats, P)
        phi = w_sol[prob.np]
        if phi > 1 - PHI_AT_BOUND:
            lo = max(lo, current + 1)
            nxt = current + step if hi == m_cap else (lo + hi) // 2
        elif phi < PHI_AT_BOUND and current > 0:
            hi = min(hi, current)
            nxt = current - step if lo == 0 else (lo + hi) // 2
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
        w_current = tried[nearest][0].copy()
        w_current[prob.np] = min(max(w_current[prob.np] + nearest - nxt, 0.02), 0.98)
        duals = tried[nearest][2]["duals"] if abs(nearest - nxt) == 1 else None
        current = nxt
    # best over everything tried (the cost is continuous across integer steps)
    best_m = min(tried, key=lambda k: (not tried[k][2]["success"], tried[k][1]))
    w_sol, cost, stats, P = tried[best_m]
    seconds = _time.perf_counter() - t_solve
    iterations = int(sum(t[2]["iter_count"] for t in tried.values()))
    info = SolverInfo(status=str(stats["return_status"]), success=bool(stats["success"]), iterations=iterations,
                      seconds=seconds, attempts=attempts, fallback=fallback if attempts > len(tried) else None)
    return _make_result(prob, data, log, w_sol, best_m, p_scale, lbp, ubp, P, info, tried)


def _initial_guess(prob, data, p_start, p_scale, phi, m, from_data=False):
    x0 = prob.steady_state(data.cv[0], p_start, np.full(prob.nx, data.pv[0]))
    if from_data:
        X = np.tile(data.pv, (prob.nx, 1))
    else:
        X = prob.simulate_states(x0, p_start, phi, data.cv, m, data.h)
        if not np.all(np.isfinite(X)):
            X = np.tile(data.pv, (prob.nx, 1))
    X_tilde = (X - data.x_offset) / data.x_scale
    return np.concatenate([p_start / p_scale, [phi], X_tilde.ravel(order="F")])


def _autocorrelation_robust_covariance(J, r, JtJ_inv, dof, n_fit):
    r"""Covariance of the least-squares estimate with autocorrelated residuals (Newey-West).

    .. math::  \mathrm{Cov} = (J^\top J)^{-1} \Big(\sum_{|l| \le L} w_l \Gamma_l\Big) (J^\top J)^{-1},
               \quad \Gamma_l = \sum_t g_t g_{t-l}^\top,\ g_t = J_t r_t,\ w_l = 1 - \frac{|l|}{L+1}

    For white residuals (L = 0) this is the Gauss-Newton :math:`\hat\sigma^2 (J^\top J)^{-1}`.
    Quantised PV (whole degrees) and slow unmodelled effects make the simulation error
    correlated over many samples; ignoring that makes standard errors too small by the square
    root of the correlation length.  The bandwidth L is the lag where the residual
    autocorrelation first falls below 0.05 (at most n/4).  Newey & West, Econometrica 55
    (1987) 703-708.
    """
    r = np.asarray(r, float)
    n = r.size
    centred = r - r.mean()
    spectrum = np.fft.rfft(centred, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n]
    acf = acf / acf[0] if acf[0] > 0 else acf
    below = np.flatnonzero(acf < 0.05)
    bandwidth = int(min(below[0] if below.size else n // 4, n // 4))
    G = J * r[:, None]
    B = G.T @ G
    for lag in range(1, bandwidth + 1):
        gamma = G[lag:].T @ G[:-lag]
        B += (1.0 - lag / (bandwidth + 1.0)) * (gamma + gamma.T)
    return JtJ_inv @ B @ JtJ_inv * (n_fit / dof)


def _make_result(prob, data, log, w, m, p_scale, lbp, ubp, P, info, tried) -> FitResult:
    model, n, nx, npar = prob.model, prob.n, prob.nx, prob.np
    names = model.parameter_names
    p_tilde, phi = w[:npar], float(w[npar])
    pvec = p_tilde * p_scale
    X = data.x_offset + data.x_scale * w[npar + 1:].reshape((nx, n), order="F")
    fitted = prob.output(X, pvec)
    params = {k: float(v) for k, v in zip(names, pvec)}
    params[DEAD_TIME] = (m + phi) * data.h
    resid = data.pv - fitted
    mask = data.weight > 0
    mse = float(np.sum(data.weight[mask] * resid[mask] ** 2) / np.sum(data.weight[mask]))

    # ---- Gauss-Newton covariance via the implicit-function theorem --------------------------
    warnings = []
    at_bound = [i for i in range(npar)
                if (math.isfinite(lbp[i]) and p_tilde[i] - lbp[i] < 1e-6 * max(1, abs(lbp[i])))
                or (math.isfinite(ubp[i]) and ubp[i] - p_tilde[i] < 1e-6 * max(1, abs(ubp[i])))]
    phi_at_bound = m == 0 and phi < 1e-6
    free_q = [i for i in range(npar) if i not in at_bound] + ([] if phi_at_bound else [npar])
    x_cols = np.arange(npar + 1, npar + 1 + nx * n)
    if prob.ic == "free":
        free_q += list(x_cols[:nx])   # the initial state is estimated
        dep = x_cols[nx:]
    else:
        dep = x_cols
    stderr = {k: float("nan") for k in list(names) + [DEAD_TIME]}
    stderr_white = dict(stderr)
    estimated, corr = (), np.zeros((0, 0))
    n_fit = int(mask.sum())
    dof = max(n_fit - len(free_q), 1)
    sigma = math.sqrt(float(np.sum(data.weight[mask] * resid[mask] ** 2)) / dof)
    try:
        # (CasADi's sparse QR: the banded solve costs O(N), and the CLI does not import scipy.sparse)
        Jg, Jr = prob._jac_fn(w, P)
        dep_list, free_list = [int(i) for i in dep], [int(i) for i in free_q]
        S = -ca.solve(Jg[:, dep_list], ca.densify(Jg[:, free_list]), "qr")
        J = np.array(ca.densify(Jr[:, free_list]) + ca.mtimes(Jr[:, dep_list], S))
        # physical units: p = p_tilde * p_scale, dead_time = (m + phi) * h, x0 = offset + scale * x0_tilde
        unit = np.array([p_scale[i] if i < npar else (data.h if i == npar else data.x_scale) for i in free_q])
        with np.errstate(over="ignore", invalid="ignore"):
            JtJ = J.T @ J
        if not np.all(np.isfinite(JtJ)):
            raise FloatingPointError("non-finite sensitivities")
        JtJ_inv = np.linalg.pinv(JtJ, rcond=1e-12, hermitian=True)
        # plain Gauss-Newton: sigma^2 (J'J)^-1, right for white residuals
        cov_white = JtJ_inv * sigma**2 * np.outer(unit, unit)
        # reported: the same with the residuals' autocorrelation (quantisation, unmodelled slow
        # effects) accounted for -- see _autocorrelation_robust_covariance
        cov = _autocorrelation_robust_covariance(J, resid * np.sqrt(data.weight), JtJ_inv, dof, n_fit)
        cov = cov * np.outer(unit, unit)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
        se_white = np.sqrt(np.clip(np.diag(cov_white), 0, None))
        label = [names[i] if i < npar else (DEAD_TIME if i == npar else f"x0_{i - npar - 1}") for i in free_q]
        for lab, s_robust, s_white in zip(label, se, se_white):
            if lab in stderr:
                stderr[lab] = float(s_robust)
                stderr_white[lab] = float(s_white)
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(se, se)
        keep = [j for j, lab in enumerate(label) if not lab.startswith("x0_")]
        corr = corr[np.ix_(keep, keep)]
        estimated = tuple(label[j] for j in keep)
        cond = np.linalg.cond(JtJ)
        if not np.isfinite(cond) or cond > 1e14:
            warnings.append(("not_identifiable", "the data do not determine all parameters (Gauss-Newton matrix is singular)"))
    except Exception as exc:  # a singular sensitivity system: report, never crash
        warnings.append(("no_stderr", f"standard errors could not be computed ({type(exc).__name__})"))

    # ---- plain-words warnings ------------------------------------------------------------------
    if not info.success:
        warnings.insert(0, ("not_converged", f"IPOPT did not converge ({info.status}); these numbers are NOT a fit"))
    for i in at_bound:
        warnings.append(("param_at_bound", f"{names[i]} = {pvec[i]:.4g} is at its bound; its value is not determined by the data"))
    if phi_at_bound:
        warnings.append(("dead_time_at_bound", "dead time is at its lower bound 0"))
    elif (phi > 1 - PHI_AT_BOUND and m + 1 not in tried) or (phi < PHI_AT_BOUND and m > 0 and m - 1 not in tried):
        warnings.append(("delay_search_unfinished", f"the dead-time fraction ended at its bound with integer delay "
                                                    f"{m}: the best dead time may lie outside what was searched"))
    if "gain" in params and math.isfinite(stderr.get("gain", math.nan)) and abs(params["gain"]) < 3 * stderr["gain"]:
        warnings.append(("no_response", f"the gain {params['gain']:.3g} is within 3 standard errors of zero: the PV "
                                        "shows no response to the CV that the data can distinguish from noise"))
    if "tau1" in params and "tau2" in params:
        spread = math.hypot(stderr["tau1"], stderr["tau2"])
        close = abs(params["tau1"] - params["tau2"]) < TAU_EQUAL_RTOL * params["tau1"]
        if close or (math.isfinite(spread) and abs(params["tau1"] - params["tau2"]) < 3 * spread):
            warnings.append(("tau_equal", f"tau1 ≈ tau2 ({params['tau1']:.4g} vs {params['tau2']:.4g}): the two lags "
                                          "are not separately determined, only their sum and product"))
    lags = sum(params[k] for k in model.lag_names) if model.lag_names else 0.0
    changes = np.flatnonzero(np.abs(np.diff(data.cv)) > 1e-9)
    if changes.size and lags > 0:
        after = data.time[-1] - data.time[changes[-1] + 1] - params[DEAD_TIME]
        if after < SETTLE_FACTOR * lags:
            warnings.append(("record_short", f"the record ends {max(after, 0.0):.4g} time units after the response to "
                                             "the last CV change, less than "
                                             f"{SETTLE_FACTOR:g} x the sum of the lags ({lags:.4g}): gain and time "
                                             "constants are extrapolated"))
    if corr.size:
        for a in range(len(estimated)):
            for b in range(a + 1, len(estimated)):
                if abs(corr[a, b]) > HIGH_CORRELATION:
                    warnings.append(("high_correlation", f"{estimated[a]} and {estimated[b]} are correlated "
                                                         f"{corr[a, b]:+.3f}: the data trade one against the other"))
    x0 = X[:, 0].copy()
    search = tuple(sorted((k, v[1], float(v[0][npar])) for k, v in tried.items()))
    return FitResult(
        model=model, params=params, stderr=stderr, correlation=corr, estimated=estimated, mse=mse, n=n,
        residuals=resid, fitted=fitted, time=data.time, cv=data.cv, pv=data.pv, solver=info,
        warnings=tuple(warnings), hold=prob.hold, ic=prob.ic, sample_period=data.h, integer_delay=m,
        delay_search=search, x0=x0, sigma=sigma, weights=None if np.all(data.weight == 1) else data.weight,
        stderr_white=stderr_white, states=X,
        units=dict(getattr(log, "units", {}) or {}), _problem=prob,
    )
