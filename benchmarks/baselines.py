r"""The usual script methods for fitting an SOPDT model, as competitors for the CasADi fit.

Both baselines fit the same continuous-time model as :mod:`hotrod_nlp.ident.shooting`,

.. math::

    \tau_1 \tau_2 \ddot y + (\tau_1+\tau_2)\dot y + y = G\,u(t-\theta) + T_a ,

written as two lags, :math:`\dot x_1 = (G u(t-\theta) + T_a - x_1)/\tau_1`,
:math:`\dot x_2 = (x_1 - x_2)/\tau_2`, :math:`y = x_2`, starting in steady
state at the first CV (:math:`x_1 = x_2 = G u_0 + T_a`, and the input before
the record equal to :math:`u_0`).  Parameters are ``gain``, ``tau1``, ``tau2``,
``dead_time`` and ``ambient``, times in the log's time unit; results report
``tau1 >= tau2``.

* :func:`fit_nelder_mead_odeint` -- the approach of the common forum and
  tutorial scripts: ``scipy.integrate.odeint`` over the whole record with the
  input taken from an ``interp1d`` of the samples at :math:`t-\theta`, a
  sum-of-squared-errors objective and ``scipy.optimize.minimize`` with
  Nelder--Mead, 1000 evaluations, restarted once from its own result.
  ``interp1d`` interpolates linearly by default, so the script's input ramps
  between samples where a PLC output holds; its dead time therefore comes out
  about half a sample longer than the zero-order-hold value (``hold="zoh"``
  uses ``kind="previous"`` instead).
* :func:`fit_least_squares_exact` -- ``scipy.optimize.least_squares`` (trust
  region reflective, finite-difference Jacobian) on the exact discretisation
  of the model under a zero-order-hold input, :func:`simulate_exact`.

Exact discretisation with a fractional dead time (:func:`simulate_exact`):
with sample period :math:`h` and :math:`\theta = m h + f h`
(:math:`m` integer, :math:`0 \le f < 1`) the delayed ZOH input inside
:math:`[t_k, t_{k+1})` is :math:`u_{k-m-1}` for the first :math:`f h` and
:math:`u_{k-m}` for the remaining :math:`(1-f) h`.  With
:math:`\Phi(s) = e^{As}` and :math:`\Gamma(s) = \int_0^s e^{A\sigma}d\sigma\,B`
(both blocks of the matrix exponential of the augmented matrix
:math:`\begin{pmatrix}A & B\\0 & 0\end{pmatrix}s`, Van Loan 1978, written in
closed form for the two lags),

.. math::

    x_{k+1} = \Phi(h)\,x_k + \Phi((1-f)h)\,\Gamma(fh)\,w_{k-m-1}
              + \Gamma((1-f)h)\,w_{k-m}, \qquad w = G u + T_a ,

exact for a piecewise-constant input and continuous in :math:`\theta` across
whole samples.  In deviation variables about the initial steady state the
recursion starts from zero, so it is evaluated as one linear filter
(``scipy.signal.lfilter``) whose transfer function is
:math:`C(zI-\Phi)^{-1}(g_0 + g_1 z^{-1})\,z^{-m}`.

References: Franklin, Powell, Workman, *Digital Control of Dynamic Systems*,
3rd ed., sec. 4.3.4 and 6.2 (ZOH equivalents, fractional delay by splitting
the sample interval); C. F. Van Loan, "Computing integrals involving the
matrix exponential", IEEE TAC 23(3), 1978; Nelder & Mead, Comput. J. 7, 1965.

This module is written independently of :mod:`hotrod_nlp.ident.shooting` and
:mod:`hotrod_nlp.ident.models`, so that it is a separate check of them.
"""

from __future__ import annotations

import math
import time as _clock
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PARAMETERS",
    "NelderMeadFit",
    "LeastSquaresFit",
    "simulate_exact",
    "simulate_odeint",
    "fit_nelder_mead_odeint",
    "fit_least_squares_exact",
    "sopdt_step_response",
]

#: Parameter order of the vectors the optimisers see.
PARAMETERS = ("gain", "tau1", "tau2", "dead_time", "ambient")


def _vector(params) -> np.ndarray:
    return np.array([float(params[name]) for name in PARAMETERS])


def _ordered(vector) -> dict:
    """Parameter dict with the lags labelled tau1 >= tau2 (the model is symmetric in them)."""
    values = dict(zip(PARAMETERS, (float(v) for v in vector)))
    if values["tau2"] > values["tau1"]:
        values["tau1"], values["tau2"] = values["tau2"], values["tau1"]
    return values


def _sample_period(time: np.ndarray) -> float:
    steps = np.diff(time)
    if steps.size == 0:
        raise ValueError("need at least two samples")
    period = float(np.median(steps))
    if period <= 0 or not np.allclose(steps, period, rtol=1e-6, atol=1e-9 * abs(period)):
        raise ValueError("the exact simulator needs uniformly sampled time (resample the log first)")
    return period


def sopdt_step_response(t, *, gain, tau1, tau2, step=1.0):
    r"""Closed-form response of the two-lag model to a unit input step at ``t = 0``.

    .. math::

        y(t) = G\,\Delta u\left[1 - \frac{\tau_1 e^{-t/\tau_1} - \tau_2 e^{-t/\tau_2}}{\tau_1-\tau_2}\right],
        \quad t \ge 0,

    and 0 for ``t < 0`` (deviation from the initial steady state).  Requires
    ``tau1 != tau2``.  Source: Seborg, Edgar, Mellichamp, *Process Dynamics and
    Control*, eq. (5-48).
    """
    t = np.asarray(t, dtype=float)
    tp = np.maximum(t, 0.0)
    shape = 1.0 - (tau1 * np.exp(-tp / tau1) - tau2 * np.exp(-tp / tau2)) / (tau1 - tau2)
    return np.where(t >= 0.0, gain * step * shape, 0.0)


def _zoh_pieces(tau1: float, tau2: float, duration: float):
    r"""Phi(duration) and Gamma(duration) of the two-lag system driven by w = G u + Ta.

    The matrix exponential of the augmented matrix :math:`[[A, B], [0, 0]]\,s`
    in closed form (the lower-triangular two-lag system):
    :math:`\Phi_{11} = e^{-s/\tau_1}`, :math:`\Phi_{22} = e^{-s/\tau_2}`,
    :math:`\Phi_{21} = \tau_1(e^{-s/\tau_1} - e^{-s/\tau_2})/(\tau_1-\tau_2)`,
    :math:`\Gamma_1 = 1 - e^{-s/\tau_1}`,
    :math:`\Gamma_2 = 1 - (\tau_1 e^{-s/\tau_1} - \tau_2 e^{-s/\tau_2})/(\tau_1-\tau_2)`.
    When the lags are within 1e-4 of each other (removable singularity) the
    exponential is computed numerically (``scipy.linalg.expm``).  The closed
    form also keeps the simulator off multi-threaded BLAS, which on a loaded
    machine turns a 3 x 3 ``expm`` into milliseconds.
    """
    if abs(tau1 - tau2) <= 1e-4 * max(tau1, tau2):
        from scipy.linalg import expm

        a, b = 1.0 / tau1, 1.0 / tau2
        augmented = np.array([[-a, 0.0, a], [b, -b, 0.0], [0.0, 0.0, 0.0]]) * duration
        e = expm(augmented)
        return e[:2, :2], e[:2, 2]
    e1, e2 = math.exp(-duration / tau1), math.exp(-duration / tau2)
    phi = np.array([[e1, 0.0], [tau1 * (e1 - e2) / (tau1 - tau2), e2]])
    gamma = np.array([1.0 - e1, 1.0 - (tau1 * e1 - tau2 * e2) / (tau1 - tau2)])
    return phi, gamma


def simulate_exact(time, cv, params) -> np.ndarray:
    """PV of the SOPDT model at the sample times, exact for a zero-order-hold CV.

    Parameters
    ----------
    time, cv : array_like
        Uniformly sampled record; ``cv[k]`` holds on ``[time[k], time[k+1])``.
    params : mapping
        ``gain``, ``tau1``, ``tau2``, ``dead_time`` (real, >= 0), ``ambient``.

    Returns
    -------
    numpy.ndarray
        Simulated PV, same length as ``time``; steady state at ``cv[0]`` initially.
    """
    from scipy.signal import lfilter

    time = np.asarray(time, dtype=float)
    cv = np.asarray(cv, dtype=float)
    h = _sample_period(time)
    gain, tau1, tau2 = float(params["gain"]), float(params["tau1"]), float(params["tau2"])
    dead_time, ambient = float(params["dead_time"]), float(params["ambient"])
    if not (tau1 > 0 and tau2 > 0 and dead_time >= 0):
        raise ValueError("need tau1 > 0, tau2 > 0 and dead_time >= 0")

    whole = math.floor(dead_time / h + 1e-12)
    fraction = min(max(dead_time / h - whole, 0.0), 1.0)
    phi_f, gamma_f = _zoh_pieces(tau1, tau2, fraction * h)
    phi_r, gamma_r = _zoh_pieces(tau1, tau2, (1.0 - fraction) * h)
    phi = phi_r @ phi_f
    g_current = gamma_r                # multiplies w[k - whole]
    g_previous = phi_r @ gamma_f       # multiplies w[k - whole - 1]

    # y = C x with C = [0, 1]: C adj(zI - Phi) g = g[1] z + (Phi21 g[0] - Phi11 g[1]).
    def numerator(g):
        return g[1], phi[1, 0] * g[0] - phi[0, 0] * g[1]

    c1, c0 = numerator(g_current)
    p1, p0 = numerator(g_previous)
    num = np.array([0.0, c1, c0 + p1, p0])
    den = np.array([1.0, -np.trace(phi), np.linalg.det(phi)])

    w = gain * cv + ambient
    w0 = w[0]
    deviation = w - w0                 # zero before the record: steady state at cv[0]
    shifted = np.zeros_like(deviation)
    if whole < deviation.size:
        shifted[whole:] = deviation[: deviation.size - whole]
    return w0 + lfilter(num, den, shifted)


def simulate_odeint(time, cv, params, *, hold="linear") -> np.ndarray:
    """PV of the SOPDT model integrated by ``odeint``, the way the usual scripts do it.

    The delayed input is ``interp1d(time, cv, kind)(t - dead_time)``, held at
    ``cv[0]`` before the record; ``hold="linear"`` (the scripts' default) or
    ``"zoh"`` (``kind="previous"``).  One ``odeint`` call over the whole record
    with its default tolerances.
    """
    from scipy.integrate import odeint
    from scipy.interpolate import interp1d

    time = np.asarray(time, dtype=float)
    cv = np.asarray(cv, dtype=float)
    kind = {"linear": "linear", "zoh": "previous"}[hold]
    u_of = interp1d(time, cv, kind=kind, bounds_error=False, fill_value=(cv[0], cv[-1]))
    gain, tau1, tau2 = float(params["gain"]), float(params["tau1"]), float(params["tau2"])
    dead_time, ambient = float(params["dead_time"]), float(params["ambient"])

    def rhs(x, t):
        u = float(u_of(t - dead_time))
        return [(gain * u + ambient - x[0]) / tau1, (x[0] - x[1]) / tau2]

    x0 = gain * cv[0] + ambient
    return odeint(rhs, [x0, x0], time)[:, 1]


@dataclass(frozen=True)
class NelderMeadFit:
    """Result of :func:`fit_nelder_mead_odeint`.

    Attributes
    ----------
    params : dict
        gain, tau1 >= tau2, dead_time, ambient (log's units).
    mse : float
        Mean squared PV error over all samples of the fitted odeint simulation.
    evaluations : int
        Objective evaluations (odeint runs) over all restarts.
    seconds : float
        Wall time of the whole fit.
    converged : bool
        Whether the last Nelder--Mead run met its tolerances before its
        evaluation budget ran out.
    message : str
        The optimiser's last message.
    fitted : numpy.ndarray
        Simulated PV at the optimum.
    """

    params: dict
    mse: float
    evaluations: int
    seconds: float
    converged: bool
    message: str
    hold: str
    fitted: np.ndarray = field(repr=False)

    def summary(self) -> str:
        p = self.params
        state = "converged" if self.converged else "NOT converged (evaluation budget spent)"
        return (
            f"Nelder-Mead + odeint ({self.hold} input): {state}, {self.evaluations} evaluations, "
            f"{self.seconds:.2f} s; MSE {self.mse:.4g}; gain {p['gain']:.5g}, tau1 {p['tau1']:.5g}, "
            f"tau2 {p['tau2']:.5g}, dead_time {p['dead_time']:.5g}, ambient {p['ambient']:.5g}"
        )

    def to_dict(self) -> dict:
        return {
            "method": "nelder_mead_odeint",
            "params": dict(self.params),
            "mse": self.mse,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "converged": self.converged,
            "message": self.message,
            "hold": self.hold,
        }


@dataclass(frozen=True)
class LeastSquaresFit:
    """Result of :func:`fit_least_squares_exact`.

    Attributes
    ----------
    params : dict
        gain, tau1 >= tau2, dead_time, ambient (log's units).
    mse : float
        Mean squared PV error over all samples of the exact ZOH simulation.
    nfev : int
        Residual evaluations (the finite-difference Jacobian's included).
    seconds : float
        Wall time of the whole fit.
    status : int
        ``scipy.optimize.least_squares`` status (> 0: a convergence test was met).
    success : bool
    message : str
    fitted : numpy.ndarray
        Simulated PV at the optimum.
    """

    params: dict
    mse: float
    nfev: int
    seconds: float
    status: int
    success: bool
    message: str
    fitted: np.ndarray = field(repr=False)

    def summary(self) -> str:
        p = self.params
        state = "success" if self.success else f"FAILED (status {self.status})"
        return (
            f"least_squares + exact ZOH simulator: {state}, {self.nfev} evaluations, {self.seconds:.3f} s; "
            f"MSE {self.mse:.4g}; gain {p['gain']:.5g}, tau1 {p['tau1']:.5g}, tau2 {p['tau2']:.5g}, "
            f"dead_time {p['dead_time']:.5g}, ambient {p['ambient']:.5g}"
        )

    def to_dict(self) -> dict:
        return {
            "method": "least_squares_exact",
            "params": dict(self.params),
            "mse": self.mse,
            "nfev": self.nfev,
            "seconds": self.seconds,
            "status": self.status,
            "success": self.success,
            "message": self.message,
        }


def fit_nelder_mead_odeint(time, cv, pv, start, *, maxiter=1000, restarts=2, hold="linear") -> NelderMeadFit:
    """Fit the SOPDT model the way the common scripts do: Nelder--Mead on odeint.

    Parameters
    ----------
    time, cv, pv : array_like
        The record.
    start : mapping
        Start values of ``gain``, ``tau1``, ``tau2``, ``dead_time``, ``ambient``.
    maxiter : int
        Evaluation budget of each Nelder--Mead run (``maxiter`` and ``maxfev``).
    restarts : int
        Number of successive runs; each starts from the previous run's result
        (the scripts' "run it again" -- 2 runs x 1000 evaluations by default).
    hold : {"linear", "zoh"}
        How the script interpolates the input (``interp1d`` default: linear).

    Notes
    -----
    Objective: sum of squared errors of :func:`simulate_odeint`.  Bounds keep
    the time constants positive and the dead time non-negative (Nelder--Mead
    with bounds, SciPy >= 1.7).
    """
    from scipy.optimize import minimize

    time = np.asarray(time, dtype=float)
    cv = np.asarray(cv, dtype=float)
    pv = np.asarray(pv, dtype=float)
    evaluations = 0

    def sse(vector):
        nonlocal evaluations
        evaluations += 1
        y = simulate_odeint(time, cv, dict(zip(PARAMETERS, vector)), hold=hold)
        value = float(np.sum((y - pv) ** 2))
        return value if math.isfinite(value) else 1e300

    span = float(time[-1] - time[0])
    bounds = [(None, None), (1e-6, None), (1e-6, None), (0.0, span), (None, None)]
    x = _vector(start)
    began = _clock.perf_counter()
    result = None
    for _ in range(max(int(restarts), 1)):
        result = minimize(
            sse, x, method="Nelder-Mead", bounds=bounds,
            options={"maxiter": int(maxiter), "maxfev": int(maxiter), "xatol": 1e-6, "fatol": 1e-9},
        )
        x = result.x
    seconds = _clock.perf_counter() - began
    fitted = simulate_odeint(time, cv, dict(zip(PARAMETERS, x)), hold=hold)
    return NelderMeadFit(
        params=_ordered(x),
        mse=float(np.mean((fitted - pv) ** 2)),
        evaluations=evaluations,
        seconds=seconds,
        converged=bool(result.success),
        message=str(result.message),
        hold=hold,
        fitted=fitted,
    )


def fit_least_squares_exact(time, cv, pv, start, *, max_nfev=None) -> LeastSquaresFit:
    """Fit the SOPDT model with ``scipy.optimize.least_squares`` on :func:`simulate_exact`.

    Parameters
    ----------
    time, cv, pv : array_like
        Uniformly sampled record (ZOH input).
    start : mapping
        Start values of ``gain``, ``tau1``, ``tau2``, ``dead_time``, ``ambient``.
    max_nfev : int or None
        Passed to ``least_squares`` (its default when None).

    Notes
    -----
    Method ``"trf"`` with bounds (tau > 0, 0 <= dead_time <= record length),
    default two-point finite-difference Jacobian, ``x_scale="jac"``.  The
    residual is continuous in the dead time across whole samples (see the
    module notes), so the trust region moves the dead time freely.
    """
    from scipy.optimize import least_squares

    time = np.asarray(time, dtype=float)
    cv = np.asarray(cv, dtype=float)
    pv = np.asarray(pv, dtype=float)
    span = float(time[-1] - time[0])
    lower = np.array([-np.inf, 1e-6, 1e-6, 0.0, -np.inf])
    upper = np.array([np.inf, np.inf, np.inf, span, np.inf])
    x0 = np.clip(_vector(start), lower + 1e-9 * (np.isfinite(lower)), upper - 1e-9 * np.isfinite(upper))

    def residual(vector):
        return simulate_exact(time, cv, dict(zip(PARAMETERS, vector))) - pv

    began = _clock.perf_counter()
    result = least_squares(residual, x0, bounds=(lower, upper), method="trf", x_scale="jac", max_nfev=max_nfev)
    seconds = _clock.perf_counter() - began
    fitted = simulate_exact(time, cv, dict(zip(PARAMETERS, result.x)))
    # nfev counts residual calls of the steps; each finite-difference Jacobian costs len(x) more.
    evaluations = int(result.nfev + result.njev * len(PARAMETERS))
    return LeastSquaresFit(
        params=_ordered(result.x),
        mse=float(np.mean((fitted - pv) ** 2)),
        nfev=evaluations,
        seconds=seconds,
        status=int(result.status),
        success=bool(result.success),
        message=str(result.message),
        fitted=fitted,
    )
