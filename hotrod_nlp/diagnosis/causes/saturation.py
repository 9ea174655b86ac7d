r"""``saturation``: an actuator that stops responding above some CV.

:math:`w = \mathrm{smin}(u, s)` with the smooth minimum
:math:`\mathrm{smin}(u,s) = \tfrac12\,(u + s - \sqrt{(u-s)^2 + \varepsilon^2})`, within
:math:`\varepsilon/2` of :math:`\min(u,s)` (``SATURATION_SMOOTHING`` = 0.2 %): the NLP needs a
twice-differentiable expression.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hotrod_nlp.diagnosis.causes.base import Cause, register
from hotrod_nlp.diagnosis.causes.heater_sensor import heater_sensor_extension, lag
from hotrod_nlp.ident.models import Parameter

__all__ = ["SATURATION", "SATURATION_SMOOTHING", "smooth_min", "CAUSE"]

#: Width of the smooth minimum of the saturation (CV units, %).
SATURATION_SMOOTHING = 0.2
#: The fit starts this far below the highest CV (at the top level exactly the gradient would vanish).
START_BELOW_MAX = 1.0
#: Trial levels of the ranking: this many, from 30 % of the CV range up to just below its top.
TRIAL_COUNT = 6

LEVEL = Parameter("cv_saturation", "cv", lower=0.0, upper=200.0, scale=50.0, default=100.0,
                  description="CV above which the actuator stops responding")


def smooth_min(a, b, width=SATURATION_SMOOTHING):
    """Smooth minimum 0.5 (a + b - sqrt((a - b)^2 + width^2)); within width/2 of min(a, b)."""
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + width**2))


def _rhs(x, u, p, t):
    w = smooth_min(u, p["cv_saturation"])
    return [lag(x[0], p["gain"] * w + p["ambient"], p["tau1"]), lag(x[1], x[0], p["tau2"])]


SATURATION = heater_sensor_extension("saturation", LEVEL, _rhs, "SOPDT + actuator saturation (smooth minimum)")


def _trials(bp, cv, duration):
    lo, hi = float(np.min(cv)), float(np.max(cv))
    return list(np.linspace(lo + 0.3 * (hi - lo), hi - START_BELOW_MAX, TRIAL_COUNT))


CAUSE = register(Cause(
    id="saturation",
    model=SATURATION,
    effect=LEVEL,
    null_effect=lambda bp, cv: float(np.max(np.asarray(cv, float))) - START_BELOW_MAX,
    trials=_trials,
    explanation="the actuator stops responding above a CV level",
    experiment="steps that end above and below the suspected saturation level (e.g. 60-70-80-90 %): a saturated "
               "actuator gives no PV change for the CV moves above it",
    signature=("cv_level",),
    static_curve=True,
))
