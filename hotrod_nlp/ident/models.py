r"""Declarative continuous-time process models.

A model is a small description -- states, parameters with units, bounds and
scales, and a right-hand side written with CasADi symbols -- that the
transcription in :mod:`hotrod_nlp.ident.shooting` turns into an NLP.  A new model is a
few lines, not a new NLP.

Every model here is driven by the *delayed* controller output
:math:`u(t-\theta)`; the dead time :math:`\theta` (``dead_time``) is a real
number handled by the transcription, not by the right-hand side, so it is not
listed among a model's parameters.  States are absolute process values (°F for
the Hot Rod), so nonlinear extensions (radiation-like losses, ...) can use the
temperature itself.  The measured PV is the last state unless ``output`` says
otherwise.

The second-order-plus-dead-time (SOPDT) model

.. math::

    \tau_1 \tau_2 \ddot y + (\tau_1+\tau_2)\dot y + y = G\,u(t-\theta) + T_a

is written as a heater lag followed by a sensor lag:

.. math::

    \dot x_1 = \frac{G\,u(t-\theta) + T_a - x_1}{\tau_1}, \qquad
    \dot x_2 = \frac{x_1 - x_2}{\tau_2}, \qquad y = x_2 .

The integrating model (:data:`INTEGRATING`) is an integrator followed by a lag, with a balance CV
:math:`u_b` at which the PV holds still:

.. math::

    \mathrm{PV}(s) = \frac{K\,e^{-\theta s}}{s\,(\tau_1 s + 1)}\,(U(s) - u_b), \qquad
    \dot x_1 = K\,(u(t-\theta) - u_b), \qquad \dot x_2 = \frac{x_1 - x_2}{\tau_1}, \qquad y = x_2 .

Both states are PV levels (the integrator's output ``level`` and the lagged ``pv``), so the
transcription's single PV scaling fits both; the PV's rate of change is
:math:`(x_1 - x_2)/\tau_1`, the state of the textbook form
:math:`\tau_1 \dot r = K (u - u_b) - r,\ \dot{\mathrm{PV}} = r` (the same transfer function).  An
integrator has no steady state unless :math:`u = u_b`: its "steady" start (``Model.integrating``)
is the steady *drift* at the first CV -- every state moving at the same rate, :math:`x_1 - x_2 =
\tau_1 K (u_0 - u_b)` -- with the PV level itself, :math:`x_2(0)`, estimated (docs/fit.md).

References: Seborg, Edgar, Mellichamp, *Process Dynamics and Control*, ch. 5-6
(FOPDT/SOPDT models); Ljung, *System Identification*, 2nd ed., ch. 4
(continuous-time model structures with delay).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from hotrod_nlp.errors import OptionError

__all__ = ["Parameter", "Model", "FOPDT", "SOPDT", "SOPDT3", "INTEGRATING", "MODELS", "get_model", "DEAD_TIME", "PV_UNIT_POWERS",
           "first_order_lag", "two_lag_rhs", "three_lag_rhs", "integrating_rhs"]

#: Every model has a dead time; the transcription owns it (see module docstring).
DEAD_TIME = "dead_time"


@dataclass(frozen=True)
class Parameter:
    """One model parameter.

    Attributes
    ----------
    name : str
        Key used in ``params`` dictionaries and the JSON output.
    unit : str
        Unit in terms of the log's units: ``"pv"``, ``"pv/cv"``, ``"time"``,
        ``"1"`` (dimensionless), ``"cv"``, ``"pv/time"``, ``"pv/cv/time"`` (an integrating
        gain: PV per CV per time) ...  Reports substitute
        the log's own units (°F, %, s).
    lower, upper : float
        Bounds (``±inf`` for none).
    scale : float or None
        Typical magnitude for scaling the decision variable; ``None`` means the
        transcription scales by the start value.
    default : float or None
        Start value when no other start is known (extensions start here, from
        the baseline fit's values for the shared parameters).
    description : str
        One line for reports.
    """

    name: str
    unit: str
    lower: float = -math.inf
    upper: float = math.inf
    scale: float | None = None
    default: float | None = None
    description: str = ""


@dataclass(frozen=True)
class Model:
    """A continuous-time model with a delayed input, for the shooting transcription.

    Attributes
    ----------
    name : str
        Short id (``"sopdt"``).
    states : tuple of str
        State names; states are absolute process values.
    parameters : tuple of Parameter
        All parameters except the dead time.
    rhs : callable
        ``rhs(x, u, p, t) -> list`` of state derivatives, where ``x`` is a list
        of CasADi scalars (one per state), ``u`` the delayed controller output,
        ``p`` a mapping from parameter name to CasADi scalar and ``t`` the time
        since the start of the record.  Must be written with operations CasADi
        can differentiate (``casadi.exp``, ``casadi.tanh``, ``**``...).
    output : callable or None
        ``output(x, p) -> scalar``; default the last state.
    inequalities : callable or None
        ``inequalities(p) -> list`` of expressions that must be ``>= 0``
        (e.g. ``tau1 - tau2`` to fix the labelling of the lags).
    description : str
        One line for reports.
    lag_names : tuple of str
        The parameters that are time constants of lags (they set the RK4 step
        count, the lower bound of a lag in the transcription and ``record_short``).
    pv_affine : bool
        The right-hand side is equivariant under an affine map of the PV, PV = a + b PV'
        (states in PV units, each parameter mapped by its unit code, :data:`PV_UNIT_POWERS`):
        true for linear lags driven by ``gain * u + ambient``, false where a constant in PV
        units appears (a switch width, a saturation temperature).  The fit then solves such a
        model in normalised PV units when the PV's offset or scale is extreme (docs/fit.md).
        Its parameters whose unit moves with the PV have no fixed ``scale``, no default and
        bounds that the map keeps (0 or infinite; infinite for ``"pv"``).
    integrating : bool
        The model has an integrator (no steady state unless the CV is at its balance): the
        steady start is the steady drift at the first CV, every state moving at the rate of the
        last one, and the last state (the PV level) is estimated.  False for the lag models.
    continuous_delay : bool
        The right-hand side is smooth in the delayed input (lags driven by the CV, smooth
        switches): one IPOPT solve may move the dead time across whole samples
        (``fit(delay_window=...)``, docs/fit.md, "One NLP over the delay").  True for the models
        here and the SOPDT-shaped extensions of the diagnosis; False (a window of one sample, and
        the integer search) for a model not measured with a window.
    """

    name: str
    states: tuple[str, ...]
    parameters: tuple[Parameter, ...]
    rhs: Callable
    output: Callable | None = None
    inequalities: Callable | None = None
    description: str = ""
    lag_names: tuple[str, ...] = field(default=())
    pv_affine: bool = False
    integrating: bool = False
    continuous_delay: bool = False

    def __post_init__(self):
        if self.pv_affine:
            for par in self.parameters:
                _check_pv_affine(self.name, par)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of :attr:`parameters`, in order (the dead time is not among them)."""
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> Parameter:
        """The :class:`Parameter` called ``name``; :class:`KeyError` when the model has none."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def y(self, x, p):
        """The measured PV from the states ``x`` and parameters ``p``: ``output`` or the last state."""
        return x[-1] if self.output is None else self.output(x, p)

    def start_values(self, known: Mapping[str, float]) -> dict[str, float]:
        """Start values for every parameter (and ``dead_time``): from ``known``
        where given, else the parameter's default; clipped into the bounds."""
        values = {}
        for par in self.parameters:
            value = known.get(par.name, par.default)
            if value is None:
                raise ValueError(f"model {self.name}: no start value for {par.name}")
            lo = par.lower if math.isfinite(par.lower) else -math.inf
            hi = par.upper if math.isfinite(par.upper) else math.inf
            values[par.name] = min(max(float(value), lo), hi)
        dead_time = float(known.get(DEAD_TIME, 0.0))
        values[DEAD_TIME] = dead_time if math.isfinite(dead_time) and dead_time > 0 else 0.0
        return values


#: How a parameter of each unit code moves under PV = offset + scale * PV': the power of the
#: scale it carries, and whether it carries the offset (``"pv"``: p = offset + scale * p').
PV_UNIT_POWERS = {"pv": 1, "pv/cv": 1, "pv/time": 1, "pv/cv/time": 1, "1/pv": -1, "time": 0, "cv": 0, "1": 0}


def _check_pv_affine(model_name: str, par: Parameter) -> None:
    """Refuse (ValueError) a parameter that the affine PV map of a ``pv_affine`` model cannot carry."""
    if par.unit not in PV_UNIT_POWERS:
        raise ValueError(f"model {model_name}: pv_affine needs a known unit code for {par.name}, not {par.unit!r}")
    if PV_UNIT_POWERS[par.unit] == 0:
        return
    kept = (-math.inf, math.inf) if par.unit == "pv" else (-math.inf, 0.0, math.inf)
    if par.scale is not None or par.default is not None or par.lower not in kept or par.upper not in kept:
        raise ValueError(f"model {model_name}: {par.name} ({par.unit}) has a scale, default or bound in PV units; "
                         "declare the model pv_affine=False")


def first_order_lag(x, target, tau):
    """Derivative of a first-order lag: ``x`` relaxes towards ``target`` with time constant ``tau``."""
    return (target - x) / tau


def _fopdt_rhs(x, u, p, t):
    return [first_order_lag(x[0], p["gain"] * u + p["ambient"], p["tau1"])]


def two_lag_rhs(x, u, p, t):
    """Right-hand side of :data:`SOPDT`: the heater lag ``tau1`` driven by ``gain * u + ambient``,
    then the sensor lag ``tau2`` (states ``x[0]``, ``x[1]``)."""
    return [
        first_order_lag(x[0], p["gain"] * u + p["ambient"], p["tau1"]),  # heater lag
        first_order_lag(x[1], x[0], p["tau2"]),                          # sensor lag
    ]


def three_lag_rhs(x, u, p, t):
    """Right-hand side of :data:`SOPDT3`: :func:`two_lag_rhs` followed by a third lag ``tau3``
    (thermowell, state ``x[2]``).  Reusable by any model with parameters gain, ambient, tau1..tau3."""
    return two_lag_rhs(x, u, p, t) + [first_order_lag(x[2], x[1], p["tau3"])]


def _gain(**kw):
    return Parameter("gain", "pv/cv", description="static gain G", **kw)


def _ambient(**kw):
    return Parameter("ambient", "pv", description="ambient / PV at zero CV, Ta", **kw)


def _tau(name, what, **kw):
    return Parameter(name, "time", lower=1e-6, description=what, **kw)


FOPDT = Model(
    name="fopdt",
    states=("pv",),
    parameters=(_gain(), _tau("tau1", "time constant"), _ambient()),
    rhs=_fopdt_rhs,
    description="first order plus dead time",
    lag_names=("tau1",),
    pv_affine=True,
    continuous_delay=True,
)

SOPDT = Model(
    name="sopdt",
    states=("heater", "sensor"),
    parameters=(_gain(), _tau("tau1", "slower time constant"), _tau("tau2", "faster time constant"), _ambient()),
    rhs=two_lag_rhs,
    inequalities=lambda p: [p["tau1"] - p["tau2"]],
    description="second order plus dead time (heater lag, sensor lag)",
    lag_names=("tau1", "tau2"),
    pv_affine=True,
    continuous_delay=True,
)

SOPDT3 = Model(
    name="sopdt3",
    states=("heater", "sensor", "well"),
    parameters=(
        _gain(),
        _tau("tau1", "slowest time constant"),
        _tau("tau2", "middle time constant"),
        _tau("tau3", "fastest time constant"),
        _ambient(),
    ),
    rhs=three_lag_rhs,
    inequalities=lambda p: [p["tau1"] - p["tau2"], p["tau2"] - p["tau3"]],
    description="third order plus dead time (heater, sensor and thermowell lags)",
    lag_names=("tau1", "tau2", "tau3"),
    pv_affine=True,
    continuous_delay=True,
)

def integrating_rhs(x, u, p, t):
    """Right-hand side of :data:`INTEGRATING`: the integrator ``level`` driven by
    ``gain * (u - cv_balance)``, then the lag ``tau1`` (states ``x[0]``, ``x[1]``)."""
    return [
        p["gain"] * (u - p["cv_balance"]),          # integrator: the PV level the lag follows
        first_order_lag(x[1], x[0], p["tau1"]),      # lag
    ]


INTEGRATING = Model(
    name="integrating",
    states=("level", "pv"),
    parameters=(
        Parameter("gain", "pv/cv/time", description="integrating gain K (PV rate per CV above the balance)"),
        _tau("tau1", "lag time constant"),
        Parameter("cv_balance", "cv", description="balance CV u_b at which the PV holds still"),
    ),
    rhs=integrating_rhs,
    description="integrator plus lag plus dead time, with a balance CV",
    lag_names=("tau1",),
    pv_affine=True,
    integrating=True,
    continuous_delay=True,
)

#: The models of ``hotrod fit --model``, by name.
MODELS = {m.name: m for m in (FOPDT, SOPDT, SOPDT3, INTEGRATING)}


def get_model(name: str) -> Model:
    """The model of :data:`MODELS` called ``name``; :class:`OptionError` naming the choices otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise OptionError(f"unknown model {name!r}; choose one of {', '.join(MODELS)}") from None
