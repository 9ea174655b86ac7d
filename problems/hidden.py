"""Virtual-plant logs with exactly one hidden effect (issue 4, item 5).

``hidden_problem(cause, seed)`` builds the Hot-Rod-like heater/sensor plant of
:mod:`problems.plant` (base parameters varied by +-15-20 % around the real
rod), adds the effect ``cause`` with a magnitude a user would meet, drives it
with an excitation that reveals that effect, and returns a
:class:`problems.Problem` whose ``truth`` holds the effect's parameter under
its exact name.

Magnitude ranges (drawn uniformly from the seed unless ``magnitude`` is given):

=======================  ==================  ===================================  ==================================
cause                    parameter           range                                excitations (seed cycles them)
=======================  ==================  ===================================  ==================================
``extra_lag``            ``tau3``            30 - 50 s                             prbs (see below)
``nonlinear_loss``       ``loss_quadratic``  4e-4 - 1e-3 /°F (G rescaled, below)  staircase, random_staircase
``input_nonlinearity``   ``cv_exponent``     0.6 - 0.8 or 1.3 - 1.6 (G rescaled)   staircase, random_staircase
``backlash``             ``backlash_width``  3 - 8 %                               staircase, prbs, random_staircase
``saturation``           ``cv_saturation``   55 - 70 %                             staircase, random_staircase
``ambient_drift``        ``ambient_rate``    +-(8 - 20) °F/h                       staircase, prbs, random_staircase
``asymmetric_dynamics``  ``tau1_cool``       1.5 - 2.5 x tau1                      staircase, prbs, random_staircase
``none``                 --                  --                                    staircase, prbs, random_staircase
=======================  ==================  ===================================  ==================================

Static effects (loss, actuator curve, saturation) cannot show on a two-level
PRBS -- any static curve is affine through two points -- so they get
multi-level staircases only.  For ``nonlinear_loss`` and
``input_nonlinearity`` the gain is rescaled so the steady state at the
highest CV level equals the base linear plant's (the final temperature stays
plausible, as on the real rod); the curvature then shows at the middle levels.
A third lag of this size is nearly invisible on a staircase -- the best SOPDT
refit absorbs it into tau2 and the dead time within ~0.2 °F rms, below the
noise floor -- so ``extra_lag`` gets PRBS excitation (levels and clock drawn
per seed), where the misfit reaches 0.5-0.7 °F rms and ~2 °F peaks.

Records are 1-2 h at 1 or 2 s, noise 0.1-0.3 °F, whole-degree PV by default.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from problems import Problem, _build
from problems.plant import EFFECT_PARAMETER, EFFECTS, VirtualHotRod, prbs, simulate_plant, staircase
from problems.sopdt import random_staircase_levels

__all__ = ["CAUSES", "EXCITATIONS", "hidden_plant", "hidden_excitation", "hidden_problem", "hidden_suite", "sopdt_misfit"]

#: Cause ids, exactly as the diagnosis names them: the virtual plant's hidden effects and ``none``.
CAUSES = EFFECTS + ("none",)

_STATIC = ("nonlinear_loss", "input_nonlinearity", "saturation")
#: Excitation designs each cause is generated with (the seed cycles through them).
EXCITATIONS = {c: (("staircase", "random_staircase") if c in _STATIC else ("staircase", "prbs", "random_staircase"))
               for c in CAUSES}
# a third lag of 30-50 s behind a 45 s sensor hides on a staircase (the best SOPDT refit
# absorbs it into tau2 and the dead time within ~0.2 °F rms, below the noise floor);
# a PRBS clocked near the sensor lag shows it (0.5-0.7 °F rms, up to 2 °F)
EXCITATIONS["extra_lag"] = ("prbs",)

# the reversal staircase: up and down at several levels, small moves (4-6 %) after
# reversals so a backlash of a few % visibly swallows part of them
_LEVELS = (10.0, 45.0, 80.0, 75.0, 40.0, 45.0, 70.0, 25.0, 60.0, 55.0)


def _magnitude(cause: str, rng: np.random.Generator, tau1: float) -> float | None:
    if cause == "extra_lag":
        return float(rng.uniform(30.0, 50.0))
    if cause == "nonlinear_loss":
        return float(rng.uniform(4e-4, 1e-3))
    if cause == "input_nonlinearity":
        return float(rng.uniform(0.6, 0.8) if rng.random() < 0.5 else rng.uniform(1.3, 1.6))
    if cause == "backlash":
        return float(rng.uniform(3.0, 8.0))
    if cause == "saturation":
        return float(rng.uniform(55.0, 70.0))
    if cause == "ambient_drift":
        return float(rng.choice([-1.0, 1.0]) * rng.uniform(8.0, 20.0) / 3600.0)
    if cause == "asymmetric_dynamics":
        return float(tau1 * rng.uniform(1.5, 2.5))
    return None


def hidden_plant(cause: str, seed: int, *, magnitude: float | None = None, noise_sd: float | None = None,
                 resolution: float = 1.0, sample_period: float | None = None, top_cv: float = 80.0):
    """The plant of :func:`hidden_problem` (without simulating it)."""
    if cause not in CAUSES:
        raise ValueError(f"unknown cause {cause!r}; expected one of {', '.join(CAUSES)}")
    rng = np.random.default_rng([5, CAUSES.index(cause), int(seed)])
    base = dict(
        gain=3.78 * float(rng.uniform(0.85, 1.15)),
        tau1=169.5 * float(rng.uniform(0.8, 1.2)),
        tau2=45.0 * float(rng.uniform(0.8, 1.2)),
        dead_time=float(rng.uniform(12.0, 28.0)),
        ambient=float(rng.uniform(65.0, 85.0)),
        noise_sd=float(rng.uniform(0.1, 0.3)) if noise_sd is None else float(noise_sd),
        resolution=float(resolution),
        sample_period=float(rng.choice([1.0, 2.0])) if sample_period is None else float(sample_period),
    )
    drawn = _magnitude(cause, rng, base["tau1"])
    if cause == "none":
        return VirtualHotRod(**base)
    value = drawn if magnitude is None else float(magnitude)
    rise = base["gain"] * top_cv
    if cause == "nonlinear_loss":
        # same final rise at the top CV as the linear rod: k d^2 + d = G' top
        base["gain"] = (rise + value * rise**2) / top_cv
    elif cause == "input_nonlinearity":
        base["gain"] = rise / (100.0 * (top_cv / 100.0) ** value)
    return VirtualHotRod(effect=cause, **{EFFECT_PARAMETER[cause]: value}, **base)


def hidden_excitation(kind: str, n: int, plant, seed: int) -> np.ndarray:
    """CV for a hidden-effect problem: ``staircase`` (the fixed reversal pattern, holds 3.5 tau1),
    ``random_staircase`` (random levels, reversals, holds 3-5 tau1) or ``prbs``
    (levels 15-30 / 65-80 %, clock 0.25-0.45 tau1, drawn from the seed)."""
    period = plant.sample_period
    lead = int(round(240.0 / period))
    if kind == "staircase":
        hold = int(round(3.5 * plant.tau1 / period))
        return staircase(n, _LEVELS, hold, lead=lead)
    if kind == "random_staircase":
        rng = np.random.default_rng([6, int(seed)])
        levels = random_staircase_levels(rng, count=9, low=10.0, high=85.0, min_move=6.0)
        holds = np.round(rng.uniform(3.0, 5.0, len(levels)) * plant.tau1 / period).astype(int)
        return staircase(n, levels, holds, lead=lead)
    if kind == "prbs":
        # levels and clock vary with the seed; a clock of 0.25-0.45 tau1 (about the sensor
        # lag) excites both lags, the usual PRBS design rule
        rng = np.random.default_rng([8, int(seed)])
        low, high = float(rng.uniform(15.0, 30.0)), float(rng.uniform(65.0, 80.0))
        clock = max(2, int(round(rng.uniform(0.25, 0.45) * plant.tau1 / period)))
        return prbs(n, round(low, 1), round(high, 1), clock, seed=int(seed), lead=lead)
    raise ValueError(f"unknown excitation {kind!r}; expected staircase, random_staircase or prbs")


def hidden_problem(cause: str, seed: int, *, magnitude: float | None = None, excitation: str | None = None,
                   noise_sd: float | None = None, resolution: float = 1.0, sample_period: float | None = None,
                   duration: float | None = None, name: str | None = None) -> Problem:
    """A log of the virtual hot rod with the hidden effect ``cause`` (or ``"none"``).

    Parameters
    ----------
    cause : str
        One of :data:`CAUSES`.
    seed : int
        Seeds the base plant, the magnitude, the excitation and the noise.
    magnitude : float, optional
        The effect's parameter (``tau3``, ``loss_quadratic`` ...); default drawn
        from the module's ranges.
    excitation : {"staircase", "random_staircase", "prbs"}, optional
        Default: ``EXCITATIONS[cause][seed % len(...)]``.
    noise_sd, resolution, sample_period, duration : float, optional
        Defaults: noise 0.1-0.3 °F (drawn), whole degrees, 1 or 2 s (drawn),
        duration 1-2 h (drawn; long enough for the staircase's reversals).
    """
    plant = hidden_plant(cause, seed, magnitude=magnitude, noise_sd=noise_sd, resolution=resolution,
                         sample_period=sample_period)
    rng = np.random.default_rng([7, CAUSES.index(cause), int(seed)])
    if excitation is None:
        kinds = EXCITATIONS[cause]
        excitation = kinds[int(seed) % len(kinds)]
    if duration is None:
        duration = float(rng.uniform(3600.0, 7200.0))
        if excitation == "staircase":
            # the fixed pattern needs all its reversals: lead + 9 holds of 3.5 tau1 (< 2 h)
            duration = max(duration, 240.0 + 9 * 3.5 * plant.tau1)
    n = int(round(duration / plant.sample_period))
    cv = hidden_excitation(excitation, n, plant, seed)
    what = "clean SOPDT" if cause == "none" else f"hidden {cause} ({plant.magnitude:.4g})"
    return _build(name or f"hidden-{cause}-{seed}", plant, cv, rng=rng, excitation=excitation,
                  description=f"virtual hot rod, {what}")


def hidden_suite(per_cause: int = 3, *, causes=CAUSES, seed: int = 0) -> list[Problem]:
    """``per_cause`` problems for every cause id: seeds ``seed .. seed + per_cause - 1``,
    so consecutive problems differ in base plant, magnitude and excitation."""
    return [hidden_problem(c, seed + i) for c in causes for i in range(per_cause)]


def sopdt_misfit(problem: Problem, *, max_nfev: int = 60) -> dict:
    """How far the noise-free PV of ``problem`` is from the best clean SOPDT.

    Refits gain, tau1, tau2, dead_time and ambient of the clean plant to
    ``problem.pv_true`` by :func:`scipy.optimize.least_squares` on the plant's
    own exact simulator (started from the base plant's values, with the dead
    time and tau2 widened for a third lag) -- so it measures what no SOPDT can
    explain, independently of the project's fitting code.  Returns ``rms`` and
    ``max`` of the misfit (°F), the ``floor`` sqrt(noise_sd^2 + q^2/12) and
    ``ratio`` = rms^2 / floor^2 (the misfit variance in units of the noise floor)
    and the refitted ``params``.  About 1-10 s per problem: for docs and slow tests.
    """
    plant = problem.plant
    base = plant.clean()
    tau3 = plant.tau3 if plant.effect == "extra_lag" else 0.0
    x0 = np.array([base.gain, base.tau1, base.tau2 + 0.7 * tau3, base.dead_time + 0.4 * tau3, base.ambient])
    time, cv = problem.log.time, problem.log.cv

    def residual(x):
        trial = replace(base, gain=x[0], tau1=x[1], tau2=x[2], dead_time=max(x[3], 0.0), ambient=x[4])
        return simulate_plant(trial, time, cv)[0] - problem.pv_true

    sol = least_squares(residual, x0, x_scale=np.abs(x0), diff_step=1e-6, max_nfev=max_nfev,
                        bounds=([1e-3, 1.0, 0.5, 0.0, -200.0], [100.0, 5000.0, 2000.0, 500.0, 500.0]))
    floor = float(np.sqrt(plant.noise_sd**2 + plant.resolution**2 / 12.0))
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    return {"rms": rms, "max": float(np.max(np.abs(sol.fun))), "floor": floor, "ratio": rms**2 / floor**2,
            "params": dict(zip(("gain", "tau1", "tau2", "dead_time", "ambient"), map(float, sol.x)))}
