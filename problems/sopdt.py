"""Generated clean SOPDT problems with known truth (issue 3: calibration and scaling).

Truth is drawn at random but within what a user meets on small heaters and
ovens: gain 1.5-5 °F/%, heater lag tau1 100-300 s, sensor lag tau2 = tau1/r with
r in 2.5-6 (a clear ratio, so the two lags are identifiable), fractional dead
time 5-30 s, ambient 60-90 °F.  The excitation is a staircase with reversals
(levels 10-90 %, moves of at least 12 %), each level held 4 tau1, which is
3-5x the dominant time constant as the identification guidelines ask
(Ljung, *System Identification*, 2nd ed., sec. 13.2).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from problems import Problem, _build
from problems.plant import REVERSAL_LEVELS, VirtualHotRod, simulate_plant, staircase

__all__ = ["random_sopdt_plant", "random_staircase_levels", "sopdt_problem", "sopdt_suite",
           "sopdt_problem_of_length", "write_hotrod_text", "reference_fit"]


def random_sopdt_plant(rng: np.random.Generator, *, noise_sd=0.2, resolution=1.0, sample_period=1.0):
    """A clean :class:`~problems.plant.VirtualHotRod` with plausible random truth."""
    tau1 = float(rng.uniform(100.0, 300.0))
    return VirtualHotRod(
        gain=float(rng.uniform(1.5, 5.0)),
        tau1=tau1,
        tau2=tau1 / float(rng.uniform(2.5, 6.0)),
        dead_time=float(rng.uniform(5.0, 30.0)),
        ambient=float(rng.uniform(60.0, 90.0)),
        noise_sd=float(noise_sd),
        resolution=float(resolution),
        sample_period=float(sample_period),
    )


def random_staircase_levels(rng: np.random.Generator, count: int = 8, low=10.0, high=90.0, min_move=12.0):
    """``count`` CV levels that cover [low, high] in a random order with reversals.

    The first level (the starting CV) is near ``low``; the others are evenly
    spread over the range with a small jitter and shuffled, so the record
    visits low, middle and high levels, moving both up and down; shuffles are
    redrawn until every move is at least ``min_move`` % (and the sequence has
    at least two reversals).
    """
    if count < 3:
        raise ValueError("need at least three levels")
    spacing = (high - low) / (count - 1)
    base = np.linspace(low + spacing, high, count - 1)
    for _ in range(1000):
        jitter = rng.uniform(-0.3, 0.3, count - 1) * spacing
        body = np.clip(base + jitter, low, high)
        levels = np.round(np.concatenate(([low + rng.uniform(0.0, 0.5) * spacing], rng.permutation(body))), 1)
        moves = np.diff(levels)
        reversals = np.count_nonzero(np.diff(np.sign(moves)) != 0)
        if np.abs(moves).min() >= min_move and reversals >= 2:
            return [float(v) for v in levels]
    raise ValueError("could not draw staircase levels with these constraints; lower min_move")


def sopdt_problem(seed: int, *, noise_sd: float = 0.2, resolution: float = 1.0, sample_period: float = 1.0,
                  n: int | None = None, levels=None, hold_factor: float = 4.0, name: str | None = None) -> Problem:
    """A generated SOPDT problem (clean plant, staircase with reversals).

    Parameters
    ----------
    seed : int
        Seeds the truth, the staircase levels and the noise.
    noise_sd, resolution, sample_period : float
        Measurement noise (°F), PV quantisation (°F, 0 = none), sampling (s).
    n : int, optional
        Number of samples; default: a lead of 2 tau1 plus 7 levels of
        ``hold_factor * tau1`` each.
    levels : sequence, optional
        CV levels (the first is the starting CV); default random (see
        :func:`random_staircase_levels`).
    """
    rng = np.random.default_rng([3, int(seed)])
    plant = random_sopdt_plant(rng, noise_sd=noise_sd, resolution=resolution, sample_period=sample_period)
    levels = random_staircase_levels(rng) if levels is None else [float(v) for v in levels]
    hold = max(2, int(round(hold_factor * plant.tau1 / sample_period)))
    lead = max(2, int(round(2.0 * plant.tau1 / sample_period)))
    if n is None:
        n = lead + (len(levels) - 1) * hold
    cv = staircase(int(n), levels, hold, lead=lead)
    q = "whole-unit PV" if resolution == 1.0 else (f"PV step {resolution:g}" if resolution else "unquantised PV")
    return _build(name or f"sopdt-{seed}", plant, cv, rng=rng, excitation="staircase",
                  description=f"clean SOPDT, noise {noise_sd:g} °F, {q}")


def sopdt_suite(count: int = 20, *, seed: int = 0) -> list[Problem]:
    """The calibration set of issue 3: ``count`` SOPDT problems.

    Problem ``i`` has noise 0.1-0.4 °F (evenly spread), whole-unit quantisation
    on even ``i`` and none on odd ``i``, sample period cycling 1, 1.5, 2 s.
    Names ``sopdt-00`` ... ; seeds ``1000 * seed + i``.
    """
    noise = np.linspace(0.1, 0.4, count) if count > 1 else np.array([0.2])
    periods = (1.0, 1.5, 2.0)
    return [
        sopdt_problem(1000 * seed + i, noise_sd=float(round(noise[i], 4)), resolution=1.0 if i % 2 == 0 else 0.0,
                      sample_period=periods[i % 3], name=f"sopdt-{i:02d}")
        for i in range(count)
    ]


def sopdt_problem_of_length(n: int, *, seed: int = 0, sample_period: float = 1.0) -> Problem:
    """An ``n``-sample SOPDT problem for the scaling benchmark (N = 1e3, 1e4, 1e5).

    The default Hot Rod plant (G 3.78, tau1 169.5 s, tau2 45 s, theta 20.3 s,
    Ta 76.2 °F, noise 0.2, whole degrees) driven by the reversal staircase
    ``plant.REVERSAL_LEVELS`` with 700 s holds, cycled to fill ``n`` samples (a
    short ``n`` still contains the first up-step: the lead is 10 % of the record
    or 120 s, whichever is shorter).
    """
    plant = VirtualHotRod(sample_period=sample_period)
    hold = max(2, int(round(700.0 / sample_period)))
    lead = max(1, min(int(round(120.0 / sample_period)), n // 10))
    cv = staircase(int(n), REVERSAL_LEVELS, hold, lead=lead)
    rng = np.random.default_rng([4, int(seed), int(n)])
    return _build(f"sopdt-n{n}", plant, cv, rng=rng, excitation="staircase",
                  description=f"Hot Rod SOPDT, {n} samples (scaling benchmark)")


def write_hotrod_text(path, problem: Problem) -> str:
    """Write ``problem.log`` as a file laid out like the real Hot Rod log; returns the path.

    Tab-separated, a quoted header ``"time" "CO" "PV"`` and two decimals per cell, as
    ``../shared/hotrod/Hotrod.txt`` (so ``hotrod fit`` reads it the same way).  For the
    scaling benchmark and the tests of the reader on long logs: write it into a temporary
    folder, never into the repository.  Two decimals keep the generated record exact: its
    time is whole seconds (or the period's multiples to 0.01 s), its CV levels have one
    decimal and its PV is rounded to whole degrees (``sopdt_problem_of_length``).
    """
    log = problem.log
    table = np.column_stack([log.time, log.cv, log.pv])
    np.savetxt(path, table, fmt="%.2f", delimiter="\t", header='"time"\t"CO"\t"PV"', comments="")
    return str(path)


def reference_fit(log, start=None) -> dict:
    """An independent SOPDT least-squares fit of ``log`` (ZOH input, steady state at the first CV).

    Minimises the simulation error of the plant's exact simulator
    (:func:`problems.plant.simulate_plant`, no noise, no rounding) over gain,
    tau1, tau2, dead_time and ambient with :func:`scipy.optimize.least_squares`
    (trust-region reflective, tolerances 1e-12).  It shares no code with
    :mod:`hotrod_nlp.ident.shooting`, so it is a reference for that fit.  ``start``
    defaults to the Hot Rod plant's values.  Returns ``params`` (dict), ``mse``,
    ``nfev`` and ``success``.  About 0.5-2 s for a few thousand samples.
    """
    names = ("gain", "tau1", "tau2", "dead_time", "ambient")
    base = VirtualHotRod(noise_sd=0.0, resolution=0.0)
    x0 = np.array([(start or {}).get(k, getattr(base, k)) for k in names], dtype=float)
    time, cv, pv = np.asarray(log.time), np.asarray(log.cv), np.asarray(log.pv)

    def residual(x):
        trial = replace(base, gain=x[0], tau1=x[1], tau2=x[2], dead_time=x[3], ambient=x[4])
        return simulate_plant(trial, time, cv)[0] - pv

    sol = least_squares(residual, x0, x_scale=np.maximum(np.abs(x0), 1.0), diff_step=1e-8,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12,
                        bounds=([1e-6, 1e-3, 1e-3, 0.0, -1e3], [1e3, 1e5, 1e5, 1e4, 1e4]))
    return {"params": dict(zip(names, map(float, sol.x))), "mse": float(np.mean(sol.fun**2)),
            "nfev": int(sol.nfev), "success": bool(sol.success)}
