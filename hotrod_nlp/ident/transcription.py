r"""The multiple-shooting transcription as an object: one NLP per model shape, built once and re-solved.

A :class:`ShootingProblem` is the NLP of one :class:`ProblemKey` -- model, number of samples, input
hold, initial condition, RK4 steps per piece and, optionally, the segment length of an unmeasured
load (:mod:`hotrod_nlp.ident.load`).  Its decision variables are the scaled parameters,
the dead-time fraction and the scaled state of every sample node; its constraints are the initial
condition, the continuity of the interval map (:mod:`hotrod_nlp.ident.integrate`) node by node and
the model's inequalities.  The data of a fit (PV, weights, the input shifted by the integer delay,
scales) are NLP *parameters*, so another log of the same length, another integer delay or other
weights re-solve the same NLP: :func:`get_problem` keeps the built NLPs in a bounded cache
(:class:`ProblemCache`).  The fit that drives it is :func:`hotrod_nlp.ident.shooting.fit`.

With a load (``load_segment`` = L samples > 0) the input of interval k is the delayed CV plus a
load level :math:`d_j`, :math:`j = \lfloor k/L \rfloor`, held over segment j (added after the dead
time, at the plant input):

.. math::

    x_{k+1} = F(x_k, p, \varphi;\ u_{k-m-1} + d_j, u_{k-m} + d_j, u_{k-m+1} + d_j),
    \qquad d_j - d_{j-1} = \Delta^+_j - \Delta^-_j,\ \Delta^\pm_j \ge 0,

with :math:`d_0 = 0` (the ambient or balance carries the level) and the objective plus
:math:`\lambda \sum_j (\Delta^+_j + \Delta^-_j)`, the L1 norm of the load's increments written as
a linear penalty on split variables (exact zeros for the increments the data do not ask for,
and no kink for IPOPT).  The weight :math:`\lambda` and the scale of :math:`d` are NLP
parameters; the bounds of :math:`\Delta^\pm` are solve-time inputs, so the same NLP re-solves
with a chosen support (the relaxed refit of :mod:`hotrod_nlp.ident.load`).

Shooting intervals
------------------
The nodes are every ``node_spacing`` = L-th sample and the last one.  Inside shooting interval j
(samples :math:`s_j .. s_j + L - 1`) the states between nodes are the interval map applied sample
by sample from the node's state, so the CV stays exact at the record's rate and every sample keeps
its residual; the continuity constraint closes the interval on the next node.  The NLP then has
N/L nodes instead of N, while the optimum is the same (docs/fit.md, "The transcription chosen").

One NLP over the delay
----------------------
With a delay window of W samples the fraction :math:`\varphi` lies in [0, W]: the interval map
of sample k takes the delayed CV samples :math:`u_{k-m-j-1}, u_{k-m-j}` with
:math:`j = \min(\max(\lfloor\varphi\rfloor, 0), W - 1)` and splits at the fraction
:math:`\varphi - j`.  At whole :math:`\varphi` the two choices coincide, so the cost is
continuous in the dead time across W samples inside one solve, and the integer search of
:func:`hotrod_nlp.ident.shooting.fit` steps by windows.  The data hold the CV shifted by the
window's first delay, A[q] = :math:`u_{q-m-W}`: an interval of L samples reads L + W + 1
contiguous entries.

The chain of a linear model
---------------------------
When the interval map is affine in the state, the inputs and the time (every linear lag model:
the SOPDT, the FOPDT, the extra lag, and a linearly drifting ambient), it is
:math:`F(x, u, t) = M x + N (u_{before}, u_{at}, u_{after}, t) + c` with :math:`M, N, c` functions of
:math:`(p, \varphi - j, h)` alone, the same for every sample of an interval.  An interval of at least
:data:`AFFINE_MIN_STEPS` steps then evaluates them once (``jacobian`` of the RK4 map, exact for an
affine map) and runs its chain on them: the same map to round-off, and a third of the Hessian's
instructions at 16 samples per node (the per-sample RK4 arithmetic is no longer differentiated twice
per sample).  Each interval also picks its delayed CV samples once: sample i's "at" is sample
i - 1's "after".

Exact derivatives are assembled from per-interval element functions
(:mod:`hotrod_nlp.ident.separable`), in O(N); the variable ordering that keeps the Jacobian
block-banded is commented where the NLP is built.
"""

from __future__ import annotations

import time as _time
from collections import OrderedDict
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident import kernels
from hotrod_nlp.ident.integrate import affine_coefficients, affine_run, delayed_inputs, rk4_piece
from hotrod_nlp.ident.models import Model
from hotrod_nlp.ident.separable import BufferedFunction, Element, HessianPair, SeparableNLP, release_free_memory
from hotrod_nlp.io import unique

__all__ = ["HOLDS", "INITIAL_CONDITIONS", "HESSIANS", "DEFAULT_MAX_ITER", "AFFINE_MIN_STEPS", "PROBLEM_CACHE_SIZE",
           "PROBLEM_CACHE_SAMPLES", "ShootingProblem", "ProblemKey", "ProblemCache", "problem_cache", "get_problem",
           "cached_problems"]


#: The CV between samples: zero-order hold (as a PLC output) or linear interpolation (``fit(hold=...)``).
HOLDS = ("zoh", "linear")


#: The initial state: steady at the first CV, estimated, or every state at the first PV (``fit(ic=...)``).
INITIAL_CONDITIONS = ("steady", "free", "rest")


#: IPOPT iteration limit per solve (``fit(max_iter=...)``).
DEFAULT_MAX_ITER = 300


#: Most NLPs :data:`problem_cache` keeps, the least recently used dropped first.  The whole
#: pipeline on one log builds four (the SOPDT and three extensions of the diagnosis).
PROBLEM_CACHE_SIZE = 16


#: Most samples the cached NLPs may hold together (their memory grows with the record: about 1.3 KB
#: per sample at 16 samples per node): before a new NLP is built the least recently used are dropped
#: until it fits, so a 10^6-sample log's steady and free fits (``ic="auto"``) never hold two NLPs
#: at once.  Far above any plant-wide batch's loops (16 of a day at 10 s: 138 240 samples).
PROBLEM_CACHE_SAMPLES = 400_000


#: Sample intervals per piece of :meth:`ShootingProblem.simulate_states` (its working memory is the
#: piece's, not the record's; the steps and their order are the same).
SIMULATE_CHUNK = 8192


#: Most element-function sets kept across NLP builds (:meth:`ShootingProblem._element_functions`), the
#: least recently used dropped first: a pipeline run on one log uses about a dozen (four models, a few
#: interval lengths, four kinds).
ELEMENT_FUNCTIONS_KEPT = 64


# (model, hold, substeps, delay window, kind, length) -> the element functions, least recently used first.
_ELEMENT_FUNCTIONS: OrderedDict = OrderedDict()


#: Fewest steps of a shooting interval whose chain runs on the affine map's coefficients (module
#: docstring, "The chain of a linear model").  Evaluating M, N, c costs about 300
#: instructions, and their second derivatives about 3 400 per interval in the Hessian kernel: at one
#: step an interval costs 3x the plain RK4 map, at four steps as much, at 16 a third (SOPDT).
AFFINE_MIN_STEPS = 4


#: Newton's method for the steady state: at most this many iterations, until the step is below
#: this relative tolerance.
STEADY_STATE_ITERATIONS = 50


STEADY_STATE_TOLERANCE = 1e-12


#: IPOPT's wall-time limit per solve is WALL_TIME_BASE + WALL_TIME_PER_SAMPLE * n seconds: a badly
#: posed extension must end with a status, never hang the caller.
WALL_TIME_BASE = 60.0


WALL_TIME_PER_SAMPLE = 0.01


# IPOPT's options for every solve, in the order they are set; the iteration limit and the wall
# time are added per problem (see _ipopt_options).
_IPOPT_TOLERANCES = {"ipopt.tol": 1e-9, "ipopt.acceptable_tol": 1e-6}


# The same NLP for re-solves near a known solution (the next integer delay): start from its
# primal-dual point with a small barrier parameter instead of IPOPT's cold start.
_WARM_START_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-5,
                       "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6}


#: The Hessians the NLP can give IPOPT (:class:`~hotrod_nlp.ident.separable.SeparableNLP`): the
#: exact Hessian of the Lagrangian (the default), or the Gauss-Newton matrix of the residuals.
HESSIANS = ("exact", "gauss-newton")


def _ipopt_options(n: int, max_iter: int) -> dict:
    """IPOPT's options for an NLP of ``n`` samples with iteration limit ``max_iter``."""
    return {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        **_IPOPT_TOLERANCES,
        "ipopt.max_iter": int(max_iter),
        "ipopt.linear_solver": "mumps",
        # QAMD ordering treats the dense parameter rows of the KKT matrix as quasi-dense:
        # 1.6x faster than MUMPS's automatic choice at N = 16000
        "ipopt.mumps_pivot_order": 6,
        "ipopt.max_wall_time": float(WALL_TIME_BASE + WALL_TIME_PER_SAMPLE * n),
        # the fit never reads the multipliers of the NLP parameters (the data): without them nlpsol
        # builds no reverse sweep of the whole NLP with respect to P (0.30 -> 0.14 s at N = 86 400)
        "calc_lam_p": False,
        # nor the Lagrangian's gradient function, which nlpsol builds for calc_lam_x, calc_f and
        # calc_g (all off: IPOPT's own f, g and multipliers are returned): 0.20 -> 0.06 s at N = 86 400
        "no_nlp_grad": True,
    }


@dataclass(frozen=True, eq=False)
class _Chain:
    """The states of one interval's chain, symbolic, for the element functions built on it
    (:meth:`ShootingProblem._chain`): ``z`` = (p~, phi, x~_node); ``d`` the data symbols with the PV
    and weight first (:meth:`ShootingProblem._interval_symbols`); ``shared`` = (h, x_offset,
    x_scale) and ``p`` the physical parameters, both of them expressions of ``z`` and ``d``."""

    z: ca.SX
    d: ca.SX
    shared: ca.SX
    p: ca.SX
    states: list


class ShootingProblem:
    """The multiple-shooting NLP for one model, data length, hold and initial condition.

    Built once; :meth:`solvers` gives IPOPT on it, which re-solves it with new data passed
    as NLP parameters (PV, weights, the input shifted by the integer delay, scales).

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
    max_iter : int, optional
        Iteration limit of a cold solver to build with the NLP; None (the default): every solver is
        built on first use (:meth:`solver`), so a fit whose first solve starts warm never builds a
        cold one (0.04 s at N = 86 400).
    load_segment : int
        Samples per segment of a piecewise-constant load at the plant input (module docstring);
        0 (default) for none.
    node_spacing : int
        Samples per shooting interval (module docstring, "Shooting intervals"); 1 (default) puts a
        node at every sample.  A problem with a load has a node at every sample.
    delay_window : int
        Whole samples the dead time may move inside one solve (module docstring, "One NLP over
        the delay"): the fraction phi lies in [0, delay_window]; 1 (default) is the fraction of
        one sample.  A problem with a load has a window of 1.
    hessian : {"exact", "gauss-newton"}
        The Hessian given to IPOPT (:data:`HESSIANS`).
    """

    def __init__(self, model: Model, n: int, *, hold: str = "zoh", ic: str = "steady", substeps: int = 1,
                 max_iter: int | None = None, load_segment: int = 0, node_spacing: int = 1,
                 delay_window: int = 1, hessian: str = "exact"):
        if hold not in HOLDS:
            raise OptionError(f"unknown hold {hold!r}; choose one of {', '.join(HOLDS)}")
        if ic not in INITIAL_CONDITIONS:
            raise OptionError(f"unknown initial condition {ic!r}; choose one of {', '.join(INITIAL_CONDITIONS)}")
        if n < 3:
            raise OptionError(f"need at least 3 samples to fit, got {n}")
        self.model, self.n, self.hold, self.ic, self.substeps = model, n, hold, ic, substeps
        self.load_segment = int(load_segment)
        self.node_spacing = int(node_spacing)
        self.delay_window = int(delay_window)
        if hessian not in HESSIANS:
            raise OptionError(f"unknown Hessian {hessian!r}; choose one of {', '.join(HESSIANS)}")
        self.hessian = hessian
        for name, value in (("node spacing", self.node_spacing), ("delay window", self.delay_window)):
            if value < 1 or (self.load_segment > 0 and value != 1):
                raise OptionError(f"{name} {value} needs to be a whole number >= 1 (1 with a load)")
        # shooting intervals: interval j runs from sample interval_start[j] for interval_length[j]
        # samples; the nodes are the interval starts and the last sample
        self.interval_start = np.arange(0, n - 1, self.node_spacing)
        self.interval_length = np.minimum(self.node_spacing, n - 1 - self.interval_start)
        self.node_samples = np.append(self.interval_start, n - 1)
        self.n_nodes = self.node_samples.size
        # load segments: interval k lies in segment k // L; the last node joins the last segment
        self.n_load = -(-(n - 1) // self.load_segment) if self.load_segment > 0 else 0
        self.nx = len(model.states)
        self.np = len(model.parameters)
        # IPOPT by (iteration limit, warm), each evaluated in place (:meth:`solve`)
        self._solvers: dict[tuple, BufferedFunction] = {}
        self._sim_cache: dict[int, ca.Function] = {}
        self._newton = None
        self._chains: dict[tuple, _Chain] = {}
        t_build = _time.perf_counter()
        self._build_interval()
        self._build_nlp()
        self._chains.clear()      # the chains' symbols live on in the element functions that need them
        if max_iter is not None:
            self.solver(max_iter)
        self.build_seconds = _time.perf_counter() - t_build

    # -- the interval map -------------------------------------------------------------------------
    def _build_interval(self):
        """F(x_k, p, phi, u_before, u_at, u_after, t_k, h) -> x_{k+1} in physical units."""
        model, nx = self.model, self.nx
        x = ca.SX.sym("x", nx)
        p = ca.SX.sym("p", self.np)
        phi = ca.SX.sym("phi")
        u_before, u_at, u_after = ca.SX.sym("u_before"), ca.SX.sym("u_at"), ca.SX.sym("u_after")
        tk, h = ca.SX.sym("t_k"), ca.SX.sym("h")
        pd = {name: p[i] for i, name in enumerate(model.parameter_names)}
        first, second = phi * h, (1 - phi) * h
        if self.hold == "zoh":
            # piece 1: input of sample k-m-1 for phi*h, piece 2: sample k-m for the rest
            x_mid = rk4_piece(model.rhs, x, u_before, u_before, pd, tk, first, self.substeps)
            x_end = rk4_piece(model.rhs, x_mid, u_at, u_at, pd, tk + first, second, self.substeps)
        else:
            # linear interpolation: the delayed input is linear on each piece, breakpoint at sample
            # k-m; u_start / u_end are the delayed input at t_k and at t_k+1
            u_start = u_before + (1 - phi) * (u_at - u_before)
            u_end = u_at + (1 - phi) * (u_after - u_at)
            x_mid = rk4_piece(model.rhs, x, u_start, u_at, pd, tk, first, self.substeps)
            x_end = rk4_piece(model.rhs, x_mid, u_at, u_end, pd, tk + first, second, self.substeps)
        self.F = ca.Function("F", [x, p, phi, u_before, u_at, u_after, tk, h], [x_end])
        self._affine = affine_coefficients(self.F, (model, self.hold, self.substeps), inputs=3)
        u0 = ca.SX.sym("u0")
        self.rhs_fn = ca.Function("rhs", [x, u0, p, tk], [ca.vertcat(*model.rhs(ca.vertsplit(x), u0, pd, tk))])
        self.y_fn = ca.Function("y", [x, p], [model.y(ca.vertsplit(x), pd)])
        ineq = model.inequalities(pd) if model.inequalities else []
        self.ineq_fn = ca.Function("ineq", [p], [ca.vertcat(*ineq) if ineq else ca.SX(0, 1)])
        self.n_ineq = len(ineq)

    # -- the NLP ----------------------------------------------------------------------------------
    # NLP parameters (data and scales; changing them never rebuilds the NLP), in this order.
    # Entries marked per-sample / per-interval hold one value per sample / interval.
    # The delayed CV is one array "u_delayed", A[q] = u_{q-m-W} (W the delay window): interval k
    # sees u_{k-m-j}, j = -1 .. W, at A[k+W-j], so a shooting interval of L samples reads the L+W+1
    # contiguous entries from its start (not a window per sample: the data of each element, which
    # every derivative function gathers again, stay about four numbers per sample).
    _PARAMETER_LAYOUT = (("pv", "sample"), ("weight", "sample"), ("u_delayed", "delayed"), ("t_start", "interval"),
                         ("h", 1), ("p_scale", "npar"), ("x_offset", 1), ("x_scale", 1),
                         ("u_first", 1), ("pv_first", 1), ("ic_scale", 1))

    # ... and, for a problem with a load, the load's scale (CV units per scaled unit) and the
    # weight of its L1 penalty.
    _LOAD_PARAMETER_LAYOUT = (("load_scale", 1), ("load_penalty", 1))

    # Decision variables, in this order: scaled parameters, the dead-time fraction, then the
    # scaled state of node 0, node 1, ...  Ordering the states by time keeps the constraint
    # Jacobian block-banded (each continuity block touches nodes k and k+1 only) plus a dense
    # strip of parameter columns, which MUMPS factorises in O(N).  With a load, segment j's
    # three variables (d_j, Delta+_j, Delta-_j) come just before the states of its first node:
    # every element touching them (the continuity of the segment's intervals, the increment
    # d_j - d_j-1) then stays inside the band of the nodes around it, instead of adding a second
    # dense strip of columns at the end that the factorisation would have to carry through.
    def _node(self, k):
        """Decision-variable columns of the states of nodes ``k`` (one row per node; with a load every
        sample is a node)."""
        k = np.asarray(k)
        before = 3 * (np.minimum(k // self.load_segment, self.n_load - 1) + 1) if self.n_load else 0
        return self.np + 1 + np.asarray(before)[..., None] + k[:, None] * self.nx + np.arange(self.nx)

    def load_columns(self):
        """``(d, plus, minus)``: decision-variable columns of the load levels d_j and of the split
        increments Delta+_j, Delta-_j, one per segment (empty without a load)."""
        j = np.arange(self.n_load)
        d = self.np + 1 + 3 * j + j * self.load_segment * self.nx
        return d, d + 1, d + 2

    def state_columns(self):
        """Decision-variable columns of every node's states, shape (nodes, nx): row j holds node j's."""
        return self._node(np.arange(self.n_nodes))

    def decision_vector(self, p_tilde, phi, X_tilde, load_tilde=None) -> np.ndarray:
        """The decision vector from scaled parameters, fraction, scaled states at every sample (nx x n;
        the nodes' are taken) and, for a problem with a load, the scaled load levels (one per
        segment; default 0, increments 0)."""
        if not self.n_load:
            nodes = np.asarray(X_tilde)[:, self.node_samples]
            return np.concatenate([p_tilde, [phi], nodes.ravel(order="F")])
        w = np.zeros(self.n_w)
        w[:self.np], w[self.np] = p_tilde, phi
        w[self.state_columns()] = np.asarray(X_tilde).T
        if load_tilde is not None:
            d, plus, minus = self.load_columns()
            w[d] = load_tilde
            step = np.diff(np.concatenate([[0.0], load_tilde]))
            step[0] = 0.0
            w[plus], w[minus] = np.maximum(step, 0), np.maximum(-step, 0)
        return w

    def states_of(self, w, P=None) -> np.ndarray:
        """The scaled states at every sample (nx x n) of decision vector ``w``: the nodes', and in
        between them the interval map run from each node on the data ``P`` (needed when the
        nodes are more than one sample apart)."""
        if self.node_spacing == 1:
            return np.asarray(w)[self.state_columns()].T
        if P is None:
            raise ValueError("states between shooting nodes need the NLP parameters P")
        pieces = [self._nlp.values_at(element, w, P).reshape(self.nx, -1, order="F")
                  for element in self._trajectory_elements]
        return np.hstack(pieces + [np.asarray(w, float).ravel()[self._node([self.n_nodes - 1])[0]][:, None]])

    def segment_of_interval(self) -> np.ndarray:
        """The load segment of every interval (empty without a load)."""
        return np.arange(self.n - 1) // self.load_segment if self.n_load else np.zeros(0, int)

    def _layout_parameters(self):
        """Positions of each entry of :attr:`_PARAMETER_LAYOUT` in the NLP parameter vector."""
        sizes = {"sample": self.n, "interval": self.n - 1, "npar": self.np, "delayed": self.n + self.delay_window}
        self._layout, pos = {}, 0
        for name, kind in self._PARAMETER_LAYOUT + (self._LOAD_PARAMETER_LAYOUT if self.n_load else ()):
            size = sizes.get(kind, kind)
            self._layout[name] = (np.arange(pos, pos + size), kind)
            pos += size
        self.n_P = pos

    def _data(self, count, *names):
        """Data index rows: per-sample / per-interval entries by instance, shared ones repeated."""
        cols = []
        for name in names:
            idx, kind = self._layout[name]
            cols.append(idx[:count, None] if kind in ("sample", "interval") else np.tile(idx, (count, 1)))
        return np.hstack(cols)

    def _interval_kinds(self):
        """``[(length, intervals)]``: the shooting intervals grouped by their number of samples (all
        :attr:`node_spacing` long but perhaps the last)."""
        kinds = [(int(length), np.flatnonzero(self.interval_length == length))
                 for length in unique(self.interval_length)]
        # in interval order, so that stacked residuals are in sample order
        return sorted(kinds, key=lambda kind: kind[1][0])

    def _span(self, name, starts, length):
        """Data index rows of a per-sample / per-interval entry over ``length`` samples from each start."""
        idx, _ = self._layout[name]
        return idx[np.asarray(starts)[:, None] + np.arange(length)]

    def _delayed(self, phi, delayed, steps):
        """``(fraction, s)`` of the interval map for the delay (m + phi) h over the interval's delayed CV
        ``delayed`` (A[q] of :attr:`_PARAMETER_LAYOUT` from its start): step i of the interval takes
        ``u_before, u_at, u_after = s[i], s[i + 1], s[i + 2]`` (module docstring, "One NLP over the delay").

        The whole samples of phi pick the window's samples, the rest is the fraction: piecewise,
        continuous in phi, and exactly today's map for a window of one.  Each sample is picked once
        for the interval (step i's "at" is step i - 1's "after"), by the same sums as a pick per step."""
        W = self.delay_window
        if W == 1:
            return phi, [delayed[j] for j in range(steps + 2)]
        # clipped at both ends: IPOPT relaxes bounds (bound_relax_factor), so phi may lie a hair
        # outside [0, W], and a whole part outside the window would pick no sample at all
        whole = ca.fmin(ca.fmax(ca.floor(phi), 0), W - 1)
        pick = ca.vertcat(*[whole == j for j in range(W)])
        return phi - whole, [ca.dot(pick, ca.vertcat(*[delayed[j + W - 1 - w] for w in range(W)]))
                             for j in range(steps + 2)]

    def _run(self, z_x, p, phi, d_u, d_shared, steps):
        """Scaled states at the ``steps + 1`` samples of a shooting interval from its node's scaled
        states ``z_x``: the interval map applied sample by sample.  ``d_u`` is ``(A, t)``: the
        interval's entries of the delayed CV (``steps + W + 1`` from its start, :attr:`_PARAMETER_LAYOUT`)
        and its samples' times; ``d_shared`` (h, x_offset, x_scale).  An interval of at least
        :data:`AFFINE_MIN_STEPS` steps of an affine map runs on its coefficients
        (module docstring, "The chain of a linear model")."""
        h, x_offset, x_scale = d_shared[0], d_shared[1], d_shared[2]
        delayed, times = d_u
        states = [z_x]
        if not steps:
            return states
        fraction, s = self._delayed(phi, delayed, steps)
        x = x_offset + x_scale * z_x
        if self._affine_chain(steps):
            M, N, c = self._affine(p, fraction, h)
            for i in range(steps):
                x = ca.mtimes(M, x) + ca.mtimes(N, ca.vertcat(s[i], s[i + 1], s[i + 2], times[i])) + c
                states.append((x - x_offset) / x_scale)
            return states
        for i in range(steps):
            x = self.F(x, p, fraction, s[i], s[i + 1], s[i + 2], times[i], h)
            states.append((x - x_offset) / x_scale)
        return states

    def _interval_symbols(self, length, steps, with_pv):
        """Symbols of an interval element: z = (p~, phi, x~_node), and d = ([pv, weight,] the
        per-sample inputs and times of ``steps`` samples, h, x_offset, x_scale, p_scale)."""
        npar, nx = self.np, self.nx
        n_delayed = steps + self.delay_window + 1 if steps else 0
        z = ca.SX.sym("z", npar + 1 + nx)
        n_pv = 2 * length if with_pv else 0
        n_u = n_delayed + steps
        d = ca.SX.sym("d", n_pv + n_u + 3 + npar)
        d_u = (d[n_pv: n_pv + n_delayed], d[n_pv + n_delayed: n_pv + n_u])
        shared = d[n_pv + n_u: n_pv + n_u + 3]
        p = z[:npar] * d[n_pv + n_u + 3:]
        return z, d, d_u, shared, p

    def _chain(self, length, steps) -> _Chain:
        """The chain of ``steps`` steps (``length`` or ``length - 1``) of an interval of ``length`` samples,
        built once per NLP build for every element function of the interval: the residuals (``length -
        1`` steps), the trajectory, the continuity and the Hessian pair (``length``).

        The shorter chain is the first ``length`` states of the longer one, on the data symbols of its own
        layout picked out of the longer one's (the extra delayed CV and time left out), wherever both
        run the same map (:data:`AFFINE_MIN_STEPS`): the same expressions as a chain of its own, so the
        same functions, built for a quarter of the symbolic work (the Hot Rod's NLP build: about 20 ms
        of 80)."""
        key = (int(length), int(steps))
        found = self._chains.get(key)
        if found is not None:
            return found
        npar = self.np
        if steps == length - 1 and self._affine_chain(steps) == self._affine_chain(length):
            full = self._chain(length, length)
            n_pv, window = 2 * length, self.delay_window
            delayed_full = length + window + 1
            delayed = steps + window + 1 if steps else 0
            # this chain's layout (_interval_symbols): PV and weight, delayed CV, times, then the rest
            d = ca.vertcat(full.d[:n_pv + delayed], full.d[n_pv + delayed_full: n_pv + delayed_full + steps],
                           full.d[n_pv + delayed_full + length:])
            found = _Chain(full.z, d, full.shared, full.p, full.states[:length])
        else:
            z, d, d_u, shared, p = self._interval_symbols(length, steps, True)
            found = _Chain(z, d, shared, p, self._run(z[npar + 1:], p, z[npar], d_u, shared, steps))
        self._chains[key] = found
        return found

    def _affine_chain(self, steps) -> bool:
        """Whether a chain of ``steps`` steps runs on the affine map's coefficients (:meth:`_run`)."""
        return self._affine is not None and steps >= AFFINE_MIN_STEPS

    def _interval_data(self, starts, length, steps, with_pv):
        """The data index rows matching :meth:`_interval_symbols`."""
        count = len(starts)
        rows = [self._span(name, starts, length) for name in ("pv", "weight")] if with_pv else []
        if steps:
            rows += [self._span("u_delayed", starts, steps + self.delay_window + 1), self._span("t_start", starts, steps)]
        return np.hstack(rows + [self._data(count, "h", "x_offset", "x_scale", "p_scale")])

    def _element_functions(self, kind: str, length: int, build) -> tuple:
        """``build()``'s element functions of ``kind`` over intervals of ``length`` samples, built once per
        shape (:data:`_ELEMENT_FUNCTIONS`): they depend on the model, the hold, the RK4 steps, the delay
        window and the length, not on the record, so the steady and free NLPs of one log (and every
        log of that shape) share them, and with them their derived kernels (separable)."""
        key = (self.model, self.hold, self.substeps, self.delay_window, kind, int(length))
        found = _ELEMENT_FUNCTIONS.get(key)
        if found is None:
            found = _ELEMENT_FUNCTIONS[key] = build()
            while len(_ELEMENT_FUNCTIONS) > ELEMENT_FUNCTIONS_KEPT:
                _ELEMENT_FUNCTIONS.popitem(last=False)
        else:
            _ELEMENT_FUNCTIONS.move_to_end(key)
        return found

    def _residual_functions(self, length):
        """``(residual2, residual_root, residual)`` of an interval of ``length`` samples (z = (p~, phi,
        x~_node)): the weighted squared residuals, their square roots (Gauss-Newton) and the weighted
        residuals in PV units (the covariance)."""
        chain = self._chain(length, length - 1)
        z, d, p = chain.z, chain.d, chain.p
        x_offset, x_scale = chain.shared[1], chain.shared[2]
        resid = ca.vertcat(*[(self.y_fn(x_offset + x_scale * x, p) - d[i]) / x_scale
                             for i, x in enumerate(chain.states)])
        weight = d[length: 2 * length]
        return (ca.Function("residual2", [z, d], [ca.dot(weight, resid**2)]),
                ca.Function("residual_root", [z, d], [ca.sqrt(weight) * resid]),
                ca.Function("residual", [z, d], [ca.sqrt(weight) * resid * x_scale]))

    def _last_residual_functions(self):
        """``(residual2_last, residual_root_last, residual_last)`` of the last sample: z = (p~, x~_last);
        d = (pv, weight, x_offset, x_scale, p_scale)."""
        npar, nx = self.np, self.nx
        z, d = ca.SX.sym("z", npar + nx), ca.SX.sym("d", 4 + npar)
        resid = (self.y_fn(d[2] + d[3] * z[npar:], z[:npar] * d[4:]) - d[0]) / d[3]
        return (ca.Function("residual2_last", [z, d], [d[1] * resid**2]),
                ca.Function("residual_root_last", [z, d], [ca.sqrt(d[1]) * resid]),
                ca.Function("residual_last", [z, d], [ca.sqrt(d[1]) * resid * d[3]]))

    def _residual_elements(self):
        """The squared residuals (objective) and the weighted residuals (Gauss-Newton), one element
        kind per interval length and one for the last sample, in sample order.

        An interval element sees the samples from its node up to the next node (excluded), whose
        states it integrates from the node's: z = (p~, phi, x~_node).  The last sample's element
        sees only the last node: z = (p~, x~_last); d = (pv, weight, x_offset, x_scale, p_scale).
        """
        npar = self.np
        objectives, residuals = [], []
        for length, intervals in self._interval_kinds():
            squared, root, weighted = self._element_functions("residual", length,
                                                              lambda: self._residual_functions(length))
            starts = self.interval_start[intervals]
            var = np.hstack([np.tile(np.arange(npar + 1), (len(intervals), 1)), self._node(intervals)])
            data = self._interval_data(starts, length, length - 1, True)
            objectives.append(Element(squared, var, data, root))
            # the weighted residual in PV units, for the Gauss-Newton covariance
            residuals.append(Element(weighted, var, data))
        squared, root, weighted = self._element_functions("residual_last", 1, self._last_residual_functions)
        last = [self.n_nodes - 1]
        var = np.hstack([np.arange(npar)[None, :], self._node(last)])
        idx_pv, _ = self._layout["pv"]
        idx_w, _ = self._layout["weight"]
        data = np.hstack([[[idx_pv[-1], idx_w[-1]]], self._data(1, "x_offset", "x_scale", "p_scale")])
        objectives.append(Element(squared, var, data, root))
        residuals.append(Element(weighted, var, data))
        return objectives, residuals

    def _trajectory_function(self, length):
        """The scaled states of an interval of ``length`` samples from its node (z = (p~, phi, x~_node))."""
        chain = self._chain(length, length - 1)
        # d without the PV and weight: the layout of _interval_symbols(length, length - 1, False)
        return ca.Function("trajectory", [chain.z, chain.d[2 * length:]], [ca.vertcat(*chain.states)])

    def _make_trajectory_elements(self):
        """The elements whose values are the scaled states at every sample (nx x n, with the last node's),
        interval kind by interval kind: the nodes, and the interval map run from each node in between
        (evaluated on numbers by :meth:`states_of`; no MX function of the whole trajectory is built)."""
        npar = self.np
        elements = []
        for length, intervals in self._interval_kinds():
            function = self._element_functions("trajectory", length, lambda: self._trajectory_function(length))
            var = np.hstack([np.tile(np.arange(npar + 1), (len(intervals), 1)), self._node(intervals)])
            elements.append(Element(function, var,
                                    self._interval_data(self.interval_start[intervals], length, length - 1, False)))
        return elements

    def _continuity_function(self, length):
        """x_end(x_node) - x_next over an interval of ``length`` samples, scaled."""
        chain = self._chain(length, length)
        z_next = ca.SX.sym("z_next", self.nx)
        # d without the PV and weight: the layout of _interval_symbols(length, length, False)
        return ca.Function("continuity", [ca.vertcat(chain.z, z_next), chain.d[2 * length:]],
                           [chain.states[-1] - z_next])

    def _continuity_element(self):
        """x_node+1 = the interval map run over the shooting interval from x_node, scaled, one element
        kind per interval length: z = (p~, phi, x~_node, x~_node+1); d = (u's, t's, h, x_offset,
        x_scale, p_scale)."""
        if self.n_load:
            return [self._load_continuity_element()]
        npar = self.np
        elements = []
        for length, intervals in self._interval_kinds():
            function = self._element_functions("continuity", length, lambda: self._continuity_function(length))
            var = np.hstack([np.tile(np.arange(npar + 1), (len(intervals), 1)), self._node(intervals),
                             self._node(intervals + 1)])
            elements.append(Element(function, var,
                                    self._interval_data(self.interval_start[intervals], length, length, False)))
        return elements

    def _pair_function(self, length):
        """``(residual2; continuity)`` of an interval of ``length`` samples from one chain of states, for
        its Hessian block (:class:`~hotrod_nlp.ident.separable.HessianPair`): z = (p~, phi, x~_node,
        x~_node+1), d = (pv, weight, u's, t's, h, x_offset, x_scale, p_scale)."""
        chain = self._chain(length, length)
        z_node, d, p, states = chain.z, chain.d, chain.p, chain.states
        z_next = ca.SX.sym("z_next", self.nx)
        x_offset, x_scale = chain.shared[1], chain.shared[2]
        resid = ca.vertcat(*[(self.y_fn(x_offset + x_scale * x, p) - d[i]) / x_scale
                             for i, x in enumerate(states[:length])])
        squared = ca.dot(d[length: 2 * length], resid**2)
        return ca.Function("interval_pair", [ca.vertcat(z_node, z_next), d], [ca.vertcat(squared, states[-1] - z_next)])

    def _hessian_pairs(self, objectives, continuity):
        """Each interval kind's residual and continuity elements as one Hessian block
        (:class:`~hotrod_nlp.ident.separable.HessianPair`): their chains of states are the same, so
        the block differentiates it once (a third fewer Hessian instructions at 16 samples per node)."""
        pairs = []
        for (length, intervals), objective, constraint in zip(self._interval_kinds(), objectives, continuity):
            function = self._element_functions("pair", length, lambda: self._pair_function(length))
            data = self._interval_data(self.interval_start[intervals], length, length, True)
            pairs.append(HessianPair(objective, constraint, Element(function, constraint.var_index, data)))
        return pairs

    def _load_continuity_element(self):
        """As :meth:`_continuity_element` with the segment's load added to the input:
        z = (p~, phi, d~_j, x~_k, x~_k+1); d = (u's, t_k, h, x_offset, x_scale, p_scale, load_scale)."""
        n, nx, npar = self.n, self.nx, self.np
        z, d = ca.SX.sym("z", npar + 2 + 2 * nx), ca.SX.sym("d", 8 + npar)
        xk = d[5] + d[6] * z[npar + 2: npar + 2 + nx]
        xk1 = d[5] + d[6] * z[npar + 2 + nx:]
        load = d[7 + npar] * z[npar + 1]
        x_end = self.F(xk, z[:npar] * d[7:7 + npar], z[npar], d[0] + load, d[1] + load, d[2] + load, d[3], d[4])
        k_int = np.arange(n - 1)
        d_cols = self.load_columns()[0][self.segment_of_interval()]
        return Element(
            ca.Function("continuity_load", [z, d], [(x_end - xk1) / d[6]]),
            np.hstack([np.tile(np.arange(npar), (n - 1, 1)), np.full((n - 1, 1), npar), d_cols[:, None],
                       self._node(k_int), self._node(k_int + 1)]),
            np.hstack([self._span("u_delayed", k_int, 3), self._data(n - 1, "t_start"),
                       self._data(n - 1, "h", "x_offset", "x_scale", "p_scale", "load_scale")]),
        )

    def _load_elements(self):
        """The increment constraints d~_j - d~_j-1 - Delta+_j + Delta-_j = 0 and the L1 penalty
        lambda (Delta+_j + Delta-_j), for j = 1 .. segments - 1."""
        d, plus, minus = self.load_columns()
        z = ca.SX.sym("z", 4)
        increment = Element(ca.Function("load_increment", [z, ca.SX.sym("d", 0)], [z[1] - z[0] - z[2] + z[3]]),
                            np.column_stack([d[:-1], d[1:], plus[1:], minus[1:]]),
                            np.zeros((self.n_load - 1, 0), int))
        zp, dp = ca.SX.sym("z", 2), ca.SX.sym("d", 1)
        penalty = Element(ca.Function("load_penalty", [zp, dp], [dp[0] * (zp[0] + zp[1])]),
                          np.column_stack([plus[1:], minus[1:]]), self._data(self.n_load - 1, "load_penalty"))
        return increment, penalty

    def _initial_condition_element(self):
        """The initial-condition constraint (None for ``ic="free"``)."""
        nx, npar, ip = self.nx, self.np, np.arange(self.np)
        if self.ic == "steady":
            # steady state at the first delayed input, scaled to state units by a time scale
            z, d = ca.SX.sym("z", npar + nx), ca.SX.sym("d", 4 + npar)
            ic = self.rhs_fn(d[2] + d[3] * z[npar:], d[0], z[:npar] * d[4:], 0) * d[1] / d[3]
            if self.model.integrating:
                # no steady state: the steady drift, every state moving at the last one's rate
                # (nx - 1 rows); the PV level itself is estimated
                ic = ic[:-1] - ic[-1]
            return Element(ca.Function("ic", [z, d], [ic]), np.hstack([ip, self._node([0])[0]])[None, :],
                           self._data(1, "u_first", "ic_scale", "x_offset", "x_scale", "p_scale"))
        if self.ic == "rest":
            z, d = ca.SX.sym("z", nx), ca.SX.sym("d", 3)
            return Element(ca.Function("ic", [z, d], [(d[1] + d[2] * z - d[0]) / d[2]]), self._node([0]),
                           self._data(1, "pv_first", "x_offset", "x_scale"))
        return None

    def _inequality_element(self):
        """The model's inequalities, scaled by the largest parameter scale."""
        z, d = ca.SX.sym("z", self.np), ca.SX.sym("d", self.np)
        return Element(ca.Function("inequalities", [z, d], [self.ineq_fn(z * d) / ca.mmax(d)]),
                       np.arange(self.np)[None, :], self._data(1, "p_scale"))

    def _build_nlp(self):
        n, nx, npar = self.n, self.nx, self.np
        self.n_w = npar + 1 + nx * self.n_nodes
        self._layout_parameters()
        self.n_w += 3 * self.n_load
        objectives, self._residual_elements_gn = self._residual_elements()
        continuity = self._continuity_element()
        # constraint order: initial condition, continuity (node by node), load increments, model
        # inequalities
        ic = self._initial_condition_element()
        constraints = ([] if ic is None else [ic]) + continuity
        self.n_ic = self.steady_rows() if self.ic == "steady" else (nx if self.ic == "rest" else 0)
        self.n_load_eq = max(self.n_load - 1, 0)
        if self.n_load_eq:
            increment, penalty = self._load_elements()
            constraints.append(increment)
            objectives.append(penalty)
        if self.n_ineq:
            constraints.append(self._inequality_element())
        self.n_eq = self.n_ic + nx * (self.n_nodes - 1)
        # the element kernels compiled to C where a library is cached (or is to be built now):
        # the same derivatives, about 3x faster (hotrod_nlp.ident.kernels)
        hook = kernels.kernel_compiler(n)
        pairs = () if self.n_load or self.hessian != "exact" else self._hessian_pairs(objectives, continuity)
        self._nlp = SeparableNLP(self.n_w, self.n_P, objectives, constraints, self.hessian, compile_kernels=hook,
                                 pairs=pairs, extra_jacobians=self._residual_elements_gn)
        self.compiled_kernels = 0 if hook is None else hook.compiled
        if self.node_spacing > 1:
            self._trajectory_elements = self._make_trajectory_elements()

    def steady_rows(self) -> int:
        """Rows of the steady initial condition: every state, or, for an integrating model, every
        state but the PV level (:attr:`Model.integrating`)."""
        return self.nx - 1 if self.model.integrating else self.nx

    def solvers(self, max_iter: int = DEFAULT_MAX_ITER) -> tuple:
        """``(cold, warm)``: IPOPT on this NLP with iteration limit ``max_iter``, built on first use.

        ``warm`` starts from a given primal-dual point with a small barrier parameter, for
        re-solves near a known solution (the next integer delay).
        """
        return self.solver(max_iter), self.solver(max_iter, warm=True)

    def solver(self, max_iter: int = DEFAULT_MAX_ITER, *, warm: bool = False) -> ca.Function:
        """IPOPT on this NLP with iteration limit ``max_iter``, cold or warm (:meth:`solvers`), built on
        first use: each costs about as much as the NLP's own build, and a fit whose first solve
        finds the dead time never needs the warm one."""
        return self._buffered_solver(max_iter, warm).function

    def _buffered_solver(self, max_iter: int, warm: bool) -> BufferedFunction:
        """The solver of :meth:`solver`, built on first use, as the :meth:`solve` evaluates it."""
        key = (int(max_iter), bool(warm))
        if key not in self._solvers:
            options = _ipopt_options(self.n, key[0])
            self._solvers[key] = BufferedFunction(
                self._nlp.solver("multiple_shooting_warm", {**options, **_WARM_START_OPTIONS})
                if warm else self._nlp.solver("multiple_shooting", options))
        return self._solvers[key]

    def solve(self, max_iter: int = DEFAULT_MAX_ITER, *, warm: bool = False, **inputs) -> tuple:
        """``(outputs, stats)``: IPOPT on this NLP (:meth:`solver`) from ``inputs`` (its input names:
        ``x0``, ``p``, the bounds, ``lam_x0`` and ``lam_g0``; those not given take the solver's
        defaults), every output a flat numpy array by name.

        Evaluated in place (:class:`~hotrod_nlp.ident.separable.BufferedFunction`): the same solve as
        calling the solver with the arrays, without their conversion to and from ``DM`` element by
        element (about 0.05 s of a 0.44 s solve at 86 400 samples, 1 ms of 9 on the Hot Rod)."""
        buffered = self._buffered_solver(max_iter, warm)
        solver = buffered.function
        values = []
        for i, name in enumerate(solver.name_in()):
            value = np.asarray(inputs.get(name, solver.default_in(i)), dtype=float)
            # a scalar (a default) for every entry
            values.append(np.full(solver.nnz_in(i), float(value)) if value.size == 1 != solver.nnz_in(i) else value)
        outputs, stats = buffered(*values)
        return dict(zip(solver.name_out(), outputs)), stats

    def release_solvers(self) -> None:
        """Drop the IPOPT solvers and hand their working memory (IPOPT's vectors, MUMPS's factors) back to
        the system; the next solve builds them again (:meth:`solver`).  At 10^6 samples that memory is
        436 MB, which the covariance's own would come on top of."""
        self._solvers.clear()
        release_free_memory()

    def equality_jacobian(self, w, P) -> ca.DM:
        """The sparse Jacobian, at decision vector ``w`` and NLP parameters ``P``, of the equality
        constraints with respect to ``w``: the first :attr:`n_eq` rows of the NLP's own constraint
        Jacobian (the same assembly, so the same numbers)."""
        return self._nlp.jac_g(w, P)[1][:self.n_eq, :]

    def residual_sensitivities(self, w, P, V: np.ndarray) -> np.ndarray:
        """``J V``: the Jacobian ``J`` of the weighted residuals (PV units) with respect to ``w``, at
        ``w`` and ``P``, times the dense ``V`` (``n_w`` rows), from the residual elements' kernels
        (:meth:`SeparableNLP.jacobian_times`; no MX function built for it)."""
        return self._nlp.jacobian_times(self._residual_elements_gn, self.n, w, P, V)

    # -- data -> NLP parameters ---------------------------------------------------------------------
    def delayed_cv(self, cv: np.ndarray, m: int) -> np.ndarray:
        """The NLP's delayed CV at integer delay ``m``: A[q] = u_{q-m-W}, q = 0 .. n+W-1 (W the delay
        window; :attr:`_PARAMETER_LAYOUT`); before the record the input holds its first value, past
        its end the last."""
        q = np.arange(self.n + self.delay_window)
        return cv[np.clip(q - m - self.delay_window, 0, self.n - 1)]

    def parameter_vector(self, data, m: int, p_scale: np.ndarray, load_scale: float = 1.0,
                         load_penalty: float = 0.0) -> np.ndarray:
        """The NLP parameters (:attr:`_PARAMETER_LAYOUT`) for ``data`` at integer delay ``m``; for a
        problem with a load, its scale (CV units) and penalty weight too."""
        return np.concatenate([
            data.pv, data.weight, self.delayed_cv(data.cv, m), data.t_start, [data.h], p_scale,
            [data.x_offset, data.x_scale, data.cv[0], data.pv[0], data.ic_scale],
        ] + ([[load_scale, load_penalty]] if self.n_load else []))

    # -- simulation with numbers ----------------------------------------------------------------------
    def simulator(self, n: int) -> ca.Function:
        """X_1..X_{n-1} from x_0 (a mapaccum of the interval map), cached per length."""
        if n not in self._sim_cache:
            self._sim_cache[n] = self.F.mapaccum("sim", n - 1)
        return self._sim_cache[n]

    def simulate_states(self, x0, params_vec, phi, cv, m, h, t0=0.0):
        """States at every sample (columns) from ``x0``, driven by ``cv`` delayed by ``(m + phi) h``.

        Run in pieces of :data:`SIMULATE_CHUNK` intervals, each from the last state of the one before:
        the same steps in the same order (the same numbers), with working memory bounded by the piece
        (at N = 2e5: 193 -> 17 MB transient, 1.12 -> 0.30 s CPU).  An affine map runs as the
        recursion on its coefficients (30x faster at N = 86 400; the same map to round-off)."""
        n = len(cv)
        u_before, u_at, u_after = delayed_inputs(cv, m)
        t_start = t0 + h * np.arange(n - 1)
        x = np.reshape(np.asarray(x0, float), (-1, 1))
        pieces = [x]
        if self._affine is not None:
            # an affine map (module docstring, "The chain of a linear model"): one compiled recursion
            # per piece (integrate.affine_run), the same map to round-off
            coefficients = self._affine(params_vec, phi, h)
        for s in range(0, n - 1, SIMULATE_CHUNK):
            e = min(s + SIMULATE_CHUNK, n - 1)
            if self._affine is not None:
                steps = np.vstack([u_before[s:e], u_at[s:e], u_after[s:e], t_start[s:e]])
                Xs = affine_run(coefficients, x, steps)[:, 1:]
            else:
                Xs = np.array(self.simulator(e - s + 1)(x, ca.repmat(params_vec, 1, e - s), ca.repmat(phi, 1, e - s),
                                                        u_before[None, s:e], u_at[None, s:e], u_after[None, s:e],
                                                        t_start[None, s:e], ca.repmat(h, 1, e - s)))
            pieces.append(Xs)
            x = Xs[:, -1:]
        return np.hstack(pieces)

    def output(self, X, params_vec):
        """The model's PV for every column of states ``X``."""
        if self.model.output is None:
            return np.array(X[-1], float)   # the PV is the last state (Model.y): the same numbers, no map
        return np.array(self.y_fn.map(X.shape[1])(X, ca.repmat(params_vec, 1, X.shape[1]))).ravel()

    def steady_state(self, u, params_vec, guess):
        """Solve rhs(x, u, p) = 0 by Newton's method from ``guess`` (works for every model here).

        For an integrating model: the steady drift (every state at the last one's rate) with the
        PV level kept at ``guess[-1]``."""
        if self._newton is None:
            # built once per problem, the CV, parameters and PV level as inputs
            x, u_s, p_s, level = ca.SX.sym("x", self.nx), ca.SX.sym("u"), ca.SX.sym("p", self.np), ca.SX.sym("level")
            r = self.rhs_fn(x, u_s, p_s, 0.0)
            if self.model.integrating:
                r = ca.vertcat(r[:-1] - r[-1], x[-1] - level)
            self._newton = ca.Function("newton", [x, u_s, p_s, level], [r, ca.jacobian(r, x)])
        xk = np.array(guess, dtype=float).reshape(-1)
        level = float(np.ravel(guess)[-1])
        for _ in range(STEADY_STATE_ITERATIONS):
            res, jac = self._newton(xk, u, params_vec, level)
            res, jac = np.array(res).ravel(), np.array(jac)
            try:
                step = np.linalg.solve(jac, -res)
            except np.linalg.LinAlgError:
                break
            xk = xk + step
            if np.max(np.abs(step)) < STEADY_STATE_TOLERANCE * (1 + np.max(np.abs(xk))):
                break
        return xk


@dataclass(frozen=True)
class ProblemKey:
    """What a :class:`ShootingProblem` is built for (the data are NLP parameters, not part of it)."""

    model: Model
    n: int
    hold: str = "zoh"
    ic: str = "steady"
    substeps: int = 1
    load_segment: int = 0
    node_spacing: int = 1
    delay_window: int = 1
    hessian: str = "exact"


class ProblemCache:
    """Built NLPs by :class:`ProblemKey`, at most ``max_size``, the least recently used dropped first.

    Parameters
    ----------
    max_size : int
        Most NLPs kept (default :data:`PROBLEM_CACHE_SIZE`).
    max_samples : int
        Most samples the kept NLPs may hold together (default :data:`PROBLEM_CACHE_SAMPLES`); a
        single NLP above it is still built, alone.

    Attributes
    ----------
    built : int
        NLPs this cache has built (a dropped and rebuilt one counts twice; :meth:`clear` keeps it).
    """

    def __init__(self, max_size: int = PROBLEM_CACHE_SIZE, max_samples: int = PROBLEM_CACHE_SAMPLES):
        if int(max_size) < 1:
            raise ValueError(f"a problem cache holds at least one NLP, not {max_size}")
        self.max_size, self.max_samples = int(max_size), int(max_samples)
        self.built = 0
        self._problems: OrderedDict[ProblemKey, ShootingProblem] = OrderedDict()

    def get(self, key: ProblemKey) -> ShootingProblem:
        """The NLP for ``key``: the cached one, or a new one built now (and cached)."""
        problem = self._problems.get(key)
        if problem is not None:
            self._problems.move_to_end(key)
            return problem
        # room first, then the build: the dropped NLPs' memory is free before the new one takes its own
        while self._problems and (len(self._problems) >= self.max_size
                                  or sum(k.n for k in self._problems) + key.n > self.max_samples):
            self._problems.popitem(last=False)
        problem = ShootingProblem(key.model, key.n, hold=key.hold, ic=key.ic, substeps=key.substeps,
                                  load_segment=key.load_segment, node_spacing=key.node_spacing,
                                  delay_window=key.delay_window, hessian=key.hessian)
        self.built += 1
        self._problems[key] = problem
        return problem

    def clear(self) -> None:
        """Drop every cached NLP."""
        self._problems.clear()

    def __len__(self) -> int:
        return len(self._problems)

    def __contains__(self, key) -> bool:
        return key in self._problems


#: The process's NLP cache, used by :func:`fit` and :func:`get_problem`.
problem_cache = ProblemCache()


def get_problem(model: Model, n: int, *, hold="zoh", ic="steady", substeps=1,
                max_iter=DEFAULT_MAX_ITER, load_segment: int = 0, node_spacing: int = 1,
                delay_window: int = 1) -> ShootingProblem:
    """The cached :class:`ShootingProblem` for this model shape (built on first use), with its
    solvers for ``max_iter`` ready."""
    problem = problem_cache.get(ProblemKey(model, n, hold, ic, substeps, load_segment, node_spacing,
                                                 delay_window))
    problem.solver(max_iter)
    return problem


def cached_problems() -> int:
    """How many NLPs this process has built (one per model shape; see :func:`get_problem`)."""
    return problem_cache.built
