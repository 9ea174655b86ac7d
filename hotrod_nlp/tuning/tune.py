r"""PID tuning on an identified model.

Pole placement (the seed worksheet): for the SOPDT model without dead time
:math:`G/((\tau_0 s+1)(\tau_1 s+1))` and an ideal PID
:math:`K(1 + 1/(\tau_i s) + \tau_d s)`, placing the three closed-loop poles at
:math:`-1/\lambda` gives

.. math::

    K = \frac{3\tau_0\tau_1 - \lambda^2}{\lambda^2 G},\quad
    \tau_i = \frac{3\lambda\tau_0\tau_1 - \lambda^3}{\tau_0\tau_1},\quad
    \tau_d = \lambda\,\frac{-3\tau_0\tau_1 + \lambda\tau_0 + \lambda\tau_1}{-3\tau_0\tau_1 + \lambda^2}.

Valid while :math:`K > 0` (:math:`\lambda^2 < 3\tau_0\tau_1`) and
:math:`\tau_d \ge 0` (:math:`\lambda \le 3\tau_0\tau_1/(\tau_0+\tau_1)`).
Source: P. Nachtwey, "Calculate System ID for Ron Beaufort's 'Hot Rod'",
2004-10-02 (the seed worksheet).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from hotrod_nlp.errors import OptionError

__all__ = [
    "default_targets","PolePlacement", "pole_placement_pid", "pole_placement_lambda_max",
           "PIDSettings", "Candidate", "TuneResult", "tune_lambda", "imc_sopdt_pid", "simc_sopdt_pid",
           "sopdt_view", "CONSTRAINTS"]


@dataclass(frozen=True)
class PolePlacement:
    """PID gains from pole placement; times in the unit of ``tau`` and ``lam``."""

    k: float
    ti: float
    td: float
    lam: float
    lambda_max: float  # largest lambda with td >= 0
    valid: bool        # k > 0 and td >= 0

    def summary(self) -> str:
        flag = "" if self.valid else "  (OUTSIDE the formulas' validity)"
        return f"lambda={self.lam:g}: K={self.k:.6g}, Ti={self.ti:.6g}, Td={self.td:.6g}{flag}"


def pole_placement_lambda_max(tau0: float, tau1: float) -> float:
    """Largest lambda with a non-negative derivative time, 3 tau0 tau1 / (tau0 + tau1)."""
    return 3.0 * tau0 * tau1 / (tau0 + tau1)


def pole_placement_pid(gain: float, tau0: float, tau1: float, lam: float) -> PolePlacement:
    """The worksheet's pole-placement PID (all times in one unit, e.g. minutes)."""
    p = 3.0 * tau0 * tau1
    k = (p - lam**2) / (lam**2 * gain)
    ti = (p * lam - lam**3) / (tau0 * tau1)
    td = lam * (-p + lam * tau0 + lam * tau1) / (-p + lam**2)
    lam_max = pole_placement_lambda_max(tau0, tau1)
    valid = bool(k > 0 and td >= 0 and math.isfinite(k))
    return PolePlacement(k=k, ti=ti, td=td, lam=lam, lambda_max=lam_max, valid=valid)


# ---------------------------------------------------------------------------------------------
# Tuning by optimisation over lambda on the identified model (issue 5)
# ---------------------------------------------------------------------------------------------

#: Constraint names, in the order they are reported.
CONSTRAINTS = ("saturation", "overshoot", "ms", "validity")

_FEASIBLE_TOL = 1e-9


@dataclass(frozen=True)
class PIDSettings:
    """Dependent (ideal/ISA) PID settings: ``kc`` in CV % per PV unit, times in minutes."""

    kc: float
    ti_min: float
    td_min: float

    def to_dict(self) -> dict:
        return {"kc": self.kc, "ti_min": self.ti_min, "td_min": self.td_min}


@dataclass(frozen=True, eq=False)
class Candidate:
    """One PID evaluated on the model: the closed-loop setpoint step, Ms and the constraint margins.

    ``margins[name] <= 0`` means the constraint holds (normalised: fraction of
    the limit); ``violates`` lists the names with a positive margin.
    """

    name: str
    lambda_min: float | None
    pid: PIDSettings
    closed_loop: object  # hotrod_nlp.tuning.closed_loop.ClosedLoopResult
    ms: float
    margins: Mapping[str, float]
    violates: tuple[str, ...]
    objective: float
    extra: Mapping[str, float] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return not self.violates

    def loop_dict(self) -> dict:
        r = self.closed_loop
        return {"iae": r.iae, "overshoot_pct": r.overshoot_pct, "max_cv": r.max_cv, "min_cv": r.min_cv,
                "saturated_s": r.saturated_s, "ms": self.ms, "itae": r.itae, "settling_s": r.settling_time}

    def to_dict(self) -> dict:
        out = {"name": self.name, "lambda_min": self.lambda_min, "pid": self.pid.to_dict(),
               "closed_loop": self.loop_dict(), "violates": list(self.violates)}
        out.update(self.extra)
        return out

    def summary(self) -> str:
        lam = "      -" if self.lambda_min is None else f"{self.lambda_min:7.4f}"
        r = self.closed_loop
        bad = ", ".join(self.violates) or "-"
        return (f"{self.name:<22} {lam} {self.pid.kc:8.4f} {self.pid.ti_min:8.4f} {self.pid.td_min:8.4f} "
                f"{r.iae:10.1f} {r.overshoot_pct:7.2f} {r.max_cv:7.2f} {r.min_cv:7.2f} {r.saturated_s:6.0f} "
                f"{self.ms:6.3f}  {bad}")


_TABLE_HEADER = (f"{'tuning':<22} {'lambda':>7} {'Kc':>8} {'Ti min':>8} {'Td min':>8} {'IAE':>10} "
                 f"{'OS %':>7} {'CVmax':>7} {'CVmin':>7} {'sat':>6} {'Ms':>6}  violates")


@dataclass(frozen=True, eq=False)
class TuneResult:
    """Result of :func:`tune_lambda`.

    ``best`` is the optimised tuning (a :class:`Candidate`), ``baselines`` the
    reference rules evaluated the same way.  ``feasible`` is False when no
    lambda satisfies every constraint (then ``best`` is the least-violating
    lambda and ``active_constraint`` names its worst violation).
    """

    best: Candidate
    active_constraint: str
    feasible: bool
    baselines: tuple[Candidate, ...]
    lambda_max_min: float
    objective: str
    limits: Mapping[str, object]
    setpoint: float
    start_pv: float
    update: float
    time_unit_s: float
    sopdt: Mapping[str, float]
    evaluations: int
    seconds: float
    load_response: object = None  # ClosedLoopResult of the default load step with the optimised PID

    @property
    def lambda_min(self) -> float:
        return self.best.lambda_min

    @property
    def pid(self) -> PIDSettings:
        return self.best.pid

    @property
    def closed_loop(self):
        return self.best.closed_loop

    @property
    def ms(self) -> float:
        return self.best.ms

    def to_dict(self) -> dict:
        return {
            "lambda_min": self.best.lambda_min,
            "pid": self.best.pid.to_dict(),
            "closed_loop": self.best.loop_dict(),
            "active_constraint": self.active_constraint,
            "feasible": self.feasible,
            "lambda_max_min": self.lambda_max_min,
            "objective": self.objective,
            "setpoint": self.setpoint,
            "start_pv": self.start_pv,
            "update_s": self.update * self.time_unit_s,
            "limits": dict(self.limits),
            "sopdt": dict(self.sopdt),
            "baselines": [b.to_dict() for b in self.baselines],
            "load_step": None if self.load_response is None else {
                "size_pct": float(self.load_response.load[-1]), "iae": self.load_response.iae,
                "max_deviation": self.load_response.max_deviation,
                "settling_s": self.load_response.settling_time * self.time_unit_s,
                "max_cv": self.load_response.max_cv, "min_cv": self.load_response.min_cv},
            "evaluations": self.evaluations,
            "seconds": self.seconds,
        }

    def summary(self) -> str:
        status = "" if self.feasible else "  NO lambda satisfies every constraint (least violation shown)"
        lines = [
            f"tune: {self.objective.upper()} of the setpoint step {self.start_pv:g} -> {self.setpoint:g}, "
            f"update {self.update * self.time_unit_s:g} s, CV {self.limits['cv_limits'][0]:g}-"
            f"{self.limits['cv_limits'][1]:g} %",
            f"  lambda = {self.best.lambda_min:.4f} min (valid up to {self.lambda_max_min:.4f}); "
            f"active constraint: {self.active_constraint}{status}",
            "  " + _TABLE_HEADER,
            "  " + self.best.summary(),
        ]
        lines += ["  " + b.summary() for b in self.baselines]
        if self.load_response is not None:
            r = self.load_response
            lines.append(f"  load step {r.load[-1]:g} % at SP {self.setpoint:g}: max deviation {r.max_deviation:.3g}, "
                         f"IAE {r.iae:.4g}, settling {r.settling_time * self.time_unit_s:.4g} s")
        lines.append(f"  ({self.evaluations} closed-loop simulations, {self.seconds:.2f} s)")
        return "\n".join(lines)


def sopdt_view(plant, at_pv: float) -> tuple[float, float, float]:
    """``(gain, tau1, tau2)`` used by the tuning rules, in the model's units.

    The model's own ``gain``, ``tau1``, ``tau2`` parameters when it has them
    (SOPDT and its extensions); otherwise the linearisation at ``at_pv``:
    static gain :math:`-c^T A^{-1} b` and the two slowest time constants
    :math:`-1/\\mathrm{Re}\\,\\lambda_i(A)`.
    """
    p = plant.params
    if all(name in plant.model.parameter_names for name in ("gain", "tau1", "tau2")):
        return float(p["gain"]), float(p["tau1"]), float(p["tau2"])
    x, u = plant.steady_state(at_pv)
    A, B, C = plant.linearize(x, u)
    gain = float(-C @ np.linalg.solve(A, B))
    taus = sorted((-1.0 / ev.real for ev in np.linalg.eigvals(A) if ev.real < 0), reverse=True)
    if len(taus) < 2:
        raise OptionError(f"model {plant.model.name}: the pole-placement rules need at least two lags")
    return gain, float(taus[0]), float(taus[1])


def imc_sopdt_pid(gain: float, tau1: float, tau2: float, dead_time: float) -> tuple[float, float, float, float]:
    r"""IMC-style rule of the common SOPDT tuning script (ideal form; any one time unit).

    .. math::

        t_c = \max(0.1\max(\tau_1,\tau_2),\ 0.8\theta),\quad
        K_c = \frac{\tau_1+\tau_2}{G(t_c+\theta)},\quad T_i = \tau_1+\tau_2,\quad
        T_d = \frac{\tau_1\tau_2}{\tau_1+\tau_2}.

    Returns ``(kc, ti, td, tc)``.
    """
    tc = max(0.1 * max(tau1, tau2), 0.8 * dead_time)
    kc = (tau1 + tau2) / (gain * (tc + dead_time))
    return kc, tau1 + tau2, tau1 * tau2 / (tau1 + tau2), tc


def simc_sopdt_pid(gain: float, tau1: float, tau2: float, dead_time: float,
                   tc: float | None = None) -> tuple[float, float, float, float]:
    r"""SIMC rule for SOPDT (Skogestad, J. Process Control 13 (2003) 291-309, table 1), as ideal PID.

    Series (interacting) form with :math:`\tau_1 \ge \tau_2` and the "tight"
    choice :math:`t_c = \theta` (when :math:`\theta = 0`,
    :math:`t_c = 0.1\tau_1`):

    .. math::

        K_c' = \frac{\tau_1}{G(t_c+\theta)},\quad T_i' = \min(\tau_1, 4(t_c+\theta)),\quad T_d' = \tau_2,

    converted to ideal form by :func:`hotrod_nlp.tuning.plc.series_to_ideal`.
    Returns ``(kc, ti, td, tc)``.
    """
    from hotrod_nlp.tuning.plc import series_to_ideal

    t1, t2 = max(tau1, tau2), min(tau1, tau2)
    if tc is None:
        tc = dead_time if dead_time > 0 else 0.1 * t1
    kc_s = t1 / (gain * (tc + dead_time))
    ti_s = min(t1, 4.0 * (tc + dead_time))
    kc, ti, td = series_to_ideal(kc_s, ti_s, t2)
    return kc, ti, td, tc


def tune_lambda(model, params: Mapping[str, float], *, setpoint: float, start_pv: float | None = None,
                cv_limits: tuple[float, float] = (0.0, 100.0), update: float = 1.0, objective: str = "iae",
                max_overshoot_pct: float = 5.0, max_saturated_s: float = 0.0, ms_max: float = 1.7,
                time_unit_s: float = 1.0, duration: float | None = None, pv_quantum: float | None = None,
                derivative_filter: float = 0.0, anti_windup: str = "conditional", grid_points: int = 41,
                lambda_lower_ratio: float = 0.02, rtol: float = 1e-5, method: str | None = None,
                baselines: bool = True) -> TuneResult:
    r"""Choose the worksheet's pole-placement lambda by optimisation on the identified model.

    For each :math:`\lambda` the worksheet's formulas
    (:func:`pole_placement_pid`, on the model's gain, :math:`\tau_1,\tau_2` in
    minutes) give :math:`K_c, T_i, T_d`; the loop is simulated for the setpoint
    step ``start_pv -> setpoint`` (:mod:`hotrod_nlp.tuning.closed_loop`) and the
    objective (IAE, or ITAE) minimised over
    :math:`\lambda \in [\text{ratio}\,\lambda_{max}, \lambda_{max}]` subject to

    * **saturation**: time with the CV clamped :math:`\le` ``max_saturated_s``
      (with the default 0, the continuous margin
      :math:`\max(v_{max} - u_{hi}, u_{lo} - v_{min})` of the unclamped output is used),
    * **overshoot** :math:`\le` ``max_overshoot_pct``,
    * **ms**: :math:`M_s \le` ``ms_max`` with the true dead time,
    * **validity**: :math:`K_c > 0,\ T_d \ge 0`, i.e. :math:`\lambda \le \lambda_{max}`.

    Method: a log-spaced grid of ``grid_points`` lambdas brackets the best
    feasible point; when its smaller neighbour is infeasible the feasibility
    boundary is located by bisection (relative tolerance ``rtol``), and the
    interior is refined by a bounded Brent search on the objective
    (infeasible points penalised).  ``active_constraint`` is the constraint
    violated just below the returned lambda ("none" for an interior optimum,
    "validity" at :math:`\lambda_{max}`).

    Parameters are in the model's time unit except ``update`` and
    ``max_saturated_s``, which are in seconds, like ``time_unit_s`` (seconds
    per model time unit).  Returns a :class:`TuneResult`.
    """
    import time as _time

    from scipy.optimize import minimize_scalar

    from hotrod_nlp.tuning import closed_loop as cl

    clock = _time.perf_counter()
    if objective not in ("iae", "itae"):
        raise OptionError(f"objective must be 'iae' or 'itae', not {objective!r}")
    lo, hi = (float(v) for v in cv_limits)
    if not lo < hi:
        raise OptionError(f"CV limits must satisfy low < high, got {lo:g} {hi:g}")
    if not (update > 0 and time_unit_s > 0):
        raise OptionError("update period and time unit must be > 0")
    plant = params if isinstance(params, cl.Plant) else cl.compile_plant(model, params)
    upd = update / time_unit_s                       # update period in model time units
    sat_limit = max_saturated_s / time_unit_s
    if start_pv is None:
        raise OptionError("start_pv is required (the initial steady state of the setpoint step)")
    if setpoint == start_pv:
        raise OptionError("setpoint equals the start PV: there is no setpoint step to tune on")
    if duration is None:
        duration = cl.default_duration(plant, setpoint)
    gain, tau1, tau2 = sopdt_view(plant, setpoint)
    if gain == 0 or not (tau1 > 0 and tau2 > 0):
        raise OptionError(f"model {plant.model.name}: need a nonzero gain and two positive lags "
                          f"(gain {gain:g}, tau1 {tau1:g}, tau2 {tau2:g})")
    to_min = time_unit_s / 60.0
    tau1_min, tau2_min = tau1 * to_min, tau2 * to_min
    lam_max = pole_placement_lambda_max(tau1_min, tau2_min)
    sign = 1.0 if gain > 0 else -1.0
    evaluations = [0]

    def evaluate(name, kc, ti_model, td_model, lambda_min=None, valid=True, extra=None):
        pid = cl.PID(kc=kc, ti=ti_model, td=td_model, update=upd, cv_limits=(lo, hi),
                     derivative_filter=derivative_filter, anti_windup=anti_windup, pv_quantum=pv_quantum)
        run = cl.simulate(plant, pid, start_pv=start_pv, setpoint=setpoint, duration=duration,
                          method=method, scenario="setpoint step")
        evaluations[0] += 1
        ms, _ = cl.sensitivity_peak(plant, pid, setpoint)
        if sat_limit <= 0:
            sat = max(run.max_cv_unclamped - hi, lo - run.min_cv_unclamped) / (hi - lo)
        else:
            sat = (run.saturated_s - sat_limit) / max(sat_limit, upd)
        over = run.overshoot_pct if math.isfinite(run.overshoot_pct) else math.inf
        margins = {
            "saturation": sat,
            "overshoot": (over - max_overshoot_pct) / max(max_overshoot_pct, 1.0),
            "ms": (ms - ms_max) / ms_max,
            "validity": 0.0 if valid else 1.0,
        }
        violates = tuple(c for c in CONSTRAINTS if margins[c] > _FEASIBLE_TOL)
        value = run.iae if objective == "iae" else run.itae
        settings = PIDSettings(kc=kc, ti_min=ti_model * to_min, td_min=td_model * to_min)
        return Candidate(name=name, lambda_min=lambda_min, pid=settings, closed_loop=run, ms=ms,
                         margins=margins, violates=violates, objective=value, extra=extra or {})

    cache: dict[float, Candidate] = {}

    def at(lam):
        lam = float(lam)
        if lam not in cache:
            pp = pole_placement_pid(abs(gain), tau1_min, tau2_min, lam)
            cache[lam] = evaluate("optimised lambda", sign * pp.k, pp.ti / to_min, max(pp.td, 0.0) / to_min,
                                  lambda_min=lam, valid=pp.valid or lam == lam_max)
        return cache[lam]

    def worst(c):
        return max(c.margins.values())

    grid = np.geomspace(lambda_lower_ratio * lam_max, lam_max, grid_points)
    grid[-1] = lam_max
    cands = [at(l) for l in grid]
    feasible = [i for i, c in enumerate(cands) if c.feasible]
    if not feasible:
        best = min(cands, key=worst)
        active = max(best.margins, key=best.margins.get)
        ok = False
    else:
        ok = True
        i = min(feasible, key=lambda j: cands[j].objective)
        left = grid[i - 1] if i > 0 else None
        right = grid[i + 1] if i + 1 < grid.size else grid[i]
        boundary = None
        if left is not None and not cands[i - 1].feasible:
            a, b = left, grid[i]                    # a infeasible, b feasible
            while (b - a) / b > rtol:
                mid = math.sqrt(a * b)
                if at(mid).feasible:
                    b = mid
                else:
                    a = mid
            boundary, infeasible_side = b, a
            low_end = b
        else:
            low_end = left if left is not None else grid[i]
        best = cands[i]
        if boundary is not None and at(boundary).objective < best.objective:
            best = at(boundary)

        def penalised(log_lam):
            c = at(math.exp(log_lam))
            return c.objective if c.feasible else c.objective * (2.0 + worst(c)) + 1e12

        if right > low_end:
            res = minimize_scalar(penalised, bounds=(math.log(low_end), math.log(right)), method="bounded",
                                  options={"xatol": rtol})
            c = at(math.exp(res.x))
            if c.feasible and c.objective < best.objective:
                best = c
        lam = best.lambda_min
        if boundary is not None and lam == boundary:
            bad = at(infeasible_side)
            active = max((c for c in CONSTRAINTS if bad.margins[c] > _FEASIBLE_TOL), key=bad.margins.get)
        elif lam >= lam_max * (1.0 - 10 * rtol):
            active = "validity"
        else:
            active = "none"

    refs = []
    if baselines:
        theta = plant.dead_time
        pp = pole_placement_pid(abs(gain), tau1_min, tau2_min, 1.0)
        refs.append(evaluate("worksheet lambda=1 min", sign * pp.k, pp.ti / to_min, max(pp.td, 0.0) / to_min,
                             lambda_min=1.0, valid=pp.valid))
        kc, ti, td, tc = imc_sopdt_pid(abs(gain), tau1, tau2, theta)
        refs.append(evaluate("IMC (SOPDT script)", sign * kc, ti, td, extra={"tc_min": tc * to_min}))
        kc, ti, td, tc = simc_sopdt_pid(abs(gain), tau1, tau2, theta)
        refs.append(evaluate("SIMC (tc = theta)", sign * kc, ti, td, extra={"tc_min": tc * to_min}))

    load = cl.load_step(plant, best.closed_loop.pid, setpoint, duration=duration, method=method)
    return TuneResult(
        load_response=load,
        best=best, active_constraint=active, feasible=ok, baselines=tuple(refs), lambda_max_min=lam_max,
        objective=objective,
        limits={"cv_limits": [lo, hi], "max_overshoot_pct": max_overshoot_pct,
                "max_saturated_s": max_saturated_s, "ms_max": ms_max},
        setpoint=float(setpoint), start_pv=float(start_pv), update=upd, time_unit_s=time_unit_s,
        sopdt={"gain": gain, "tau1_min": tau1_min, "tau2_min": tau2_min, "dead_time_min": plant.dead_time * to_min},
        evaluations=evaluations[0], seconds=_time.perf_counter() - clock)


def default_targets(log) -> tuple[float, float]:
    """``(start_pv, setpoint)``: the initial steady PV (mean before the first CV move) and
    start + half the PV range, rounded to a tenth of the range's decade (114 -> 250 for the Hot Rod)."""
    cv, pv = np.asarray(log.cv), np.asarray(log.pv)
    moved = np.nonzero(np.abs(cv - cv[0]) > 1e-9)[0]
    start = float(np.mean(pv[: max(int(moved[0]) if moved.size else 1, 1)]))
    span = float(np.ptp(pv))
    if span <= 0:
        return start, start
    step = 10.0 ** (math.floor(math.log10(span)) - 1)
    sign = 1.0 if pv[-1] >= start else -1.0
    return start, round((start + sign * span / 2) / step) * step
