r"""The seed worksheet's ARX least squares, made exact, automatic and safe.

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
different ``T``.  :func:`search_arx` ranks by ``mse_1s`` instead: the
continuous-time equivalent (poles, gain, ambient and the dead time the fit
implies, see :func:`implied_dead_time`) simulated at the log's own sample rate
over the whole record.  :func:`fit_arx_constrained` solves the same regression
as a QP that keeps the model physical.

References: Ljung, *System Identification*, 2nd ed. (1999), sec. 4.2 (ARX) and
sec. 10.1 (least squares by QR); Åström & Wittenmark, *Computer-Controlled
Systems*, 3rd ed. (1997), sec. 2.3-2.4 (zero-order-hold sampling, fractional
delay) and sec. 3.3 (Jury's stability triangle for second-order polynomials).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hotrod_nlp.errors import FitError, LogError, OptionError
from hotrod_nlp.io import require_excitation, require_rows

__all__ = [
    "ArxResult", "ArxCandidate", "ArxSearch", "WorksheetResult",
    "fit_arx", "fit_arx_constrained", "seed_worksheet", "search_arx",
    "implied_dead_time", "simulate_sopdt", "worksheet_simulation", "arx_regression",
    "step_features", "default_search_ranges", "MIN_REGRESSION_ROWS",
]

#: Fewest regression rows (rows of Phi) accepted: 5 parameters need redundancy.
MIN_REGRESSION_ROWS = 10

#: Candidates (smallest worksheet ISE) refitted by the QP when no least-squares fit is physical.
CONSTRAINED_SEARCH_COUNT = 8

_SECONDS = {None: 1.0, "": 1.0, "s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0,
            "ms": 1e-3, "min": 60.0, "minute": 60.0, "minutes": 60.0, "h": 3600.0, "hour": 3600.0}


# --------------------------------------------------------------------------- checks

def _as_int(value, option: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not float(value).is_integer():
        raise OptionError(f"option {option} = {value!r} must be a whole number of samples")
    return int(value)


def _check_T_d(log, T, d) -> tuple[int, int]:
    """Validate T (decimation, samples) and d (PV shift, samples) against the log."""
    T = _as_int(T, "--T")
    d = _as_int(d, "--d")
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


def _iir2(drive, c1: float, c2: float, y_prev2: float, y_prev1: float) -> np.ndarray:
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
    est[2:] = _iir2(drive, a1, a2, est[0], est[1])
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
    if abs(b - a) <= 1e-9 * max(a, b):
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
    return ambient + gain * cv[0] + _iir2(drive, -a[1], -a[2], 0.0, 0.0)


def _sopdt_filter(gain, tau1, tau2, dead_time, h):
    """(b, a) of the exact ZOH sampling of the SOPDT (see :func:`simulate_sopdt`)."""
    tau1, tau2 = max(tau1, tau2), min(tau1, tau2)
    if tau1 - tau2 <= 1e-6 * tau1:
        # repeated pole: split it by 1e-6 relative, a change far below any data resolution
        tau2 = tau1 * (1.0 - 1e-6)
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


def arx_regression(log, T: int, d: int):
    """The worksheet's regression at (T, d): ``(Phi, y, CV, PV)`` with the decimated CV and shifted PV."""
    T, d = _check_T_d(log, T, d)
    CV, PV = _decimate(np.asarray(log.cv), np.asarray(log.pv), T, d)
    Phi, y = _regression(CV, PV)
    return Phi, y, CV, PV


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

    @property
    def seconds_per_unit(self) -> float:
        """Seconds in one unit of the log's time axis (unknown units are taken as seconds)."""
        unit = self.time_unit.strip().lower() if isinstance(self.time_unit, str) else None
        return _SECONDS.get(unit, 1.0)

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
            res = fit_arx_constrained(res.log, res.T, res.d)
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
                     ls_problem=ls_problem, solver=solver, estimate=est, simulated=sim, log=log)


def fit_arx(log, T: int, d: int, *, fallback: bool = True, gain_sign: float = 1.0) -> ArxResult:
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
    gain_sign : {+1, -1}
        Expected sign of the static gain (+1: PV rises with CV, as a heater).

    Returns
    -------
    ArxResult
    """
    require_excitation(log)
    T, d = _check_T_d(log, T, d)
    CV, PV = _decimate(np.asarray(log.cv), np.asarray(log.pv), T, d)
    Phi, y = _regression(CV, PV)
    if np.all(CV == CV[0]):
        raise LogError(f"the CV decimated by T = {T} never changes: there is nothing to identify",
                       path=log.source, fix="use a smaller T")
    theta, _, rank, _ = np.linalg.lstsq(Phi, y, rcond=None)
    if rank < Phi.shape[1]:
        raise FitError(f"ARX regression at T={T}, d={d} is rank deficient (rank {rank} of 5): "
                       "the decimated data do not determine the model (fix: choose another T/d)")
    res = _result_from_theta(log, T, d, theta, CV, PV, gain_sign=gain_sign)
    if res.physical or not fallback:
        return res
    con = fit_arx_constrained(log, T, d, gain_sign=gain_sign)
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
    import cvxpy as cp

    require_excitation(log)
    T, d = _check_T_d(log, T, d)
    CV, PV = _decimate(np.asarray(log.cv), np.asarray(log.pv), T, d)
    Phi, y = _regression(CV, PV)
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
            prob.solve(solver=cp.OSQP, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, **_osqp_polish())
        except cp.error.SolverError as exc:
            status = f"solver error: {exc}"
            break
        status = prob.status
        total_iter += int(prob.solver_stats.num_iters or 0) if prob.solver_stats else 0
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
            break
        theta = np.asarray(v.value) / scale
        new_star = float(np.clip(theta[0], 2 * margin, 2.0 - 2 * margin))
        if abs(new_star - a1_star) <= 1e-9:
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
    if a1 * a1 + 4 * a2 < 0 and a1 * a1 + 4 * a2 > -1e-9:
        theta[1] = -a1 * a1 / 4.0
    return _result_from_theta(log, T, d, theta, CV, PV, method="constrained", gain_sign=gain_sign, solver=solver)


def _osqp_polish() -> dict:
    """OSQP's solution-polishing switch (renamed from ``polish`` to ``polishing`` in OSQP 1.0)."""
    try:
        from importlib.metadata import version

        major = int(version("osqp").split(".")[0])
    except Exception:  # noqa: BLE001 - unknown version: use the old, still accepted name
        major = 0
    return {"polishing": True} if major >= 1 else {"polish": True}


def _replace_problem(res, theta, problem):
    from dataclasses import replace

    return replace(res, theta=theta, physical=False, problem=problem, gain=float("nan"),
                   ambient=float("nan"), mse_1s=float("nan"), dead_time=float("nan"), simulated=None)


# --------------------------------------------------------------------------- the worksheet

def worksheet_simulation(cv, pv, *, A1, A2, B1, B2, C, delay: int, n_samples: int) -> tuple:
    r"""The worksheet's simulation at the PID update rate, with integer dead time ``delay``.

    ``Est_n = PV_n`` for :math:`n \le delay+1`, then for :math:`n = delay \ldots n_{samples}-3`

    .. math::  Est_{n+2} = -A_1 Est_{n+1} - A_2 Est_n + B_1 CV_{n+1-delay} + B_2 CV_{n-delay} + C

    (``B1``, ``B2`` already multiplied by the gain).  Returns ``(est, ise)``
    with ``ise`` :math:`= \sum (PV-Est)^2 / n_{samples}` over the first
    ``n_samples`` samples.
    """
    cv = np.asarray(cv, dtype=float)[:n_samples]
    pv = np.asarray(pv, dtype=float)[:n_samples]
    est = pv.copy()
    k = np.arange(delay, n_samples - 2)
    if k.size:
        drive = B1 * cv[k + 1 - delay] + B2 * cv[k - delay] + C
        est[delay + 2:] = _iir2(drive, -A1, -A2, est[delay], est[delay + 1])
    return est, float(np.sum((pv - est) ** 2) / n_samples)


@dataclass(frozen=True, eq=False)
class WorksheetResult:
    """Every number of the seed worksheet, recomputed from a log.

    Attributes
    ----------
    arx : ArxResult
        The least-squares ARX fit at (T, d) (never the constrained fallback:
        the worksheet is reproduced as written, ``arx.physical`` says whether it holds).
    lam : float
        Closed-loop time constant, minutes.
    pid : hotrod_nlp.tuning.tune.PolePlacement
        K in %/PV unit, ``ti``/``td`` in minutes; ``pid.lambda_max`` is
        :math:`3\\tau_0\\tau_1/(\\tau_0+\\tau_1)` in minutes.
    tau_min : tuple
        (tau0, tau1) in minutes, ascending (the worksheet's ``τ0 = 0.749694``, ``τ1 = 2.824237``).
    update : float
        PID update / simulation period in seconds (the worksheet's ``T_ms = 1``).
    Q, R : float
        :math:`e^{-T_{ms}/\\tau_0}`, :math:`e^{-T_{ms}/\\tau_1}`: the poles at the update period.
    A, B : float
        The worksheet's ZOH numerator terms :math:`A z + B` (unit gain ``a b`` removed).
    B1, B2 : float
        ``B1·G`` and ``B2·G``: the numerator of the simulation, gain included
        (the numbers the worksheet prints as ``B1·G = 0.000245427``); the
        unit-gain ``B1 = A a b``, ``B2 = B a b`` are ``B1_unit``, ``B2_unit``.
    A1, A2, C : float
        :math:`-(Q+R)`, :math:`QR`, :math:`(1+A_1+A_2) T_a`.
    n_1s : int
        Samples of the worksheet's 1 s simulation, ``rows(Data) - 2 - d + 1`` (1306 on Hotrod.txt).
    ise_1s : float
        Its ISE with integer dead time ``d`` (4.124598 on Hotrod.txt).
    ise_1s_by_delay : dict
        The same simulation (same samples) for each integer delay, in update
        steps (= log samples when ``update`` is the sample period); ``best_delay_1s``
        minimises it -- the dead time the 1 s simulation needed.
    rs500_kc : float
        :func:`hotrod_nlp.tuning.plc.rs500_gain` of K with ``input_span``.
    """

    arx: ArxResult
    lam: float
    pid: object
    tau_min: tuple
    update: float
    Q: float
    R: float
    A: float
    B: float
    B1: float
    B2: float
    B1_unit: float
    B2_unit: float
    A1: float
    A2: float
    C: float
    n_1s: int
    ise_1s: float
    ise_1s_by_delay: dict
    best_delay_1s: int
    input_span: float
    rs500_kc: float

    @property
    def delay_steps(self) -> int:
        """The ARX's d in update steps: the integer dead time of the worksheet's simulation."""
        a = self.arx
        return int(round(a.d * a.sample_period * a.seconds_per_unit / self.update))

    def to_dict(self) -> dict:
        a = self.arx
        sec = a.seconds_per_unit
        return {
            "T": a.T, "d": a.d, "lam": self.lam,
            "theta": list(a.theta), "ise": a.ise, "n_points": a.n_points,
            "z_poles": list(a.z_poles) if a.physical else None,
            "s_poles": [s / sec for s in a.s_poles],
            "tau_s": [t * sec for t in a.tau],
            "tau_min": list(self.tau_min),
            "gain": a.gain if a.physical else None, "ambient": a.ambient if a.physical else None,
            "physical": a.physical, "problem": a.problem,
            "pid": {"k": self.pid.k, "ti_min": self.pid.ti, "td_min": self.pid.td, "valid": self.pid.valid},
            "lambda_max_min": self.pid.lambda_max,
            "lambda_k_positive_max_min": math.sqrt(3.0 * self.tau_min[0] * self.tau_min[1]),
            "update_s": self.update,
            "discrete": {"Q": self.Q, "R": self.R, "A": self.A, "B": self.B, "B1": self.B1, "B2": self.B2,
                         "B1_unit": self.B1_unit, "B2_unit": self.B2_unit,
                         "A1": self.A1, "A2": self.A2, "C": self.C},
            "n_1s": self.n_1s, "ise_1s": self.ise_1s,
            "ise_1s_by_delay": {str(k): v for k, v in self.ise_1s_by_delay.items()},
            "best_delay_1s": self.best_delay_1s,
            "implied_dead_time_s": a.dead_time * sec, "mse_1s": a.mse_1s,
            "input_span": self.input_span, "rs500_kc": self.rs500_kc,
        }

    def summary(self) -> str:
        a, p = self.arx, self.pid
        d = self.to_dict()["discrete"]
        lines = [a.summary(),
                 f"Pole-placement PID at lambda = {self.lam:g} min: K = {p.k:.6f} %/PV, "
                 f"Ti = {p.ti:.6f} min, Td = {p.td:.6f} min" + ("" if p.valid else "  (OUTSIDE validity)"),
                 f"  Td >= 0 needs lambda <= 3 t0 t1/(t0+t1) = {p.lambda_max:.6f} min; "
                 f"K > 0 needs lambda < sqrt(3 t0 t1) = {math.sqrt(3 * self.tau_min[0] * self.tau_min[1]):.6f} min",
                 f"Discrete at update = {self.update:g} s: " + ", ".join(
                     f"{k} = {d[k]:.9g}" for k in ("Q", "R", "A", "B", "B1", "B2", "A1", "A2", "C")),
                 f"  (B1, B2 include the gain G; unit-gain B1 = {self.B1_unit:.6g}, B2 = {self.B2_unit:.6g})",
                 f"Simulation at the update period ({self.n_1s} samples, integer dead time "
                 f"{self.delay_steps * self.update:g} s): ISE = {self.ise_1s:.6f}",
                 f"  it needed dead time {self.best_delay_1s * self.update:g} s "
                 f"(ISE {self.ise_1s_by_delay[self.best_delay_1s]:.6f}); "
                 f"the ARX fit implies {a.dead_time * a.seconds_per_unit:.2f} s",
                 f"RS500 gain Kc = K * ({self.input_span:g}/16384) * (16384/100) = {self.rs500_kc:.6f}"]
        return "\n".join(lines)


def seed_worksheet(log, T: int = 19, d: int = 12, lam: float = 1.0, update: float | None = None,
                   input_span: float = 500.0, delays=None) -> WorksheetResult:
    r"""Recompute the seed worksheet: ARX, pole-placement PID, update-rate model, 1 s check, RS500 gain.

    Parameters
    ----------
    log : Log
    T, d : int
        Decimation and PV shift, samples (worksheet: 19, 12).
    lam : float
        Closed-loop time constant in minutes (worksheet: 1).
    update : float, optional
        PID update period in seconds (worksheet ``T_ms = 1``); default the log's
        sample period.  The worksheet simulation runs on the log decimated by
        ``update / h`` (must be a whole number), with ``d`` converted to update steps.
    input_span : float
        PV span of 16384 input counts for the RS500 gain (worksheet: 500 °F).
    delays : iterable of int, optional
        Integer dead times (update steps) for ``ise_1s_by_delay``; default
        ``0 .. max(2d, d+T)``.

    Notes
    -----
    The 1 s simulation has ``rows(Data) - 2 - d + 1 = n - d`` samples (1306 on
    Hotrod.txt, as the worksheet's ``N`` with its 1 s sample time); every delay
    in ``ise_1s_by_delay`` is scored over those same samples so the numbers compare.
    """
    from hotrod_nlp.tuning.plc import rs500_gain
    from hotrod_nlp.tuning.rules import pole_placement_pid

    arx = fit_arx(log, T, d, fallback=False)
    if not arx.physical:
        raise FitError(f"the worksheet's ARX model at T={T}, d={d} is not physical ({arx.problem}), so it has "
                       "no time constants to tune on (fix: choose other T/d, or use hotrod arx --auto)")
    sec = arx.seconds_per_unit
    h_s = arx.sample_period * sec
    update = h_s if update is None else float(update)
    step = update / h_s
    if update <= 0 or abs(step - round(step)) > 1e-9:
        raise OptionError(f"option --update = {update:g} s must be a positive whole multiple of the log's "
                          f"sample period {h_s:g} s")
    step = int(round(step))
    tau0, tau1 = (t * sec for t in arx.tau)          # seconds, tau0 < tau1 as in the worksheet
    pid = pole_placement_pid(arx.gain, tau0 / 60.0, tau1 / 60.0, lam)
    G, Ta = arx.gain, arx.ambient
    a, b = 1.0 / tau0, 1.0 / tau1
    Q, R = math.exp(-a * update), math.exp(-b * update)
    A = (b * (1 - Q) - a * (1 - R)) / (a * b * (b - a))
    Bc = (a * Q * (1 - R) - b * R * (1 - Q)) / (a * b * (b - a))
    B1u, B2u = A * a * b, Bc * a * b
    A1, A2 = -(Q + R), Q * R
    C = (1 + A1 + A2) * Ta
    cv = np.asarray(log.cv)[::step]
    pv = np.asarray(log.pv)[::step]
    d_steps = int(round(d / step))
    # the worksheet's N = (rows(Data) - 2 - d) / T_ms with rows(Data) = n + 1: samples 0..N
    n_1s = min((log.n - 1 - d) // step + 1, pv.size)
    if delays is None:
        delays = range(0, max(2 * d_steps, d_steps + max(1, T // step)) + 1)
    delays = [int(x) for x in delays if 0 <= int(x) <= n_1s - 3]
    if d_steps not in delays:
        delays = sorted(set(delays) | {d_steps})
    coeffs = dict(A1=A1, A2=A2, B1=G * B1u, B2=G * B2u, C=C, n_samples=n_1s)
    by_delay = {k: worksheet_simulation(cv, pv, delay=k, **coeffs)[1] for k in delays}
    best = min(by_delay, key=by_delay.get)
    return WorksheetResult(arx=arx, lam=float(lam), pid=pid, tau_min=(tau0 / 60.0, tau1 / 60.0), update=update,
                           Q=Q, R=R, A=A, B=Bc, B1=G * B1u, B2=G * B2u, B1_unit=B1u, B2_unit=B2u,
                           A1=A1, A2=A2, C=C, n_1s=int(n_1s), ise_1s=by_delay[d_steps],
                           ise_1s_by_delay=by_delay, best_delay_1s=int(best), input_span=float(input_span),
                           rs500_kc=rs500_gain(pid.k, input_span=input_span))


# --------------------------------------------------------------------------- the T/d search

def step_features(log) -> dict | None:
    """Apparent dead time and 10-90 % rise time (samples) of the response to the first CV change.

    The PV noise band is the larger of the PV's spread before the change and
    half its resolution (smallest non-zero PV step; 0.5 °F for whole degrees).
    The apparent dead time is the first sample after the change outside that
    band; the rise runs from 10 % to 90 % of the change between the pre-change
    median and the median of the last 5 % of the record.  ``None`` when there
    is no CV change or no PV response beyond twice the band.
    """
    cv, pv = np.asarray(log.cv), np.asarray(log.pv)
    changes = np.flatnonzero(np.diff(cv)) + 1
    if changes.size == 0:
        return None
    j0 = int(changes[0])
    pre = pv[:j0]
    base = float(np.median(pre))
    steps = np.abs(np.diff(pv))
    steps = steps[steps > 0]
    band = max(float(np.max(np.abs(pre - base))), 0.5 * float(steps.min()) if steps.size else 0.0)
    final = float(np.median(pv[-max(1, pv.size // 20):]))
    total = final - base
    if abs(total) <= 2.0 * band or abs(total) == 0.0:
        return None
    after = pv[j0:]
    out = np.flatnonzero(np.abs(after - base) > band)
    frac = (after - base) / total
    i10, i90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
    if out.size == 0 or i10.size == 0 or i90.size == 0:
        return None
    return {"change_index": j0, "band": band, "dead_time": int(out[0]),
            "rise_10_90": int(i90[0] - i10[0]), "pv_change": total}


def default_search_ranges(log) -> tuple[list, list, str]:
    """The (T, d) grid :func:`search_arx` tries by default, and the rule in words.

    * ``T = 1 .. rise/10``: at least ten decimated samples across the 10-90 %
      rise, so the second-order model sees the S-shaped response;
    * ``d = 0 .. apparent dead time``: a shift beyond the first visible PV
      movement would ask the model to answer before it is driven (the fit's
      fraction-of-a-step term and the decimation lag cover the rest);
    * both clipped so every fit keeps ``MIN_REGRESSION_ROWS`` rows.

    Without a usable step response (no CV change, no PV response) the grid is
    ``T = 1 .. 20``, ``d = 0 .. 20``.
    """
    f = step_features(log)
    if f is None:
        T_max, d_max, rule = 20, 20, "no clear step response: T = 1..20, d = 0..20"
    else:
        T_max = max(1, f["rise_10_90"] // 10)
        d_max = f["dead_time"]
        rule = (f"T = 1..rise/10 = {T_max} (10-90 % rise {f['rise_10_90']} samples), "
                f"d = 0..apparent dead time = {d_max} samples")
    span = MIN_REGRESSION_ROWS + 1
    d_max = max(0, min(d_max, log.n - 1 - span))
    T_max = max(1, min(T_max, (log.n - 1 - d_max) // span))
    return list(range(1, T_max + 1)), list(range(0, d_max + 1)), rule


@dataclass(frozen=True)
class ArxCandidate:
    """One (T, d) of the search: the worksheet's ISE and the comparable ``mse_1s``."""

    T: int
    d: int
    ise: float
    mse_1s: float
    physical: bool
    gain: float
    tau1: float
    tau2: float
    dead_time: float
    ambient: float
    method: str = "lstsq"

    def to_dict(self) -> dict:
        return {"T": self.T, "d": self.d, "ise": self.ise, "mse_1s": self.mse_1s, "physical": self.physical,
                "gain": self.gain, "tau1": self.tau1, "tau2": self.tau2, "dead_time": self.dead_time,
                "ambient": self.ambient, "method": self.method}


@dataclass(frozen=True, eq=False)
class ArxSearch:
    """Result of :func:`search_arx`.

    Attributes
    ----------
    best : ArxResult
        ``fit_arx`` at the (T, d) that minimises ``criterion``.
    criterion : str
        ``"mse_1s"``.
    candidates : tuple of ArxCandidate
        Every (T, d) tried, in (T, d) order; non-physical ones have NaN
        ``mse_1s`` and are not ranked.
    ise_minimiser : ArxCandidate
        The candidate with the smallest worksheet ISE (shown to explain why
        that ISE cannot rank different T).
    rule : str
        How the ranges were chosen.
    """

    best: ArxResult
    criterion: str
    candidates: tuple
    ise_minimiser: ArxCandidate
    rule: str

    def ranked(self, count: int | None = None) -> list:
        ok = [c for c in self.candidates if c.physical and np.isfinite(c.mse_1s)]
        ok.sort(key=lambda c: c.mse_1s)
        return ok if count is None else ok[:count]

    def to_dict(self) -> dict:
        out = self.best.to_dict()
        out.update({"criterion": self.criterion, "rule": self.rule,
                    "n_candidates": len(self.candidates),
                    "n_physical": sum(c.physical for c in self.candidates),
                    "ise_minimiser": self.ise_minimiser.to_dict(),
                    "candidates": [c.to_dict() for c in self.candidates]})
        return out

    def summary(self, count: int = 10) -> str:
        b, m = self.best, self.ise_minimiser
        lines = [f"T/d search over {len(self.candidates)} candidates ({self.rule}), criterion {self.criterion}",
                 f"{'T':>4} {'d':>4} {'mse_1s':>10} {'ISE':>10} {'gain':>8} {'tau1':>9} {'tau2':>8} {'dead':>7}"]
        for c in self.ranked(count):
            lines.append(f"{c.T:4d} {c.d:4d} {c.mse_1s:10.5f} {c.ise:10.5f} {c.gain:8.4f} "
                         f"{c.tau1:9.3f} {c.tau2:8.3f} {c.dead_time:7.2f}")
        lines.append(f"chosen: T = {b.T}, d = {b.d}, mse_1s = {b.mse_1s:.6f}")
        lines.append(f"the worksheet's ISE would pick T = {m.T}, d = {m.d} (ISE {m.ise:.6f}) whose "
                     + (f"mse_1s is {m.mse_1s:.6f}" if np.isfinite(m.mse_1s) else "model is not physical"))
        return b.summary() + "\n" + "\n".join(lines)


def _batch_lstsq(Phi, y):
    r"""Least squares for a stack of problems (zero rows pad the shorter ones).

    QR of the augmented matrix :math:`[\Phi\,|\,y]` (``mode="r"``: Q is never
    formed): its R is :math:`[[R, Q^T y], [0, r]]`, so :math:`R\theta = Q^T y`
    is solved with the triangle alone.  Columns are scaled to unit maximum first.
    """
    scale = np.max(np.abs(Phi), axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    R = np.linalg.qr(np.concatenate([Phi / scale, y[..., None]], axis=2), mode="r")
    Rt, qty = R[:, :5, :5], R[:, :5, 5]
    diag = np.abs(np.diagonal(Rt, axis1=1, axis2=2))
    ok = np.all(diag > 1e-10 * np.max(diag, axis=1, keepdims=True), axis=1)
    Rt = np.where(ok[:, None, None], Rt, np.eye(5))   # keep the batch solvable; flagged rank deficient
    v = np.linalg.solve(Rt, qty[..., None])[..., 0]
    return v / scale[:, 0, :], ok


def _zoh_shape_array(p_fast, p_slow):
    """Vectorised :func:`_zoh_shape` (distinct poles; a repeated pole is split by 1e-9 relative)."""
    a, b = -np.log(p_fast), -np.log(p_slow)
    b = np.where(np.abs(b - a) <= 1e-9 * np.maximum(a, b), a * (1 - 1e-9), b)
    A = (b * (1 - p_fast) - a * (1 - p_slow)) / (b - a)
    B = (a * p_fast * (1 - p_slow) - b * p_slow * (1 - p_fast)) / (b - a)
    return B / (A + B)


def _grid_regressions(cv, pv, T_values, d_values):
    """theta, rank flags, T, d, number of decimated points for every feasible (T, d)."""
    n = pv.size
    span = MIN_REGRESSION_ROWS + 1
    thetas, oks, Ts, ds_all, npts_all = [], [], [], [], []
    for T in T_values:
        ds = np.array([x for x in d_values if (n - 1 - x) // T >= span], dtype=int)
        if ds.size == 0:
            continue
        npts = (n - 1 - ds) // T + 1
        k = np.arange(npts.max())
        PV = pv[np.minimum(k[None, :] * T + ds[:, None], n - 1)]
        CV = cv[k * T]
        valid = (np.arange(k.size - 2)[None, :] + 2) < npts[:, None]
        Phi = np.empty((ds.size, k.size - 2, 5))
        Phi[:, :, 0], Phi[:, :, 1] = PV[:, 1:-1], PV[:, :-2]
        Phi[:, :, 2], Phi[:, :, 3], Phi[:, :, 4] = CV[1:-1], CV[:-2], 1.0
        Phi *= valid[:, :, None]
        theta, ok = _batch_lstsq(Phi, PV[:, 2:] * valid)
        thetas.append(theta)
        oks.append(ok)
        Ts.append(np.full(ds.size, T))
        ds_all.append(ds)
        npts_all.append(npts)
    if not thetas:
        return None
    return (np.concatenate(thetas), np.concatenate(oks), np.concatenate(Ts), np.concatenate(ds_all),
            np.concatenate(npts_all))


def _grid_free_run_ise(cv, pv, theta, Ts, ds, npts):
    """The worksheet's ISE for every candidate at once.

    Candidates are grouped in bands of similar record length (within a factor
    of 2); each band runs one recursion vectorised over its candidates, so the
    number of Python-level steps is about twice the longest record.
    """
    n = pv.size
    ise = np.empty(npts.size)
    order = np.argsort(-npts, kind="stable")
    start = 0
    while start < order.size:
        longest = npts[order[start]]
        stop = start + int(np.searchsorted(-npts[order[start:]], -(longest // 2), side="right"))
        idx = order[start:stop]
        T, d, m, th = Ts[idx], ds[idx], npts[idx], theta[idx]
        k = np.arange(int(longest))[:, None]            # (points, candidates)
        CV = cv[np.minimum(k * T[None, :], n - 1)]
        PV = pv[np.minimum(k * T[None, :] + d[None, :], n - 1)]
        a1, a2, b1, b2, c = th.T
        drive = b1 * CV[1:-1] + b2 * CV[:-2] + c
        est = PV.copy()
        tmp = np.empty(idx.size)
        with np.errstate(over="ignore", invalid="ignore"):
            for j in range(int(longest) - 2):
                row = est[j + 2]
                np.multiply(a1, est[j + 1], out=row)
                np.multiply(a2, est[j], out=tmp)
                row += tmp
                row += drive[j]
            err = np.where(k < m[None, :], PV - est, 0.0)
            ise[idx] = np.sum(err * err, axis=0) / m
        start = stop
    return ise


def _grid_mse_1s(cv, pv, gain, tau1, tau2, dead, ambient, h):
    """mse_1s of :func:`simulate_sopdt` for every physical candidate at once (exact ZOH sampling).

    Each candidate is two first-order modes (partial fractions); the modes of all
    candidates are one state vector stepped together.  The integer part of the
    delay shifts the output, the fractional part is in the input weights.
    """
    n = pv.size
    P = gain.size
    tau2 = np.where(tau1 - tau2 <= 1e-6 * tau1, tau1 * (1 - 1e-6), tau2)
    steps = dead / h
    m = np.floor(steps).astype(int)
    phi = steps - m
    p = np.concatenate([np.exp(-h / tau1), np.exp(-h / tau2)])
    K = np.concatenate([gain * tau1 / (tau1 - tau2), -gain * tau2 / (tau1 - tau2)])
    pf = p ** (1 - np.concatenate([phi, phi]))
    g0, g1 = K * (1 - pf), K * (pf - p)           # weights of u[k-m] and u[k-m-1] in x[k+1]
    du = cv - cv[0]
    x = np.zeros(2 * P)
    Z = np.zeros((n, P))                          # delay-free response, modes summed
    g01 = g0 + g1
    steady = None                                 # (value, g01 * value) while du is constant
    prev = 0.0                                    # du before the record
    for i in range(n - 1):
        # x[i+1] = p x[i] + g0 du[i] + g1 du[i-1]  (delay-free; the shift comes below)
        x *= p
        cur = du[i]
        if cur == prev:
            if cur != 0.0:
                if steady is None or steady[0] != cur:
                    steady = (cur, g01 * cur)
                x += steady[1]
        else:
            x += g0 * cur + g1 * prev
        np.add(x[:P], x[P:], out=Z[i + 1])
        prev = cur
    base = ambient + gain * cv[0]
    sse = np.empty(P)
    for shift in np.unique(m):
        cols = np.flatnonzero(m == shift)
        model = np.broadcast_to(base[cols], (n, cols.size)).copy()
        if shift < n:
            model[shift:] += Z[: n - shift, cols]
        e = pv[:, None] - model
        sse[cols] = np.sum(e * e, axis=0)
    return sse / n


def search_arx(log, T_values=None, d_values=None, *, gain_sign: float = 1.0) -> ArxSearch:
    """Search T and d: rank every ARX fit by ``mse_1s``, comparable across T.

    Parameters
    ----------
    log : Log
    T_values, d_values : iterable of int, optional
        Grid to try; default :func:`default_search_ranges`.  Pairs that leave
        fewer than ``MIN_REGRESSION_ROWS`` regression rows are skipped.
    gain_sign : {+1, -1}
        Expected sign of the static gain; other candidates are not physical.

    Returns
    -------
    ArxSearch
        When no least-squares candidate is physical, the ``CONSTRAINED_SEARCH_COUNT``
        candidates with the smallest worksheet ISE are refitted by
        :func:`fit_arx_constrained` and ranked (``method="constrained"`` in the
        table, said in ``rule``); :class:`FitError` when none of those is physical either.

    Notes
    -----
    The regressions of one T are solved together (batched QR); the free-run
    ISE and the whole-record simulation (the same exact ZOH sampling as
    :func:`simulate_sopdt`) run as one recursion vectorised over all
    candidates, so the default grid on Hotrod.txt (897 candidates) takes a few
    tens of milliseconds (measured in docs/arx.md).
    """
    require_excitation(log)
    default_T, default_d, rule = default_search_ranges(log)
    if T_values is not None or d_values is not None:
        rule = "given grid"
    T_values = sorted({_as_int(t, "--T") for t in (default_T if T_values is None else T_values)})
    d_values = sorted({_as_int(x, "--d") for x in (default_d if d_values is None else d_values)})
    if not T_values or T_values[0] < 1:
        raise OptionError("option --T: search values must be whole numbers >= 1")
    if not d_values or d_values[0] < 0:
        raise OptionError("option --d: search values must be whole numbers >= 0")
    cv, pv = np.asarray(log.cv, dtype=float), np.asarray(log.pv, dtype=float)
    n, h = pv.size, float(log.sample_period)
    grid = _grid_regressions(cv, pv, T_values, d_values)
    if grid is None:
        raise OptionError(f"no (T, d) pair of the search leaves {MIN_REGRESSION_ROWS} regression rows in "
                          f"{n} samples (fix: smaller T or d values)")
    theta, ok, Ts, ds, npts = grid
    a1, a2, b1, b2, c = theta.T
    ise = np.where(ok, _grid_free_run_ise(cv, pv, theta, Ts, ds, npts), np.nan)
    disc = a1 * a1 + 4 * a2
    root = np.sqrt(np.maximum(disc, 0.0))
    p_lo, p_hi = 0.5 * (a1 - root), 0.5 * (a1 + root)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = (b1 + b2) / (1 - a1 - a2)
        physical = ok & (disc >= 0) & (p_lo > 0) & (p_hi < 1) & (gain * gain_sign > 0)
    nan = np.full(Ts.size, np.nan)
    tau1, tau2, dead, ambient, mse = nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy()
    if physical.any():
        P = physical
        Tp = Ts[P]
        tau2[P] = -Tp * h / np.log(p_lo[P])
        tau1[P] = -Tp * h / np.log(p_hi[P])
        ambient[P] = c[P] / (1 - a1[P] - a2[P])
        # decimation lag of the CV changes inside each candidate's record (see _decimation_lag)
        changes = np.flatnonzero(np.diff(cv)) + 1
        w = np.abs(cv[changes] - cv[changes - 1])
        inside = changes[None, :] <= ((npts[P] - 1) * Tp)[:, None]
        wsum = (inside * w).sum(axis=1)
        lag = (inside * w * ((-changes[None, :]) % Tp[:, None])).sum(axis=1) / np.where(wsum > 0, wsum, 1.0)
        shape = b2[P] / (b1[P] + b2[P]) - _zoh_shape_array(p_lo[P], p_hi[P])
        dead[P] = np.maximum(0.0, ds[P] + Tp * shape + lag) * h
        mse[P] = _grid_mse_1s(cv, pv, gain[P], tau1[P], tau2[P], dead[P], ambient[P], h)
    gain = np.where(physical, gain, np.nan)
    candidates = tuple(ArxCandidate(*row) for row in zip(
        Ts.tolist(), ds.tolist(), ise.tolist(), mse.tolist(), physical.tolist(), gain.tolist(),
        tau1.tolist(), tau2.tolist(), dead.tolist(), ambient.tolist()))
    finite = np.isfinite(mse)
    by_ise = candidates[int(np.nanargmin(np.where(np.isfinite(ise), ise, np.inf)))]
    if not finite.any():
        # No least-squares model is physical: fit the constrained QP for the candidates with the
        # smallest worksheet ISE (a QP costs ~0.1 s, so not for the whole grid) and rank those.
        order = np.argsort(np.where(np.isfinite(ise), ise, np.inf), kind="stable")[:CONSTRAINED_SEARCH_COUNT]
        candidates = list(candidates)
        for i in order:
            con = fit_arx_constrained(log, int(Ts[i]), int(ds[i]), gain_sign=gain_sign)
            if con.physical:
                mse[i] = con.mse_1s
                candidates[i] = ArxCandidate(int(Ts[i]), int(ds[i]), con.ise, con.mse_1s, True, con.gain,
                                             con.tau[1], con.tau[0], con.dead_time, con.ambient, "constrained")
        candidates = tuple(candidates)
        finite = np.isfinite(mse)
        if not finite.any():
            raise FitError(f"none of the {Ts.size} (T, d) candidates gives a physical ARX model, not even "
                           "constrained (fix: a log with a cleaner step)")
        rule += (f"; no least-squares fit was physical: the constrained QP ranked the "
                 f"{order.size} candidates of smallest ISE")
    chosen = candidates[int(np.nanargmin(np.where(finite, mse, np.inf)))]
    best = fit_arx(log, chosen.T, chosen.d, gain_sign=gain_sign)
    return ArxSearch(best=best, criterion="mse_1s", candidates=candidates, ise_minimiser=by_ise, rule=rule)
