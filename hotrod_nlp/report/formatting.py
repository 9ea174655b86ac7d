"""How the report writes numbers and units: the log's units, axis labels, table cells."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["log_units", "axis_label", "fmt"]

#: Significant digits of a number in a table cell or a sentence, unless the caller asks for others.
DIGITS = 4
#: What a missing (None or NaN) value prints as.
MISSING = "–"


def log_units(log) -> dict:
    """``{"time", "cv", "pv"}`` units of ``log`` (time ``s`` and CV ``%`` when the log names none)."""
    u = dict(getattr(log, "units", {}) or {})
    return {"time": u.get("time") or "s", "cv": u.get("cv") or "%", "pv": u.get("pv") or ""}


def axis_label(name, unit):
    """``"name (unit)"``, or ``name`` alone for no unit."""
    return f"{name} ({unit})" if unit else name


def fmt(x, digits=DIGITS):
    """A value for a table cell: ``digits`` significant digits, yes/no, –, ∞ or the text itself."""
    if x is None:
        return MISSING
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return MISSING if math.isnan(x) else ("∞" if x > 0 else "−∞")
    return f"{x:.{digits}g}"
