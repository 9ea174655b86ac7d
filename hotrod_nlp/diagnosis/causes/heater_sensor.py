"""The shape most extensions share: the SOPDT's heater and sensor states plus one effect parameter."""

from __future__ import annotations

from hotrod_nlp.ident.models import SOPDT, Model, Parameter

__all__ = ["heater_sensor_extension", "lag", "BASE_PARAMETERS"]

#: gain, tau1, tau2, ambient: the SOPDT's parameters, which every extension keeps.
BASE_PARAMETERS = SOPDT.parameters


def lag(x, target, tau):
    """First-order lag towards ``target``: (target - x) / tau."""
    return (target - x) / tau


def heater_sensor_extension(name, effect: Parameter, rhs, description, inequalities=None) -> Model:
    """The SOPDT's two states and parameters plus ``effect``, with right-hand side ``rhs``.

    Every such right-hand side is smooth in the delayed CV (the switches are tanh or a smooth
    minimum), so its fits move the dead time across whole samples in one solve, as the SOPDT's
    (``Model.continuous_delay``; measured on the hidden-cause problems and the demo, docs/fit.md)."""
    return Model(name=name, states=("heater", "sensor"), parameters=BASE_PARAMETERS + (effect,), rhs=rhs,
                 inequalities=inequalities or SOPDT.inequalities, description=description,
                 lag_names=("tau1", "tau2"), continuous_delay=True)
