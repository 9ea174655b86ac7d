r"""The virtual hot rod: a heater/sensor plant with dead time, one optional hidden effect.

This simulator is the independent truth for the tests of the fitting and
diagnosis code, so it deliberately shares no code with
:mod:`hotrod_nlp.ident.models` or :mod:`hotrod_nlp.ident.shooting`: it integrates with
SciPy, exactly.

Physics (states in absolute °F, CV ``u`` in %, held between samples)::

    actuator  w = A(u)                                   (identity unless an effect changes it)
    heater    x1' = (G w(t - theta) + Ta(t) - x1 - L(x1)) / tau1
    sensor    x2' = (x1 - x2) / tau2
    [well     x3' = (x2 - x3) / tau3]                     (effect ``extra_lag``)
    PV = last state + N(0, noise_sd^2), rounded to ``resolution`` (0 = no rounding)

The dead time ``theta`` is real-valued: the delayed input switches at
``t_k + theta``, generally inside a sample interval.  Before the record starts
the plant is at steady state at the first CV (the input history is constant).

Exactly one hidden effect at a time (``effect=None`` is the clean SOPDT):

=====================  =================  ==================================================
effect                 parameter          what it does
=====================  =================  ==================================================
``extra_lag``          ``tau3`` (s)       a third lag, PV = x3 (thermowell)
``nonlinear_loss``     ``loss_quadratic`` L(x1) = loss_quadratic (x1 - Ta)^2  (1/°F)
``input_nonlinearity`` ``cv_exponent``    A(u) = 100 (u/100)^cv_exponent
``backlash``           ``backlash_width`` play operator of width b on the CV (%)
``saturation``         ``cv_saturation``  A(u) = min(u, cv_saturation) (%)
``ambient_drift``      ``ambient_rate``   Ta(t) = Ta + ambient_rate (t - t0) (°F/s)
``asymmetric_dynamics`` ``tau1_cool``     heater lag tau1_cool while cooling (G w + Ta < x1)
=====================  =================  ==================================================

Integration.  Between consecutive *events* (sample instants and the instants
``t_k + theta`` where the delayed input switches) the input is constant.
Every effect except ``nonlinear_loss`` is then an affine ODE on each segment,
integrated exactly by the matrix exponential of the augmented matrix
``[[F, B], [0, 0]]`` (Van Loan 1978).  ``asymmetric_dynamics`` is affine per
segment too: with constant input, x1 relaxes monotonically towards its target
and never crosses it, so the heating/cooling mode fixed at the segment start
holds for the whole segment.  ``ambient_drift`` carries Ta(t) as an extra state
with constant slope.  ``nonlinear_loss`` is integrated by
:func:`scipy.integrate.solve_ivp` (DOP853, rtol 1e-11) piecewise between input
switches, evaluated at the sample times.

References: Van Loan, "Computing integrals involving the matrix exponential",
IEEE TAC 23 (1978); Seborg, Edgar & Mellichamp, *Process Dynamics and Control*,
ch. 5-6 (lags in series, dead time); Tao & Kokotović, *Adaptive Control of
Systems with Actuator and Sensor Nonlinearities* (1996), ch. 2 (the backlash /
play operator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.integrate import solve_ivp

from hotrod_nlp.io import log_from_arrays

__all__ = [
    "EFFECTS",
    "EFFECT_PARAMETER",
    "VirtualHotRod",
    "simulate_plant",
    "simulate_log",
    "plant_truth",
    "actuator_output",
    "steady_state",
    "step",
    "staircase",
    "prbs",
    "demo_plant",
    "demo_log",
    "demo_step_log",
]

#: Hidden effect id -> the name of its magnitude parameter (the cause ids of the diagnosis).
EFFECT_PARAMETER = {
    "extra_lag": "tau3",
    "nonlinear_loss": "loss_quadratic",
    "input_nonlinearity": "cv_exponent",
    "backlash": "backlash_width",
    "saturation": "cv_saturation",
    "ambient_drift": "ambient_rate",
    "asymmetric_dynamics": "tau1_cool",
}
#: Every hidden effect id (``"none"`` is the clean SOPDT, ``effect=None``).
EFFECTS = tuple(EFFECT_PARAMETER)


@dataclass(frozen=True)
class VirtualHotRod:
    """A heater/sensor plant with dead time and at most one hidden effect.

    Defaults are what the real Hot Rod log implies (the seed worksheet's ARX
    fit and the continuous-time fit of the same log): gain 3.78 °F/%,
    tau1 = 169.5 s, tau2 = 45.0 s, dead time 20.3 s, ambient 76.2 °F,
    measurement noise 0.2 °F, whole-degree PV, 1 s sampling.

    Attributes
    ----------
    gain : float
        Static gain G (°F per % of actuator output).
    tau1 : float
        Heater lag (s); the heating lag when ``effect == "asymmetric_dynamics"``.
    tau2 : float
        Sensor lag (s).
    dead_time : float
        Transport delay theta (s), real-valued.
    ambient : float
        Ambient temperature Ta at the start of the record (°F).
    noise_sd : float
        Standard deviation of the Gaussian measurement noise (°F), added before rounding.
    resolution : float
        PV quantisation step q (°F); 0 means no rounding.
    sample_period : float
        Default sample period (s) used by :func:`simulate_log` when no time is given.
    effect : str or None
        One of :data:`EFFECTS`, or None (``"none"`` is accepted) for the clean SOPDT.
    tau3, loss_quadratic, cv_exponent, backlash_width, cv_saturation, ambient_rate, tau1_cool : float or None
        The magnitude of the active effect (see the module table); only the
        parameter of the active effect may be set.
    """
    gain: float = 3.78
    tau1: float = 169.5
    tau2: float = 45.0
    dead_time: float = 20.3
    ambient: float = 76.2
    noise_sd: float = 0.2
    resolution: float = 1.0
    sample_period: float = 1.0
    effect: str | None = None
    tau3: float | None = None
    loss_quadratic: float | None = None
    cv_exponent: float | None = None
    backlash_width: float | None = None
    cv_saturation: float | None = None
    ambient_rate: float | None = None
    tau1_cool: float | None = None

    def __post_init__(self):
        if self.effect == "none":
            object.__setattr__(self, "effect", None)
        if self.effect is not None and self.effect not in EFFECT_PARAMETER:
            raise ValueError(f"unknown effect {self.effect!r}; expected one of {', '.join(EFFECTS)} or None")
        for effect, name in EFFECT_PARAMETER.items():
            value = getattr(self, name)
            if effect == self.effect:
                if value is None:
                    raise ValueError(f"effect {effect!r} needs its magnitude {name}=...")
            elif value is not None:
                raise ValueError(f"{name} belongs to effect {effect!r}, but effect is {self.effect!r}")
        for name in ("tau1", "tau2", "sample_period"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.dead_time < 0 or self.noise_sd < 0 or self.resolution < 0:
            raise ValueError("dead_time, noise_sd and resolution must be >= 0")
        positive = {"tau3", "tau1_cool", "cv_exponent", "cv_saturation"}
        if self.effect is not None:
            name = EFFECT_PARAMETER[self.effect]
            if name in positive and not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
            if name in ("backlash_width", "loss_quadratic") and getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")

    @classmethod
    def with_effect(cls, effect: str | None, magnitude: float | None = None, **base) -> "VirtualHotRod":
        """The plant ``cls(**base)`` with ``effect`` of the given magnitude."""
        if effect in (None, "none"):
            return cls(**base)
        return cls(effect=effect, **{EFFECT_PARAMETER[effect]: magnitude}, **base)

    @property
    def effect_id(self) -> str:
        """The cause id of the hidden effect, ``"none"`` for the clean SOPDT."""
        return "none" if self.effect is None else self.effect

    @property
    def magnitude(self) -> float | None:
        """The value of the active effect's parameter (None for the clean SOPDT)."""
        return None if self.effect is None else getattr(self, EFFECT_PARAMETER[self.effect])

    def clean(self) -> "VirtualHotRod":
        """The same plant with the hidden effect removed (the SOPDT it is built on)."""
        fields = {name: None for name in EFFECT_PARAMETER.values()}
        return replace(self, effect=None, **fields)

    def truth(self, sample_period: float | None = None) -> dict:
        """The ground truth: see :func:`plant_truth`."""
        return plant_truth(self, sample_period)


def plant_truth(plant: VirtualHotRod, sample_period: float | None = None) -> dict:
    """Ground-truth dictionary of a plant.

    Keys: ``gain``, ``tau1``, ``tau2``, ``dead_time``, ``ambient``, ``effect``
    (a cause id: one of :data:`EFFECTS` or ``"none"``), ``noise_sd``,
    ``resolution``, ``sample_period`` -- plus the active effect's parameter
    under its exact name (e.g. ``tau3``), only for that effect.
    """
    truth = {
        "gain": float(plant.gain),
        "tau1": float(plant.tau1),
        "tau2": float(plant.tau2),
        "dead_time": float(plant.dead_time),
        "ambient": float(plant.ambient),
        "effect": plant.effect_id,
        "noise_sd": float(plant.noise_sd),
        "resolution": float(plant.resolution),
        "sample_period": float(plant.sample_period if sample_period is None else sample_period),
    }
    if plant.effect is not None:
        truth[EFFECT_PARAMETER[plant.effect]] = float(plant.magnitude)
    return truth


# ----------------------------------------------------------------------------- actuator


def actuator_output(plant: VirtualHotRod, cv) -> np.ndarray:
    """The actuator output w = A(u) for a sampled CV sequence (held between samples).

    Static curves act sample by sample.  The backlash (play) operator of width
    b has memory: w_k = u_k - b/2 if u_k > w_{k-1} + b/2, u_k + b/2 if
    u_k < w_{k-1} - b/2, else w_{k-1}; it starts at w_{-1} = u_0 (the plant has
    rested at the first CV with the play centred).  Since u is piecewise
    constant, so is w, and the operator is exact on the samples.
    """
    u = np.asarray(cv, dtype=float)
    effect = plant.effect
    if effect == "input_nonlinearity":
        # negative CV has no physical meaning for a heater; clip to keep the power real
        return 100.0 * (np.clip(u, 0.0, None) / 100.0) ** plant.cv_exponent
    if effect == "saturation":
        return np.minimum(u, plant.cv_saturation)
    if effect == "backlash":
        return play_operator(u, plant.backlash_width)
    return u.copy()


def play_operator(cv, width: float) -> np.ndarray:
    """The backlash (play) operator of width ``width`` on a sampled, held CV.

    The output follows the input only once the input has moved ``width / 2`` beyond it:
    ``w = u - b/2`` when ``u > w + b/2``, ``w = u + b/2`` when ``u < w - b/2``, else ``w``
    holds; it starts at the first CV.  Exact on the samples because the CV is held between
    them.  (The diagnosis' backlash extension applies this same operator to the data.)
    """
    u = np.asarray(cv, dtype=float)
    half = 0.5 * max(float(width), 0.0)
    w = np.empty_like(u)
    last = float(u[0]) if u.size else 0.0
    for k, value in enumerate(u.tolist()):
        if value > last + half:
            last = value - half
        elif value < last - half:
            last = value + half
        w[k] = last
    return w


def steady_state(plant: VirtualHotRod, w: float, ambient: float | None = None) -> float:
    r"""Steady-state heater (= PV) temperature at a constant actuator output ``w``.

    Linear plants: x = G w + Ta.  With the quadratic loss L = k (x - Ta)^2 the
    rise d = x - Ta solves k d^2 + d = G w, i.e.
    d = (sqrt(1 + 4 k G w) - 1) / (2 k) (the positive root, taken in a
    cancellation-free form).
    """
    ta = plant.ambient if ambient is None else ambient
    drive = plant.gain * w
    if plant.effect == "nonlinear_loss" and plant.loss_quadratic > 0:
        k = plant.loss_quadratic
        disc = 1.0 + 4.0 * k * drive
        if disc < 0:
            raise ValueError("no steady state: drive too negative for the quadratic loss")
        return ta + 2.0 * drive / (1.0 + math.sqrt(disc))
    return ta + drive


# ----------------------------------------------------------------------------- simulation


def _event_grid(time: np.ndarray, dead_time: float):
    """Segment boundaries (samples and delayed switches), which boundary is which
    sample, and the index of the delayed input sample active on each segment."""
    period = float(np.median(np.diff(time))) if time.size > 1 else 1.0
    tol = 1e-9 * period
    switches = time + dead_time
    inner = switches[(switches > time[0] + tol) & (switches < time[-1] - tol)]
    events = np.union1d(time, inner)
    if events.size > 1:
        # merge a switch that coincides with a sample (integer dead time) up to rounding
        keep = np.concatenate(([True], np.diff(events) > tol))
        events = events[keep]
    sample_pos = np.searchsorted(events, time - tol)
    starts = events[:-1]
    active = np.searchsorted(switches, starts + tol, side="right") - 1
    active = np.clip(active, 0, time.size - 1)  # before the first switch: the initial CV
    return events, sample_pos, active, period


def _affine_system(plant: VirtualHotRod, tau1: float):
    """F, B of x' = F x + B [w, 1] for the linear effects (state order x1, x2[, x3][, Ta])."""
    third = plant.effect == "extra_lag"
    drift = plant.effect == "ambient_drift"
    n = 2 + third + drift
    F = np.zeros((n, n))
    B = np.zeros((n, 2))
    F[0, 0] = -1.0 / tau1
    B[0, 0] = plant.gain / tau1
    if drift:
        F[0, n - 1] = 1.0 / tau1  # Ta(t) is the last state
        B[n - 1, 1] = plant.ambient_rate
    else:
        B[0, 1] = plant.ambient / tau1
    F[1, 0] = 1.0 / plant.tau2
    F[1, 1] = -1.0 / plant.tau2
    if third:
        F[2, 1] = 1.0 / plant.tau3
        F[2, 2] = -1.0 / plant.tau3
    return F, B


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring with a Taylor series.

    ``M`` is scaled by 2^-s so its 1-norm is <= 1/2, the series is summed to
    order 18 (truncation < 0.5^19/19! ~ 1e-23 relative), and the result squared
    s times (Moler & Van Loan, "Nineteen dubious ways to compute the exponential
    of a matrix", SIAM Review 45 (2003), method 3).  Written out with NumPy
    products because scipy.linalg.expm pays a large fixed cost per call on
    3x3..5x5 matrices, and this plant calls it once per distinct segment length.
    """
    norm = float(np.abs(M).sum(axis=0).max())
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    A = M / 2.0**squarings
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 19):
        term = term @ A / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def _discretise(F, B, lengths):
    """Exact ZOH transition (Phi, Gamma) for each segment length (Van Loan's augmented expm)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = F
    M[:n, n:] = B
    out = []
    for h in lengths:
        E = _expm(M * h)
        out.append((E[:n, :n].copy(), E[:n, n:].copy()))
    return out


def _simulate_affine(plant, time, w):
    events, sample_pos, active, period = _event_grid(time, plant.dead_time)
    drift = plant.effect == "ambient_drift"
    x0 = steady_state(plant, w[0])
    n_lag = 3 if plant.effect == "extra_lag" else 2
    z = np.full(n_lag + drift, x0)
    if drift:
        z[-1] = plant.ambient
    lengths = np.diff(events)
    # few distinct segment lengths on a uniform grid: discretise each once
    keys = np.round(lengths / period, 9)
    unique, inverse = np.unique(keys, return_inverse=True)
    unique_lengths = [float(lengths[inverse == i][0]) for i in range(unique.size)]
    modes = [_discretise(*_affine_system(plant, plant.tau1), unique_lengths)]
    asymmetric = plant.effect == "asymmetric_dynamics"
    if asymmetric:
        modes.append(_discretise(*_affine_system(plant, plant.tau1_cool), unique_lengths))
    w_active = w[active]
    # the input part of each step is known in advance: c_i = Gamma_i [w_i, 1]
    phis = [np.stack([phi for phi, _ in mode]) for mode in modes]
    gammas = [np.stack([gamma for _, gamma in mode]) for mode in modes]
    steps = [(g[inverse, :, 0] * w_active[:, None] + g[inverse, :, 1]) for g in gammas]
    states = np.empty((events.size, z.size))
    states[0] = z
    if not asymmetric:
        phi_of, step_of = phis[0][inverse], steps[0]
        for i in range(lengths.size):
            z = phi_of[i] @ z + step_of[i]
            states[i + 1] = z
    else:
        targets = plant.gain * w_active + plant.ambient
        for i in range(lengths.size):
            # cooling: tau1_cool for the whole segment (x1 never crosses its target, see module doc)
            mode = 1 if targets[i] - z[0] < 0 else 0
            z = phis[mode][inverse[i]] @ z + steps[mode][i]
            states[i + 1] = z
    return states[sample_pos, n_lag - 1]


def _rhs(plant: VirtualHotRod):
    """Right-hand side for solve_ivp at a constant actuator output (all effects)."""
    G, ta0, tau2 = plant.gain, plant.ambient, plant.tau2
    effect = plant.effect
    k = plant.loss_quadratic if effect == "nonlinear_loss" else 0.0
    rate = plant.ambient_rate if effect == "ambient_drift" else 0.0
    tau3 = plant.tau3 if effect == "extra_lag" else None
    tau_cool = plant.tau1_cool if effect == "asymmetric_dynamics" else plant.tau1

    def rhs(t, x, w, t0):
        ta = ta0 + rate * (t - t0)
        target = G * w + ta
        tau1 = plant.tau1 if target - x[0] >= 0 else tau_cool
        d1 = (target - x[0] - k * (x[0] - ta) ** 2) / tau1
        d2 = (x[0] - x[1]) / tau2
        if tau3 is None:
            return [d1, d2]
        return [d1, d2, (x[1] - x[2]) / tau3]

    return rhs


def _simulate_ode(plant, time, w, rtol=1e-11):
    """Piecewise solve_ivp between input switches, output at the sample times."""
    period = float(np.median(np.diff(time))) if time.size > 1 else 1.0
    tol = 1e-9 * period
    rhs = _rhs(plant)
    n_lag = 3 if plant.effect == "extra_lag" else 2
    x = np.full(n_lag, steady_state(plant, w[0]))
    scale = max(1.0, float(np.max(np.abs(x))))
    # switch instants of the delayed input where its value actually changes
    change = np.flatnonzero(np.diff(w) != 0) + 1
    switch_times = time[change] + plant.dead_time
    switch_vals = w[change]
    inside = (switch_times > time[0] + tol) & (switch_times < time[-1] - tol)
    bounds = np.concatenate(([time[0]], switch_times[inside], [time[-1]]))
    values = np.concatenate(([w[0]], switch_vals[inside]))
    # values before the first in-record switch: w[0] unless a switch happened before t0
    before = switch_times <= time[0] + tol
    if before.any():
        values[0] = switch_vals[before][-1]
    pv = np.empty(time.size)
    pv[0] = x[-1]
    for a, b, value in zip(bounds[:-1], bounds[1:], values):
        if b - a <= tol:
            continue
        lo = np.searchsorted(time, a + tol, side="left")
        hi = np.searchsorted(time, b + tol, side="right")
        t_eval = time[lo:hi]
        if t_eval.size == 0 or abs(t_eval[-1] - b) > tol:
            t_eval = np.append(t_eval, b)
        t_eval = np.clip(t_eval, a, b)
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", t_eval=t_eval, args=(float(value), time[0]),
                        rtol=rtol, atol=rtol * scale)
        if not sol.success:
            raise RuntimeError(f"plant integration failed on [{a}, {b}]: {sol.message}")
        count = hi - lo
        pv[lo:hi] = sol.y[-1, :count]
        x = sol.y[:, -1]
    return pv


def simulate_plant(plant: VirtualHotRod, time, cv, *, rng=None, method: str = "auto"):
    """Simulate the plant on a sampled CV held between samples (ZOH).

    Parameters
    ----------
    plant : VirtualHotRod
    time : array_like
        Strictly increasing sample instants (s).
    cv : array_like
        Controller output (%) at those instants, held until the next sample.
    rng : numpy.random.Generator or int or None
        Noise source; an int seeds a new generator; None means seed 0, so
        every call is deterministic.
    method : {"auto", "expm", "ode"}
        ``auto``: exact matrix exponential for the affine effects, solve_ivp
        (DOP853) for ``nonlinear_loss``.  ``ode`` forces solve_ivp (used to
        cross-check the two integrators).

    Returns
    -------
    pv_true : ndarray
        The noise-free PV (the last state) at the sample instants.
    pv_measured : ndarray
        ``pv_true`` plus N(0, noise_sd^2) noise, rounded half-up to multiples of
        ``resolution`` (unless it is 0).
    """
    time = np.asarray(time, dtype=float)
    cv = np.asarray(cv, dtype=float)
    if time.ndim != 1 or time.shape != cv.shape or time.size < 2:
        raise ValueError("time and cv must be 1-D arrays of the same length (>= 2)")
    if not np.all(np.diff(time) > 0):
        raise ValueError("time must be strictly increasing")
    if not np.all(np.isfinite(cv)):
        raise ValueError("cv must be finite")
    w = actuator_output(plant, cv)
    if method == "auto":
        method = "ode" if plant.effect == "nonlinear_loss" else "expm"
    if method == "expm":
        if plant.effect == "nonlinear_loss":
            raise ValueError("nonlinear_loss is not affine: use method='ode'")
        pv_true = _simulate_affine(plant, time, w)
    elif method == "ode":
        pv_true = _simulate_ode(plant, time, w)
    else:
        raise ValueError(f"method must be 'auto', 'expm' or 'ode', not {method!r}")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)
    pv = pv_true + plant.noise_sd * rng.standard_normal(time.size)
    if plant.resolution > 0:
        pv = plant.resolution * np.floor(pv / plant.resolution + 0.5)
    return pv_true, pv


def simulate_log(plant: VirtualHotRod, cv, *, time=None, rng=None, source: str = "virtual hot rod"):
    """Simulate a trend log: returns ``(log, truth)``.

    ``log`` is a :class:`hotrod_nlp.io.Log` (columns ``time``, ``CO``, ``PV``;
    units s, %, °F); ``truth`` is :func:`plant_truth` with the log's sample period.
    ``time`` defaults to ``arange(len(cv)) * plant.sample_period``.
    """
    cv = np.asarray(cv, dtype=float)
    if time is None:
        time = np.arange(cv.size) * plant.sample_period
    time = np.asarray(time, dtype=float)
    _, pv = simulate_plant(plant, time, cv, rng=rng)
    log = log_from_arrays(time, cv, pv, names=("time", "CO", "PV"),
                          units={"time": "s", "cv": "%", "pv": "°F"}, source=source)
    return log, plant_truth(plant, float(np.median(np.diff(time))))


# ----------------------------------------------------------------------------- excitation


def step(n: int, low: float = 10.0, high: float = 80.0, at: int = 86) -> np.ndarray:
    """A single step: ``low`` for samples ``0 .. at-1``, then ``high`` (the Hot Rod test: 10 -> 80 % at 86)."""
    if not 0 <= at <= n:
        raise ValueError("step: need 0 <= at <= n")
    cv = np.full(n, float(low))
    cv[at:] = high
    return cv


#: A staircase that moves up and down at several levels (reversals), for the Hot Rod's 10-80 % range.
REVERSAL_LEVELS = (10.0, 45.0, 80.0, 60.0, 30.0, 70.0, 20.0, 55.0)


def staircase(n: int, levels=REVERSAL_LEVELS, hold=700, *, lead: int = 120) -> np.ndarray:
    """A staircase with reversals.

    ``levels[0]`` for the first ``lead`` samples, then ``levels[1]``,
    ``levels[2]``, ... each for ``hold`` samples (a scalar or one per level),
    cycling through ``levels[1:]`` until ``n`` samples.  Choose ``hold`` of
    about 3-5 times the dominant time constant in samples (the default 700
    samples is ~4 tau1 of the Hot Rod at 1 s) and levels that go both up and
    down, so level-dependent gain, direction-dependent dynamics and backlash
    all show.
    """
    levels = [float(v) for v in levels]
    if len(levels) < 2:
        raise ValueError("staircase: need at least two levels")
    holds = np.broadcast_to(np.asarray(hold, dtype=int), (len(levels),))
    if np.any(holds <= 0):
        raise ValueError("staircase: hold must be positive")
    cv = np.empty(n)
    pos = min(lead, n)
    cv[:pos] = levels[0]
    k = 1
    while pos < n:
        length = int(holds[k])
        cv[pos:pos + length] = levels[k]
        pos += length
        k = k + 1 if k + 1 < len(levels) else 1
    return cv


# taps of maximal-length Fibonacci LFSRs (x^n + x^m + 1), e.g. Xilinx XAPP052
_LFSR_TAPS = {5: 3, 6: 5, 7: 6, 9: 5, 10: 7, 11: 9, 15: 14, 17: 14, 18: 11, 20: 17}


def prbs(n: int, low: float = 20.0, high: float = 70.0, min_hold: int = 60, seed: int = 0,
         *, lead: int = 120) -> np.ndarray:
    """A pseudo-random binary sequence between ``low`` and ``high``.

    A maximal-length LFSR sequence, each bit held ``min_hold`` samples, started
    from a seeded non-zero register; the first ``lead`` samples sit at ``low``
    so the record starts near steady state.  Set ``min_hold`` to about the
    dominant time constant to excite both lags (PRBS design rule: the clock
    period ~ the fastest time constant of interest, the period ~ several times
    the slowest).
    """
    if min_hold <= 0:
        raise ValueError("prbs: min_hold must be positive")
    bits_needed = max(1, -(-(n - lead) // min_hold))
    order = next((o for o in sorted(_LFSR_TAPS) if 2**o - 1 >= bits_needed), max(_LFSR_TAPS))
    tap = _LFSR_TAPS[order]
    rng = np.random.default_rng(seed)
    state = int(rng.integers(1, 2**order))
    bits = np.empty(bits_needed, dtype=bool)
    for i in range(bits_needed):
        bits[i] = state & 1
        feedback = ((state >> (order - 1)) ^ (state >> (tap - 1))) & 1
        state = ((state << 1) | feedback) & (2**order - 1)
    cv = np.full(n, float(low))
    body = np.repeat(np.where(bits, high, low), min_hold)[: max(0, n - lead)]
    cv[lead:lead + body.size] = body
    return cv


# ----------------------------------------------------------------------------- demo


def demo_plant() -> VirtualHotRod:
    """The plant behind ``hotrod demo``: the Hot Rod with a quadratic heat loss.

    ``loss_quadratic = 6e-4 /°F`` (radiation-like loss growing with the
    temperature rise), and the gain raised so the steady state at 80 % is the
    real rod's 378 °F: G = (d + k d^2)/80 with d = 378 - 76.2.  The loss makes
    the static curve concave (the rod settles ~8 °F above a straight line
    through its 10 % and 80 % levels at 40 %) and the effective lag faster
    when hot -- what the diagnosis should name ``nonlinear_loss``.
    """
    k = 6e-4
    rise = 378.0 - 76.2
    return VirtualHotRod(gain=(rise + k * rise**2) / 80.0, effect="nonlinear_loss", loss_quadratic=k)


def demo_log(seed: int = 0):
    """The log ``hotrod demo`` runs on: ``(log, truth)``.

    A deterministic 1.5 h staircase at 1 s (5400 samples; levels 10, 80, 40,
    65, 25, 55, 80, 30 % with 700 s holds, up and down moves), whole-degree PV,
    noise 0.2 °F, from :func:`demo_plant` (hidden effect ``nonlinear_loss``).
    """
    plant = demo_plant()
    cv = staircase(5400, levels=(10.0, 80.0, 40.0, 65.0, 25.0, 55.0, 80.0, 30.0), hold=700, lead=120)
    return simulate_log(plant, cv, rng=np.random.default_rng(seed), source="virtual hot rod (demo)")


def demo_step_log(seed: int = 0):
    """A Hot-Rod-like step test on the clean SOPDT plant: ``(log, truth)``.

    1318 samples at 1 s, CV 10 -> 80 % at t = 86 s, whole-degree PV -- the
    shape of the real Hotrod.txt, for the seed (ARX) pipeline.
    """
    plant = VirtualHotRod()
    return simulate_log(plant, step(1318, 10.0, 80.0, 86), rng=np.random.default_rng(seed),
                        source="virtual hot rod (step test)")
