r"""Closed-loop simulation of an identified model under a PID as PLCs run it.

The controller is the dependent (ISA) position-form PID of the SLC 500 /
Logix ``PID`` instructions, evaluated every ``update`` time units:

.. math::

    e_k = r_k - y^m_k,\qquad
    P_k = K_c\,(b\,r_k - y^m_k),\qquad
    I_k = I_{k-1} + K_c\,\frac{T}{T_i}\,e_k,\qquad
    D_k = \frac{T_f}{T_f+T}\,D_{k-1} - \frac{K_c T_d}{T_f+T}\,(y^m_k - y^m_{k-1}),

.. math::

    v_k = P_k + I_k + D_k,\qquad u_k = \min(\max(v_k, u_{lo}), u_{hi}),

i.e. proportional on the weighted error :math:`b\,r - y^m` (setpoint weight
:math:`b`, ``PID.setpoint_weight``; :math:`b = 1` is proportional on error,
:math:`b = 0` proportional on PV; Åström & Hägglund, *Advanced PID Control*, ISA
2006, sec. 3.4), integral on the error, derivative on the measured PV (no kick on a
setpoint step) through an optional first-order filter of time constant
:math:`T_f`, backward-Euler integration, and the CV clamped to its limits.  The
feedback path from :math:`y^m` to :math:`u` does not depend on :math:`b`, so
neither do :math:`M_s` nor the load response; :math:`b` shapes the setpoint
response only (a two-degree-of-freedom PID).
:math:`y^m` is the PV as the PLC reads it (optionally rounded to
``pv_quantum``, whole degrees for the Hot Rod).  The CV computed at
:math:`t_k` is applied at :math:`t_k` (no computation delay) and held until
:math:`t_{k+1}`.

Anti-windup (``anti_windup``):

* ``"conditional"`` (default; what the Logix PID instruction documents): the
  integral is frozen during an update whose output would be beyond a limit in
  the direction the integration would push it (conditional integration,
  also called clamping);
* ``"back_calculation"``: the integral is corrected by
  :math:`(T/T_t)(u_k - v_k)` with tracking time :math:`T_t`
  (default :math:`\sqrt{T_i T_d}`, or :math:`T_i/2` without derivative);
  Åström & Hägglund, *Advanced PID Control* (ISA 2006), sec. 3.5;
* ``"none"``: clamp only; the integral winds up (for comparison).

Bumpless start: the plant starts at the steady state giving ``start_pv``
(solved from the model's right-hand side), the PID's integral term holds the
steady CV (bias) less the proportional term at rest,
:math:`I_{-1} = u_0 - K_c (b - 1)\,y_0` with :math:`y_0` = ``start_pv`` (no
correction for :math:`b = 1`), and
the previous PV equals the current PV.  An integrating
plant (``Model.integrating``, or a linear model whose state matrix is singular)
holds any PV still at one CV only, its balance CV: its steady state for
``start_pv`` is that PV with every state at rest and the CV at the balance.

Sign: ``kc`` carries the controller's action.  A positive ``kc`` is reverse
acting (E = SP - PV; a process with a positive gain, e.g. a heater), a negative
``kc`` direct acting (E = PV - SP as the PLC computes it, with the magnitude of
``kc``; a process with a negative gain, e.g. a cooler): the same arithmetic.

Bounded work: a run longer than :data:`MAX_UPDATES` PID updates is refused with
one line (a fit with absurd time constants once asked for a horizon of 1e12 updates).

The plant is driven by the delayed CV :math:`u(t-\theta)` with a real dead
time :math:`\theta = mT + fT` (:math:`0 \le f < 1`): inside update interval
:math:`[t_k, t_{k+1})` the plant input is :math:`u_{k-m-1}` for the first
:math:`fT` and :math:`u_{k-m}` after, so a fractional dead time switches the
input inside the interval.  Two integrators:

* **exact linear** (``method="exact"``): for a model whose right-hand side is
  affine in states and input and does not depend on time (the SOPDT family),
  the matrix exponential of the augmented matrix (Van Loan 1978) gives the
  exact transition over both pieces;
* **generic** (``method="rk4"``): fixed-step RK4 sub-steps on both pieces with
  :func:`hotrod_nlp.ident.integrate.rk4_piece`, the integrator of the fit and the
  diagnosis, compiled once per update period to a :class:`casadi.Function`.  Used for
  any model (nonlinear extensions from ``diagnose``); agrees with the exact
  path on linear models (tested).  The PID update and the RK4 interval run together as
  one compiled CasADi map over chunks of :data:`LOOP_CHUNK` updates (conditional
  integration by ``if_else``, the clamp by ``fmin``/``fmax``, the PV rounding by ``floor``
  written as Python's round-half-to-even), the same operations in the same order as the
  update-by-update Python loop, hence the same numbers (tested bit for bit), about 15x
  faster (docs/tune.md).

Metrics are computed on the true model PV at the update instants with the
rectangle rule: :math:`\mathrm{IAE} = T\sum_k |r_k - y_k|`,
:math:`\mathrm{ITAE} = T\sum_k t_k |r_k - y_k|` (PV unit x time unit).

The robustness measure is the maximum sensitivity
:math:`M_s = \max_\omega |1/(1 + C(j\omega)P(j\omega))|` of the continuous
loop with the model linearised at the operating point (CasADi Jacobians) and
the exact delay :math:`e^{-j\omega\theta}`, on a dense log grid refined
around the peak; :math:`C(s) = K_c(1 + 1/(T_i s) + T_d s/(T_f s + 1))`.
Åström & Hägglund (2006) sec. 4.8 recommend :math:`M_s` in 1.2-2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np
from scipy.linalg import expm

from hotrod_nlp.errors import OptionError
from hotrod_nlp.ident.integrate import rk4_piece
from hotrod_nlp.tuning import native

__all__ = [
    "PID",
    "Plant",
    "compile_plant",
    "ClosedLoopResult",
    "simulate",
    "setpoint_step",
    "load_step",
    "sensitivity_peak",
    "default_duration",
    "DEFAULT_LOAD_STEP_PCT",
    "DEFAULT_CV_LIMITS",
    "DEFAULT_SUBSTEPS",
    "MAX_UPDATES",
    "LOOP_CHUNK",
    "INTEGRATOR_EIGEN_TOL",
]

#: Size of the default load step, in CV percent at the plant input: a loss of
#: 10 % of the full CV's effect (documented in docs/tune.md).
DEFAULT_LOAD_STEP_PCT = -10.0
#: CV clamp unless one is given, %.
DEFAULT_CV_LIMITS = (0.0, 100.0)
#: RK4 sub-steps per update period of the generic integrator.
DEFAULT_SUBSTEPS = 10
#: Longest closed-loop run, PID updates: 1e5 updates take about 1.4 s on the exact path (the
#: λ search runs ~80); a longer horizon means the model's time scale dwarfs the PID update.
MAX_UPDATES = 100_000
#: An eigenvalue of the linear state matrix within this x (the largest |eigenvalue|) of zero is
#: an integrator (the plant has no steady state except at its balance CV).
INTEGRATOR_EIGEN_TOL = 1e-12

_ANTI_WINDUP = ("conditional", "back_calculation", "none")
#: Relative tolerance of the update instants (a step at t counts from the update at t).
_TIME_TOL = 1e-9
#: The CV counts as clamped when the unclamped output is beyond a limit by more than this x span.
_CLAMP_TOL = 1e-9
#: Settling band: this fraction of the setpoint step (or of the largest deviation without one) ...
_SETTLING_BAND_FRACTION = 0.02
#: ... and at least this, PV units.
_MIN_SETTLING_BAND = 1e-12


@dataclass(frozen=True)
class PID:
    """A dependent-form (ISA) PID as the PLC runs it.

    Attributes
    ----------
    kc : float
        Controller gain, CV % per PV unit.  The sign gives the action
        (positive: reverse acting, e = SP - PV, for a positive process gain;
        negative: direct acting, for a negative process gain).
    ti : float
        Integral (reset) time in the model's time unit; ``inf`` for none.
    td : float
        Derivative (rate) time in the model's time unit.
    update : float
        Loop update period in the model's time unit (default 1, the worksheet's 1 s).
    cv_limits : (float, float)
        CV clamp (default 0-100 %).
    derivative_filter : float
        Time constant of the first-order filter on the derivative term (0: none).
    anti_windup : str
        ``"conditional"``, ``"back_calculation"`` or ``"none"`` (module docstring).
    tracking_time : float or None
        Back-calculation tracking time; default :math:`\\sqrt{T_i T_d}` (or :math:`T_i/2`).
    pv_quantum : float or None
        Round the PV the controller reads to this step (1.0: whole degrees).
    setpoint_weight : float
        Setpoint weight b of the proportional term, which acts on ``b*SP - PV`` (1: on the
        error, as the SLC 500 PID; 0: on the PV).  The integral acts on the error whatever b.
    """

    kc: float
    ti: float
    td: float = 0.0
    update: float = 1.0
    cv_limits: tuple[float, float] = DEFAULT_CV_LIMITS
    derivative_filter: float = 0.0
    anti_windup: str = "conditional"
    tracking_time: float | None = None
    pv_quantum: float | None = None
    setpoint_weight: float = 1.0

    def __post_init__(self):
        if self.anti_windup not in _ANTI_WINDUP:
            raise OptionError(f"anti_windup must be one of {', '.join(_ANTI_WINDUP)}, not {self.anti_windup!r}")
        if not (self.update > 0 and math.isfinite(self.update)):
            raise OptionError(f"PID update period must be a positive number, not {self.update!r}")
        lo, hi = self.cv_limits
        if not lo < hi:
            raise OptionError(f"CV limits must satisfy low < high, got {lo!r} {hi!r}")
        if not self.ti > 0:
            raise OptionError(f"integral time must be > 0 (inf for none), not {self.ti!r}")
        if self.td < 0 or self.derivative_filter < 0:
            raise OptionError("derivative time and derivative filter must be >= 0")
        if not math.isfinite(self.setpoint_weight):
            raise OptionError(f"setpoint weight must be a finite number, not {self.setpoint_weight!r}")

    def frequency_response(self, s: np.ndarray) -> np.ndarray:
        """Continuous controller :math:`C(s) = K_c(1 + 1/(T_i s) + T_d s/(T_f s+1))`."""
        integral = 0.0 if math.isinf(self.ti) else 1.0 / (self.ti * s)
        return self.kc * (1.0 + integral + self.td * s / (self.derivative_filter * s + 1.0))


def _is_linear(expr, z) -> bool:
    jac = ca.jacobian(expr, z)
    return not ca.depends_on(jac, z)


@dataclass(frozen=True, eq=False)
class Plant:
    """A model with numeric parameters, compiled once for simulation.

    Build with :func:`compile_plant`.  ``linear`` holds ``(A, B, e, c, y0)``
    with :math:`\\dot x = Ax + Bu + e`, :math:`y = c^T x + y_0` when the model
    is affine and time-invariant, else ``None``.  ``integrating``: the plant
    holds still only at its balance CV (module docstring).
    """

    model: object
    params: Mapping[str, float]
    dead_time: float
    n_states: int
    rhs: object            # casadi.Function (x, u, t) -> xdot
    output: object         # casadi.Function (x) -> y
    jacobians: object      # casadi.Function (x, u, t) -> (df/dx, df/du, dy/dx)
    linear: tuple | None
    integrating: bool = False
    _cache: dict = field(default_factory=dict, repr=False)
    #: The RK4 path may run this plant as one compiled CasADi map (:meth:`_loop_function`).  A subclass
    #: that changes the update-by-update stepper (e.g. a valve between the PID and the plant) sets it
    #: False, and the RK4 path then runs the Python loop, which calls its stepper.
    compiled_loop = True

    def steady_state(self, pv: float, *, t: float = 0.0, guess_u: float | None = None):
        """State and CV holding the PV at ``pv``: solve rhs(x, u) = 0, y(x) = pv (Newton).

        Returns ``(x, u)``.  Raises :class:`OptionError` when no steady state is found.
        """
        n = self.n_states
        if self.linear is not None:
            A, B, e, c, y0 = self.linear
            M = np.zeros((n + 1, n + 1))
            M[:n, :n], M[:n, n], M[n, :n] = A, B, c
            rhs = np.concatenate([-e, [pv - y0]])
            try:
                z = np.linalg.solve(M, rhs)
            except np.linalg.LinAlgError:
                raise OptionError(f"model {self.model.name}: no unique steady state (zero gain?)") from None
            return z[:n], float(z[n])
        x = np.full(n, float(pv))
        u = 0.0 if guess_u is None else float(guess_u)
        if guess_u is None and "gain" in self.params and "ambient" in self.params and self.params["gain"] != 0:
            u = (pv - self.params["ambient"]) / self.params["gain"]
        for _ in range(60):
            f = np.asarray(self.rhs(x, u, t)).ravel()
            y = float(self.output(x))
            fx, fu, yx = (np.asarray(m) for m in self.jacobians(x, u, t))
            F = np.concatenate([f, [y - pv]])
            J = np.zeros((n + 1, n + 1))
            J[:n, :n], J[:n, n], J[n, :n] = fx, fu.ravel(), yx.ravel()
            try:
                dz = np.linalg.solve(J, -F)
            except np.linalg.LinAlgError:
                break
            x, u = x + dz[:n], u + dz[n]
            if np.max(np.abs(dz)) < 1e-10 * (1.0 + abs(pv)):
                return x, float(u)
        raise OptionError(f"model {self.model.name}: no steady state found for PV = {pv:g}")

    def linearize(self, x, u, t: float = 0.0):
        """``(A, B, C)`` of the model at ``(x, u)``: CasADi Jacobians of rhs and output."""
        fx, fu, yx = (np.asarray(m, dtype=float) for m in self.jacobians(x, u, t))
        return fx, fu.ravel(), yx.ravel()

    def time_scale(self, x, u) -> float:
        """Sum of the linearisation's time constants plus the dead time (sets horizons)."""
        A, _, _ = self.linearize(x, u)
        eig = np.linalg.eigvals(A)
        stable = eig[eig.real < 0]
        lags = float(np.sum(-1.0 / stable.real)) if stable.size else 1.0
        return lags + self.dead_time

    # -- one update interval --------------------------------------------------------------
    def _stepper(self, update: float, method: str, substeps: int):
        key = (update, method, substeps)
        if key in self._cache:
            return self._cache[key]
        m = int(math.floor(self.dead_time / update + 1e-9))
        frac = self.dead_time / update - m
        if frac < 1e-9:
            frac = 0.0
        self._cache[("fraction", update)] = frac
        if method == "exact":
            step = self._exact_stepper(update, frac)
        else:
            step = self._rk4_stepper(update, frac, substeps)
        self._cache[key] = (m, step)
        return m, step

    def _exact_stepper(self, update, frac):
        A, B, e, _, _ = self.linear
        n = self.n_states

        def piece(h):
            # Van Loan: expm([[A, B, e], [0, 0, 0], [0, 0, 0]] h) = [[Phi, Gamma_B, Gamma_e], ...]
            M = np.zeros((n + 2, n + 2))
            M[:n, :n], M[:n, n], M[:n, n + 1] = A, B, e
            E = expm(M * h)
            return E[:n, :n], E[:n, n], E[:n, n + 1]

        phi2, gb2, ge2 = piece((1.0 - frac) * update)
        if frac > 0:
            phi1, gb1, ge1 = piece(frac * update)
        else:
            phi1, gb1, ge1 = np.eye(n), np.zeros(n), np.zeros(n)
        # x+ = phi2 (phi1 x + gb1 u_old + ge1) + gb2 u_new + ge2
        Ad = phi2 @ phi1
        b_old = phi2 @ gb1
        b_new = gb2
        c = phi2 @ ge1 + ge2
        self._cache[("exact_transition", update)] = (Ad, b_old, b_new, c)   # for the compiled loop (native.py)
        # Plain Python floats: for a handful of states this is several times faster than
        # small numpy products inside the per-update loop (the lambda search runs it ~80 times).
        rows = [(tuple(Ad[i]), float(b_old[i]), float(b_new[i]), float(c[i])) for i in range(n)]
        if n == 2:
            # the two-state models (SOPDT, integrating) written out: the same products summed in the
            # same order as the general loop below (bit-identical), without its per-element overhead
            ((a00, a01), bo0, bn0, c0), ((a10, a11), bo1, bn1, c1) = rows

            def step(x, u_old, u_new, t):
                x0, x1 = x
                return [a00 * x0 + a01 * x1 + bo0 * u_old + bn0 * u_new + c0,
                        a10 * x0 + a11 * x1 + bo1 * u_old + bn1 * u_new + c1]

            return step
        if n == 3:
            # three states (SOPDT3, the extra_lag extension) written out as the general loop's sum computes
            # them: 0 + t0 + t1 + t2 left to right (the builtin sum of CPython 3.11, plain double adds)
            ((a00, a01, a02), bo0, bn0, c0), ((a10, a11, a12), bo1, bn1, c1), ((a20, a21, a22), bo2, bn2, c2) = rows

            def step(x, u_old, u_new, t):
                x0, x1, x2 = x
                return [0 + a00 * x0 + a01 * x1 + a02 * x2 + bo0 * u_old + bn0 * u_new + c0,
                        0 + a10 * x0 + a11 * x1 + a12 * x2 + bo1 * u_old + bn1 * u_new + c1,
                        0 + a20 * x0 + a21 * x1 + a22 * x2 + bo2 * u_old + bn2 * u_new + c2]

            return step

        def step(x, u_old, u_new, t):
            return [sum(a * xj for a, xj in zip(ar, x)) + bo * u_old + bn * u_new + ci for ar, bo, bn, ci in rows]

        return step

    def _rk4_stepper(self, update, frac, substeps):
        F = self._rk4_function(update, frac, substeps)

        def step(x, u_old, u_new, t):
            return np.asarray(F(x, u_old, u_new, t), dtype=float).ravel()

        return step

    def _rk4_function(self, update, frac, substeps):
        """The RK4 transition over one update interval as a :class:`casadi.Function`
        ``(x, u_old, u_new, t) -> x+`` (``u_old`` for the first ``frac`` of the interval)."""
        key = ("rk4_function", update, frac, substeps)
        if key in self._cache:
            return self._cache[key]
        n = self.n_states
        x = ca.SX.sym("x", n)
        u_old, u_new, t0 = ca.SX.sym("u_old"), ca.SX.sym("u_new"), ca.SX.sym("t")
        p = {name: float(self.params[name]) for name in self.model.parameter_names}

        def integrate(x, u, t, h, k):
            # The one integrator (ident.integrate.rk4_piece), called once per sub-step: its time
            # arithmetic over k sub-steps (t + (j/k) h) differs in the last bit from this loop's
            # (t + i dt), which a time-dependent model (ambient drift) would see.  Called per
            # sub-step it builds the very expression graph of the RK4 loop this replaced.
            dt = h / k
            for i in range(k):
                x = rk4_piece(self.model.rhs, x, u, u, p, t + i * dt, dt, 1)
            return x

        xe = x
        if frac > 0:
            xe = integrate(xe, u_old, t0, frac * update, max(1, math.ceil(substeps * frac)))
        xe = integrate(xe, u_new, t0 + frac * update, (1 - frac) * update,
                       max(1, math.ceil(substeps * (1 - frac))))
        F = ca.Function("closed_loop_step", [x, u_old, u_new, t0], [xe])
        self._cache[key] = F
        return F

    def _loop_function(self, update: float, substeps: int, *, conditional: bool, back: bool, quantized: bool):
        """The PID and the plant over :data:`LOOP_CHUNK` updates as one compiled CasADi map (the RK4 path).

        One update (:func:`_loop_update`) is a :class:`casadi.Function` of the loop state
        ``(x, CV history, integral, derivative, previous measured PV)``, the update's inputs
        ``(SP, load, t)`` and the PID's numbers; ``mapaccum`` iterates it over the horizon inside
        CasADi's virtual machine, so no Python runs per update.  Structure (anti-windup,
        quantisation) is fixed per Function; numbers are inputs, so one Function serves every PID.
        A run chains calls of the chunk (the state out of one is the state into the next): one
        Function for every horizon, where a map of the run's own length would cost a build per
        length (measured: ~150 ms to build a 1400-update map, ~2 ms a 256-update one).
        """
        key = ("loop", update, substeps, conditional, back, quantized)
        if key in self._cache:
            return self._cache[key]
        m, _ = self._stepper(update, "rk4", substeps)
        frac = self._cache[("fraction", update)]
        base_key = ("loop_update", update, substeps, conditional, back, quantized)
        if base_key not in self._cache:
            self._cache[base_key] = _loop_update(self, self._rk4_function(update, frac, substeps), self.output, m,
                                                 conditional=conditional, back=back, quantized=quantized)
        F = self._cache[base_key].mapaccum("closed_loop", LOOP_CHUNK)
        self._cache[key] = F
        return F


#: Updates per call of the compiled RK4 loop (:meth:`Plant._loop_function`): a map of 256 builds in ~2 ms
#: and a run of N updates takes ceil(N / 256) calls (at most 255 padded updates wasted).
LOOP_CHUNK = 256
#: Entries of the PID's number vector of :func:`_loop_update`, in order.
_LOOP_PID_NUMBERS = ("kc", "b", "ki", "d_decay", "d_gain", "back", "lo", "hi", "quantum")


def _round_half_even(z):
    """CasADi expression of Python's ``round(z)`` (round half to even), exact for |z| < 2**52:
    ``z - floor(z)`` is exact there, so the tie test is exact."""
    fl = ca.floor(z)
    frac = z - fl
    odd = ca.fmod(fl, 2) != 0
    return fl + ca.if_else(frac > 0.5, 1.0, 0.0) + ca.if_else(ca.logic_and(frac == 0.5, odd), 1.0, 0.0)


def _loop_update(plant: "Plant", step, output, m: int, *, conditional: bool, back: bool, quantized: bool):
    """One PID update and plant interval as a :class:`casadi.Function` ``(state, inputs, numbers) ->
    (state+, outputs)``: the arithmetic of :func:`_run_loop`, operation for operation, so the two agree
    to the last bit.  ``state`` = (x, cv_{k-m-1..k-1}, integral, derivative, previous measured PV),
    ``inputs`` = (SP, load, t), ``outputs`` = (PV, measured PV, CV, unclamped CV)."""
    n = plant.n_states
    state = ca.SX.sym("state", n + m + 4)
    inputs = ca.SX.sym("inputs", 3)
    numbers = ca.SX.sym("pid", len(_LOOP_PID_NUMBERS))
    x, hist = state[:n], state[n:n + m + 1]
    integral, deriv, y_prev = state[n + m + 1], state[n + m + 2], state[n + m + 3]
    sp, load, t = inputs[0], inputs[1], inputs[2]
    kc, b, ki, d_decay, d_gain, back_gain, lo, hi, quantum = (numbers[i] for i in range(len(_LOOP_PID_NUMBERS)))
    y = output(x)
    ym = quantum * _round_half_even(y / quantum) if quantized else y
    e = sp - ym
    prop = kc * (b * sp - ym)             # = kc * e when b = 1 (1 * sp is sp exactly)
    deriv = d_decay * deriv - d_gain * (ym - y_prev)
    increment = ki * e
    v_full = prop + integral + increment + deriv
    if conditional:
        freeze = ca.logic_or(ca.logic_and(v_full > hi, increment > 0), ca.logic_and(v_full < lo, increment < 0))
        v = ca.if_else(freeze, prop + integral + deriv, v_full)
        integral = ca.if_else(freeze, integral, integral + increment)
    else:
        v = v_full
        integral = integral + increment
    u = ca.fmin(ca.fmax(v, lo), hi)
    if back:
        integral = integral + back_gain * (u - v)
    window = ca.vertcat(hist, u)           # cv_{k-m-1} .. cv_k
    x_next = step(x, window[0] + load, window[1] + load, t)
    state_next = ca.vertcat(x_next, window[1:], integral, deriv, ym)
    return ca.Function("pid_plant_update", [state, inputs, numbers],
                       [state_next, ca.vertcat(y, ym, u, v)])


def compile_plant(model, params: Mapping[str, float]) -> Plant:
    """Compile ``model.rhs`` with numeric ``params`` (incl. ``dead_time``) to CasADi Functions once."""
    missing = [name for name in model.parameter_names if name not in params]
    if missing:
        raise OptionError(f"model {model.name}: parameters missing: {', '.join(missing)}")
    dead_time = float(params.get("dead_time", 0.0))
    if not (dead_time >= 0 and math.isfinite(dead_time)):
        raise OptionError(f"dead_time must be a finite number >= 0, not {dead_time!r}")
    n = len(model.states)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u")
    t = ca.SX.sym("t")
    p = {name: float(params[name]) for name in model.parameter_names}
    xs = [x[i] for i in range(n)]
    xdot = ca.vertcat(*model.rhs(xs, u, p, t))
    y = model.y(xs, p)
    rhs = ca.Function("rhs", [x, u, t], [xdot])
    output = ca.Function("pv_output", [x], [y])
    jac = ca.Function("linearisation", [x, u, t], [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(y, x)])
    linear = None
    z = ca.vertcat(x, u)
    if _is_linear(xdot, z) and _is_linear(y, x) and not ca.depends_on(xdot, t):
        zero = np.zeros(n)
        A, B, C = (np.asarray(m, dtype=float) for m in jac(zero, 0.0, 0.0))
        e = np.asarray(rhs(zero, 0.0, 0.0), dtype=float).ravel()
        y0 = float(output(zero))
        linear = (A, B.ravel(), e, C.ravel(), y0)
    integrating = bool(getattr(model, "integrating", False))
    if linear is not None and not integrating:
        eig = np.abs(np.linalg.eigvals(linear[0]))
        integrating = bool(eig.size and eig.min() <= INTEGRATOR_EIGEN_TOL * max(eig.max(), 1.0))
    return Plant(model=model, params=dict(params), dead_time=dead_time, n_states=n, rhs=rhs,
                 output=output, jacobians=jac, linear=linear, integrating=integrating)


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run.

    Arrays (one value per update instant ``time``): ``pv`` (model PV),
    ``pv_measured`` (as the PLC reads it), ``sp``, ``cv`` (clamped output),
    ``cv_unclamped``, ``load``.  Metrics: ``iae``, ``itae`` (PV unit x time
    unit), ``overshoot_pct`` (% of the setpoint step; NaN without a step),
    ``max_cv``, ``min_cv``, ``saturated_s`` (time the clamp was active, time
    units), ``settling_time`` (last exit from the band; NaN if never inside),
    ``max_deviation`` (largest |SP - PV| after the first setpoint or load change),
    ``max_cv_unclamped``, ``min_cv_unclamped``.
    """

    time: np.ndarray
    pv: np.ndarray
    pv_measured: np.ndarray
    sp: np.ndarray
    cv: np.ndarray
    cv_unclamped: np.ndarray
    load: np.ndarray
    pid: PID
    scenario: str
    method: str
    iae: float
    itae: float
    overshoot_pct: float
    max_cv: float
    min_cv: float
    saturated_s: float
    settling_time: float
    settling_band: float
    max_deviation: float
    max_cv_unclamped: float
    min_cv_unclamped: float

    def metrics(self) -> dict:
        return {k: getattr(self, k) for k in ("iae", "itae", "overshoot_pct", "max_cv", "min_cv", "saturated_s",
                                              "settling_time", "max_deviation")}

    def to_dict(self, arrays: bool = False) -> dict:
        out = {"scenario": self.scenario, "method": self.method, **self.metrics()}
        if arrays:
            out.update(time=self.time, pv=self.pv, sp=self.sp, cv=self.cv)
        return out

    def summary(self) -> str:
        return (f"{self.scenario}: IAE {self.iae:.4g}, ITAE {self.itae:.4g}, overshoot {self.overshoot_pct:.3g} %, "
                f"CV {self.min_cv:.3g}..{self.max_cv:.3g} %, saturated {self.saturated_s:g}, "
                f"settling {self.settling_time:.4g} (band ±{self.settling_band:.3g})")


def default_duration(plant: Plant, pv: float) -> float:
    """Simulation horizon: 6 x (sum of the linearisation's time constants + dead time)."""
    x, u = plant.steady_state(pv)
    return 6.0 * plant.time_scale(x, u)


def simulate(plant: Plant, pid: PID, *, start_pv: float, setpoint: float, duration: float,
             setpoint_time: float = 0.0, load: float = 0.0, load_time: float = 0.0,
             method: str | None = None, substeps: int = DEFAULT_SUBSTEPS, settling_band: float | None = None,
             scenario: str = "custom") -> ClosedLoopResult:
    """Simulate the loop from steady state at ``start_pv``.

    The setpoint steps from ``start_pv`` to ``setpoint`` at ``setpoint_time``;
    a load of ``load`` CV-% is added at the plant input (after the dead time)
    from ``load_time`` on.  ``method``: ``"exact"`` (linear models only),
    ``"rk4"`` (any model) or ``None`` (exact when possible).  ``substeps``:
    RK4 steps per update period.
    """
    if method is None:
        method = "exact" if plant.linear is not None else "rk4"
    if method == "exact" and plant.linear is None:
        raise OptionError(f"model {plant.model.name} is not linear: use method='rk4'")
    if method not in ("exact", "rk4"):
        raise OptionError(f"method must be 'exact' or 'rk4', not {method!r}")
    T = pid.update
    if not math.isfinite(duration / T):
        raise OptionError(f"closed-loop horizon {duration:g} is not finite (model {plant.model.name}: "
                          "check its fitted time constants)")
    n_steps = int(round(duration / T))
    if n_steps < 2:
        raise OptionError(f"duration {duration:g} is shorter than two update periods")
    if n_steps > MAX_UPDATES:
        raise OptionError(f"closed-loop horizon {duration:.4g} is {n_steps:.3g} PID updates of {T:g} "
                          f"(at most {MAX_UPDATES}): the {plant.model.name} model's time scale dwarfs the update "
                          "(fix: check the fit's time constants, or a longer update period)")
    time = np.arange(n_steps + 1) * T
    sp = np.where(time >= setpoint_time - _TIME_TOL * T, setpoint, start_pv)
    loads = np.where(time >= load_time - _TIME_TOL * T, load, 0.0)
    pv, pvm, cv, v_out = _run_loop(plant, pid, method, substeps, start_pv, time, sp, loads)
    metrics = _loop_metrics(time, pv, sp, v_out, pid, start_pv=start_pv, setpoint=setpoint,
                            setpoint_time=setpoint_time, load=load, load_time=load_time,
                            settling_band=settling_band)
    for a in (time, pv, pvm, sp, cv, v_out, loads):
        a.setflags(write=False)
    return ClosedLoopResult(
        time=time, pv=pv, pv_measured=pvm, sp=sp, cv=cv, cv_unclamped=v_out, load=loads, pid=pid,
        scenario=scenario, method=method, max_cv=float(cv.max()), min_cv=float(cv.min()),
        max_cv_unclamped=float(v_out.max()), min_cv_unclamped=float(v_out.min()), **metrics)


def _pid_numbers(pid: PID) -> dict:
    """The per-update constants of the PID arithmetic (module docstring), shared by both loops."""
    T = pid.update
    kc, td, tf = pid.kc, pid.td, pid.derivative_filter
    if pid.tracking_time is not None:
        tracking = pid.tracking_time
    elif math.isinf(pid.ti):
        tracking = math.inf
    else:
        tracking = math.sqrt(pid.ti * td) if td > 0 else pid.ti / 2
    return {"kc": kc, "b": pid.setpoint_weight, "ki": 0.0 if math.isinf(pid.ti) else kc * T / pid.ti,
            "d_decay": tf / (tf + T), "d_gain": kc * td / (tf + T),
            "back": T / tracking if pid.anti_windup == "back_calculation" and tracking > 0 else 0.0,
            "lo": pid.cv_limits[0], "hi": pid.cv_limits[1],
            "quantum": pid.pv_quantum, "conditional": pid.anti_windup == "conditional"}


def _run_loop(plant: Plant, pid: PID, method: str, substeps: int, start_pv: float, time: np.ndarray,
              sp: np.ndarray, loads: np.ndarray, *, compiled: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The PID and the plant, update by update (module docstring): ``(pv, pv_measured, cv, cv_unclamped)``.

    The RK4 path runs the loop as one compiled CasADi map over the horizon
    (:meth:`Plant._loop_function`) unless ``compiled`` is False: the Python loop, update by update,
    kept as the reference the compiled one is tested against bit for bit.  The exact path runs the
    same loop in C (:mod:`hotrod_nlp.tuning.native`: the same double operations in the same order,
    tested bit for bit) where a C compiler is present and unless ``compiled`` is False, else the
    Python loop: CasADi's virtual machine is no faster than Python on two states (measured on the
    Hot Rod's 1401 updates: 4.1 ms in Python, 4.8 ms as a mapaccum, 3.4 ms fully expanded), the C
    loop takes about 0.05 ms.
    """
    T = pid.update
    n_steps = time.size - 1
    m, step = plant._stepper(T, method, substeps)
    x, u0 = plant.steady_state(start_pv)
    g = _pid_numbers(pid)
    lo, hi, kc, ki, d_decay, d_gain, back = (g[k] for k in ("lo", "hi", "kc", "ki", "d_decay", "d_gain", "back"))
    conditional, quantum, b = g["conditional"], g["quantum"], g["b"]
    weighted = b != 1.0
    if compiled and method == "rk4" and plant.compiled_loop:
        return _run_compiled_loop(plant, g, substeps, T, m, x, u0, start_pv, time, sp, loads)
    if compiled and method == "exact" and type(plant)._stepper is Plant._stepper:
        # the same loop in C where it is available (tuning.native: the same operations, bit for bit); a
        # plant whose stepper adds a valve (robust._ValvePlant) keeps the Python loop
        bias = u0 - kc * (b - 1.0) * start_pv if weighted else u0
        done = native.exact_loop(plant._cache[("exact_transition", T)], plant.linear[3], plant.linear[4], x, u0, m,
                                 g, bias, sp, loads)
        if done is not None:
            return done

    pv, pvm, cv, v_out = [], [], [], []
    hist = [u0] * (m + 1)      # cv_{k-m-1} is hist[k]: before the start, the steady CV
    integral = u0              # bumpless: the integral term holds the bias
    deriv = 0.0
    if method == "exact":
        c_out, y0 = tuple(float(v) for v in plant.linear[3]), float(plant.linear[4])
        x = [float(v) for v in x]
        if len(c_out) == 2:
            c0, c1 = c_out

            def pv_of(x):
                return c0 * x[0] + c1 * x[1] + y0   # = the sum below, same order (bit-identical)
        elif len(c_out) == 3:
            c0, c1, c2 = c_out

            def pv_of(x):
                return 0 + c0 * x[0] + c1 * x[1] + c2 * x[2] + y0   # the sum below, as CPython 3.11 adds it
        else:
            def pv_of(x):
                return sum(a * xj for a, xj in zip(c_out, x)) + y0
    else:
        def pv_of(x):
            return float(plant.output(x))
    # plain Python floats in the loop (numpy element access costs more than the arithmetic)
    sp_k, load_k, time_k = sp.tolist(), loads.tolist(), time.tolist()
    y = pv_of(x)
    y_prev_meas = y if quantum is None else quantum * round(y / quantum)
    if weighted:
        # bumpless with a setpoint weight: at rest (SP = PV = start_pv) the proportional term holds
        # Kc (b - 1) start_pv, which the integral's bias gives back (P + I = u0 + Kc (start_pv - y^m) as b = 1)
        integral = u0 - kc * (b - 1.0) * start_pv
    for k in range(n_steps + 1):
        if k:
            y = pv_of(x)
        ym = y if quantum is None else quantum * round(y / quantum)
        pv.append(y)
        pvm.append(ym)
        e = sp_k[k] - ym
        prop = kc * (b * sp_k[k] - ym) if weighted else kc * e
        deriv = d_decay * deriv - d_gain * (ym - y_prev_meas)
        y_prev_meas = ym
        increment = ki * e
        v = prop + integral + increment + deriv
        if conditional and ((v > hi and increment > 0) or (v < lo and increment < 0)):
            v = prop + integral + deriv          # freeze the integral this update
        else:
            integral += increment
        u = lo if lo > v else v                  # = min(max(v, lo), hi), the builtins' own tests, inlined
        if hi < u:
            u = hi
        if back:
            integral += back * (u - v)
        cv.append(u)
        v_out.append(v)
        if k == n_steps:
            break
        hist.append(u)
        # Interval [t_k, t_k+1): cv_{k-m-1} for the first f T, then cv_{k-m}.
        x = step(x, hist[k] + load_k[k], hist[k + 1] + load_k[k], time_k[k])
    return np.array(pv), np.array(pvm), np.array(cv), np.array(v_out)


def _run_compiled_loop(plant: Plant, g: dict, substeps: int, T: float, m: int, x, u0: float,
                       start_pv: float, time: np.ndarray, sp: np.ndarray, loads: np.ndarray):
    """The RK4 loop as one CasADi call (:meth:`Plant._loop_function`); the same start as :func:`_run_loop`."""
    quantized = g["quantum"] is not None
    F = plant._loop_function(T, substeps, conditional=g["conditional"], back=g["back"] != 0.0, quantized=quantized)
    y0 = float(plant.output(x))
    y_prev = g["quantum"] * round(y0 / g["quantum"]) if quantized else y0
    integral = u0 if g["b"] == 1.0 else u0 - g["kc"] * (g["b"] - 1.0) * start_pv
    state0 = np.concatenate([np.asarray(x, dtype=float).ravel(), np.full(m + 1, u0), [integral, 0.0, y_prev]])
    numbers = np.array([g[k] if g[k] is not None else 1.0 for k in _LOOP_PID_NUMBERS], dtype=float)
    numbers = np.repeat(numbers[:, None], LOOP_CHUNK, axis=1)
    n = time.size
    chunks = -(-n // LOOP_CHUNK)
    # the last chunk is padded with the last update's inputs; its extra updates are dropped
    pad = chunks * LOOP_CHUNK - n
    native_update = _native_update(plant, T, substeps, g, quantized)
    if native_update is not None:
        # the same function compiled to C (tuning.native), bit for bit, over the whole horizon at once
        done = native.rk4_loop(native_update, state0, np.vstack([sp, loads, time]), numbers[:, 0])
        if done is not None:
            return done
    inputs = np.vstack([np.concatenate([a, np.full(pad, a[-1])]) for a in (sp, loads, time)])
    state, out = state0, []
    for c in range(chunks):
        states, o = F(state, inputs[:, c * LOOP_CHUNK:(c + 1) * LOOP_CHUNK], numbers)
        state = states[:, -1]
        out.append(np.asarray(o, dtype=float))
    out = np.hstack(out)[:, :n]
    return out[0].copy(), out[1].copy(), out[2].copy(), out[3].copy()


#: The RK4 path compiles a plant's update to C (tuning.native) once the virtual machine has run it this many
#: times: compiling costs 0.2-0.8 s of ``cc`` and saves ~12 ms per 1400-update run (measured on the Hot Rod
#: with a quadratic loss), so a model the tuning runs only a few times stays in the virtual machine.
NATIVE_AFTER_RUNS = 24


def _native_update(plant: Plant, update: float, substeps: int, g: dict, quantized: bool):
    """The plant's update compiled to C (:func:`hotrod_nlp.tuning.native.compile_update`) once it has run
    :data:`NATIVE_AFTER_RUNS` times in the virtual machine, else None (counting this run)."""
    base_key = ("loop_update", update, substeps, g["conditional"], g["back"] != 0.0, quantized)
    key = ("native", base_key)
    if key in plant._cache:
        return plant._cache[key]
    runs = plant._cache.get(("vm_runs", base_key), 0) + 1
    plant._cache[("vm_runs", base_key)] = runs
    if runs <= NATIVE_AFTER_RUNS:
        return None
    plant._cache[key] = native.compile_update(plant._cache[base_key])   # None stays None: never retried
    return plant._cache[key]


def _loop_metrics(time, pv, sp, v_out, pid: PID, *, start_pv: float, setpoint: float, setpoint_time: float,
                  load: float, load_time: float, settling_band: float | None) -> dict:
    """IAE, ITAE, overshoot, saturated time, largest deviation and settling of one run (module docstring)."""
    T = pid.update
    lo, hi = pid.cv_limits
    n_steps = time.size - 1
    err = sp - pv
    iae = float(T * np.sum(np.abs(err)))
    itae = float(T * np.sum(time * np.abs(err)))
    step_size = setpoint - start_pv
    if step_size != 0:
        overshoot = max(0.0, float(np.max((pv - setpoint) * np.sign(step_size)))) / abs(step_size) * 100.0
    else:
        overshoot = math.nan
    tol = _CLAMP_TOL * max(1.0, hi - lo)
    saturated = float(T * np.count_nonzero((v_out > hi + tol) | (v_out < lo - tol)))
    start = min(setpoint_time if step_size != 0 else math.inf, load_time if load != 0 else math.inf)
    after = time >= start - _TIME_TOL * T if math.isfinite(start) else np.ones_like(time, dtype=bool)
    max_dev = float(np.max(np.abs(err[after]))) if after.any() else 0.0
    if settling_band is None:
        settling_band = (_SETTLING_BAND_FRACTION * abs(step_size) if step_size != 0
                         else max(_SETTLING_BAND_FRACTION * max_dev, _MIN_SETTLING_BAND))
    outside = np.nonzero(np.abs(err) > settling_band)[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == n_steps:
        settling = math.nan
    else:
        settling = float(time[outside[-1] + 1] - (start if math.isfinite(start) else 0.0))
    return {"iae": iae, "itae": itae, "overshoot_pct": overshoot, "saturated_s": saturated,
            "settling_time": settling, "settling_band": float(settling_band), "max_deviation": max_dev}


def setpoint_step(plant: Plant, pid: PID, setpoint: float, *, start_pv: float, duration: float | None = None,
                  **kw) -> ClosedLoopResult:
    """Setpoint step from steady state at ``start_pv`` to ``setpoint`` at t = 0."""
    if duration is None:
        duration = default_duration(plant, setpoint)
    return simulate(plant, pid, start_pv=start_pv, setpoint=setpoint, duration=duration,
                    scenario="setpoint step", **kw)


def load_step(plant: Plant, pid: PID, at_pv: float, *, size: float = DEFAULT_LOAD_STEP_PCT,
              duration: float | None = None, **kw) -> ClosedLoopResult:
    """Load step of ``size`` CV-% at the plant input at t = 0, from steady state at ``at_pv`` (= setpoint)."""
    if duration is None:
        duration = default_duration(plant, at_pv)
    return simulate(plant, pid, start_pv=at_pv, setpoint=at_pv, duration=duration, load=size,
                    load_time=0.0, scenario="load step", **kw)


def _plant_response(A, B, C, dead_time, w):
    """P(jw) = c^T (jw I - A)^{-1} b e^{-jw theta}, batched over the grid."""
    n = A.shape[0]
    s = 1j * w
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    g = np.linalg.solve(M, np.broadcast_to(B, (w.size, n))[..., None].astype(complex))[..., 0] @ C
    return g * np.exp(-s * dead_time)


def sensitivity_peak(plant: Plant, pid: PID, at_pv: float, *, points: int = 4000) -> tuple[float, float]:
    """Maximum sensitivity :math:`M_s` and the frequency of the peak (rad per time unit).

    The model is linearised at the steady state for ``at_pv``; the dead time is
    the exact :math:`e^{-j\\omega\\theta}`.  Dense log grid over nine decades
    around :math:`1/(\\sum\\tau + \\theta)` (the plant's response on it is
    computed once per plant and operating point), then a golden-section
    refinement between the neighbours of the grid peak.

    The golden section is evaluated :data:`_GOLDEN_LOOKAHEAD` iterations at a time: every point
    the next iterations could ask for (both outcomes of each comparison) in one vectorised call,
    then the iterations replayed on those values.  The same points, the same arithmetic per
    point, hence the same result as one point per iteration (tested bit for bit), in a quarter
    of the numpy calls.  The result is remembered per plant, operating point and
    ``(kc, ti, td, derivative_filter)``, all that :math:`C(s)` depends on: the same PID at another
    setpoint weight (which is outside the feedback path) or on a relaxed scenario costs nothing.
    """
    memo = plant._cache.setdefault(("ms", float(at_pv), points), {})
    pid_key = (pid.kc, pid.ti, pid.td, pid.derivative_filter)   # all C(s) depends on (not b, update, limits)
    if pid_key in memo:
        return memo[pid_key]
    if len(memo) >= _MS_MEMO_MAX:
        memo.clear()
    memo[pid_key] = _sensitivity_peak(plant, pid, at_pv, points)
    return memo[pid_key]


def _sensitivity_peak(plant: Plant, pid: PID, at_pv: float, points: int) -> tuple[float, float]:
    """:func:`sensitivity_peak` without its memo."""
    key = ("frequency_response", float(at_pv), points)
    if key not in plant._cache:
        x, u = plant.steady_state(at_pv)
        A, B, C = plant.linearize(x, u)
        scale = 1.0 / plant.time_scale(x, u)
        w = np.logspace(math.log10(scale) - 3, math.log10(scale) + 6, points)
        plant._cache[key] = (A, B, C, w, _plant_response(A, B, C, plant.dead_time, w))
    A, B, C, w, response = plant._cache[key]
    sens = np.abs(1.0 / (1.0 + response * pid.frequency_response(1j * w)))
    i = int(np.argmax(sens))
    if not np.isfinite(sens[i]):
        return math.inf, float(w[i])
    a, b = math.log(w[max(i - 1, 0)]), math.log(w[min(i + 1, w.size - 1)])

    def s_at(log_ws):
        wi = np.array([math.exp(v) for v in log_ws])   # math.exp: the value the one-point loop used
        return np.abs(1.0 / (1.0 + _plant_response(A, B, C, plant.dead_time, wi)
                             * pid.frequency_response(1j * wi))).tolist()

    best, log_w = _golden_section_max(s_at, a, b, _GOLDEN_ITERATIONS)
    if best > sens[i]:
        return best, math.exp(log_w)
    return float(sens[i]), float(w[i])


#: Ms values remembered per plant and operating point (the memo is emptied when full: a tuning
#: evaluates a few hundred PIDs, a batch of loops compiles a plant per loop).
_MS_MEMO_MAX = 10_000
#: Golden-section iterations of the Ms refinement (the interval shrinks to 0.618^40 ~ 4e-9 of a grid cell).
_GOLDEN_ITERATIONS = 40
#: Moves evaluated per vectorised call: 2 + 4 + 8 + 16 = 30 candidate points for 4 moves (measured fastest of 2-5).
_GOLDEN_LOOKAHEAD = 4
_GOLDEN_RATIO = (math.sqrt(5.0) - 1.0) / 2.0


def _golden_section_max(f, a: float, b: float, iterations: int) -> tuple[float, float]:
    """``(max, argmax)`` of a unimodal ``f`` on ``[a, b]`` by golden section: two interior points,
    then ``iterations`` moves, each keeping ``[a, d]`` when f(c) > f(d) (a new c) or ``[c, b]``
    (a new d).  ``f`` maps a list of points to a list of values.  The bracket after a sequence of
    moves does not depend on the values, so the new points of the next ``_GOLDEN_LOOKAHEAD``
    moves, for every outcome, go to ``f`` in one call and the moves are then replayed on the
    values: the same points by the same arithmetic as evaluating one point per move."""
    r = _GOLDEN_RATIO
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f([c, d])
    done = 0
    while done < iterations:
        depth = min(_GOLDEN_LOOKAHEAD, iterations - done)
        bracket = {(): (a, b, c, d)}       # outcome path (True: left move) -> (a, b, c, d)
        frontier = [()]
        for _ in range(depth):
            grown = []
            for path in frontier:
                pa, pb, pc, pd = bracket[path]
                bracket[path + (True,)] = (pa, pd, pd - r * (pd - pa), pc)    # b <- d, d <- c, new c
                bracket[path + (False,)] = (pc, pb, pd, pc + r * (pb - pc))   # a <- c, c <- d, new d
                grown += [path + (True,), path + (False,)]
            frontier = grown
        paths = [p for p in bracket if p]
        values = dict(zip(paths, f([bracket[p][2] if p[-1] else bracket[p][3] for p in paths])))
        path = ()
        for _ in range(depth):
            path = path + (fc > fd,)
            a, b, c, d = bracket[path]
            if path[-1]:
                fd, fc = fc, values[path]
            else:
                fc, fd = fd, values[path]
        done += depth
    return (fc, c) if fc > fd else (fd, d)
