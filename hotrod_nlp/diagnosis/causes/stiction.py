r"""``stiction``: a sticky valve (stick-slip), the two-parameter model of Choudhury, Thornhill & Shah.

The valve position :math:`y` follows the controller output :math:`u` (both in % CV) through a
deadband plus stickband of total width :math:`S` and a slip jump :math:`J` (Choudhury, Thornhill &
Shah, "Modelling valve stiction", *Control Engineering Practice* 13 (2005) 641-658, sec. 3):

* while the valve moves, it lags the CV by the half-band :math:`y = u - \mathrm{sgn}(\dot u)\,(S-J)/2`;
* when the CV stops or reverses, the valve sticks where it is, and the CV at that moment
  :math:`u_s` is remembered;
* a stuck valve moves again once the CV has left :math:`u_s` by more than :math:`S` in the
  opposite direction (a reversal: deadband and stickband) or by more than :math:`J` in the same
  direction (a restart: the stickband only); it then *slips*: it jumps to
  :math:`u - \mathrm{sgn}(\dot u)\,(S-J)/2`, a jump of :math:`J` past where a plain deadband would be.

:math:`J = 0` is the play operator of width :math:`S` (``backlash``); :math:`J = S` a pure stick-slip
with no deadband.  In closed loop the stuck valve lets the integral action wind the CV up while the
PV stays flat, until the valve slips and overshoots: the loop hunts in a limit cycle whose CV-PV
phase plot is a parallelogram.

The model acts on the measured CV alone, so (as for backlash) it is applied exactly to the CV data
(:func:`stiction`) and the SOPDT is fitted to the valve position.  It is non-smooth in :math:`S` and
:math:`J`, so no gradient is used for them: a bounded 1-D search on :math:`S` at a fixed ratio
:math:`J/S`, then on the ratio at that :math:`S`, then on :math:`S` again (coordinate search), each
evaluation re-solving the cached SOPDT NLP warm-started
(:func:`hotrod_nlp.diagnosis.causes.base.fit_cv_transform`).

A *one-way* valve -- one that opens but never closes (a broken return spring, a ratchet, a
positioner that only acts one way) -- is the extreme case the explanation names: its position is
the running maximum of the CV (:func:`one_way`), the PV never answers a falling CV, and the
stiction fit runs :math:`S` to the top of its range.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hotrod_nlp.diagnosis.bounded import bounded_minimum
from hotrod_nlp.diagnosis.causes.base import (CV_TRANSFORM_MAX_FRACTION, NO_OPTIONS, Cause, fit_cv_transform,
                                              register)
from hotrod_nlp.ident.models import SOPDT, Parameter
from hotrod_nlp.ident.shooting import fit

__all__ = ["stiction", "one_way", "reversal_count", "BAND", "JUMP", "CAUSE", "TRIAL_JUMP_RATIO",
           "MIN_REVERSALS"]

BAND = Parameter("stiction_band", "cv", lower=0.0,
                 description="deadband plus stickband S of a sticky valve (Choudhury et al. 2005)")
JUMP = Parameter("stiction_jump", "cv", lower=0.0, description="slip jump J of a sticky valve, 0 <= J <= S")
#: The slip jump as a fraction of S where the ranking and the first search on S hold it.
TRIAL_JUMP_RATIO = 0.5
#: Trial bands of the ranking, as multiples of 3 % of the CV span (as backlash's).
TRIAL_MULTIPLES = (1.0, 2.0, 3.5, 5.0)
#: Tolerance of the search on the ratio J/S.
RATIO_XATOL = 0.05
#: The cause is considered only on a record whose CV reverses at least this often: S and J are told
#: apart (from each other and from a play) by what the valve does at reversals and restarts, and a
#: hunting loop reverses every half period; a step or staircase test has a few reversals at most.
MIN_REVERSALS = 20
#: A CV difference larger than this is a move (smaller ones are a CV that holds: the valve sticks).
MOVE_TOLERANCE = 1e-9


def stiction(cv, band: float, jump: float | None = None) -> np.ndarray:
    """The valve position of the stick-slip model (module docstring) for the sampled, held CV ``cv``.

    ``jump`` defaults to :data:`TRIAL_JUMP_RATIO` x ``band`` and is clipped into [0, band].  The valve
    starts stuck at the first CV with no remembered direction, so its first move must overcome the
    whole band S.
    """
    u = np.asarray(cv, dtype=float)
    s = max(float(band), 0.0)
    j = min(max(TRIAL_JUMP_RATIO * s if jump is None else float(jump), 0.0), s)
    lag = 0.5 * (s - j)
    out = np.empty_like(u)
    if not u.size:
        return out
    y = stuck_at = float(u[0])
    stuck, direction = True, 0.0
    out[0] = y
    for k in range(1, u.size):
        move = u[k] - u[k - 1]
        sense = 0.0 if abs(move) <= MOVE_TOLERANCE else math.copysign(1.0, move)
        if sense == 0.0 or (not stuck and sense != direction):
            # the CV stops or reverses: the valve sticks where it is
            if not stuck:
                stuck, stuck_at = True, float(u[k - 1])
            if sense == 0.0:
                out[k] = y
                continue
        if stuck:
            needed = j if sense == direction else s  # a restart needs J, a reversal S
            if sense * (u[k] - stuck_at) > needed:  # beyond the stuck point, in the direction of the move
                stuck, direction = False, sense
                y = u[k] - sense * lag
        else:
            y = u[k] - sense * lag
        out[k] = y
    return out


def one_way(cv) -> np.ndarray:
    """The position of a one-way valve that opens but never closes: the running maximum of the CV."""
    return np.maximum.accumulate(np.asarray(cv, dtype=float))


def reversal_count(cv) -> int:
    """How often the CV's direction of motion changes (holds in between do not count)."""
    du = np.diff(np.asarray(cv, dtype=float))
    signs = np.sign(du[np.abs(du) > MOVE_TOLERANCE])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def _trials(bp, cv, duration):
    lo, hi = float(np.min(cv)), float(np.max(cv))
    return [0.03 * (hi - lo) * f for f in TRIAL_MULTIPLES] if hi > lo else []


def _fit(cause, log, start, weights, progress, stderr=True, options=None):
    """Coordinate search on (S, J/S) (module docstring); returns ``(fit_result, params, stderr)``."""
    options = options or NO_OPTIONS
    cv = np.asarray(log.cv, float)
    span = float(np.ptp(cv)) or 1.0

    def at_ratio(ratio):
        return replace(cause, cv_transform=lambda u, band: stiction(u, band, ratio * band))

    ratio = TRIAL_JUMP_RATIO
    r, params, errors = fit_cv_transform(at_ratio(ratio), log, start, weights, progress, stderr=False,
                                         options=options)
    band = params[BAND.name]
    if band > 0 and r.success:
        fits = {}

        def cost(x):
            # the SOPDT re-solved at the band found, with the jump at x S, warm from the band's fit
            x = float(round(x, 4))
            if x not in fits:
                if progress:
                    progress(f"fitting stiction: jump {x:.2f} of the band {band:.3g}")
                fits[x] = fit(options.log_for(log, stiction(cv, band, x * band)), cause.model, start=params,
                              weights=weights, warm=r, search_delay=False, **options.kwargs())
            return fits[x].mse if fits[x].success else float("inf")

        best_x = bounded_minimum(cost, 0.0, 1.0, RATIO_XATOL)
        if cost(best_x) < r.mse:
            ratio = float(round(best_x, 4))
            r, params, errors = fit_cv_transform(at_ratio(ratio), log, dict(fits[ratio].params), weights, progress,
                                                 bounds=(0.0, CV_TRANSFORM_MAX_FRACTION * span), stderr=stderr,
                                                 options=options)
        elif stderr:
            r, params, errors = fit_cv_transform(at_ratio(ratio), log, params, weights, progress, stderr=True,
                                                 options=options)
    band = params[BAND.name]
    return r, {**params, JUMP.name: ratio * band}, {**errors, JUMP.name: ratio * errors.get(BAND.name, math.nan)}


def _transform(cv, band, jump=None):
    return stiction(cv, band, jump)


CAUSE = register(Cause(
    id="stiction",
    model=SOPDT,
    effect=BAND,
    null_effect=lambda bp, cv: 0.0,
    trials=_trials,
    cv_transform=_transform,
    extra_effects=(JUMP,),
    fit_transform=_fit,
    applies=lambda log: reversal_count(log.cv) >= MIN_REVERSALS,
    explanation="a sticky valve (stick-slip) holds still while the CV moves through its band S and then "
                "jumps by J: the PV stays flat while the CV ramps, then moves at once; in automatic the loop "
                "hunts. A one-way valve, which opens but never closes (the PV never answers a falling CV), "
                "is its extreme case",
    experiment="in manual, small CV moves (1-2 % of the loop's own CV range, each held until the PV settles) "
               "up, up again, then down: a sticky valve ignores the first move after each reversal and then "
               "jumps; or a valve-travel (positioner) record beside the CV",
    signature=("reversals", "hunting"),
    needs_reversals=True,
))
