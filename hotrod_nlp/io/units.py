"""Time units: the one table of names a log, an option or a model may use for its time unit.

Every layer converts through :func:`seconds_per` (or :data:`SECONDS_PER_UNIT`), so a unit
the loader accepts is a unit the ARX search, the fit and the tuning understand the same way.
"""

from __future__ import annotations

__all__ = ["SECONDS_PER_UNIT", "seconds_per", "is_time_unit"]

#: Time-unit name (lower case) -> seconds per unit.
SECONDS_PER_UNIT = {
    "ms": 1e-3, "msec": 1e-3, "millis": 1e-3, "milliseconds": 1e-3,
    "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
    "min": 60.0, "minute": 60.0, "minutes": 60.0,
    "h": 3600.0, "hr": 3600.0, "hour": 3600.0, "hours": 3600.0,
}


def is_time_unit(name) -> bool:
    """Whether ``name`` is a time unit of :data:`SECONDS_PER_UNIT` (case and surrounding blanks ignored)."""
    return isinstance(name, str) and name.strip().lower() in SECONDS_PER_UNIT


def seconds_per(name, default: float | None = None) -> float:
    """Seconds per ``name`` time unit; ``default`` for no unit (None or "") or an unknown one.

    Raises KeyError for an unknown unit when no default is given.
    """
    if is_time_unit(name):
        return SECONDS_PER_UNIT[name.strip().lower()]
    if default is not None:
        return default
    raise KeyError(name)
