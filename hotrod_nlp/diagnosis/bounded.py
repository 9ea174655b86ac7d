"""The one bounded 1-D minimisation of the diagnosis (a CV transform's width, stiction's jump ratio).

Brent's bounded minimisation (Brent 1973, ch. 5; scipy's ``minimize_scalar(method="bounded")``),
with scipy.optimize imported on first use: importing it costs about 0.6 s, a third of a Hot Rod
diagnosis whose candidates need no such search (issue 13; docs/architecture.md, "Import rules").
"""

from __future__ import annotations

__all__ = ["bounded_minimum"]


def bounded_minimum(cost, lower: float, upper: float, xatol: float) -> float:
    """The ``x`` in [``lower``, ``upper``] that Brent's bounded method finds for ``cost`` to ``xatol``."""
    from scipy.optimize import minimize_scalar   # lazy: 0.6 s of start-up (module docstring)
    return float(minimize_scalar(cost, bounds=(lower, upper), method="bounded", options={"xatol": xatol}).x)
