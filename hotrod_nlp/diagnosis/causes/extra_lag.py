r"""``extra_lag``: a third lag (sensor / thermowell) the SOPDT does not have.

:math:`\dot x_3 = (x_2 - x_3)/\tau_3`, PV = :math:`x_3`.  Lags in series commute, so a third lag
is identified only as a pair with :math:`\tau_2`; the inequality :math:`\tau_2 \ge \tau_3` fixes
the labelling (the fitted ``tau3`` is the *faster* of the two sensor-side lags), and
:math:`\tau_3 \ge` ``MIN_LAG_FRACTION`` :math:`\tau_2` keeps it a lag rather than dead time
(and the transcription's fixed-step RK4 stable).

Reference: Seborg, Edgar & Mellichamp, *Process Dynamics and Control*, ch. 5-6 (lags in series).
"""

from __future__ import annotations

from dataclasses import replace

from hotrod_nlp.diagnosis.causes.base import MIN_LAG_FRACTION, Cause, register
from hotrod_nlp.ident.models import SOPDT, SOPDT3, Parameter

__all__ = ["EXTRA_LAG", "CAUSE"]

#: Start of the fit: the baseline's sensor lag split between the two sensor-side lags (their sum
#: is what the SOPDT saw) in these fractions.
TAU2_START_FRACTION = 0.85
TAU3_START_FRACTION = 0.25

TAU3 = Parameter("tau3", "time", lower=1e-3, default=10.0, description="third (thermowell) lag; the faster of tau2, tau3")

#: The SOPDT3's three lags in series (its right-hand side), with the SOPDT's parameters plus a bounded third lag.
EXTRA_LAG = replace(
    SOPDT3,
    name="extra_lag",
    parameters=SOPDT.parameters[:3] + (TAU3,) + SOPDT.parameters[3:],
    inequalities=lambda p: [p["tau1"] - p["tau2"], p["tau2"] - p["tau3"], p["tau3"] - MIN_LAG_FRACTION * p["tau2"]],
    description="SOPDT + a third lag (sensor / thermowell)",
)


def _start(cause, baseline_params, cv):
    return {**baseline_params, "tau2": TAU2_START_FRACTION * baseline_params["tau2"],
            "tau3": TAU3_START_FRACTION * baseline_params["tau2"]}


CAUSE = register(Cause(
    id="extra_lag",
    model=EXTRA_LAG,
    effect=TAU3,
    null_effect=lambda bp, cv: max(0.1 * bp["tau2"], 1e-2),
    trials=lambda bp, cv, duration: [f * bp["tau2"] for f in (0.3, 0.6, 1.0)],
    start=_start,
    explanation="a third lag (sensor or thermowell) rounds the response right after each CV move",
    experiment="a PRBS (or short pulses) clocked near the sensor lag tau2, which shows the response's curvature "
               "right after each move",
    signature=("autocorrelation", "cross_correlation"),
))
