r"""Declarative extensions of the SOPDT, one per cause id of the diagnosis.

Each extension is the heater/sensor SOPDT of :mod:`hotrod_nlp.ident.models` plus
exactly one physical effect, with the effect's parameter named as in the
virtual plant (:mod:`problems.plant`), so a fitted effect compares directly
with the truth of a generated problem.  With ``u`` the delayed CV, ``Ta`` the
ambient, ``G`` the gain:

=======================  ==================  =================================================================
cause id                 parameter           model (everything else is the SOPDT)
=======================  ==================  =================================================================
``extra_lag``            ``tau3`` (s)        third lag, :math:`\dot x_3 = (x_2 - x_3)/\tau_3`, PV = x3
``nonlinear_loss``       ``loss_quadratic``  :math:`\dot x_1 = (G u + T_a - x_1 - k (x_1 - T_a)^2)/\tau_1`
``input_nonlinearity``   ``cv_exponent``     :math:`w = 100 (u/100)^\alpha` drives the heater
``backlash``             ``backlash_width``  play operator of width b on the CV (outer 1-D search, see below)
``saturation``           ``cv_saturation``   :math:`w = \mathrm{smin}(u, s)` (smooth minimum, width 0.2 %)
``ambient_drift``        ``ambient_rate``    :math:`T_a(t) = T_a + r\,t`
``asymmetric_dynamics``  ``tau1_cool`` (s)   heater lag :math:`\tau_{1,c}` while cooling (smooth switch)
=======================  ==================  =================================================================

Smoothness.  The NLP needs twice-differentiable expressions:

* the smooth minimum is :math:`\mathrm{smin}(u,s) = \tfrac12\,(u + s - \sqrt{(u-s)^2 + \varepsilon^2})`,
  within :math:`\varepsilon/2` of :math:`\min(u,s)` (``SATURATION_SMOOTHING`` = 0.2 %);
* the heating/cooling switch weights the two rates by
  :math:`\sigma = \tfrac12(1 + \tanh(d/\delta))` of the heater's driving difference
  :math:`d = G w + T_a - x_1` (``SWITCH_WIDTH`` = 0.5 in PV units), so
  :math:`\dot x_1 = d\,(\sigma/\tau_1 + (1-\sigma)/\tau_{1,c})` -- the plant's
  hard switch away from :math:`|d| \lesssim \delta`;
* the actuator curve uses :math:`\exp(\alpha \ln(\max(u, 10^{-3})/100))`: no
  :math:`0^\alpha` singularity, and the CV is data, so the ``max`` never cuts
  through a decision variable.

Backlash.  A play operator has memory and a hard switch; a smooth state
approximation of it is stiff (the state must track the CV within a sample)
and biased.  Since the operator acts on the *measured* CV only, the diagnosis
applies it exactly to the CV data (:func:`play_operator`, the same convention
as the plant: it starts centred on the first CV) and fits the plain SOPDT to
the transformed input; an outer bounded 1-D search on ``b`` re-solves the same
cached SOPDT NLP (only its data parameters change, nothing is rebuilt).
``BACKLASH`` here is therefore the SOPDT driven by the play-transformed CV and
carries ``backlash_width`` only as metadata.

Extra lag labelling.  Lags in series commute, so a third lag is identified
only as a pair with ``tau2``; the inequality :math:`\tau_2 \ge \tau_3` fixes the
labelling: the fitted ``tau3`` is the *faster* of the two sensor-side lags.

References: Seborg, Edgar & Mellichamp, *Process Dynamics and Control*, ch. 5-6;
Tao & Kokotović, *Adaptive Control of Systems with Actuator and Sensor
Nonlinearities* (1996), ch. 2 (backlash as a play operator); Incropera &
DeWitt, *Fundamentals of Heat and Mass Transfer*, ch. 1 (radiation loss
:math:`\propto T^4 - T_a^4 \approx` linear + quadratic in the rise).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hotrod_nlp.ident.models import SOPDT, Model, Parameter

__all__ = [
    "EXTENSIONS",
    "EFFECT_PARAMETER",
    "CAUSES",
    "SATURATION_SMOOTHING",
    "SWITCH_WIDTH",
    "MIN_LAG_FRACTION",
    "extension",
    "play_operator",
    "effect_start",
    "EXTRA_LAG",
    "NONLINEAR_LOSS",
    "INPUT_NONLINEARITY",
    "SATURATION",
    "AMBIENT_DRIFT",
    "ASYMMETRIC_DYNAMICS",
    "BACKLASH",
]

#: Width of the smooth minimum of the saturation (CV units, %).
SATURATION_SMOOTHING = 0.2
#: Width of the tanh heating/cooling switch (PV units).
SWITCH_WIDTH = 0.5
#: Smallest extra lag, as a fraction of the lag it follows (tau3 >= 0.1 tau2; tau1_cool >= 0.1 tau1).
MIN_LAG_FRACTION = 0.1

#: Cause id -> name of its effect parameter: one table for the virtual plant's hidden effects and
#: the diagnosis' extensions, so a fitted effect parameter compares directly with the truth.
from problems.plant import EFFECT_PARAMETER, play_operator  # noqa: E402,F401  (plant imports only numpy)

#: Every cause id the diagnosis can name (``"none"``: the SOPDT explains the data).
CAUSES = tuple(EFFECT_PARAMETER) + ("none",)

_BASE = SOPDT.parameters  # gain, tau1, tau2, ambient


def _lag(x, target, tau):
    return (target - x) / tau


def _extra_lag_rhs(x, u, p, t):
    return [
        _lag(x[0], p["gain"] * u + p["ambient"], p["tau1"]),
        _lag(x[1], x[0], p["tau2"]),
        _lag(x[2], x[1], p["tau3"]),
    ]


def _loss_rhs(x, u, p, t):
    rise = x[0] - p["ambient"]
    return [
        (p["gain"] * u + p["ambient"] - x[0] - p["loss_quadratic"] * rise**2) / p["tau1"],
        _lag(x[1], x[0], p["tau2"]),
    ]


def _curve(u, alpha):
    # 100 (u/100)^alpha without 0^alpha: the CV is data, so max() never cuts a decision variable
    return 100.0 * ca.exp(alpha * ca.log(ca.fmax(u, 1e-3) / 100.0))


def _input_rhs(x, u, p, t):
    w = _curve(u, p["cv_exponent"])
    return [_lag(x[0], p["gain"] * w + p["ambient"], p["tau1"]), _lag(x[1], x[0], p["tau2"])]


def smooth_min(a, b, width=SATURATION_SMOOTHING):
    """Smooth minimum 0.5 (a + b - sqrt((a - b)^2 + width^2)); within width/2 of min(a, b)."""
    return 0.5 * (a + b - ca.sqrt((a - b) ** 2 + width**2))


def _saturation_rhs(x, u, p, t):
    w = smooth_min(u, p["cv_saturation"])
    return [_lag(x[0], p["gain"] * w + p["ambient"], p["tau1"]), _lag(x[1], x[0], p["tau2"])]


def _drift_rhs(x, u, p, t):
    ambient = p["ambient"] + p["ambient_rate"] * t
    return [_lag(x[0], p["gain"] * u + ambient, p["tau1"]), _lag(x[1], x[0], p["tau2"])]


def _asymmetric_rhs(x, u, p, t):
    drive = p["gain"] * u + p["ambient"] - x[0]
    heating = 0.5 * (1.0 + ca.tanh(drive / SWITCH_WIDTH))
    rate = heating / p["tau1"] + (1.0 - heating) / p["tau1_cool"]
    return [drive * rate, _lag(x[1], x[0], p["tau2"])]


EXTRA_LAG = Model(
    name="extra_lag",
    states=("heater", "sensor", "well"),
    parameters=_BASE[:3] + (
        Parameter("tau3", "time", lower=1e-3, default=10.0, description="third (thermowell) lag; the faster of tau2, tau3"),
    ) + _BASE[3:],
    rhs=_extra_lag_rhs,
    # tau3 >= MIN_LAG_FRACTION tau2: a shorter lag is indistinguishable from dead time, and it keeps the
    # fixed-step RK4 of the transcription stable (h / tau3 small)
    inequalities=lambda p: [p["tau1"] - p["tau2"], p["tau2"] - p["tau3"], p["tau3"] - MIN_LAG_FRACTION * p["tau2"]],
    description="SOPDT + a third lag (sensor / thermowell)",
    lag_names=("tau1", "tau2", "tau3"),
)

def _heater_sensor_extension(name, effect: Parameter, rhs, description, inequalities=None) -> Model:
    """The SOPDT's two states and parameters plus one effect parameter: most extensions are this."""
    return Model(name=name, states=("heater", "sensor"), parameters=_BASE + (effect,), rhs=rhs,
                 inequalities=inequalities or SOPDT.inequalities, description=description,
                 lag_names=("tau1", "tau2"))


NONLINEAR_LOSS = _heater_sensor_extension(
    "nonlinear_loss",
    Parameter("loss_quadratic", "1/pv", lower=0.0, upper=0.05, scale=1e-3, default=1e-4,
              description="quadratic heat loss k (x1 - Ta)^2 in the heater balance"),
    _loss_rhs,
    "SOPDT + heat loss growing with the square of the temperature rise",
)

INPUT_NONLINEARITY = _heater_sensor_extension(
    "input_nonlinearity",
    Parameter("cv_exponent", "1", lower=0.2, upper=5.0, scale=1.0, default=1.0,
              description="actuator curve w = 100 (u/100)^alpha"),
    _input_rhs,
    "SOPDT + static actuator curve (power not proportional to CV)",
)

SATURATION = _heater_sensor_extension(
    "saturation",
    Parameter("cv_saturation", "cv", lower=0.0, upper=200.0, scale=50.0, default=100.0,
              description="CV above which the actuator stops responding"),
    _saturation_rhs,
    "SOPDT + actuator saturation (smooth minimum)",
)

AMBIENT_DRIFT = _heater_sensor_extension(
    "ambient_drift",
    Parameter("ambient_rate", "pv/time", scale=1e-3, default=0.0,
              description="linear drift of the ambient / load, Ta(t) = Ta + rate t"),
    _drift_rhs,
    "SOPDT + linearly drifting ambient (unmeasured input)",
)

ASYMMETRIC_DYNAMICS = _heater_sensor_extension(
    "asymmetric_dynamics",
    Parameter("tau1_cool", "time", lower=1e-3, default=None,
              description="heater lag while cooling (tau1 is the heating lag)"),
    _asymmetric_rhs,
    "SOPDT with a different heater lag when cooling (smooth tanh switch)",
    # no tau1 >= tau2 ordering on tau1_cool: either heater lag may be the larger; but it stays a lag
    # comparable to tau1 (>= MIN_LAG_FRACTION tau1), which keeps the RK4 steps stable
    inequalities=lambda p: [p["tau1"] - p["tau2"], p["tau1_cool"] - MIN_LAG_FRACTION * p["tau1"]],
)

#: The backlash extension is the SOPDT on the play-transformed CV (see module docstring).
BACKLASH = SOPDT

EXTENSIONS: dict[str, Model] = {
    "extra_lag": EXTRA_LAG,
    "nonlinear_loss": NONLINEAR_LOSS,
    "input_nonlinearity": INPUT_NONLINEARITY,
    "backlash": BACKLASH,
    "saturation": SATURATION,
    "ambient_drift": AMBIENT_DRIFT,
    "asymmetric_dynamics": ASYMMETRIC_DYNAMICS,
}


def extension(cause: str) -> Model:
    """The declarative model of a cause id (``backlash``: the SOPDT, driven by :func:`play_operator`)."""
    from hotrod_nlp.errors import OptionError

    try:
        return EXTENSIONS[cause]
    except KeyError:
        raise OptionError(f"unknown cause {cause!r}; choose from {', '.join(EXTENSIONS)}") from None


def effect_start(cause: str, baseline_params: dict, cv) -> float:
    """A start value of the effect parameter that is the SOPDT itself (or next to it).

    Starting at the null effect makes the extension's first iterate the baseline
    fit, so the NLP can only improve on it.  Saturation starts just below the
    highest CV (at the top level exactly the gradient would vanish).
    """
    cv = np.asarray(cv, float)
    if cause == "extra_lag":
        return max(0.1 * baseline_params["tau2"], 1e-2)
    if cause == "nonlinear_loss":
        return 1e-5
    if cause == "input_nonlinearity":
        return 1.0
    if cause == "saturation":
        return float(np.max(cv)) - 1.0
    if cause == "ambient_drift":
        return 0.0
    if cause == "asymmetric_dynamics":
        return float(baseline_params["tau1"])
    if cause == "backlash":
        return 0.0
    raise KeyError(cause)

