r"""``backlash``: a play (deadband after reversals) between the CV and the actuator.

A play operator of width :math:`b` passes a CV move only once the CV has moved :math:`b/2`
beyond the actuator's position; after a reversal, part of each move is swallowed.  It has memory
and a hard switch, and a smooth state approximation of it is stiff (the state must track the CV
within a sample) and biased.  Since the operator acts on the *measured* CV only, it is applied
exactly to the CV data (:func:`play`; it starts centred on the first CV) and the plain SOPDT is
fitted to the transformed input, with an outer bounded 1-D search on :math:`b`
(:func:`hotrod_nlp.diagnosis.causes.base.fit_cv_transform`).

Reference: Tao & Kokotović, *Adaptive Control of Systems with Actuator and Sensor
Nonlinearities* (1996), ch. 2 (backlash as a play operator).
"""

from __future__ import annotations

import numpy as np

from hotrod_nlp.diagnosis.causes.base import Cause, register
from hotrod_nlp.ident.models import SOPDT, Parameter

__all__ = ["play", "WIDTH", "CAUSE"]

WIDTH = Parameter("backlash_width", "cv", lower=0.0, description="play (deadband after reversals) on the CV")
#: Trial widths of the ranking, as multiples of 3 % of the CV span.
TRIAL_MULTIPLES = (1.0, 2.0, 3.5, 5.0)


def play(cv, width: float) -> np.ndarray:
    """The play operator of width ``width`` on a sampled, held CV (exact on the samples).

    The actuator position is the CV clamped into the band of half-width ``width / 2`` around the
    previous position: it moves only when the CV pushes the band's edge.
    """
    u = np.asarray(cv, dtype=float)
    half = 0.5 * max(float(width), 0.0)
    out = np.empty_like(u)
    position = float(u[0]) if u.size else 0.0
    for k, value in enumerate(u.tolist()):
        if value - position > half:
            position = value - half
        elif position - value > half:
            position = value + half
        out[k] = position
    return out


def _trials(bp, cv, duration):
    lo, hi = float(np.min(cv)), float(np.max(cv))
    return [0.03 * (hi - lo) * f for f in TRIAL_MULTIPLES] if hi > lo else []


CAUSE = register(Cause(
    id="backlash",
    model=SOPDT,
    effect=WIDTH,
    null_effect=lambda bp, cv: 0.0,
    trials=_trials,
    cv_transform=play,
    explanation="a play in the actuator swallows part of each CV move after a reversal",
    experiment="small moves (3-5 % of CV) right after reversals of direction: a deadband swallows part of each "
               "move after a reversal and none after a move in the same direction",
    signature=("reversals",),
    needs_reversals=True,
))
