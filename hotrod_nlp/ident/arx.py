r"""The seed worksheet's ARX least squares, made exact and safe.

The worksheet (P. Nachtwey, "Calculate System ID for Ron Beaufort's 'Hot Rod'
System with Second Order Lag and Dead Time", 2004-10-02) decimates the log by
``T`` samples, shifts the PV by ``d`` samples,

.. math::  CV_k = cv[kT], \qquad PV_k = pv[kT + d], \qquad
           k = 0 \ldots \lfloor (N_{rows} - 2 - d)/T \rfloor,

(Mathcad's ``rows(Data)`` counts the header row, so ``rows(Data) - 2 - d`` is
``n - 1 - d`` for ``n`` samples: exactly every ``k`` with ``kT + d <= n - 1``)
and fits the second-order ARX model

.. math::  PV_{k+2} = \theta_0 PV_{k+1} + \theta_1 PV_k
                      + \theta_2 CV_{k+1} + \theta_3 CV_k + \theta_4

by least squares (here: :func:`numpy.linalg.lstsq`, an orthogonal factorisation,
never the normal-equation inverse the worksheet writes).  From :math:`\theta`:
z-poles are the roots of :math:`z^2 - \theta_0 z - \theta_1`, s-poles
:math:`\ln z / (T\,h)` (``h`` the log's sample period), time constants
:math:`-1/s`, static gain :math:`G = (\theta_2+\theta_3)/(1-\theta_0-\theta_1)`
and ambient :math:`T_a = \theta_4/(1-\theta_0-\theta_1)`.  The worksheet's ISE is
the free-run error over the decimated points, :math:`\sum (PV-Est)^2 /
\mathrm{rows}(PV)`, with :math:`Est_0, Est_1` copied from the data.

That ISE depends on ``T`` (fewer, farther-apart points), so it cannot rank
different ``T``.  The automated search (:mod:`hotrod_nlp.ident.arx_search`) ranks
by ``mse_1s`` instead: the continuous-time equivalent (poles, gain, ambient and
the dead time the fit implies, see :func:`implied_dead_time`) simulated at the
log's own sample rate over the whole record (:func:`simulate_sopdt`).
:func:`fit_arx_constrained` solves the same regression as a QP that keeps the
model physical.  The rest of the worksheet (pole-placement PID, the simulation at
the update rate, the RS500 gain) is :mod:`hotrod_nlp.workflows.worksheet`.

Checks.  The entry points :func:`fit_arx`, :func:`fit_arx_constrained`,
:func:`arx_regression` and :func:`arx_data` check the log and the (T, d) once
(``require_excitation``, then T and d against the log's length); :class:`ArxData`
is the checked data at one (T, d), and :func:`fit_arx_data` /
:func:`fit_arx_constrained_data` fit it without checking again (the search's
candidates, the fallback to the constrained fit).

References: Ljung, *System Identification*, 2nd ed. (1999), sec. 4.2 (ARX) and
sec. 10.1 (least squares by QR); Åström & Wittenmark, *Computer-Controlled
Systems*, 3rd ed. (1997), sec. 2.3-2.4 (zero-order-hold sampling, fractional
delay) and sec. 3.3 (Jury's stability triangle for second-order polynomials).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hotrod_nlp.errors import FitError, LogError, OptionError
from hotrod_nlp.io import require_excitation, require_rows, solver_output_to_stderr
from hotrod_nlp.io.units import seconds_per

__all__ = [
    "ArxResult", "ArxData",
    "fit_arx", "fit_arx_constrained", "fit_arx_data", "fit_arx_constrained_data", "arx_data", "arx_regression",
    "implied_dead_time", "simulate_sopdt", "ls_gain_sign", "second_order_recursion", "whole_samples",
    "MIN_REGRESSION_ROWS", "REPEATED_POLE_SPLIT", "REPEATED_RATE_RTOL", "DEFAULT_SECONDS_PER_UNIT",
]

#: Fewest regression rows (rows of Phi) accepted: 5 parameters need redundancy.
MIN_REGRESSION_ROWS = 10

#: Seconds per time unit for a log without a time unit, or with one :mod:`hotrod_nlp.io.units` does not know.
DEFAULT_SECONDS_PER_UNIT = 1.0

#: Two lags closer than this (relative) are split by it for the exact ZOH sampling (a repeated
#: pole has no partial fractions; the change is far below any data resolution).
REPEATED_POLE_SPLIT = 1e-6

#: Poles whose per-step rates differ by less than this (relative) are one repeated pole in the
#: worksheet's numerator formulas.
REPEATED_RATE_RTOL = 1e-9

# The constrained QP: OSQP's absolute and relative tolerance and iteration limit; the tangent
# of the real-pole cut has converged when a1* moves less than _TANGENT_TOLERANCE; a discriminant
# this far below zero (solver tolerance) is snapped to a double pole.
_QP_TOLERANCE = 1e-10
_QP_MAX_ITER = 200000
_TANGENT_TOLERANCE = 1e-9
_DOUBLE_POLE_SNAP = 1e-9

# --------------------------------------------------------------------------- checks

def whole_samples(value, option: str) -> int:
    """``value`` as an int; :class:`OptionError` naming ``option`` when it is not a whole number."""
    if isinstance(value, (bool, np.bool_)) or not float(value).is_integer():
        raise OptionError(f"option {option} = {value!r} must be a whole number of samples")
    return int(value)


def _check_T_d(log, T, d) -> tuple[int, int]:
    """Validate T (decimation, samples) and d (PV shift, samples) against the log."""
    T = whole_samples(T, "--T")
    d = whole_samples(d, "--d")
    n = log.n
    # rows of Phi = floor((n-1-d)/T) - 1 >= MIN_REGRESSION_ROWS
    span = MIN_REGRESSION_ROWS + 1
    require_rows(log, span + 1, f"an ARX fit ({MIN_REGRESSION_ROWS} regression rows)")
    d_hi = n - 1 - span          # largest d at T = 1
    if d < 0 or d > d_hi:
        raise OptionError(f"option --d = {d} is out of range: the valid range for this log "
                          f"({n} rows) is 0..{d_hi} samples (fix: choose d in that range)")
    T_hi = (n - 1 - d) // span
    if T < 1 or T > T_hi:
        raise OptionError(f"option --T = {T} is out of range: with {n} rows and d = {d} the valid "
                          f"range is 1..{T_hi} samples ({MIN_REGRESSION_ROWS} regression rows needed)")
    return T, d


# --------------------------------------------------------------------------- pieces

def _decimate(cv, pv, T: int, d: int):
    """The worksheet's CV_k = cv[kT], PV_k = pv[kT+d] for every k with kT+d <= n-1."""
    k = np.arange((pv.size - 1 - d) // T + 1)
    return cv[k * T], pv[k * T + d]


def _regression(CV, PV):
    """Phi (rows: PV_{k+1}, PV_k, CV_{k+1}, CV_k, 1) and y = PV_{k+2}, as printed in the worksheet."""
    m = PV.size - 2
    Phi = np.column_stack([PV[1:-1], PV[:-2], CV[1:-1], CV[:-2], np.ones(m)])
    return Phi, PV[2:].astype(float)


def second_order_recursion(drive, c1: float, c2: float, y_prev2: float, y_prev1: float) -> np.ndarray:
    """y[k] = c1 y[k-1] + c2 y[k-2] + drive[k], started from y[-2], y[-1].

    A plain loop on Python floats (about a microsecond per sample): scipy.signal
    would cost more to import than every recursion of a fit (CLI start-up matters).
    """
    out = [0.0] * len(drive)
    a, b = float(y_prev2), float(y_prev1)
    for k, w in enumerate(np.asarray(drive, dtype=float).tolist()):
        y = c1 * b + c2 * a + w
        out[k] = y
        a, b = b, y
    return np.array(out)


def _free_run(theta, CV, PV):
    """Worksheet estimate: Est_0, Est_1 from data, then the ARX recursion on its own output."""
    a1, a2, b1, b2, c = (float(v) for v in theta)
    est = np.array(PV, dtype=float)
    drive = b1 * CV[1:-1] + b2 * CV[:-2] + c
    est[2:] = second_order_recursion(drive, a1, a2, est[0], est[1])
    return est


def _z_poles(a1: float, a2: float):
    """Roots of z^2 - a1 z - a2, ascending (real) or by imaginary part (complex)."""
    disc = a1 * a1 + 4.0 * a2
    if disc >= 0.0:
        r = math.sqrt(disc)
        return (0.5 * (a1 - r), 0.5 * (a1 + r)), True
    r = math.sqrt(-disc)
    return (complex(0.5 * a1, -0.5 * r), complex(0.5 * a1, 0.5 * r)), False


def _physical_problem(theta, gain_sign: float = 1.0):
    """None if both poles are real in (0, 1) and the gain has the expected sign, else why not."""
    a1, a2, b1, b2, _ = theta
    poles, real = _z_poles(a1, a2)
    if not real:
        return f"complex z-poles {poles[0]:.6g}, {poles[1]:.6g} (oscillatory model)"
    if not (0.0 < poles[0] and poles[1] < 1.0):
        return f"z-poles {poles[0]:.6g}, {poles[1]:.6g} not both in (0, 1)"
    gain = (b1 + b2) / (1.0 - a1 - a2)
    if not gain * gain_sign > 0.0:
        return f"static gain {gain:.6g} has the wrong sign (expected {'positive' if gain_sign > 0 else 'negative'})"
    return None


def _zoh_shape(p_fast: float, p_slow: float) -> float:
    r"""Fraction :math:`B/(A+B)` of a unit second-order lag's ZOH numerator at lag 2.

    For :math:`1/((\tau_0 s+1)(\tau_1 s+1))` sampled with a zero-order hold and
    no delay, the pulse transfer function is :math:`(A'z + B')/((z-Q)(z-R))` with
    the worksheet's formulas (here in pole form, :math:`Q, R` the z-poles).
    """
    a, b = -math.log(p_fast), -math.log(p_slow)   # per step
    if abs(b - a) <= REPEATED_RATE_RTOL * max(a, b):
        # repeated pole: limit of the formulas below
        q = p_fast
        A = 1.0 - q - a * q
        B = q * q - q + a * q
    else:
        A = (b * (1 - p_fast) - a * (1 - p_slow)) / (b - a)
        B = (a * p_fast * (1 - p_slow) - b * p_slow * (1 - p_fast)) / (b - a)
    return B / (A + B)


def _decimation_lag(cv, T: int, n_points: int) -> float:
    r"""Mean lag (samples) with which the decimated CV shows the CV's changes.

    A change at sample ``j`` (``cv[j] != cv[j-1]``) appears in ``CV_k = cv[kT]``
    only at the next multiple of ``T``: :math:`(-j) \bmod T` samples late.  The
    lags are averaged with weights :math:`|\Delta cv_j|` over the changes inside
    the decimated record (exact for a single step).
    """
    j = np.flatnonzero(np.diff(cv)) + 1
    j = j[j <= (n_points - 1) * T]
    if j.size == 0:
        return 0.0
    w = np.abs(cv[j] - cv[j - 1])
    return float(np.sum(w * ((-j) % T)) / np.sum(w))


def implied_dead_time(theta, T: int, d: int, cv, n_points: int) -> float:
    r"""The dead time (in samples of the log) that an ARX fit at (T, d) implies.

    .. math::

        \theta_{dead} = d + T\left(\frac{\theta_3}{\theta_2+\theta_3}
                        - \frac{B}{A+B}\right) + \ell_{dec}

    * ``d``: the PV shift.
    * The numerator-shape term.  For a fixed denominator, the mean lag (first
      moment, :math:`\sum_k k\,h_k / \sum_k h_k`) of the pulse response is the
      mean lag of the numerator plus a term of the poles alone, so the
      difference between the fitted numerator's share at lag 2,
      :math:`\theta_3/(\theta_2+\theta_3)`, and the share :math:`B/(A+B)` that
      the zero-order-hold sampling of the same poles with no delay gives
      (:func:`_zoh_shape`) is the extra delay in decimation steps.  It is a
      fraction of a step (negative when the shift ``d`` overshoots).
    * :math:`\ell_{dec}`: the regression sees CV changes late by
      :math:`(-j) \bmod T` samples (:func:`_decimation_lag`), so the fitted
      delay is short by that much; it is added back.

    The result is clipped at 0 (a model cannot respond before its input).
    Returns NaN when the poles are not real in (0, 1) or the B coefficients sum
    to zero.
    """
    a1, a2, b1, b2, _ = theta
    poles, real = _z_poles(a1, a2)
    if not real or not (0.0 < poles[0] and poles[1] < 1.0) or b1 + b2 == 0.0:
        return float("nan")
    shift = T * (b2 / (b1 + b2) - _zoh_shape(poles[0], poles[1]))
    return max(0.0, d + shift + _decimation_lag(cv, T, n_points))


def simulate_sopdt(cv, gain: float, tau1: float, tau2: float, dead_time: float, ambient: float,
                   sample_period: float = 1.0) -> np.ndarray:
    r"""PV of :math:`G e^{-\theta s}/((\tau_1 s+1)(\tau_2 s+1))` plus :math:`T_a`, sampled like ``cv``.

    The CV is held constant over each sample (zero-order hold, ``cv[k]`` on
    :math:`[k h, (k+1) h)`), the model starts in steady state at ``cv[0]``
    (CV before the record is ``cv[0]``) and the dead time may be fractional.
    With :math:`\theta = (m + \varphi) h`, :math:`0 \le \varphi < 1`, each
    first-order part :math:`K/(\tau s+1)`, :math:`p = e^{-h/\tau}`, samples
    exactly to

    .. math::  x_{k+1} = p\,x_k + K(1-p^{1-\varphi})\,u_{k-m} + K(p^{1-\varphi}-p)\,u_{k-m-1}

    (Åström & Wittenmark sec. 2.4), and the lag pair is the partial-fraction sum
    :math:`G[\tau_1/(\tau_1-\tau_2)]/(\tau_1 s+1) - G[\tau_2/(\tau_1-\tau_2)]/(\tau_2 s+1)`.
    Times are in the unit of ``sample_period``.
    """
    cv = np.asarray(cv, dtype=float)
    # a dead time longer than the record only delays the response out of it
    dead_time = min(dead_time, cv.size * sample_period) if math.isfinite(dead_time) else cv.size * sample_period
    b, a = _sopdt_filter(gain, tau1, tau2, dead_time, sample_period)
    du = cv - cv[0]
    drive = np.zeros(du.size)
    for lag, coef in enumerate(b):          # b: lags 0 .. m+3, only the last three non-zero
        if coef != 0.0 and lag < du.size:
            drive[lag:] += coef * du[: du.size - lag]
    return ambient + gain * cv[0] + second_order_recursion(drive, -a[1], -a[2], 0.0, 0.0)


def _sopdt_filter(gain, tau1, tau2, dead_time, h):
    """(b, a) of the exact ZOH sampling of the SOPDT (see :func:`simulate_sopdt`)."""
    tau1, tau2 = max(tau1, tau2), min(tau1, tau2)
    if tau1 - tau2 <= REPEATED_POLE_SPLIT * tau1:
        # repeated pole: split it by REPEATED_POLE_SPLIT relative, a change far below any data resolution
        tau2 = tau1 * (1.0 - REPEATED_POLE_SPLIT)
    steps = dead_time / h
    m = int(math.floor(steps))
    phi = steps - m
    num = np.zeros(3)
    p = np.array([math.exp(-h / tau1), math.exp(-h / tau2)])
    k = gain * np.array([tau1, -tau2]) / (tau1 - tau2)
    g0 = k * (1.0 - p ** (1.0 - phi))
    g1 = k * (p ** (1.0 - phi) - p)
    # (g0_1 q^-1 + g1_1 q^-2)(1 - p2 q^-1) + (g0_2 q^-1 + g1_2 q^-2)(1 - p1 q^-1)
    num[0] = g0[0] + g0[1]
    num[1] = g1[0] + g1[1] - g0[0] * p[1] - g0[1] * p[0]
    num[2] = -g1[0] * p[1] - g1[1] * p[0]
    b = np.concatenate([np.zeros(m + 1), num])
    a = np.array([1.0, -(p[0] + p[1]), p[0] * p[1]])
    return b, a


@dataclass(frozen=True, eq=False)
class ArxData:
    """The worksheet's data at one (T, d) whose T and d fit the log (built by :func:`arx_data`).

    Attributes
    ----------
    log : Log
    T, d : int
        Decimation and PV shift, samples.
    CV, PV : ndarray
        The decimated CV and the shifted, decimated PV.
    Phi, y : ndarray
        The regression (rows: PV_{k+1}, PV_k, CV_{k+1}, CV_k, 1) and its target PV_{k+2}.
    """

    log: object
    T: int
    d: int
    CV: np.ndarray
    PV: np.ndarray
    Phi: np.ndarray
    y: np.ndarray

    @classmethod
    def at(cls, log, T: int, d: int) -> "ArxData":
        """The data at a (T, d) already known to fit ``log`` (no checks: see :func:`arx_data`)."""
        CV, PV = _decimate(np.asarray(log.cv), np.asarray(log.pv), T, d)
        Phi, y = _regression(CV, PV)
        return cls(log, T, d, CV, PV, Phi, y)


def arx_data(log, T: int, d: int) -> ArxData:
    """The worksheet's data at (T, d), after checking T and d against the log.

    Raises :class:`OptionError` for a T or d outside the range the log supports (the
    message gives the range) and :class:`LogError` for a log too short for any ARX fit.
    """
    T, d = _check_T_d(log, T, d)
    return ArxData.at(log, T, d)


def arx_regression(log, T: int, d: int):
    """The worksheet's regression at (T, d): ``(Phi, y, CV, PV)`` with the decimated CV and shifted PV."""
    data = arx_data(log, T, d)
    return data.Phi, data.y, data.CV, data.PV


# --------------------------------------------------------------------------- results

@dataclass(frozen=True, eq=False)
class ArxResult:
    """An ARX fit at decimation ``T`` and PV shift ``d`` (both in samples of the log).

    Attributes
    ----------
    T, d : int
        Decimation and PV shift, samples.
    sample_period : float
        The log's sample period ``h`` (log time unit); ``time_unit`` its name.
    theta : tuple of 5 float
        :math:`(\\theta_0 \\ldots \\theta_4)` = (A[n-1], A[n-2], B[n-1], B[n-2], C) in the worksheet.
    ise : float
        The worksheet's ISE: free-run squared error averaged over the decimated points.
    n_points : int
        Decimated samples (``rows(PV)``); ``Phi`` has ``n_points - 2`` rows.
    z_poles, s_poles, tau : tuple
        Poles (ascending), s-poles per log time unit, time constants ascending
        in log time units.  NaN when not physical (complex z-poles are kept in ``z_poles``).
    gain, ambient : float
        :math:`G` (PV per CV unit) and :math:`T_a` (PV); NaN when not physical.
    dead_time : float
        Dead time implied by the fit (log time unit), :func:`implied_dead_time`.
    mse_1s : float
        Mean squared error of :func:`simulate_sopdt` with these parameters over
        every sample of the log (NaN when not physical).
    physical : bool
        Real z-poles in (0, 1) and a gain of the expected sign.
    problem : str or None
        Why the model is not physical.
    method : str
        ``"lstsq"`` or ``"constrained"`` (QP, :func:`fit_arx_constrained`).
    fallback : bool
        True when ``fit_arx`` returned the constrained fit because plain least
        squares was not physical; ``ls_theta`` / ``ls_problem`` keep what it gave.
    gain_sign : float
        The sign the gain was required to have (+1 or -1), which a refit keeps.
    """

    T: int
    d: int
    sample_period: float
    time_unit: str | None
    theta: tuple
    ise: float
    n_points: int
    z_poles: tuple
    s_poles: tuple
    tau: tuple
    gain: float
    ambient: float
    dead_time: float
    mse_1s: float
    physical: bool
    problem: str | None
    method: str = "lstsq"
    fallback: bool = False
    ls_theta: tuple | None = None
    ls_problem: str | None = None
    solver: dict | None = None
    estimate: np.ndarray = field(default=None, repr=False)
    simulated: np.ndarray = field(default=None, repr=False)
    log: object = field(default=None, repr=False)
    gain_sign: float = 1.0

    @property
    def seconds_per_unit(self) -> float:
        """Seconds in one unit of the log's time axis (unknown units are taken as seconds)."""
        return seconds_per(self.time_unit, DEFAULT_SECONDS_PER_UNIT)

    def continuous_start(self) -> dict:
        """Start point for the continuous-time (CasADi) fit, in the log's units.

        Returns ``dict(gain=, tau1=, tau2=, dead_time=, ambient=)`` with
        ``tau1 >= tau2 > 0``.  When this fit is not physical the constrained
        fit at the same (T, d) is used; :class:`FitError` if that fails too.
        """
        res = self
        if not res.physical:
            if res.log is None:
                raise FitError(f"ARX model at T={self.T}, d={self.d} is not physical ({self.problem}) "
                               "and no log is attached to refit it")
            # the log was checked when this fit was made; the refit keeps the sign this fit required
            res = fit_arx_constrained_data(ArxData.at(res.log, res.T, res.d), gain_sign=res.gain_sign)
            if not res.physical:
                raise FitError(f"no physical ARX model at T={self.T}, d={self.d}: {res.problem} "
                               "(fix: try other T/d, e.g. hotrod arx --auto)")
        tau2, tau1 = res.tau
        return dict(gain=float(res.gain), tau1=float(tau1), tau2=float(tau2),
                    dead_time=float(res.dead_time), ambient=float(res.ambient))

    def to_dict(self) -> dict:
        sec = self.seconds_per_unit
        real = all(isinstance(z, float) for z in self.z_poles)
        out = {
            "T": self.T, "d": self.d, "sample_period": self.sample_period, "time_unit": self.time_unit,
            "method": self.method, "physical": self.physical, "problem": self.problem,
            "fallback": self.fallback,
            "theta": list(self.theta), "ise": self.ise, "n_points": self.n_points,
            "z_poles": list(self.z_poles) if real else None,
            "z_poles_complex": None if real else [[z.real, z.imag] for z in self.z_poles],
            "s_poles": [s / sec for s in self.s_poles],
            "tau_s": [t * sec for t in self.tau],
            "gain": self.gain, "ambient": self.ambient,
            "dead_time_s": self.dead_time * sec,
            "mse_1s": self.mse_1s,
        }
        if self.fallback:
            out["ls_theta"] = list(self.ls_theta)
            out["ls_problem"] = self.ls_problem
        if self.solver is not None:
            out["solver"] = dict(self.solver)
        return out

    def summary(self) -> str:
        th = ", ".join(f"{v:.6f}" for v in self.theta)
        lines = [f"ARX at T = {self.T}, d = {self.d} samples ({self.method}"
                 + (", fallback: least squares gave " + str(self.ls_problem) if self.fallback else "") + ")",
                 f"  theta          = ({th})",
                 f"  ISE (decimated) = {self.ise:.6f} over {self.n_points} points"]
        if self.physical:
            lines += [f"  z-poles        = {self.z_poles[0]:.6f}, {self.z_poles[1]:.6f}",
                      f"  tau            = {self.tau[0]:.6f}, {self.tau[1]:.6f} {self.time_unit or ''}",
                      f"  gain G         = {self.gain:.6f}    ambient Ta = {self.ambient:.6f}",
                      f"  dead time      = {self.dead_time:.3f} {self.time_unit or ''} (implied)",
                      f"  mse_1s         = {self.mse_1s:.6f} (whole record at the log's rate)"]
        else:
            lines.append(f"  NOT PHYSICAL: {self.problem}; tau and gain are not reported")
        return "\n".join(lines)


def _result_from_theta(log, T, d, theta, CV, PV, *, method="lstsq", gain_sign=1.0, solver=None,
                       fallback=False, ls_theta=None, ls_problem=None) -> ArxResult:
    theta = tuple(float(v) for v in theta)
    a1, a2, b1, b2, c = theta
    est = _free_run(theta, CV, PV)
    ise = float(np.sum((PV - est) ** 2) / PV.size)
    problem = _physical_problem(theta, gain_sign)
    poles, real = _z_poles(a1, a2)
    h = float(log.sample_period)
    nan = float("nan")
    if real and poles[0] > 0.0 and poles[1] < 1.0:
        s_poles = tuple(math.log(z) / (T * h) for z in poles)
        tau = tuple(sorted(-1.0 / s for s in s_poles))
    else:
        s_poles = tau = (nan, nan)
    if problem is None:
        gain = (b1 + b2) / (1.0 - a1 - a2)
        ambient = c / (1.0 - a1 - a2)
        dead = implied_dead_time(theta, T, d, np.asarray(log.cv), PV.size) * h
        sim = simulate_sopdt(log.cv, gain, tau[1], tau[0], dead, ambient, h)
        mse = float(np.mean((np.asarray(log.pv) - sim) ** 2))
        sim.setflags(write=False)
    else:
        gain = ambient = dead = mse = nan
        sim = None
    est.setflags(write=False)
    return ArxResult(T=T, d=d, sample_period=h, time_unit=(log.units or {}).get("time"), theta=theta,
                     ise=ise, n_points=int(PV.size), z_poles=tuple(poles), s_poles=s_poles, tau=tau,
                     gain=gain, ambient=ambient, dead_time=dead, mse_1s=mse, physical=problem is None,
                     problem=problem, method=method, fallback=fallback, ls_theta=ls_theta,
                     ls_problem=ls_problem, solver=solver, estimate=est, simulated=sim, log=log,
                     gain_sign=float(gain_sign))


def fit_arx(log, T: int, d: int, *, fallback: bool = True, gain_sign: float | None = 1.0) -> ArxResult:
    """Fit the worksheet's ARX model at decimation ``T`` and PV shift ``d`` (samples).

    Parameters
    ----------
    log : hotrod_nlp.io.Log
    T, d : int
        Decimation (>= 1) and PV shift (>= 0), in samples; :class:`OptionError`
        when out of the range the log supports.
    fallback : bool
        When least squares gives a non-physical model (complex poles, poles
        outside (0, 1), gain of the wrong sign), return
        :func:`fit_arx_constrained` instead, flagged ``fallback=True``.  With
        ``False`` the non-physical least-squares result is returned as it is.
    gain_sign : {+1, -1} or None
        Expected sign of the static gain (+1: PV rises with CV, as a heater; -1: a cooler).
        None: the sign of the least-squares fit's own static gain (:func:`ls_gain_sign`), so only
        the poles decide whether it is physical.

    Returns
    -------
    ArxResult
    """
    require_excitation(log)
    return fit_arx_data(arx_data(log, T, d), fallback=fallback, gain_sign=gain_sign)


def ls_gain_sign(theta) -> float:
    """The sign of the static gain :math:`(\theta_2+\theta_3)/(1-\theta_0-\theta_1)` of an ARX fit:
    ``-1.0`` when it is negative, ``+1.0`` otherwise (zero or undefined included)."""
    a1, a2, b1, b2, _ = theta
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = (b1 + b2) / (1.0 - a1 - a2)
    return -1.0 if np.isfinite(gain) and gain < 0 else 1.0


def fit_arx_data(data: ArxData, *, fallback: bool = True, gain_sign: float | None = 1.0) -> ArxResult:
    """:func:`fit_arx` on checked data (:func:`arx_data`), without checking the log again."""
    log, T, d, CV, PV, Phi = data.log, data.T, data.d, data.CV, data.PV, data.Phi
    if np.all(CV == CV[0]):
        raise LogError(f"the CV decimated by T = {T} never changes: there is nothing to identify",
                       path=log.source, fix="use a smaller T")
    theta, _, rank, _ = np.linalg.lstsq(Phi, data.y, rcond=None)
    if rank < Phi.shape[1]:
        raise FitError(f"ARX regression at T={T}, d={d} is rank deficient (rank {rank} of 5): "
                       "the decimated data do not determine the model (fix: choose another T/d)")
    if gain_sign is None:
        gain_sign = ls_gain_sign(theta)
    res = _result_from_theta(log, T, d, theta, CV, PV, gain_sign=gain_sign)
    if res.physical or not fallback:
        return res
    con = fit_arx_constrained_data(data, gain_sign=gain_sign)
    return _result_from_theta(log, T, d, con.theta, CV, PV, method="constrained", gain_sign=gain_sign,
                              solver=con.solver, fallback=True, ls_theta=res.theta, ls_problem=res.problem)


def fit_arx_constrained(log, T: int, d: int, *, ambient_bounds=None, gain_sign: float = 1.0,
                        margin: float = 1e-6, iterations: int = 4) -> ArxResult:
    r"""The worksheet's regression as a QP whose solution is a physical model (cvxpy + OSQP).

    Minimise :math:`\|\Phi\theta - y\|^2` (written as :math:`\|R\theta - Q^T y\|^2`
    with :math:`\Phi = QR`, which is better conditioned for the solver) subject to,
    with :math:`a_1 = \theta_0, a_2 = \theta_1` and the characteristic
    polynomial :math:`z^2 - a_1 z - a_2` (poles :math:`p_1 p_2 = -a_2`,
    :math:`p_1 + p_2 = a_1`):

    * stability triangle (Jury): :math:`|a_2| < 1`, :math:`|a_1| < 1 - a_2`;
      with the positivity below (:math:`a_1 > 0`, :math:`a_2 < 0`) it reduces to
      :math:`a_2 \ge -1 + \epsilon` and :math:`a_1 + a_2 \le 1 - \epsilon`
      (``margin`` :math:`= \epsilon`);
    * positive poles: :math:`a_2 \le -\epsilon` (product > 0), :math:`a_1 \ge \epsilon` (sum > 0);
    * real poles: :math:`a_1^2 + 4a_2 \ge 0` is not convex (the region above a
      concave parabola).  Its tangent at :math:`a_1^*`,
      :math:`a_2 \ge a_1^{*2}/4 - a_1^* a_1/2`, lies above the parabola, so the
      half-plane is a convex inner approximation.  It is re-linearised at the
      solution's :math:`a_1` (``iterations`` times): each new problem contains
      the previous solution, so the objective never increases (sequential
      convex programming);
    * static gain of the sign ``gain_sign``: :math:`\mathrm{sign}\,(\theta_2+\theta_3) \ge 0`
      (the denominator :math:`1-a_1-a_2` is positive by stability);
    * optional ambient bounds :math:`lo \le \theta_4/(1-a_1-a_2) \le hi`, linear
      as :math:`lo(1-a_1-a_2) \le \theta_4 \le hi(1-a_1-a_2)`.

    When least squares is already physical no constraint is active and the QP
    returns the least-squares solution.  A solver failure is reported in
    ``solver`` and ``problem`` (``physical=False``), never hidden.
    """
    require_excitation(log)
    return fit_arx_constrained_data(arx_data(log, T, d), ambient_bounds=ambient_bounds, gain_sign=gain_sign,
                                    margin=margin, iterations=iterations)


def fit_arx_constrained_data(data: ArxData, *, ambient_bounds=None, gain_sign: float = 1.0,
                             margin: float = 1e-6, iterations: int = 4) -> ArxResult:
    """:func:`fit_arx_constrained` on checked data (:func:`arx_data`), without checking the log again."""
    # Imported here, not at the top: cvxpy takes about a second to import, and only the
    # constrained fit (a fallback) needs it -- `hotrod fit` and `hotrod seed` never pay for it.
    import cvxpy as cp

    log, T, d, CV, PV, Phi, y = data.log, data.T, data.d, data.CV, data.PV, data.Phi, data.y
    scale = np.max(np.abs(Phi), axis=0)
    scale[scale == 0] = 1.0
    Qm, Rm = np.linalg.qr(Phi / scale)
    qty = Qm.T @ y
    ls = np.linalg.lstsq(Phi, y, rcond=None)[0]
    a1_star = float(np.clip(ls[0], 2 * margin, 2.0 - 2 * margin))

    v = cp.Variable(5)                      # scaled coefficients: theta = v / scale
    th = cp.multiply(1.0 / scale, v)
    cons = [th[1] >= -1.0 + margin, th[0] + th[1] <= 1.0 - margin,
            th[1] <= -margin, th[0] >= margin,
            gain_sign * (th[2] + th[3]) >= 0.0]
    if ambient_bounds is not None:
        lo, hi = ambient_bounds
        den = 1.0 - th[0] - th[1]
        if lo is not None and np.isfinite(lo):
            cons.append(th[4] >= lo * den)
        if hi is not None and np.isfinite(hi):
            cons.append(th[4] <= hi * den)
    objective = cp.Minimize(cp.sum_squares(Rm @ v - qty))
    theta = None
    status = "not run"
    total_iter = 0
    for _ in range(max(1, iterations)):
        # tangent of the discriminant parabola a2 = -a1^2/4 at a1*: a convex inner approximation
        # of "real poles".  The problem is rebuilt (not re-parametrised): OSQP's in-place data
        # update rejected the changed tangent row in testing.
        cut = th[1] >= a1_star * a1_star / 4.0 - a1_star * th[0] / 2.0
        prob = cp.Problem(objective, cons + [cut])
        try:
            with solver_output_to_stderr():  # OSQP prints on descriptor 1: keep stdout for the command's output
                prob.solve(solver=cp.OSQP, eps_abs=_QP_TOLERANCE, eps_rel=_QP_TOLERANCE, max_iter=_QP_MAX_ITER,
                           **_osqp_polish())
        except cp.error.SolverError as exc:
            status = f"solver error: {exc}"
            break
        status = prob.status
        total_iter += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
            break
        theta = np.asarray(v.value) / scale
        new_star = float(np.clip(theta[0], 2 * margin, 2.0 - 2 * margin))
        if abs(new_star - a1_star) <= _TANGENT_TOLERANCE:
            break
        a1_star = new_star
    solver = {"name": "OSQP", "status": str(status), "iterations": total_iter,
              "success": theta is not None and status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)}
    if theta is None:
        nan = (float("nan"),) * 5
        res = _result_from_theta(log, T, d, ls, CV, PV, method="constrained", gain_sign=gain_sign, solver=solver)
        return _replace_problem(res, nan, f"constrained QP failed ({status})")
    # the tangent cut admits a tiny negative discriminant within solver tolerance: snap to a double pole
    a1, a2 = theta[0], theta[1]
    if a1 * a1 + 4 * a2 < 0 and a1 * a1 + 4 * a2 > -_DOUBLE_POLE_SNAP:
        theta[1] = -a1 * a1 / 4.0
    return _result_from_theta(log, T, d, theta, CV, PV, method="constrained", gain_sign=gain_sign, solver=solver)


def _osqp_polish() -> dict:
    """OSQP's solution-polishing switch (renamed from ``polish`` to ``polishing`` in OSQP 1.0)."""
    # imported here: importlib.metadata costs 19-28 ms (it pulls in email and zipfile), and only the
    # constrained QP asks
    from importlib.metadata import PackageNotFoundError, version
    try:
        major = int(version("osqp").split(".")[0])
    except (PackageNotFoundError, ValueError):  # unknown version: use the old, still accepted name
        major = 0
    return {"polishing": True} if major >= 1 else {"polish": True}


def _replace_problem(res, theta, problem):
    """``res`` marked not physical because of ``problem``, with ``theta`` and no derived numbers."""
    return replace(res, theta=theta, physical=False, problem=problem, gain=float("nan"),
                   ambient=float("nan"), mse_1s=float("nan"), dead_time=float("nan"), simulated=None)
