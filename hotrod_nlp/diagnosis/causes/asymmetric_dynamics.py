r"""``asymmetric_dynamics``: the heater responds with a different lag when it cools.

The heating/cooling switch weights the two rates by :math:`\sigma = \tfrac12(1 + \tanh(d/\delta))`
of the heater's driving difference :math:`d = G u + T_a - x_1` (``SWITCH_WIDTH`` = 0.5 PV units),
so :math:`\dot x_1 = d\,(\sigma/\tau_1 + (1-\sigma)/\tau_{1,c})`: the plant's hard switch away
from :math:`|d| \lesssim \delta`, twice differentiable for the NLP.
"""

from __future__ import annotations

import casadi as ca

from hotrod_nlp.diagnosis.causes.base import MIN_LAG_FRACTION, Cause, register
from hotrod_nlp.diagnosis.causes.heater_sensor import heater_sensor_extension, lag
from hotrod_nlp.ident.models import Parameter

__all__ = ["ASYMMETRIC_DYNAMICS", "SWITCH_WIDTH", "CAUSE"]

#: Width of the tanh heating/cooling switch (PV units).
SWITCH_WIDTH = 0.5

TAU1_COOL = Parameter("tau1_cool", "time", lower=1e-3, default=None,
                      description="heater lag while cooling (tau1 is the heating lag)")


def _rhs(x, u, p, t):
    drive = p["gain"] * u + p["ambient"] - x[0]
    heating = 0.5 * (1.0 + ca.tanh(drive / SWITCH_WIDTH))
    rate = heating / p["tau1"] + (1.0 - heating) / p["tau1_cool"]
    return [drive * rate, lag(x[1], x[0], p["tau2"])]


ASYMMETRIC_DYNAMICS = heater_sensor_extension(
    "asymmetric_dynamics", TAU1_COOL, _rhs,
    "SOPDT with a different heater lag when cooling (smooth tanh switch)",
    # no tau1 >= tau2 ordering on tau1_cool: either heater lag may be the larger; but it stays a lag
    # comparable to tau1 (>= MIN_LAG_FRACTION tau1), which keeps the RK4 steps stable
    inequalities=lambda p: [p["tau1"] - p["tau2"], p["tau1_cool"] - MIN_LAG_FRACTION * p["tau1"]],
)

CAUSE = register(Cause(
    id="asymmetric_dynamics",
    model=ASYMMETRIC_DYNAMICS,
    effect=TAU1_COOL,
    null_effect=lambda bp, cv: float(bp["tau1"]),
    trials=lambda bp, cv, duration: [f * bp["tau1"] for f in (0.5, 0.7, 1.5, 2.0)],
    explanation="the heater cools with a different time constant from the one it heats with",
    experiment="up and down moves of the same size at the same levels (e.g. 30->60->30 %): the cooling "
               "response then has a different time constant from the heating one",
    signature=("direction",),
    needs_reversals=True,
))
