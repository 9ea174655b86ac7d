r"""The seed worksheet recomputed from a log: every number it prints, from the ARX fit to the RS500 gain.

The worksheet (P. Nachtwey, 2004-10-02; docs/arx.md) fits the ARX model at ``T = 19``,
``d = 12`` (:func:`hotrod_nlp.ident.arx.fit_arx`), tunes a PID by pole placement on its
two lags (:func:`hotrod_nlp.tuning.rules.pole_placement_pid`), samples the model at the
PID update period, checks it with a simulation at that rate against the log
(:func:`worksheet_simulation`), and converts the gain for the SLC-500 PID instruction
(:func:`hotrod_nlp.tuning.plc.rs500_gain`).  :func:`seed_worksheet` does all of it and
returns a :class:`WorksheetResult` (``hotrod seed``).

A workflow: it chains identification and tuning, so it sits above both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hotrod_nlp.errors import FitError, OptionError
from hotrod_nlp.ident.arx import ArxResult, fit_arx, second_order_recursion
from hotrod_nlp.io.units import seconds_per
from hotrod_nlp.tuning.plc import rs500_gain
from hotrod_nlp.tuning.rules import pole_placement_pid

__all__ = ["WorksheetResult", "seed_worksheet", "worksheet_simulation", "WORKSHEET_T", "WORKSHEET_D",
           "WORKSHEET_LAMBDA_MIN", "WORKSHEET_INPUT_SPAN"]

#: The worksheet's decimation and PV shift, samples.
WORKSHEET_T = 19
WORKSHEET_D = 12
#: The worksheet's closed-loop time constant, minutes.
WORKSHEET_LAMBDA_MIN = 1.0
#: PV span of 16384 input counts in the worksheet's RS500 conversion (°F).
WORKSHEET_INPUT_SPAN = 500.0
#: The update period must be a whole multiple of the sample period within this tolerance.
_WHOLE_MULTIPLE_TOLERANCE = 1e-9
_SECONDS_PER_MINUTE = seconds_per("min")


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
        est[delay + 2:] = second_order_recursion(drive, -A1, -A2, est[delay], est[delay + 1])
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
    pid : hotrod_nlp.tuning.rules.PolePlacement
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


def seed_worksheet(log, T: int = WORKSHEET_T, d: int = WORKSHEET_D, lam: float = WORKSHEET_LAMBDA_MIN,
                   update: float | None = None, input_span: float = WORKSHEET_INPUT_SPAN,
                   delays=None) -> WorksheetResult:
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
    arx = fit_arx(log, T, d, fallback=False)
    if not arx.physical:
        raise FitError(f"the worksheet's ARX model at T={T}, d={d} is not physical ({arx.problem}), so it has "
                       "no time constants to tune on (fix: choose other T/d, or use hotrod arx --auto)")
    sec = arx.seconds_per_unit
    update, step = _update_period(arx.sample_period * sec, update)
    tau0, tau1 = (t * sec for t in arx.tau)          # seconds, tau0 < tau1 as in the worksheet
    pid = pole_placement_pid(arx.gain, tau0 / _SECONDS_PER_MINUTE, tau1 / _SECONDS_PER_MINUTE, lam)
    G = arx.gain
    c = _discrete_model(arx.ambient, tau0, tau1, update)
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
    coeffs = dict(A1=c["A1"], A2=c["A2"], B1=G * c["B1u"], B2=G * c["B2u"], C=c["C"], n_samples=n_1s)
    by_delay = {k: worksheet_simulation(cv, pv, delay=k, **coeffs)[1] for k in delays}
    best = min(by_delay, key=by_delay.get)
    return WorksheetResult(arx=arx, lam=float(lam), pid=pid,
                           tau_min=(tau0 / _SECONDS_PER_MINUTE, tau1 / _SECONDS_PER_MINUTE), update=update,
                           Q=c["Q"], R=c["R"], A=c["A"], B=c["B"], B1=G * c["B1u"], B2=G * c["B2u"],
                           B1_unit=c["B1u"], B2_unit=c["B2u"], A1=c["A1"], A2=c["A2"], C=c["C"], n_1s=int(n_1s),
                           ise_1s=by_delay[d_steps], ise_1s_by_delay=by_delay, best_delay_1s=int(best),
                           input_span=float(input_span), rs500_kc=rs500_gain(pid.k, input_span=input_span))


def _update_period(h_s: float, update: float | None) -> tuple:
    """``(update, step)``: the PID update period in seconds (default the sample period ``h_s``) and
    the log samples per update; :class:`OptionError` unless it is a whole multiple of ``h_s``."""
    update = h_s if update is None else float(update)
    step = update / h_s
    if update <= 0 or abs(step - round(step)) > _WHOLE_MULTIPLE_TOLERANCE:
        raise OptionError(f"option --update = {update:g} s must be a positive whole multiple of the log's "
                          f"sample period {h_s:g} s")
    return update, int(round(step))


def _discrete_model(ambient: float, tau0: float, tau1: float, update: float) -> dict:
    r"""The worksheet's ZOH sampling of the two lags (seconds) at the update period (seconds).

    Poles :math:`Q = e^{-T/\tau_0}`, :math:`R = e^{-T/\tau_1}`; numerator terms ``A``, ``B``
    (unit gain ``a b`` removed) and ``B1u = A a b``, ``B2u = B a b``; denominator ``A1``, ``A2``;
    the constant ``C`` of the ambient.
    """
    a, b = 1.0 / tau0, 1.0 / tau1
    Q, R = math.exp(-a * update), math.exp(-b * update)
    A = (b * (1 - Q) - a * (1 - R)) / (a * b * (b - a))
    Bc = (a * Q * (1 - R) - b * R * (1 - Q)) / (a * b * (b - a))
    B1u, B2u = A * a * b, Bc * a * b
    A1, A2 = -(Q + R), Q * R
    C = (1 + A1 + A2) * ambient
    return dict(Q=Q, R=R, A=A, B=Bc, B1u=B1u, B2u=B2u, A1=A1, A2=A2, C=C)
