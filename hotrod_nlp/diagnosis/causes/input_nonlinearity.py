r"""``input_nonlinearity``: a static actuator curve, power not proportional to the CV.

:math:`w = 100\,(u/100)^\alpha` drives the heater.  Written as
:math:`\exp(\alpha \ln(\max(u, 10^{-3})/100))`: no :math:`0^\alpha` singularity, and the CV is data,
so the ``max`` never cuts through a decision variable.
"""

from __future__ import annotations

import casadi as ca

from hotrod_nlp.diagnosis.causes.base import Cause, register
from hotrod_nlp.diagnosis.causes.heater_sensor import heater_sensor_extension, lag
from hotrod_nlp.ident.models import Parameter

__all__ = ["INPUT_NONLINEARITY", "CAUSE", "actuator_curve"]

#: Smallest CV inside the logarithm of the curve (%).
CURVE_FLOOR = 1e-3

EXPONENT = Parameter("cv_exponent", "1", lower=0.2, upper=5.0, scale=1.0, default=1.0,
                     description="actuator curve w = 100 (u/100)^alpha")


def actuator_curve(u, alpha):
    """100 (u/100)^alpha, smooth in alpha for a CV u that is data."""
    return 100.0 * ca.exp(alpha * ca.log(ca.fmax(u, CURVE_FLOOR) / 100.0))


def _rhs(x, u, p, t):
    w = actuator_curve(u, p["cv_exponent"])
    return [lag(x[0], p["gain"] * w + p["ambient"], p["tau1"]), lag(x[1], x[0], p["tau2"])]


INPUT_NONLINEARITY = heater_sensor_extension("input_nonlinearity", EXPONENT, _rhs,
                                             "SOPDT + static actuator curve (power not proportional to CV)")

CAUSE = register(Cause(
    id="input_nonlinearity",
    model=INPUT_NONLINEARITY,
    effect=EXPONENT,
    null_effect=lambda bp, cv: 1.0,
    trials=lambda bp, cv, duration: [0.6, 0.8, 1.25, 1.6],
    explanation="a static actuator curve makes the gain depend on the CV level",
    experiment="steps at several CV levels (e.g. 20-40-60-80 % and back), each held 4 tau1: a static "
               "actuator curve changes the gain per CV level at an unchanged speed of response",
    signature=("cv_level",),
    static_curve=True,
))
