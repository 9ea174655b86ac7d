r"""``ambient_drift``: an unmeasured input (ambient, load) that drifts linearly during the record.

:math:`T_a(t) = T_a + r\,t`: a drift moves the PV with no CV move.
"""

from __future__ import annotations

from hotrod_nlp.diagnosis.causes.base import Cause, register
from hotrod_nlp.diagnosis.causes.heater_sensor import heater_sensor_extension, lag
from hotrod_nlp.ident.models import Parameter

__all__ = ["AMBIENT_DRIFT", "CAUSE"]

#: Trial drifts of the ranking: this PV change over the whole record, up and down.
TRIAL_RISE = 10.0

RATE = Parameter("ambient_rate", "pv/time", scale=1e-3, default=0.0,
                 description="linear drift of the ambient / load, Ta(t) = Ta + rate t")


def _rhs(x, u, p, t):
    ambient = p["ambient"] + p["ambient_rate"] * t
    return [lag(x[0], p["gain"] * u + ambient, p["tau1"]), lag(x[1], x[0], p["tau2"])]


AMBIENT_DRIFT = heater_sensor_extension("ambient_drift", RATE, _rhs,
                                        "SOPDT + linearly drifting ambient (unmeasured input)")

CAUSE = register(Cause(
    id="ambient_drift",
    model=AMBIENT_DRIFT,
    effect=RATE,
    null_effect=lambda bp, cv: 0.0,
    trials=lambda bp, cv, duration: [TRIAL_RISE / duration, -TRIAL_RISE / duration],
    explanation="an unmeasured input (ambient or load) drifts during the record",
    experiment="a long hold at constant CV, or a return to the first CV level at the end of the record: "
               "a drift moves the PV with no CV move",
    signature=("trend",),
))
