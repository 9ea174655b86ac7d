"""The immutable trend log :class:`Log`, and the checks a log must pass before it is used.

A :class:`Log` is a uniformly sampled record of time (seconds), controller output CV
and process value PV.  Every reader (:mod:`hotrod_nlp.io.readers`) returns one, and
:func:`log_from_arrays` builds one from arrays with the same checks.  The guards
:func:`require_excitation` and :func:`require_rows` are for the fitting code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.sample_stats import median

__all__ = ["Log", "log_from_arrays", "require_excitation", "require_rows", "require_finite", "first_disorder",
           "UNIFORM_TOLERANCE",
           "FLAT_CV_TOLERANCE", "MIN_SAMPLES"]

#: Deviation below which a time axis counts as exactly uniform (floating-point rounding).
UNIFORM_TOLERANCE = 1e-6
#: A CV whose range is at most this fraction of max(1, max |CV|) never changes (no excitation).
FLAT_CV_TOLERANCE = 1e-9
#: Fewest samples a log may have.
MIN_SAMPLES = 2


def _frozen(a) -> np.ndarray:
    """A private, read-only float64 copy of ``a``."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _row_error(message, row, **where) -> LogError:
    """A :class:`LogError` about the 1-based ``row`` of an array log (the row is also in ``err.row``)."""
    err = LogError(message, **where)
    err.row = row
    return err


def require_finite(values, role, name, source) -> None:
    """Raise :class:`LogError` at the first non-finite entry of ``values``.

    Parameters
    ----------
    values : numpy.ndarray
        One column of a log.
    role : str
        ``"time"``, ``"cv"`` or ``"pv"``, as the message names it.
    name : str
        The column's name (the error's column).
    source : str or None
        The log's file, or None for arrays.
    """
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        raise _row_error(f"row {i + 1}: {role} is {values[i]!r}, not a finite number", i + 1,
                         path=source or "<arrays>", column=name, fix="pass finite values only")


@dataclass(frozen=True, eq=False)
class Log:
    """An immutable, uniformly sampled trend log.

    Attributes
    ----------
    time, cv, pv : numpy.ndarray
        Read-only float64 arrays of equal length; ``time`` in seconds, uniform.
    names : tuple of str
        Column names (time, cv, pv) as they appear in the file.
    units : dict
        ``{"time": "s", "cv": unit or None, "pv": unit or None}``; a unit is known
        when the header gives it, e.g. ``PV (°F)``.
    source : str or None
        The file the log was read from.
    notes : tuple of str
        What the loader did to the data (resampled, masked, interpolated, jitter accepted...).
    filled : int
        How many of this log's CV and PV values the loader filled across gaps (``max_gap``);
        0 for a log built from arrays.  A slice starts again from 0.
    sp : numpy.ndarray or None
        The setpoint column, read-only float64 of the log's length, or None when the log has
        none.  NaN marks a sample whose setpoint is unknown.  Its name is ``sp_name``.
    sp_name : str or None
        The setpoint column's name as it appears in the file (None without a setpoint).
    dropouts : int
        How many PV samples of the record the loader masked as dropouts (a sample at 0 or at a
        sentinel far outside its neighbours' range, :mod:`hotrod_nlp.io.dropouts`) and filled
        as gaps; 0 when none were found or detection was off.  Kept by :meth:`slice` and
        :meth:`with_arrays` (it describes the record as read).
    """

    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    names: tuple = ("time", "cv", "pv")
    units: dict = field(default_factory=lambda: {"time": "s", "cv": None, "pv": None})
    source: str | None = None
    notes: tuple = ()
    filled: int = 0
    sp: np.ndarray | None = None
    sp_name: str | None = None
    dropouts: int = 0

    def __post_init__(self):
        for k in ("time", "cv", "pv"):
            object.__setattr__(self, k, _frozen(getattr(self, k)).reshape(-1))
        if not (self.time.size == self.cv.size == self.pv.size):
            raise LogError(f"time, cv and pv have different lengths ({self.time.size}, {self.cv.size}, "
                           f"{self.pv.size})", path=self.source)
        if self.sp is not None:
            object.__setattr__(self, "sp", _frozen(self.sp).reshape(-1))
            if self.sp.size != self.time.size:
                raise LogError(f"the setpoint has {self.sp.size} samples, the log has {self.time.size}",
                               path=self.source, fix="pass a setpoint of the log's length")
            object.__setattr__(self, "sp_name", str(self.sp_name or "sp"))
        else:
            object.__setattr__(self, "sp_name", None)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "units", _units(self.units))
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))
        if self.source is not None:
            object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "dropouts", int(self.dropouts))

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time.size)

    def __len__(self) -> int:
        return self.n

    @property
    def sample_period(self) -> float:
        """The uniform sample period in seconds, ``(t[-1] - t[0]) / (n - 1)`` (NaN for n < 2)."""
        if self.n < MIN_SAMPLES:
            return float("nan")
        return float((self.time[-1] - self.time[0]) / (self.n - 1))

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` in seconds."""
        return float(self.time[-1] - self.time[0]) if self.n else 0.0

    def slice(self, start=None, stop=None) -> "Log":
        """The samples ``start:stop`` (0-based, Python slice semantics) as a new Log.

        Raises
        ------
        LogError
            When fewer than :data:`MIN_SAMPLES` samples are left.
        """
        index = range(self.n)[slice(start, stop)]
        if len(index) < MIN_SAMPLES:
            raise LogError(f"slice {start}:{stop} of a {self.n}-sample log leaves {len(index)} samples; "
                           f"a log needs at least {MIN_SAMPLES}", path=self.source or "<arrays>",
                           fix=f"choose a range of at least {MIN_SAMPLES} samples")
        sl = slice(index.start, index.stop)
        note = f"sliced to samples {index.start}..{index.stop - 1} of {self.n}"
        return Log(self.time[sl], self.cv[sl], self.pv[sl], self.names, dict(self.units), self.source,
                   self.notes + (note,), sp=None if self.sp is None else self.sp[sl], sp_name=self.sp_name,
                   dropouts=self.dropouts)

    def with_arrays(self, cv=None, pv=None) -> "Log":
        """A new Log with ``cv`` and/or ``pv`` replaced (same length, finite), everything else kept."""
        new_cv = self.cv if cv is None else np.asarray(cv, dtype=float).reshape(-1)
        new_pv = self.pv if pv is None else np.asarray(pv, dtype=float).reshape(-1)
        for role, values in (("cv", new_cv), ("pv", new_pv)):
            if values.size != self.n:
                raise LogError(f"new {role} has {values.size} samples, the log has {self.n}", path=self.source,
                               fix="pass an array of the log's length")
            require_finite(values, role, self.names[1 if role == "cv" else 2], self.source)
        return Log(self.time, new_cv, new_pv, self.names, dict(self.units), self.source, self.notes, self.filled,
                   sp=self.sp, sp_name=self.sp_name, dropouts=self.dropouts)

    def summary(self) -> str:
        """One paragraph: size, period, ranges and the loader's notes."""
        u = self.units
        text = (f"{self.source or '<arrays>'}: {self.n} samples at {self.sample_period:g} s "
                f"({self.duration:g} s); CV {self.names[1]!r} {self.cv.min():g}..{self.cv.max():g}"
                f"{' ' + u['cv'] if u.get('cv') else ''}, PV {self.names[2]!r} {self.pv.min():g}.."
                f"{self.pv.max():g}{' ' + u['pv'] if u.get('pv') else ''}")
        if self.notes:
            text += "\n" + "\n".join(f"  note: {n}" for n in self.notes)
        return text

    def to_dict(self) -> dict:
        """Metadata for JSON (not the arrays).

        ``sp_name`` is present only when the log has a setpoint, ``dropouts`` only when PV
        dropouts were masked, so a log without either gives the same keys as before.
        """
        out = {"source": self.source, "n": self.n, "sample_period": self.sample_period,
               "names": list(self.names), "units": dict(self.units), "notes": list(self.notes)}
        if self.sp is not None:
            out["sp_name"] = self.sp_name
        if self.dropouts:
            out["dropouts"] = self.dropouts
        return out


def _units(given) -> dict:
    """The units dict of a log: seconds for time, and CV/PV units as given (None when unknown)."""
    units = {"time": "s", "cv": None, "pv": None}
    units.update(dict(given or {}))
    return units


def first_disorder(t):
    """The first index ``i`` where ``t[i] <= t[i - 1]``, and whether it repeats ``t[i - 1]``; None when
    ``t`` increases strictly.

    Returns
    -------
    (int, bool) or None
    """
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if not bad.size:
        return None
    i = int(bad[0]) + 1
    return i, bool(step[i - 1] == 0)


def _require_increasing(t, names, where) -> None:
    """Refuse a time axis that repeats or goes back, naming the first such row."""
    found = first_disorder(t)
    if found is not None:
        i, repeated = found
        what = "duplicated time stamp" if repeated else "time goes backwards"
        raise _row_error(f"row {i + 1}: {what} (t = {t[i]:g} after {t[i - 1]:g})", i + 1, path=where,
                         column=names[0], fix="time must increase strictly")


def _require_uniform(t, names, where) -> None:
    """Refuse a time axis with an interval more than :data:`UNIFORM_TOLERANCE` off the median one."""
    step = np.diff(t)
    period = (t[-1] - t[0]) / (t.size - 1)
    reference = median(step)  # the first interval unlike most is the one reported
    off = (np.abs(step - reference) > UNIFORM_TOLERANCE * reference)
    if off.any():
        i = int(np.flatnonzero(off)[0]) + 1
        raise _row_error(f"row {i + 1}: non-uniform sampling (interval {step[i - 1]:g} s, period {period:g} s)",
                         i + 1, path=where, column=names[0], fix="resample to a uniform period first")


def log_from_arrays(time, cv, pv, *, names=("time", "cv", "pv"), units=None, source=None, notes=(),
                    sp=None, sp_name="sp") -> Log:
    """Build a :class:`Log` from arrays, validated like :func:`~hotrod_nlp.io.read_log`.

    Parameters
    ----------
    time, cv, pv : array_like
        Time in seconds, controller output and process value.
    names : tuple of str
        Column names (time, cv, pv).
    units : dict, optional
        CV/PV units (``{"cv": "%", "pv": "°F"}``); time is always seconds.
    source : str, optional
        Where the arrays came from.
    notes : iterable of str
        Notes to carry.
    sp : array_like, optional
        The setpoint, of the same length (NaN where unknown); ``sp_name`` names it.

    Returns
    -------
    Log

    Raises
    ------
    LogError
        Unless the arrays have equal lengths and at least :data:`MIN_SAMPLES` samples, the
        values are finite, time increases strictly and every interval is within
        :data:`UNIFORM_TOLERANCE` of the period.  The error names the 1-based row (also in ``err.row``).
    """
    arrays = [np.asarray(a, dtype=float).reshape(-1) for a in (time, cv, pv)]
    names = tuple(str(n) for n in names)
    where = source or "<arrays>"
    sizes = [a.size for a in arrays]
    if len(set(sizes)) != 1:
        raise LogError(f"time, cv and pv have different lengths {tuple(sizes)}", path=where,
                       fix="pass arrays of equal length")
    n = sizes[0]
    if n < MIN_SAMPLES:
        raise LogError(f"{n} samples: a log needs at least {MIN_SAMPLES}", path=where, fix="pass a longer record")
    for role, values, name in zip(("time", "cv", "pv"), arrays, names):
        require_finite(values, role, name, source)
    _require_increasing(arrays[0], names, where)
    _require_uniform(arrays[0], names, where)
    return Log(arrays[0], arrays[1], arrays[2], names, _units(units), source, tuple(notes),
               sp=sp, sp_name=sp_name if sp is not None else None)


def require_excitation(log: Log) -> None:
    """Refuse a log whose CV never changes.

    Raises
    ------
    LogError
        "CV never changes: there is nothing to identify", naming the CV column, when the
        CV's range is at most :data:`FLAT_CV_TOLERANCE` of max(1, max |CV|).
    """
    cv = log.cv
    scale = max(1.0, float(np.max(np.abs(cv)))) if cv.size else 1.0
    if cv.size == 0 or float(np.ptp(cv)) <= FLAT_CV_TOLERANCE * scale:
        raise LogError("CV never changes: there is nothing to identify", path=log.source, column=log.names[1],
                       fix="use a log with a step or other change in the controller output")


def require_rows(log: Log, n_needed: int, why: str) -> None:
    """Refuse a log with fewer than ``n_needed`` samples.

    Parameters
    ----------
    log : Log
    n_needed : int
        Samples the caller needs.
    why : str
        What needs them; the message reads "<why> needs at least N rows, the log has M".

    Raises
    ------
    LogError
    """
    if log.n < int(n_needed):
        raise LogError(f"{why} needs at least {int(n_needed)} rows, the log has {log.n}",
                       path=log.source or "<arrays>", fix="use a longer record or smaller settings")
