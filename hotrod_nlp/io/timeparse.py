"""Time cells to seconds: numbers in a time unit, clock times, dates and date-times.

The first row fixes the kind: numbers (seconds, or scaled by a time unit), clock times
``HH:MM:SS[.fff]`` (optional AM/PM; a drop of more than 12 h is midnight), or date-times
(ISO ``YYYY-MM-DD HH:MM:SS``, US ``M/D/YYYY``, European ``D.M.YYYY``), also with the date
in a column of its own and milliseconds in another (the RSView export).  A date-time may
end in ``Z`` or a UTC offset (``+02:00``, ``-0500``): stamps with offsets are converted to
UTC, so rows with different offsets (a change to or from summer time) lie on one time
base; a stamp without any zone among stamps with offsets is refused (its time base is
unknown).  Stamps are turned into seconds from the first row; the absolute start is kept
as the origin.
"""

from __future__ import annotations

import datetime as _dt
import re
from dataclasses import dataclass

import numpy as np

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.cells import numbers
from hotrod_nlp.io.quoting import shorten
from hotrod_nlp.io.table import NUMBER, Table, colname, is_number
from hotrod_nlp.io.units import is_time_unit, seconds_per

__all__ = ["ParsedTime", "parse_time", "parse_date", "parse_clock", "time_scale", "DATETIME", "SECONDS_PER_DAY",
           "MIDNIGHT_DROP", "TWO_DIGIT_YEAR_BASE", "MAX_CLOCK_SECONDS", "MAX_UTC_OFFSET_HOURS", "utc_offset"]

#: Seconds in a day.
SECONDS_PER_DAY = 86400.0
#: A clock time this many seconds below the previous row's has passed midnight (12 h).
MIDNIGHT_DROP = 43200.0
#: A two-digit year ``yy`` is the year TWO_DIGIT_YEAR_BASE + yy.
TWO_DIGIT_YEAR_BASE = 2000
#: Seconds of a clock time must be below this (60, or a leap second).
MAX_CLOCK_SECONDS = 61
_TWO_DIGIT_YEARS = 100
_HOURS_AMPM = 12
_MAX_HOUR = 23
_MAX_MINUTE = 59
_MS_PER_SECOND = 1000.0
#: A UTC offset lies within +-MAX_UTC_OFFSET_HOURS (UTC-12 .. UTC+14).
MAX_UTC_OFFSET_HOURS = 14
_UTC = "Z"

_CLOCK = re.compile(r"(\d{1,2}):(\d{2})(?::(\d{2}(?:[.,]\d*)?))?\s*([AaPp][Mm])?")
_DATE_ISO = re.compile(r"(\d{4})-(\d{1,2})-(\d{1,2})")
_DATE_US = re.compile(r"(\d{1,2})/(\d{1,2})/(\d{2,4})")
_DATE_EU = re.compile(r"(\d{1,2})\.(\d{1,2})\.(\d{4})")
#: A date-time cell: a date, then optionally a clock time (``T`` or blanks between), then optionally
#: ``Z`` or a UTC offset ``+HH:MM`` / ``-HHMM``.
DATETIME = re.compile(r"(?P<date>\d{4}-\d{1,2}-\d{1,2}|\d{1,2}/\d{1,2}/\d{2,4}|\d{1,2}\.\d{1,2}\.\d{4})"
                      r"(?:[ T]+(?P<clock>.+?))?\s*(?P<zone>Z|[+-]\d{2}:?\d{2})?")
_OFFSET = re.compile(r"([+-])(\d{2}):?(\d{2})")


def time_scale(unit, path):
    """Seconds per time unit from a name of :mod:`hotrod_nlp.io.units` or a positive number; None for None.

    Raises
    ------
    LogError
        For anything else.
    """
    if unit is None:
        return None
    if isinstance(unit, (int, float)) and not isinstance(unit, bool):
        if unit > 0 and np.isfinite(unit):
            return float(unit)
    elif is_time_unit(unit):
        return seconds_per(unit)
    raise LogError(f"time_unit {unit!r} is not one of ms, s, min, h or a positive number of seconds per unit",
                   path=path, fix="pass time_unit='ms' (or 's', 'min', 'h')")


def parse_date(text):
    """The ordinal day of an ISO, US or European date, or None."""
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
    if y < _TWO_DIGIT_YEARS:
        y += TWO_DIGIT_YEAR_BASE
    try:
        return _dt.date(y, mo, d).toordinal()
    except ValueError:
        return None


def parse_clock(text):
    """Seconds of the day of a clock time ``HH:MM[:SS[.fff]] [AM|PM]``, or None."""
    m = _CLOCK.fullmatch(text.strip())
    if not m:
        return None
    h, mi = int(m.group(1)), int(m.group(2))
    s = float(m.group(3).replace(",", ".")) if m.group(3) else 0.0
    ampm = (m.group(4) or "").lower()
    if ampm:
        if not 1 <= h <= _HOURS_AMPM:
            return None
        h = h % _HOURS_AMPM + (_HOURS_AMPM if ampm == "pm" else 0)
    if h > _MAX_HOUR or mi > _MAX_MINUTE or s >= MAX_CLOCK_SECONDS:
        return None
    return h * 3600.0 + mi * 60.0 + s


def utc_offset(zone):
    """Seconds east of UTC of a zone designator ``Z``, ``+02:00``, ``-0500``; None when it is none of them."""
    if zone == _UTC:
        return 0.0
    m = _OFFSET.fullmatch(zone or "")
    if not m:
        return None
    hours, minutes = int(m.group(2)), int(m.group(3))
    if hours > MAX_UTC_OFFSET_HOURS or minutes > _MAX_MINUTE:
        return None
    return (-1.0 if m.group(1) == "-" else 1.0) * (hours * 3600.0 + minutes * 60.0)


@dataclass(frozen=True)
class ParsedTime:
    """A time column in seconds.

    Attributes
    ----------
    seconds : numpy.ndarray
        Numbers times the scale; stamps in seconds from the first row.
    notes : tuple of str
        The conversion done (scale, stamps and their start, midnight).
    origin : tuple or None
        ``(ordinal day, seconds of the day)`` of t = 0 for clock or date-time stamps.
    """

    seconds: np.ndarray
    notes: tuple = ()
    origin: tuple | None = None


def _fail(table, number, j, what, fix):
    raise LogError(what, path=table.path, line=number, column=colname(table.header, j), fix=fix)


class _StampReader:
    """Reads the stamp of one row after another; remembers the dates seen and the kind of the first."""

    def __init__(self, table, j, date_j, ms_j):
        self.table, self.j, self.date_j, self.ms_j = table, j, date_j, ms_j
        self.dates = {}
        self.kind = None  # "clock" or "datetime" (time column only)
        self.offsets = set()  # the UTC offsets seen (``+02:00``...), converted to UTC
        self.unzoned = False  # a date-time without Z or offset was seen

    def __call__(self, number, cells):
        """``(ordinal day or None, seconds of the day)`` of a row."""
        if self.date_j is not None:
            day, seconds = self._date_and_clock(number, cells)
        else:
            day, seconds = self._stamp(number, cells[self.j])
        if self.ms_j is not None:
            ms = cells[self.ms_j]
            if not NUMBER.fullmatch(ms) or not 0 <= float(ms) < _MS_PER_SECOND:
                _fail(self.table, number, self.ms_j,
                      f"milliseconds {self.table.quote(ms)} are not a number from 0 to 999",
                      "correct the cell")
            seconds += float(ms) / _MS_PER_SECOND
        return day, seconds

    def _date_and_clock(self, number, cells):
        """A date column and a clock-time column."""
        dcell = cells[self.date_j]
        day = self.dates.get(dcell)
        if day is None:
            day = parse_date(dcell)
            if day is None:
                _fail(self.table, number, self.date_j, f"cannot read the date {self.table.quote(dcell)}",
                      "write dates as YYYY-MM-DD, M/D/YYYY or D.M.YYYY")
            self.dates[dcell] = day
        cell = cells[self.j]
        seconds = parse_clock(cell)
        if seconds is None:
            _fail(self.table, number, self.j, f"cannot read the clock time {self.table.quote(cell)}",
                  "write times as HH:MM:SS[.fff]")
        return day, seconds

    def _offset(self, number, cell, zone):
        """Seconds east of UTC of a stamp's zone (0 for ``Z`` or none); refuse a stamp without a zone
        among stamps with offsets, and an offset beyond +-14 h."""
        offset = utc_offset(zone) if zone else 0.0
        if offset is None:
            _fail(self.table, number, self.j, f"the UTC offset of {self.table.quote(cell)} is beyond "
                  f"+-{MAX_UTC_OFFSET_HOURS} h", "write the offset as +HH:MM")
        if zone and zone != _UTC:
            self.offsets.add(zone)
        elif not zone:
            self.unzoned = True
        if self.offsets and self.unzoned:
            _fail(self.table, number, self.j, f"time stamp {self.table.quote(cell)} mixes stamps with a UTC "
                  "offset and stamps without one: their time base is unknown",
                  "write every stamp with its offset (or Z), or none")
        return offset

    def _stamp(self, number, cell):
        """A date-time or a clock time in one cell, of the same kind as the first row's."""
        day = None
        m = DATETIME.fullmatch(cell)
        if m:
            day = self.dates.get(m.group("date"))
            if day is None:
                day = parse_date(m.group("date"))
                self.dates[m.group("date")] = day
            seconds = parse_clock(m.group("clock")) if m.group("clock") else 0.0
            if day is None or seconds is None:
                _fail(self.table, number, self.j, f"cannot read the date-time {self.table.quote(cell)}",
                      "write date-times as YYYY-MM-DD HH:MM:SS[.fff]")
            seconds -= self._offset(number, cell, m.group("zone"))
            this = "datetime"
        else:
            seconds = parse_clock(cell)
            if seconds is None:
                _fail(self.table, number, self.j,
                      f"time {self.table.quote(cell)} is neither a number nor a clock time" if cell
                      else "blank time cell", "write the time as seconds, HH:MM:SS or a date-time")
            this = "clock"
        if self.kind is None:
            self.kind = this
        elif self.kind != this:
            _fail(self.table, number, self.j,
                  f"time {self.table.quote(cell)} is a {this} but earlier rows hold a {self.kind}",
                  "use one time format throughout")
        return day, seconds


def _stamped_time(table, j, date_j, ms_j) -> ParsedTime:
    rows = table.rows
    read = _StampReader(table, j, date_j, ms_j)
    out = np.empty(len(rows))
    day_numbers = np.zeros(len(rows), dtype=np.int64)
    for i, (number, cells) in enumerate(rows):
        day, seconds = read(number, cells)
        # Day number and seconds of the day kept apart: ordinal days x 86400 is ~6e10 s, where a
        # float64 resolves only ~1e-5 s; differences are formed before they are combined.
        day_numbers[i] = day or 0
        out[i] = seconds
    notes = []
    if date_j is None and read.kind == "clock":
        # Clock times without a date: a drop of more than 12 h is the midnight roll-over.
        drops = np.flatnonzero(np.diff(out) < -MIDNIGHT_DROP)
        if drops.size:
            for k in drops:
                out[k + 1:] += SECONDS_PER_DAY
            notes.append(f"clock time passed midnight {drops.size} time(s): 24 h added after each")
    if day_numbers.any():
        out += (day_numbers - day_numbers[0]) * SECONDS_PER_DAY
    start = out[0]
    origin = (int(day_numbers[0]), float(start))
    if read.offsets:
        notes.append(f"time stamps with UTC offsets ({', '.join(sorted(read.offsets))}) converted to UTC")
    if date_j is not None or read.kind == "datetime":
        stamp = _dt.datetime.fromordinal(int(day_numbers[0])) + _dt.timedelta(seconds=float(start))
        notes.append(f"time from time stamps, t = 0 at {stamp.isoformat(sep=' ', timespec='milliseconds')}"
                     + (" UTC" if read.offsets else ""))
    else:
        notes.append(f"time from clock times, t = 0 at {shorten(rows[0][1][j])}")
    return ParsedTime(out - start, tuple(notes), origin)


def parse_time(table: Table, j, scale, *, date_j=None, ms_j=None, scale_note=True) -> ParsedTime:
    """Column ``j`` of ``table`` in seconds.

    Parameters
    ----------
    table : Table
    j : int
        The time column.
    scale : float or None
        Seconds per unit of numeric cells (None: seconds).
    date_j, ms_j : int, optional
        A column of dates (``j`` then holds clock times) and one of milliseconds.
    scale_note : bool
        Note a scale other than 1 (the caller has not noted it already).

    Raises
    ------
    LogError
        At the first cell that cannot be read, or whose kind differs from the first row's.
    """
    if date_j is None and is_number(table.rows[0][1][j], table.decimal):
        values, _ = numbers(table, j, can_mask=False, mask=False)
        scale = 1.0 if scale is None else scale
        notes = (f"time converted to seconds (x {scale:g})",) if scale != 1.0 and scale_note else ()
        return ParsedTime(values * scale, notes)
    return _stamped_time(table, j, date_j, ms_j)
