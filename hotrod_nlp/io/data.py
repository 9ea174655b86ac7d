"""Trend logs: reading them, refusing bad ones, and the immutable :class:`Log`.

A :class:`Log` is a uniformly sampled record of time (seconds), controller
output CV and process value PV.  :func:`read_log` builds one from the files PLC
trend tools and historians write; anything it cannot read *exactly* is refused
with a :class:`~hotrod_nlp.errors.LogError` naming the file, the 1-based line,
the column and the fix -- never a silent wrong number.  Whatever the loader
changes on purpose (masked cells, interpolated gaps, accepted clock jitter,
resampling) is written to :attr:`Log.notes`.

Formats read (the separator, decimal mark, quoting, BOM and line ends are
detected):

- the Hot Rod TSV, header ``"time" "CO" "PV"``;
- any CSV/TSV/semicolon/whitespace table with a header line, columns by name
  (case-insensitive, aliases :data:`TIME_ALIASES`, :data:`CV_ALIASES`,
  :data:`PV_ALIASES`) or by 0-based index;
- the RSView/Mathcad-style export of the seed worksheet: ``Date, Time,
  Millitm, Marker, <CV>, Sts_00, <PV>, Sts_01``; time is built from
  Date + Time + Millitm and the logger's millisecond jitter is accepted within
  :data:`JITTER_TOLERANCE` of the period;
- long (tag, time, value) exports through :func:`read_long_log`.

Time may be numbers (seconds, or ``time_unit``), clock times ``HH:MM:SS[.fff]``,
date-times (ISO ``YYYY-MM-DD HH:MM:SS``, US ``M/D/YYYY``, European
``D.M.YYYY``), or separate date and time columns.

Reading the 1318-row Hot Rod log takes a few milliseconds: no pandas, no
heavy imports.
"""

from __future__ import annotations

import csv
import datetime as _dt
import re
from dataclasses import dataclass, field

import numpy as np

from hotrod_nlp.errors import LogError

__all__ = [
    "Log",
    "read_log",
    "read_log_segments",
    "read_long_log",
    "log_from_arrays",
    "require_excitation",
    "require_rows",
    "TIME_ALIASES",
    "CV_ALIASES",
    "PV_ALIASES",
    "SENTINELS",
    "JITTER_TOLERANCE",
    "UNIFORM_TOLERANCE",
]

#: Header names recognised as the time column (compared case-insensitively).
TIME_ALIASES = ("time", "t", "sec", "secs", "seconds", "timestamp", "time_s", "ms", "msec", "millis",
                "milliseconds", "time_ms")
#: Header names recognised as the controller output.
CV_ALIASES = ("cv", "co", "op", "mv", "out", "output", "cv%", "co%", "op%")
#: Header names recognised as the process value.
PV_ALIASES = ("pv", "temp", "temperature")
#: Values PLCs and historians write for "no valid value" (INT limits of a 16-bit register).
SENTINELS = (32767.0, -32768.0)
#: Largest accepted deviation of a time stamp from the uniform grid, as a fraction of the
#: period.  The worksheet's logger stamps 1 s samples with +-10 ms of jitter (1 %).
JITTER_TOLERANCE = 0.1
#: Deviation below which a time axis counts as exactly uniform (floating-point rounding).
UNIFORM_TOLERANCE = 1e-6

_UNIT_SECONDS = {"s": 1.0, "sec": 1.0, "secs": 1.0, "seconds": 1.0, "ms": 1e-3, "msec": 1e-3,
                 "millis": 1e-3, "milliseconds": 1e-3, "min": 60.0, "minutes": 60.0, "h": 3600.0,
                 "hr": 3600.0, "hours": 3600.0}
_STATUS_TEXT = ("bad input", "i/o timeout", "#n/a", "n/a", "comm fail", "no data", "shutdown", "bad",
                "bad data", "calc failed", "scan off", "over range", "under range", "invalid",
                "not connected", "error", "timeout", "pt created", "no sample")
_MISSING_TEXT = ("nan", "na", "null", "none", "-nan", "#nan", "nan%")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_UNIT_IN_NAME = re.compile(r"^(.*?)\s*[\(\[]\s*([^\)\]]*?)\s*[\)\]]$")
_CLOCK = re.compile(r"(\d{1,2}):(\d{2})(?::(\d{2}(?:[.,]\d*)?))?\s*([AaPp][Mm])?")
_DATE_ISO = re.compile(r"(\d{4})-(\d{1,2})-(\d{1,2})")
_DATE_US = re.compile(r"(\d{1,2})/(\d{1,2})/(\d{2,4})")
_DATE_EU = re.compile(r"(\d{1,2})\.(\d{1,2})\.(\d{4})")
_DATETIME = re.compile(r"(?P<date>\d{4}-\d{1,2}-\d{1,2}|\d{1,2}/\d{1,2}/\d{2,4}|\d{1,2}\.\d{1,2}\.\d{4})"
                       r"(?:[ T]+(?P<clock>.+?))?\s*Z?")

_FIX_RESAMPLE = "pass --resample S (resample=S) to resample to a period of S seconds (CV held, PV linear)"
_FIX_GAP = ("pass --max-gap S (max_gap=S) to interpolate PV and hold CV across gaps up to S seconds, "
            "or split the record at longer gaps (gap='split')")


# ---------------------------------------------------------------------------------------------
# The Log


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)  # always a private copy
    a.setflags(write=False)
    return a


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
    """

    time: np.ndarray
    cv: np.ndarray
    pv: np.ndarray
    names: tuple = ("time", "cv", "pv")
    units: dict = field(default_factory=lambda: {"time": "s", "cv": None, "pv": None})
    source: str | None = None
    notes: tuple = ()

    def __post_init__(self):
        for k in ("time", "cv", "pv"):
            object.__setattr__(self, k, _frozen(getattr(self, k)).reshape(-1))
        if not (self.time.size == self.cv.size == self.pv.size):
            raise LogError(f"time, cv and pv have different lengths ({self.time.size}, {self.cv.size}, "
                           f"{self.pv.size})", path=self.source)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        units = {"time": "s", "cv": None, "pv": None}
        units.update(dict(self.units or {}))
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "notes", tuple(str(n) for n in self.notes))
        if self.source is not None:
            object.__setattr__(self, "source", str(self.source))

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time.size)

    def __len__(self) -> int:
        return self.n

    @property
    def sample_period(self) -> float:
        """The uniform sample period in seconds, ``(t[-1] - t[0]) / (n - 1)`` (NaN for n < 2)."""
        if self.n < 2:
            return float("nan")
        return float((self.time[-1] - self.time[0]) / (self.n - 1))

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` in seconds."""
        return float(self.time[-1] - self.time[0]) if self.n else 0.0

    def slice(self, start=None, stop=None) -> "Log":
        """The samples ``start:stop`` (0-based, Python slice semantics) as a new Log."""
        index = range(self.n)[slice(start, stop)]
        if len(index) < 2:
            raise LogError(f"slice {start}:{stop} of a {self.n}-sample log leaves {len(index)} samples; "
                           "a log needs at least 2", path=self.source, fix="choose a wider range")
        sl = slice(index.start, index.stop)
        note = f"sliced to samples {index.start}..{index.stop - 1} of {self.n}"
        return Log(self.time[sl], self.cv[sl], self.pv[sl], self.names, dict(self.units), self.source,
                   self.notes + (note,))

    def with_arrays(self, cv=None, pv=None) -> "Log":
        """A new Log with ``cv`` and/or ``pv`` replaced (same length, finite), everything else kept."""
        new_cv = self.cv if cv is None else np.asarray(cv, dtype=float).reshape(-1)
        new_pv = self.pv if pv is None else np.asarray(pv, dtype=float).reshape(-1)
        for role, values in (("cv", new_cv), ("pv", new_pv)):
            if values.size != self.n:
                raise LogError(f"new {role} has {values.size} samples, the log has {self.n}", path=self.source,
                               fix="pass an array of the log's length")
            _require_finite(values, role, self.names[1 if role == "cv" else 2], self.source)
        return Log(self.time, new_cv, new_pv, self.names, dict(self.units), self.source, self.notes)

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
        """Metadata for JSON (not the arrays)."""
        return {"source": self.source, "n": self.n, "sample_period": self.sample_period,
                "names": list(self.names), "units": dict(self.units), "notes": list(self.notes)}


def _require_finite(values, role, name, source):
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        err = LogError(f"row {i + 1}: {role} is {values[i]!r}, not a finite number", path=source or "<arrays>",
                       column=name, fix="pass finite values only")
        err.row = i + 1
        raise err


def log_from_arrays(time, cv, pv, *, names=("time", "cv", "pv"), units=None, source=None, notes=()) -> Log:
    """Build a :class:`Log` from arrays, validated like :func:`read_log`.

    Checks: equal lengths, at least 2 samples, finite values, strictly increasing time and
    uniform sampling (every interval within :data:`UNIFORM_TOLERANCE` of the period).
    A failure raises :class:`LogError` naming the 1-based row (also in ``err.row``).
    """
    arrays = [np.asarray(a, dtype=float).reshape(-1) for a in (time, cv, pv)]
    names = tuple(str(n) for n in names)
    where = source or "<arrays>"
    sizes = [a.size for a in arrays]
    if len(set(sizes)) != 1:
        raise LogError(f"time, cv and pv have different lengths {tuple(sizes)}", path=where,
                       fix="pass arrays of equal length")
    n = sizes[0]
    if n < 2:
        raise LogError(f"{n} samples: a log needs at least 2", path=where, fix="pass a longer record")
    for role, values, name in zip(("time", "cv", "pv"), arrays, names):
        _require_finite(values, role, name, source)
    t = arrays[0]
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "duplicated time stamp" if step[i - 1] == 0 else "time goes backwards"
        err = LogError(f"row {i + 1}: {what} (t = {t[i]:g} after {t[i - 1]:g})", path=where, column=names[0],
                       fix="time must increase strictly")
        err.row = i + 1
        raise err
    period = (t[-1] - t[0]) / (n - 1)
    reference = float(np.median(step))  # the first interval unlike most is the one reported
    off = (np.abs(step - reference) > UNIFORM_TOLERANCE * reference)
    if off.any():
        i = int(np.flatnonzero(off)[0]) + 1
        err = LogError(f"row {i + 1}: non-uniform sampling (interval {step[i - 1]:g} s, period {period:g} s)",
                       path=where, column=names[0], fix="resample to a uniform period first")
        err.row = i + 1
        raise err
    base_units = {"time": "s", "cv": None, "pv": None}
    base_units.update(dict(units or {}))
    return Log(t, arrays[1], arrays[2], names, base_units, source, tuple(notes))


def require_excitation(log: Log) -> None:
    """Raise :class:`LogError` when the CV is constant: "CV never changes: there is nothing to identify"."""
    cv = log.cv
    scale = max(1.0, float(np.max(np.abs(cv)))) if cv.size else 1.0
    if cv.size == 0 or float(np.ptp(cv)) <= 1e-9 * scale:
        raise LogError("CV never changes: there is nothing to identify", path=log.source, column=log.names[1],
                       fix="use a log with a step or other change in the controller output")


def require_rows(log: Log, n_needed: int, why: str) -> None:
    """Raise :class:`LogError` when the log has fewer than ``n_needed`` samples for ``why``."""
    if log.n < int(n_needed):
        raise LogError(f"{why} needs at least {int(n_needed)} rows, the log has {log.n}", path=log.source,
                       fix="use a longer record or smaller settings")


# ---------------------------------------------------------------------------------------------
# Options shared by every reader


@dataclass(frozen=True)
class _Options:
    resample: float | None = None
    time_unit: object = None
    delimiter: str | None = None
    decimal: str | None = None
    encoding: str | None = None
    mask_bad_cells: bool = False
    mask_sentinels: bool = False
    sentinels: tuple = SENTINELS
    max_gap: float | None = None
    gap: str = "interpolate"
    jitter_tolerance: float = JITTER_TOLERANCE


def _check_options(opts: _Options, path):
    def bad(text, fix):
        raise LogError(text, path=path, fix=fix)

    if opts.resample is not None and not (isinstance(opts.resample, (int, float)) and np.isfinite(opts.resample)
                                          and opts.resample > 0):
        bad(f"resample period {opts.resample!r} is not a positive number of seconds", "pass e.g. --resample 1")
    if opts.max_gap is not None and not (isinstance(opts.max_gap, (int, float)) and opts.max_gap >= 0):
        bad(f"max_gap {opts.max_gap!r} is not a non-negative number of seconds", "pass e.g. max_gap=10")
    if opts.gap not in ("interpolate", "split"):
        bad(f"gap={opts.gap!r} is not one of 'interpolate', 'split'", "pass gap='interpolate' or gap='split'")
    if opts.decimal not in (None, ".", ","):
        bad(f"decimal={opts.decimal!r} is not '.' or ','", "pass decimal='.' or decimal=','")
    if opts.delimiter is not None and (not isinstance(opts.delimiter, str) or len(opts.delimiter) != 1
                                       or opts.delimiter in "\"\r\n"):
        bad(f"delimiter={opts.delimiter!r} is not a single separator character", "pass e.g. delimiter=';'")
    if opts.delimiter == "," and opts.decimal == ",":
        bad("decimal commas cannot be read from a comma-separated file", "export with ';' or tab between columns")
    if not (0 < opts.jitter_tolerance < 0.5):
        bad(f"jitter_tolerance={opts.jitter_tolerance!r} must lie in (0, 0.5)", "pass e.g. 0.1")


def _time_scale(unit, path):
    """Seconds per time unit from a name ('ms', 's', 'min', 'h') or a positive number."""
    if unit is None:
        return None
    if isinstance(unit, (int, float)) and not isinstance(unit, bool):
        if unit > 0 and np.isfinite(unit):
            return float(unit)
    elif isinstance(unit, str) and unit.strip().lower() in _UNIT_SECONDS:
        return _UNIT_SECONDS[unit.strip().lower()]
    raise LogError(f"time_unit {unit!r} is not one of ms, s, min, h or a positive number of seconds per unit",
                   path=path, fix="pass time_unit='ms' (or 's', 'min', 'h')")


# ---------------------------------------------------------------------------------------------
# Text -> table of cells


@dataclass
class _Table:
    path: str
    header: list | None          # column names, or None when the file has no header line
    rows: list                   # list of (line number, list of cell strings)
    delimiter: str | None        # None: whitespace
    decimal: str
    notes: list
    header_line: int = 1         # file line of the header (or of the first row without one)


def _decode(raw: bytes, path, encoding):
    if not raw.strip():
        raise LogError("the file is empty", path=path, line=1,
                       fix="export the trend log with a header line and data rows")
    notes = []
    if encoding:
        try:
            return raw.decode(encoding).lstrip("\ufeff"), notes
        except (UnicodeDecodeError, LookupError) as exc:
            raise LogError(f"cannot decode the file as {encoding}: {exc}", path=path,
                           fix="pass the file's encoding") from None
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            text = raw.decode("utf-16")
        except UnicodeDecodeError:
            raise LogError("the file has a UTF-16 byte-order mark but is not valid UTF-16", path=path,
                           fix="save the file as UTF-8") from None
        notes.append("decoded as UTF-16 (byte-order mark)")
        return text.lstrip("\ufeff"), notes
    if b"\x00" in raw:
        line = raw[: raw.index(b"\x00")].count(b"\n") + 1
        raise LogError("the file contains NUL bytes: it is binary or UTF-16 without a byte-order mark", path=path,
                       line=line, fix="export the trend as a text file (CSV/TSV, UTF-8)")
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
        notes.append("UTF-8 byte-order mark skipped")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        text = raw.decode("latin-1")
        line = raw[: exc.start].count(b"\n") + 1
        notes.append(f"not UTF-8 (first odd byte on line {line}): read as Latin-1")
    return text, notes


def _split_quoted(line, delimiter):
    try:
        return next(csv.reader([line], delimiter=delimiter, quotechar='"', skipinitialspace=True))
    except (csv.Error, StopIteration):
        return line.split(delimiter)


_WS_CELL = re.compile(r'"[^"]*"|\S+')


def _cells(line, delimiter):
    if delimiter is None:
        cells = _WS_CELL.findall(line)
    elif '"' in line:
        cells = _split_quoted(line, delimiter)
    else:
        cells = line.split(delimiter)
    out = []
    for c in cells:
        c = c.strip().strip("\ufeff").strip()
        if len(c) >= 2 and c[0] == c[-1] and c[0] in "\"'":
            c = c[1:-1].strip()
        out.append(c)
    return out


def _unquoted(line):
    return re.sub(r'"[^"]*"', "x", line)


def _detect_delimiter(header_line, sample_lines):
    head = _unquoted(header_line)
    counts = {d: head.count(d) for d in ("\t", ";", ",", "|")}
    present = [d for d in counts if counts[d] > 0]
    if not present:
        return None
    consistent = [d for d in present
                  if sample_lines and all(_unquoted(s).count(d) == counts[d] for s in sample_lines)]
    for d in ("\t", ";", ",", "|"):
        if d in consistent:
            return d
    # No separator agrees with the data: take the header's most frequent one and let the
    # ragged-row check report the first line that does not fit.
    return max(present, key=lambda d: counts[d])


def _is_number(cell, decimal):
    if decimal == ",":
        cell = cell.replace(",", ".")
    return _NUMBER.fullmatch(cell) is not None


def _read_table(path, opts: _Options) -> _Table:
    path = str(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise LogError("file not found", path=path, fix="check the path") from None
    except IsADirectoryError:
        raise LogError("this is a folder, not a log file", path=path, fix="pass the log file itself") from None
    except OSError as exc:
        raise LogError(f"cannot read the file ({exc.strerror or exc})", path=path,
                       fix="check the path and permissions") from None
    text, notes = _decode(raw, path, opts.encoding)
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")

    numbered = []          # (line number, text) of content lines
    blank_inside = 0
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped or not stripped.strip(",;\t|"):
            if numbered:
                blank_inside += 1
            continue
        if stripped.startswith("#"):
            continue
        numbered.append((number, line))
    if not numbered:
        raise LogError("the file has no content (only blank or comment lines)", path=path, line=1,
                       fix="export the trend log with a header line and data rows")
    # Blank lines after the last row are ordinary; blank lines between rows are reported.
    trailing = sum(1 for line in lines[numbered[-1][0]:] if not line.strip())
    blank_inside -= trailing
    if blank_inside > 0:
        notes.append(f"{blank_inside} blank line(s) between data rows skipped")

    header_number, header_line = numbered[0]
    delimiter = opts.delimiter
    if delimiter is None:
        delimiter = _detect_delimiter(header_line, [ln for _, ln in numbered[1:21]])
    header = _cells(header_line, delimiter)
    rows = [(number, _cells(line, delimiter)) for number, line in numbered[1:]]

    # Mathcad's matrix display: a first line of column indices 0 1 2 ... and a row index in front.
    index_line = header[1:] if header and header[0] == "" else header
    if (len(index_line) >= 3 and index_line == [str(i) for i in range(len(index_line))] and rows
            and len(rows[0][1]) == len(index_line) + 1 and rows[0][1][0] == "0"
            and not _is_number(rows[0][1][1], ".")):
        header = rows[0][1][1:]
        header_number = rows[0][0]
        rows = [(number, cells[1:]) for number, cells in rows[1:]]
        notes.append("Mathcad matrix display: index row and index column skipped")

    decimal = opts.decimal
    sample = [c for _, cells in rows[:50] for c in cells]
    if decimal is None:
        decimal = "."
        if delimiter != ",":
            comma = sum(1 for c in sample if re.fullmatch(r"[+-]?\d*,\d+", c))
            point = sum(1 for c in sample if re.fullmatch(r"[+-]?\d*\.\d+(?:[eE][+-]?\d+)?", c))
            if comma and point:
                bad = next(((n, j) for n, cells in rows[:50] for j, c in enumerate(cells)
                            if re.fullmatch(r"[+-]?\d*,\d+", c)), (header_number + 1, 0))
                raise LogError("the file mixes decimal commas and decimal points", path=path, line=bad[0],
                               column=_colname(header, bad[1]),
                               fix="pass decimal=',' or decimal='.' (or export with one decimal mark)")
            if comma:
                decimal = ","
                notes.append("decimal commas read as decimal points")
    header_is_names = any(c and not _is_number(c, decimal) for c in header)
    if not header_is_names:
        rows = [(header_number, header)] + rows
        header = None
    if not rows:
        raise LogError("no data rows after the header", path=path, line=header_number,
                       fix="export the trend log with its data rows")
    return _Table(path, header, rows, delimiter, decimal, notes, header_number)


def _colname(header, j):
    if header is not None and 0 <= j < len(header) and header[j]:
        return header[j]
    return j + 1  # 1-based column number when there is no name


# ---------------------------------------------------------------------------------------------
# Column choice


def _split_unit(name):
    m = _UNIT_IN_NAME.match(name)
    if m and m.group(1):
        return m.group(1).strip(), m.group(2).strip() or None
    return name.strip(), None


def _tokens(base):
    return [t for t in re.split(r"[._\s\-:/]+", base.lower()) if t]


def _find_alias(header, candidates, aliases, role, path, line):
    """Index of the one column among ``candidates`` whose name is an alias of ``role``."""
    bases = {j: _split_unit(header[j])[0].lower() for j in candidates}
    exact = [j for j in candidates if bases[j] in aliases]
    found = exact or [j for j in candidates
                      if (tok := _tokens(bases[j])) and (tok[0] in aliases or tok[-1] in aliases)]
    if len(found) > 1:
        listed = ", ".join(repr(header[j]) for j in found)
        raise LogError(f"ambiguous {role} column: {listed} all look like the {role}", path=path, line=line,
                       column=header[found[0]],
                       fix=f"choose one with {role.lower()}=NAME or a 0-based index (--{role.lower()} COL)")
    return found[0] if found else None


def _resolve(table, spec, role, aliases, candidates, taken):
    """0-based column index for ``role`` ('time', 'CV' or 'PV') given by name, index or alias."""
    header, path, line = table.header, table.path, table.header_line
    ncols = len(header) if header is not None else len(table.rows[0][1])
    names = ", ".join(repr(h) for h in header) if header is not None else f"{ncols} unnamed columns"
    flag = f"--{role.lower()}"
    if isinstance(spec, bool):
        raise LogError(f"{role} column {spec!r} is neither a name nor an index", path=path, fix=f"pass {flag} COL")
    if isinstance(spec, (int, np.integer)):
        j = int(spec)
        if not 0 <= j < ncols:
            raise LogError(f"{role} column index {j} is out of range: the file has {ncols} columns "
                           f"(0..{ncols - 1}): {names}", path=path, line=line,
                           fix=f"pass a 0-based index below {ncols} or a name ({flag} COL)")
        return j
    if isinstance(spec, str):
        if header is None:
            if spec.strip().lstrip("-").isdigit():
                return _resolve(table, int(spec), role, aliases, candidates, taken)
            raise LogError(f"the file has no header line, so there is no column named {spec!r}", path=path,
                           line=line, fix=f"choose the {role} column by 0-based index ({flag} N)")
        key = spec.strip().strip('"').strip().lower()
        found = [j for j, h in enumerate(header) if h.lower() == key]
        if not found:
            found = [j for j, h in enumerate(header) if _split_unit(h)[0].lower() == key]
        if not found:
            raise LogError(f"no column named {spec!r} for the {role}; columns found: {names}", path=path, line=line,
                           fix=f"pass one of the names above or a 0-based index ({flag} COL)")
        if len(found) > 1:
            raise LogError(f"ambiguous {role} column: {len(found)} columns are named {spec!r} (0-based "
                           f"{', '.join(map(str, found))})", path=path, line=line, column=spec,
                           fix=f"choose by 0-based index ({flag} N)")
        return found[0]
    if spec is not None:
        raise LogError(f"{role} column {spec!r} is neither a name nor an index", path=path, fix=f"pass {flag} COL")
    if header is None:
        raise LogError("the first line has no column names, so the columns cannot be told apart", path=path,
                       line=line, fix="add a header line such as 'time,CV,PV', or give all three columns by 0-based "
                                      "index (--time 0 --cv 1 --pv 2)")
    j = _find_alias(header, [c for c in candidates if c not in taken], aliases, role, path, line)
    if j is None:
        again = _find_alias(header, [c for c in candidates if c in taken], aliases, role, path, line)
        if again is not None:
            raise LogError(f"the same column {header[again]!r} was chosen as {taken[again]} and {role}", path=path,
                           line=line, fix=f"choose different columns (--{role.lower()} COL)")
        raise LogError(f"no {role} column found; columns found: {names}", path=path, line=line,
                       fix=f"name the {role} column ({flag} COL, by name or 0-based index)")
    return j


# ---------------------------------------------------------------------------------------------
# Cells -> numbers


def _bad_cell(table, number, j, cell, *, can_mask):
    name = _colname(table.header, j)
    low = cell.strip().lower()
    mask_hint = (" or mask such cells as gaps with --mask-bad-cells (mask_bad_cells=True) and "
                 "--max-gap S" if can_mask else "")
    if cell == "":
        what, fix = "blank cell", "fill in the value or delete the row" + mask_hint
    elif low in _MISSING_TEXT:
        what, fix = f"missing value {cell!r}", "fill in the value or delete the row" + mask_hint
    elif low.lstrip("+-") in ("inf", "infinity"):
        what, fix = f"infinite value {cell!r}", "replace it with a number or delete the row" + mask_hint
    elif low in _STATUS_TEXT:
        what, fix = f"status text {cell!r} instead of a number", "delete the row" + mask_hint
    elif table.decimal == "." and re.fullmatch(r"[+-]?\d*,\d+", cell):
        what, fix = f"decimal comma in {cell!r}", "pass decimal=',' (and use ';' or tab between columns)"
    else:
        what, fix = f"non-numeric value {cell!r}", "correct the cell or delete the row" + mask_hint
    return LogError(what, path=table.path, line=number, column=name, fix=fix)


def _numbers(table, j, *, can_mask, mask):
    """Column j as floats; bad cells raise, or become NaN when ``mask``; also returns the mask."""
    cells = [cells[j] for _, cells in table.rows]
    if table.decimal == ",":
        cells = [c.replace(",", ".") for c in cells]
    match = _NUMBER.fullmatch
    if all(map(match, cells)):
        values = np.array(cells, dtype=float)
        if np.all(np.isfinite(values)):
            return values, None
        i = int(np.flatnonzero(~np.isfinite(values))[0])
        raise LogError(f"number {table.rows[i][1][j]!r} is out of the floating-point range", path=table.path,
                       line=table.rows[i][0], column=_colname(table.header, j), fix="correct the cell")
    values = np.empty(len(cells))
    bad = np.zeros(len(cells), dtype=bool)
    for i, c in enumerate(cells):
        if match(c) and np.isfinite(float(c)):
            values[i] = float(c)
        elif mask:
            values[i] = np.nan
            bad[i] = True
        else:
            raise _bad_cell(table, table.rows[i][0], j, table.rows[i][1][j], can_mask=can_mask)
    return values, bad


def _check_ragged(table, used):
    width = len(table.header) if table.header is not None else len(table.rows[0][1])
    for number, cells in table.rows:
        if len(cells) != width:
            if len(cells) < width:
                missing = _colname(table.header, len(cells))
                what = f"ragged row: {len(cells)} cells, the header has {width}"
                column = missing
            else:
                what = f"ragged row: {len(cells)} cells, the header has {width}"
                column = width + 1
            fix = "every row needs one value per column"
            if table.delimiter == "," and len(cells) > width:
                fix += ("; if the file uses decimal commas, separate the columns with ';' or tab "
                        "(decimal commas cannot be told apart from comma separators)")
            raise LogError(what, path=table.path, line=number, column=column, fix=fix)


def _parse_date(text):
    m = _DATE_ISO.fullmatch(text)
    if m:
        y, mo, d = int(m.group(1)), int(m.group(2)), int(m.group(3))
    else:
        m = _DATE_US.fullmatch(text)
        if m:
            mo, d, y = int(m.group(1)), int(m.group(2)), int(m.group(3))
        else:
            m = _DATE_EU.fullmatch(text)
            if not m:
                return None
            d, mo, y = int(m.group(1)), int(m.group(2)), int(m.group(3))
    if y < 100:
        y += 2000
    try:
        return _dt.date(y, mo, d).toordinal()
    except ValueError:
        return None


def _parse_clock(text):
    m = _CLOCK.fullmatch(text.strip())
    if not m:
        return None
    h, mi = int(m.group(1)), int(m.group(2))
    s = float(m.group(3).replace(",", ".")) if m.group(3) else 0.0
    ampm = (m.group(4) or "").lower()
    if ampm:
        if not 1 <= h <= 12:
            return None
        h = h % 12 + (12 if ampm == "pm" else 0)
    if h > 23 or mi > 59 or s >= 61:
        return None
    return h * 3600.0 + mi * 60.0 + s


class _TimeParser:
    """Turns time cells into seconds: numbers, clock times, or date-times (kind fixed by the first row)."""

    def __init__(self, table, j, scale, date_j=None, ms_j=None, scale_note=True):
        self.table, self.j, self.scale, self.date_j, self.ms_j = table, j, scale, date_j, ms_j
        self.scale_note = scale_note
        self.notes = []
        self.origin = None  # absolute seconds of t = 0 when the time comes from clock/date stamps

    def _fail(self, number, j, what, fix):
        raise LogError(what, path=self.table.path, line=number, column=_colname(self.table.header, j), fix=fix)

    def parse(self):
        rows, j = self.table.rows, self.j
        first = rows[0][1][j]
        if self.date_j is None and _is_number(first, self.table.decimal):
            values, _ = _numbers(self.table, j, can_mask=False, mask=False)
            scale = 1.0 if self.scale is None else self.scale
            if scale != 1.0 and self.scale_note:
                self.notes.append(f"time converted to seconds (x {scale:g})")
            return values * scale, False
        dates = {}
        out = np.empty(len(rows))
        day_numbers = np.zeros(len(rows), dtype=np.int64)
        kind = None
        for i, (number, cells) in enumerate(rows):
            cell = cells[j]
            day = None
            if self.date_j is not None:
                dcell = cells[self.date_j]
                day = dates.get(dcell)
                if day is None:
                    day = _parse_date(dcell)
                    if day is None:
                        self._fail(number, self.date_j, f"cannot read the date {dcell!r}",
                                   "write dates as YYYY-MM-DD, M/D/YYYY or D.M.YYYY")
                    dates[dcell] = day
                seconds = _parse_clock(cell)
                if seconds is None:
                    self._fail(number, j, f"cannot read the clock time {cell!r}", "write times as HH:MM:SS[.fff]")
            else:
                m = _DATETIME.fullmatch(cell)
                if m:
                    day = dates.get(m.group("date"))
                    if day is None:
                        day = _parse_date(m.group("date"))
                        dates[m.group("date")] = day
                    seconds = _parse_clock(m.group("clock")) if m.group("clock") else 0.0
                    if day is None or seconds is None:
                        self._fail(number, j, f"cannot read the date-time {cell!r}",
                                   "write date-times as YYYY-MM-DD HH:MM:SS[.fff]")
                    this = "datetime"
                else:
                    seconds = _parse_clock(cell)
                    if seconds is None:
                        self._fail(number, j, f"time {cell!r} is neither a number nor a clock time" if cell
                                   else "blank time cell", "write the time as seconds, HH:MM:SS or a date-time")
                    this = "clock"
                if kind is None:
                    kind = this
                elif kind != this:
                    self._fail(number, j, f"time {cell!r} is a {this} but earlier rows hold a {kind}",
                               "use one time format throughout")
            if self.ms_j is not None:
                ms = cells[self.ms_j]
                if not _NUMBER.fullmatch(ms) or not 0 <= float(ms) < 1000:
                    self._fail(number, self.ms_j, f"milliseconds {ms!r} are not a number from 0 to 999",
                               "correct the cell")
                seconds += float(ms) / 1000.0
            # Day number and seconds of the day kept apart: ordinal days x 86400 is ~6e10 s, where a
            # float64 resolves only ~1e-5 s; differences are formed before they are combined.
            day_numbers[i] = day or 0
            out[i] = seconds
        if self.date_j is None and kind == "clock":
            # Clock times without a date: a drop of more than 12 h is the midnight roll-over.
            drops = np.flatnonzero(np.diff(out) < -43200.0)
            if drops.size:
                for k in drops:
                    out[k + 1:] += 86400.0
                self.notes.append(f"clock time passed midnight {drops.size} time(s): 24 h added after each")
        if day_numbers.any():
            out += (day_numbers - day_numbers[0]) * 86400.0
        start = out[0]
        self.origin = (int(day_numbers[0]), float(start))
        if self.date_j is not None or kind == "datetime":
            stamp = _dt.datetime.fromordinal(int(day_numbers[0])) + _dt.timedelta(seconds=float(start))
            self.notes.append(f"time from time stamps, t = 0 at {stamp.isoformat(sep=' ', timespec='milliseconds')}")
        else:
            self.notes.append(f"time from clock times, t = 0 at {rows[0][1][j]}")
        return out - start, True


# ---------------------------------------------------------------------------------------------
# Raw series -> uniform Log


def _gap_runs(missing):
    """(start, stop) index pairs of runs of True in a boolean array."""
    if not missing.any():
        return []
    edges = np.diff(np.concatenate(([0], missing.view(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _regularize(path, t, cv, pv, lines, names, units, notes, opts: _Options):
    """Validate the time axis, handle jitter, gaps, masked cells and resampling; return Log segments."""
    n = t.size
    col_t = names[0]
    if n < 2:
        raise LogError(f"only {n} data row: a log needs at least 2", path=path, line=int(lines[0]) if n else None,
                       fix="export a longer record")
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        if step[i - 1] == 0:
            raise LogError(f"duplicated time stamp (t = {t[i]:g} s also on line {int(lines[i - 1])})", path=path,
                           line=int(lines[i]), column=col_t,
                           fix="delete the duplicated row, or export with finer time resolution")
        raise LogError(f"time not strictly increasing (t = {t[i]:g} s after {t[i - 1]:g} s)", path=path,
                       line=int(lines[i]), column=col_t, fix="sort the rows by time or remove the stray rows")

    if opts.resample is not None:
        return [_resample(path, t, cv, pv, lines, names, units, notes, opts)]

    tol = opts.jitter_tolerance

    def misfits(p):
        kk = np.rint(step / p)
        return kk, (kk < 1) | (np.abs(step - kk * p) > tol * p)

    # The nominal period: the median interval, or -- when missing samples make the median a
    # multiple -- the median of the shortest intervals; whichever explains more intervals.
    # A log with a few gaps still has mostly single intervals, so the shorter candidate must explain
    # at least half of the intervals as single steps.
    period0 = float(np.median(step))
    k, off = misfits(period0)
    if off.any():
        shortest = float(np.median(step[step <= 1.5 * step.min()]))
        k2, off2 = misfits(shortest)
        if off2.sum() < off.sum() and np.count_nonzero(k2 == 1) >= 0.5 * k2.size:
            period0, k, off = shortest, k2, off2
    if off.any():
        i = int(np.flatnonzero(off)[0]) + 1
        raise LogError(f"non-uniform sampling: interval {step[i - 1]:g} s before this row, the period is "
                       f"{period0:g} s", path=path, line=int(lines[i]), column=col_t, fix=_FIX_RESAMPLE)
    if k.sum() > 100 * n + 10000:
        i = int(np.argmax(k)) + 1
        raise LogError(f"gap of {step[i - 1]:g} s ({int(k[i - 1]) - 1} missing samples at {period0:g} s) is far too "
                       "long to fill", path=path, line=int(lines[i]), column=col_t,
                       fix="split the record or remove the stray time stamp")
    index = np.concatenate(([0], np.cumsum(k))).astype(np.int64)
    # The period and origin of the grid by least squares over all stamps: a logger whose
    # clock runs slightly slow drifts, and the fit follows it.
    period, origin = np.polyfit(index, t - t[0], 1)  # relative to t[0]: epoch-sized stamps stay well conditioned
    deviation = (t - t[0]) - (origin + period * index)
    worst = float(np.max(np.abs(deviation)))
    if worst > tol * period:
        i = int(np.argmax(np.abs(deviation)))
        raise LogError(f"time stamps drift {worst:g} s from a uniform {period:g} s grid", path=path,
                       line=int(lines[i]), column=col_t, fix=_FIX_RESAMPLE)
    exact = worst <= UNIFORM_TOLERANCE * period
    if exact and np.all(k == 1):
        grid_t = t
    else:
        # The grid starts at the first stamp (t = 0 stays 0); its period is the fitted one,
        # or, for exactly uniform stamps with missing samples, the end-to-end mean.
        if exact:
            period = (t[-1] - t[0]) / index[-1]
        grid_t = t[0] + period * np.arange(index[-1] + 1)
        if not exact:
            notes.append(f"time-stamp jitter up to {worst * 1000:.3g} ms around a uniform {period:.6g} s grid "
                         f"accepted (tolerance {tol:g} of the period); time replaced by the grid")
    m = index[-1] + 1
    full_cv = np.full(m, np.nan)
    full_pv = np.full(m, np.nan)
    full_cv[index] = cv
    full_pv[index] = pv
    # file line of each grid point (the next real row for a missing sample)
    pos = np.searchsorted(index, np.arange(m))
    grid_lines = np.asarray(lines)[np.minimum(pos, n - 1)]

    missing_cv = np.isnan(full_cv)
    missing_pv = np.isnan(full_pv)
    if not (missing_cv.any() or missing_pv.any()):
        return [Log(grid_t, full_cv, full_pv, names, units, path, tuple(notes))]

    # Gaps: missing samples (time jumps) and masked cells.
    runs = sorted(set((int(a), int(b), role) for role, miss in (("CV", missing_cv), ("PV", missing_pv))
                      for a, b in _gap_runs(miss)))
    leading = max([b for a, b, _ in runs if a == 0], default=0)
    trailing = min([a for a, b, _ in runs if b == m], default=m)
    if opts.max_gap is None:
        a, b, role = runs[0]
        span = (b - a + 1) * period
        rows_missing = bool(np.all(np.isin(np.arange(a, b), index, invert=True)))
        cause = "missing samples" if rows_missing else f"masked {role} cells"
        column = names[0] if rows_missing else names[1] if role == "CV" else names[2]
        raise LogError(f"gap: {cause}, {b - a} sample(s) ({span:g} s between valid samples)", path=path,
                       line=int(grid_lines[a]), column=column, fix=_FIX_GAP)
    if leading >= trailing:
        raise LogError("no sample has both a valid CV and a valid PV", path=path, fix="check the masked columns")
    # Gaps longer than max_gap (CV and PV runs may overlap: merge them) end a segment.
    long_runs = []
    filled = 0
    for a, b, role in runs:
        if a == 0 or b == m:
            continue
        span = (b - a + 1) * period
        if span > opts.max_gap + 1e-9 * period:
            if opts.gap != "split":
                rows_missing = bool(np.all(np.isin(np.arange(a, b), index, invert=True)))
                what = "missing samples" if rows_missing else f"masked {role} cells"
                column = names[0] if rows_missing else names[1] if role == "CV" else names[2]
                raise LogError(f"gap ({what}) of {span:g} s between valid samples exceeds max_gap = "
                               f"{opts.max_gap:g} s", path=path, line=int(grid_lines[a]), column=column,
                               fix="raise --max-gap, or split the record at long gaps (gap='split')")
            if long_runs and a <= long_runs[-1][1]:
                long_runs[-1] = (long_runs[-1][0], max(b, long_runs[-1][1]))
            else:
                long_runs.append((a, b))
        else:
            filled += b - a
    segments_bounds = []
    seg_start = leading
    for a, b in long_runs:
        segments_bounds.append((seg_start, a))
        seg_start = b
    segments_bounds.append((seg_start, trailing))
    # Fill short gaps: PV linearly, CV held (what the controller output did between scans).
    idx = np.arange(m)
    ok_pv = ~missing_pv
    ok_cv = ~missing_cv
    fill_pv = np.interp(idx, idx[ok_pv], full_pv[ok_pv])
    last = np.maximum.accumulate(np.where(ok_cv, idx, -1))
    fill_cv = full_cv[np.maximum(last, 0)]
    if leading:
        notes.append(f"first {leading} sample(s) dropped: no valid CV/PV before line {int(grid_lines[leading])}")
    if trailing < m:
        notes.append(f"last {m - trailing} sample(s) dropped: no valid CV/PV after line {int(grid_lines[trailing - 1])}")
    if filled:
        notes.append(f"{filled} missing sample value(s) filled across gaps up to max_gap = {opts.max_gap:g} s "
                     "(PV linearly, CV held)")
    logs = []
    for a, b in segments_bounds:
        if b - a < 2:
            continue
        seg_notes = list(notes)
        if len(segments_bounds) > 1:
            seg_notes.append(f"segment of lines {int(grid_lines[a])}..{int(grid_lines[b - 1])}: the record was split "
                             f"at {len(segments_bounds) - 1} gap(s) longer than max_gap = {opts.max_gap:g} s")
        logs.append(Log(grid_t[a:b], fill_cv[a:b], fill_pv[a:b], names, units, path, tuple(seg_notes)))
    if not logs:
        raise LogError("every segment between gaps is shorter than 2 samples", path=path, fix="raise --max-gap")
    return logs


def _resample(path, t, cv, pv, lines, names, units, notes, opts):
    period = float(opts.resample)
    ok_cv, ok_pv = np.isfinite(cv), np.isfinite(pv)
    if ok_cv.sum() < 1 or ok_pv.sum() < 2:
        raise LogError("too few valid samples to resample", path=path, fix="check the masked cells")
    start = max(t[ok_cv][0], t[ok_pv][0])
    stop = t[ok_pv][-1]
    span = (stop - start) / period
    if span > 100 * t.size + 10000:
        i = int(np.argmax(np.diff(t))) + 1
        raise LogError(f"resampling {stop - start:g} s at {period:g} s would make {span:.3g} samples out of {t.size}",
                       path=path, line=int(np.asarray(lines)[i]), column=names[0],
                       fix="check the time column for a stray stamp, or pass a larger --resample period")
    count = int(np.floor(span + 1e-9)) + 1
    if count < 2:
        raise LogError(f"the record ({stop - start:g} s) is shorter than two resampling periods of {period:g} s",
                       path=path, fix="pass a smaller --resample period")
    grid = start + period * np.arange(count)
    tc, vc = t[ok_cv], cv[ok_cv]
    new_cv = vc[np.maximum(np.searchsorted(tc, grid + 1e-9 * period, side="right") - 1, 0)]
    new_pv = np.interp(grid, t[ok_pv], pv[ok_pv])
    longest = 0.0
    for ok, role in ((ok_cv, "CV"), (ok_pv, "PV")):
        tv = t[ok]
        if tv.size > 1:
            steps = np.diff(tv)
            i = int(np.argmax(steps))
            longest = max(longest, float(steps[i]))
            if opts.max_gap is not None and steps[i] > opts.max_gap + 1e-9:
                line = int(np.asarray(lines)[ok][i + 1])
                raise LogError(f"gap of {steps[i]:g} s between valid {role} samples exceeds max_gap = "
                               f"{opts.max_gap:g} s", path=path, line=line,
                               column=names[1] if role == "CV" else names[2], fix="raise --max-gap")
    masked = int((~ok_cv).sum() + (~ok_pv).sum())
    notes.append(f"resampled from {t.size} samples (longest interval {longest:g} s) to {count} samples at "
                 f"{period:g} s: CV by zero-order hold, PV linearly"
                 + (f"; {masked} masked cell(s) skipped" if masked else ""))
    return Log(grid, new_cv, new_pv, names, units, path, tuple(notes))


def _mask_sentinels(path, table_lines, values, name, opts, masks):
    if not opts.sentinels:
        return values
    hit = np.isin(values, np.asarray(opts.sentinels, dtype=float))
    if not hit.any():
        return values
    i = int(np.flatnonzero(hit)[0])
    if not opts.mask_sentinels:
        raise LogError(f"sentinel value {values[i]:g} (a PLC 'no valid value' marker) in {int(hit.sum())} cell(s)",
                       path=path, line=int(table_lines[i]), column=name,
                       fix="mask sentinel cells as gaps with --mask-sentinels (mask_sentinels=True) and --max-gap S")
    masks.append(f"{int(hit.sum())} sentinel cell(s) ({', '.join(f'{s:g}' for s in opts.sentinels)}) in column "
                 f"{name!r} masked, first on line {int(table_lines[i])}")
    values = values.copy()
    values[hit] = np.nan
    return values


def _finish(table, t, cv, pv, names, units, notes, opts):
    lines = np.array([number for number, _ in table.rows])
    masks = []
    cv = _mask_sentinels(table.path, lines, cv, names[1], opts, masks)
    pv = _mask_sentinels(table.path, lines, pv, names[2], opts, masks)
    notes = list(notes) + masks
    return _regularize(table.path, t, cv, pv, lines, names, units, notes, opts)


# ---------------------------------------------------------------------------------------------
# Wide tables (one row per sample)


def _segments(path, time, cv, pv, opts: _Options):
    from hotrod_nlp.io.outputs import register_input

    _check_options(opts, str(path))
    table = _read_table(path, opts)
    register_input(path)
    notes = list(table.notes)
    header = table.header
    width = len(header) if header is not None else len(table.rows[0][1])
    if header is not None:
        low = [h.lower() for h in header]
    else:
        low = [""] * width

    date_j = ms_j = None
    status_of = {}
    is_rsview = header is not None and "millitm" in low and "date" in low and "time" in low
    if is_rsview:
        date_j, ms_j = low.index("date"), low.index("millitm")
        time_default = low.index("time")
        values = [j for j, h in enumerate(low) if h not in ("date", "time", "millitm", "marker")
                  and not h.startswith("sts")]
        for j, h in enumerate(low):
            if h.startswith("sts") and j > 0 and (j - 1) in values:
                status_of[j - 1] = j
        time_j = _resolve(table, time, "time", TIME_ALIASES, range(width), {}) if time is not None \
            else time_default
        if cv is None and pv is None and not any(_split_unit(header[j])[0].lower() in CV_ALIASES + PV_ALIASES
                                                 for j in values):
            if len(values) != 2:
                raise LogError(f"the export has {len(values)} value columns "
                               f"({', '.join(repr(header[j]) for j in values)}): which is CV and which PV?",
                               path=table.path, line=table.header_line, fix="choose them with --cv COL --pv COL")
            cv_j, pv_j = values
            notes.append(f"RSView/Mathcad-style export: CV is column {header[cv_j]!r} and PV column "
                         f"{header[pv_j]!r} by position, as in the seed worksheet (choose with --cv/--pv)")
        else:
            cv_j = _resolve(table, cv, "CV", CV_ALIASES, values, {time_j: "time"})
            pv_j = _resolve(table, pv, "PV", PV_ALIASES, values, {time_j: "time", cv_j: "CV"})
    else:
        everything = range(width)
        time_j = _resolve(table, time, "time", TIME_ALIASES, everything, {})
        cv_j = _resolve(table, cv, "CV", CV_ALIASES, everything, {time_j: "time"})
        pv_j = _resolve(table, pv, "PV", PV_ALIASES, everything, {time_j: "time", cv_j: "CV"})
        if header is not None and "date" in low and low.index("date") not in (time_j, cv_j, pv_j):
            first = table.rows[0][1][time_j] if len(table.rows[0][1]) > time_j else ""
            if ":" in first and _DATETIME.fullmatch(first) is None:
                date_j = low.index("date")
    chosen = {"time": time_j, "CV": cv_j, "PV": pv_j}
    for a in chosen:
        for b in chosen:
            if a < b and chosen[a] == chosen[b]:
                raise LogError(f"the same column {_colname(header, chosen[a])!r} was chosen as {a} and {b}",
                               path=table.path, line=table.header_line, fix="choose different columns")
    _check_ragged(table, chosen.values())

    # time unit: option, else from the header ("time (ms)", "time_ms", "ms")
    scale = _time_scale(opts.time_unit, table.path)
    if scale is None and header is not None:
        base, unit = _split_unit(header[time_j])
        tokens = _tokens(base)
        for word in ([unit.lower()] if unit else []) + ([tokens[-1]] if tokens else []):
            if word in _UNIT_SECONDS:
                scale = _UNIT_SECONDS[word]
                if scale != 1.0:
                    notes.append(f"time column {header[time_j]!r} is in {word} (from its name): converted to seconds")
                break
        scale_note = False
    else:
        scale_note = True
    tp = _TimeParser(table, time_j, scale, date_j=date_j, ms_j=ms_j, scale_note=scale_note)
    t, _ = tp.parse()
    notes.extend(tp.notes)
    cv_values, cv_bad = _numbers(table, cv_j, can_mask=True, mask=opts.mask_bad_cells)
    pv_values, pv_bad = _numbers(table, pv_j, can_mask=True, mask=opts.mask_bad_cells)
    for j, values, bad in ((cv_j, cv_values, cv_bad), (pv_j, pv_values, pv_bad)):
        if bad is not None and bad.any():
            first = int(np.flatnonzero(bad)[0])
            notes.append(f"{int(bad.sum())} non-numeric cell(s) in column {_colname(header, j)!r} masked as gaps, "
                         f"first on line {table.rows[first][0]} ({table.rows[first][1][j]!r})")
    for j, values in ((cv_j, cv_values), (pv_j, pv_values)):
        s = status_of.get(j)
        if s is None:
            continue
        flagged = np.array([c not in ("", "0") for c in (cells[s] for _, cells in table.rows)])
        if flagged.any():
            i = int(np.flatnonzero(flagged)[0])
            if not opts.mask_bad_cells:
                raise LogError(f"status {table.rows[i][1][s]!r} flags the value in column {header[j]!r} as bad",
                               path=table.path, line=table.rows[i][0], column=header[s],
                               fix="mask flagged values as gaps with --mask-bad-cells (mask_bad_cells=True) "
                                   "and --max-gap S")
            values[flagged] = np.nan
            notes.append(f"{int(flagged.sum())} value(s) in column {header[j]!r} flagged bad by {header[s]!r} masked")
    # without a header the names are the 0-based indices the columns were chosen by, as "[1]"
    names = tuple(header[j] if header is not None and header[j] else f"[{j}]" for j in (time_j, cv_j, pv_j))
    units = {"time": "s", "cv": None, "pv": None}
    if header is not None:
        units["cv"] = _split_unit(header[cv_j])[1]
        units["pv"] = _split_unit(header[pv_j])[1]
    return _finish(table, t, cv_values, pv_values, names, units, notes, opts)


def read_log(path, time=None, cv=None, pv=None, *, resample=None, time_unit=None, delimiter=None, decimal=None,
             encoding=None, mask_bad_cells=False, mask_sentinels=False, sentinels=SENTINELS, max_gap=None,
             gap="interpolate", jitter_tolerance=JITTER_TOLERANCE) -> Log:
    """Read a trend log file into a uniformly sampled :class:`Log`.

    Parameters
    ----------
    path : str or path-like
        The log: CSV/TSV/semicolon/whitespace table with a header line, or the
        RSView/Mathcad-style export (Date, Time, Millitm, Marker, values, Sts_nn).
    time, cv, pv : str or int, optional
        Column by header name (case-insensitive, a trailing ``(unit)`` may be omitted) or
        0-based index.  Default: the aliases :data:`TIME_ALIASES`, :data:`CV_ALIASES`,
        :data:`PV_ALIASES`; in the RSView export the two value columns are CV then PV.
    resample : float, optional
        Resample to this period in seconds: CV by zero-order hold (it is a held
        controller output), PV by linear interpolation.  Only when asked; a
        non-uniform log is otherwise refused.
    time_unit : {'s', 'ms', 'min', 'h'} or float, optional
        Unit of numeric time cells (or seconds per unit).  Default: from the header
        (``time (ms)``, ``time_ms``), else seconds.  :attr:`Log.time` is always seconds.
    delimiter, decimal, encoding : str, optional
        Override detection of the separator, decimal mark (``'.'`` or ``','``) and encoding.
    mask_bad_cells : bool
        Treat status text (``Bad Input``, ``I/O Timeout``, ``#N/A``), blank/NaN cells
        and values flagged by an ``Sts_nn`` column in the CV/PV columns as gaps,
        instead of refusing them.
    mask_sentinels : bool
        Treat the :data:`SENTINELS` (32767, -32768; option ``sentinels``) as gaps
        instead of refusing them.
    max_gap : float, optional
        Longest gap in seconds (interval between valid samples) that is filled, PV
        linearly and CV held.  Without it any gap is refused.
    gap : {'interpolate', 'split'}
        What to do with a gap longer than ``max_gap``: refuse (``'interpolate'``), or
        split the record there and keep the longest segment (``'split'``; all
        segments: :func:`read_log_segments`).
    jitter_tolerance : float
        Largest accepted deviation of a time stamp from the uniform grid, as a fraction
        of the period (default :data:`JITTER_TOLERANCE`).  Accepted jitter replaces
        the stamps by the fitted grid and says so in :attr:`Log.notes`.

    Returns
    -------
    Log

    Raises
    ------
    LogError
        For any input that cannot be read exactly: the message names the file, the
        1-based line (header = line 1), the column and the fix.
    """
    opts = _Options(resample, time_unit, delimiter, decimal, encoding, mask_bad_cells, mask_sentinels,
                    tuple(sentinels or ()), max_gap, gap, jitter_tolerance)
    segments = _segments(path, time, cv, pv, opts)
    return _longest(segments)


def _longest(segments):
    if len(segments) == 1:
        return segments[0]
    best = max(segments, key=lambda s: s.n)
    kept = (f"kept the longest of {len(segments)} segments ({best.n} samples; others: "
            f"{', '.join(str(s.n) for s in segments if s is not best)})")
    return Log(best.time, best.cv, best.pv, best.names, best.units, best.source, best.notes + (kept,))


def read_log_segments(path, time=None, cv=None, pv=None, **options) -> tuple:
    """Like :func:`read_log` with ``gap='split'``: every segment between gaps longer than ``max_gap``.

    Returns a tuple of :class:`Log`, in time order.  ``max_gap`` is required.
    """
    options.setdefault("gap", "split")
    if options.get("max_gap") is None:
        raise LogError("read_log_segments needs max_gap (the longest gap to fill, in seconds)", path=str(path),
                       fix="pass max_gap=S")
    opts = _Options(**{**_Options().__dict__, **options})
    return tuple(_segments(path, time, cv, pv, opts))


# ---------------------------------------------------------------------------------------------
# Long tables (tag, time, value)

_TAG_ALIASES = ("tag", "tagname", "tag_name", "name", "point", "item", "signal", "variable")
_VALUE_ALIASES = ("value", "val", "v", "reading")


def read_long_log(path, cv_tag, pv_tag, *, tag=None, time=None, value=None, **options) -> Log:
    """Pivot a long (tag, time, value) export into a :class:`Log`.

    Historians often export one row per tag and sample.  The PV tag's time stamps
    become the time axis; the CV at each of them is the CV tag's most recent value at
    or before it (a controller output holds between its samples).  Rows of other tags
    are ignored (counted in :attr:`Log.notes`).

    Parameters
    ----------
    path : str or path-like
    cv_tag, pv_tag : str
        The tag names of the controller output and the process value (exact, case-insensitive).
    tag, time, value : str or int, optional
        The tag, time and value columns (name or 0-based index); default by alias
        (tag/tagname/name/point, time/timestamp, value/val).
    **options
        As for :func:`read_log` (``time_unit``, ``resample``, ``max_gap``, masking, ...).
    """
    from hotrod_nlp.io.outputs import register_input

    opts = _Options(**{**_Options().__dict__, **options})
    _check_options(opts, str(path))
    table = _read_table(path, opts)
    register_input(path)
    if table.header is None:
        raise LogError("the first line has no column names", path=table.path, line=table.header_line,
                       fix="add a header line 'tag,time,value'")
    width = len(table.header)
    every = range(width)
    tag_j = _resolve(table, tag, "tag", _TAG_ALIASES, every, {})
    time_j = _resolve(table, time, "time", TIME_ALIASES, every, {tag_j: "tag"})
    value_j = _resolve(table, value, "value", _VALUE_ALIASES, every, {tag_j: "tag", time_j: "time"})
    _check_ragged(table, (tag_j, time_j, value_j))
    keys = [cells[tag_j].lower() for _, cells in table.rows]
    found = list(dict.fromkeys(cells[tag_j] for _, cells in table.rows))
    for role, wanted in (("CV", cv_tag), ("PV", pv_tag)):
        if str(wanted).lower() not in keys:
            shown = ", ".join(repr(t) for t in found[:12]) + (" ..." if len(found) > 12 else "")
            raise LogError(f"no rows for the {role} tag {wanted!r}; tags found: {shown}", path=table.path,
                           column=table.header[tag_j], fix=f"pass one of the tags above as {role.lower()}_tag")
    if str(cv_tag).lower() == str(pv_tag).lower():
        raise LogError(f"the same tag {cv_tag!r} was given for CV and PV", path=table.path,
                       fix="pass two different tags")
    scale = _time_scale(opts.time_unit, table.path)
    notes = list(table.notes)
    series = {}
    for role, wanted in (("CV", cv_tag), ("PV", pv_tag)):
        # Each tag as a table of its own rows: cells of other tags are never parsed.
        sub = _Table(table.path, table.header, [r for r, k in zip(table.rows, keys) if k == str(wanted).lower()],
                     table.delimiter, table.decimal, [], table.header_line)
        tp = _TimeParser(sub, time_j, scale)
        tt, _ = tp.parse()
        if role == "PV":
            notes.extend(tp.notes)
        vv, bad = _numbers(sub, value_j, can_mask=True, mask=opts.mask_bad_cells)
        if bad is not None and bad.any():
            notes.append(f"{int(bad.sum())} non-numeric {role} value cell(s) masked as gaps")
        ll = np.array([number for number, _ in sub.rows])
        step = np.diff(tt)
        bad_step = np.flatnonzero(step <= 0)
        if bad_step.size:
            i = int(bad_step[0]) + 1
            what = "duplicated time stamp" if step[i - 1] == 0 else "time not strictly increasing"
            raise LogError(f"{what} for the {role} tag (t = {tt[i]:g} s after {tt[i - 1]:g} s on line "
                           f"{int(ll[i - 1])})", path=table.path, line=int(ll[i]), column=table.header[time_j],
                           fix="remove the duplicated or out-of-order rows of that tag")
        series[role] = (tt, vv, ll, tp)
    # Both tags on one clock: re-express each tag's times from the earlier of the two origins.
    (tc, vc, lc, tpc), (tp_, vp, lp, tpp) = series["CV"], series["PV"]
    if tpc.origin is not None and tpp.origin is not None:
        offset = (tpc.origin[0] - tpp.origin[0]) * 86400.0 + (tpc.origin[1] - tpp.origin[1])
        if offset >= 0:
            tc = tc + offset
        else:
            tp_ = tp_ - offset
    other = int(sum(1 for k in keys if k not in (str(cv_tag).lower(), str(pv_tag).lower())))
    ok_cv = np.isfinite(vc)
    if not ok_cv.any():
        raise LogError(f"the CV tag {cv_tag!r} has no valid value", path=table.path, fix="check the tag")
    start = np.searchsorted(tp_, tc[ok_cv][0], side="left")
    if start:
        notes.append(f"{start} PV sample(s) before the first CV sample dropped (CV unknown there)")
    tp_, vp, lp = tp_[start:], vp[start:], lp[start:]
    held = np.searchsorted(tc[ok_cv], tp_, side="right") - 1
    cv_on_pv = vc[ok_cv][held]
    same = tc.size == tp_.size and np.array_equal(tc, tp_)
    notes.append(f"long export pivoted: PV tag {pv_tag!r} ({tp_.size} rows) gives the time axis, CV tag {cv_tag!r} "
                 f"({tc.size} rows) " + ("on the same stamps" if same else "held at its latest value") +
                 (f"; {other} row(s) of other tags ignored" if other else ""))
    names = (table.header[time_j], str(cv_tag), str(pv_tag))
    units = {"time": "s", "cv": None, "pv": None}
    masks = []
    cv_on_pv = _mask_sentinels(table.path, lp, cv_on_pv, names[1], opts, masks)
    vp = _mask_sentinels(table.path, lp, vp, names[2], opts, masks)
    segments = _regularize(table.path, tp_, cv_on_pv, vp, lp, names, units, notes + masks, opts,
                           )
    return _longest(segments)
