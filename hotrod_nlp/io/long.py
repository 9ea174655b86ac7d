"""Long tables, one row per tag and sample: (tag, time, value) exports pivoted into a CV/PV series.

Historians often export this way.  The PV tag's time stamps become the time axis; the
CV at each of them is the CV tag's most recent value at or before it (a controller
output holds between its samples).  Rows of other tags are counted, never parsed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.cells import numbers
from hotrod_nlp.io.columns import TAG_ALIASES, TIME_ALIASES, VALUE_ALIASES, resolve
from hotrod_nlp.io.gaps import to_segments
from hotrod_nlp.io.log import first_disorder
from hotrod_nlp.io.table import Table, check_ragged, colname
from hotrod_nlp.io.timeparse import SECONDS_PER_DAY, parse_time, time_scale

__all__ = ["read_long", "TAGS_SHOWN"]

#: Tags an "unknown tag" error lists at most.
TAGS_SHOWN = 12


@dataclass(frozen=True)
class _Series:
    """One tag's rows: time (s), value, file line, and the absolute origin of its stamps."""

    time: np.ndarray
    value: np.ndarray
    lines: np.ndarray
    origin: tuple | None


def _require_tags(table: Table, tag_j, keys, cv_tag, pv_tag) -> None:
    """Refuse a CV or PV tag without rows, and one tag for both."""
    found = list(dict.fromkeys(cells[tag_j] for _, cells in table.rows))
    for role, wanted in (("CV", cv_tag), ("PV", pv_tag)):
        if str(wanted).lower() not in keys:
            shown = ", ".join(table.quote(t) for t in found[:TAGS_SHOWN]) + (" ..." if len(found) > TAGS_SHOWN else "")
            raise LogError(f"no rows for the {role} tag {wanted!r}; tags found: {shown}", path=table.path,
                           column=colname(table.header, tag_j), fix=f"pass one of the tags above as {role.lower()}_tag")
    if str(cv_tag).lower() == str(pv_tag).lower():
        raise LogError(f"the same tag {cv_tag!r} was given for CV and PV", path=table.path,
                       fix="pass two different tags")


def _series(table: Table, keys, wanted, role, time_j, value_j, scale, opts, notes) -> _Series:
    """The rows of tag ``wanted`` (the ``role`` 'CV' or 'PV'); time must increase strictly."""
    # The tag as a table of its own rows: cells of other tags are never parsed.
    sub = replace(table, rows=[r for r, k in zip(table.rows, keys) if k == str(wanted).lower()], notes=[])
    parsed = parse_time(sub, time_j, scale)
    if role == "PV":
        notes.extend(parsed.notes)
    values, bad = numbers(sub, value_j, can_mask=True, mask=opts.mask_bad_cells)
    if bad is not None and bad.any():
        notes.append(f"{int(bad.sum())} non-numeric {role} value cell(s) masked as gaps")
    tt = parsed.seconds
    lines = np.array([number for number, _ in sub.rows])
    found = first_disorder(tt)
    if found is not None:
        i, repeated = found
        what = "duplicated time stamp" if repeated else "time not strictly increasing"
        raise LogError(f"{what} for the {role} tag (t = {tt[i]:g} s after {tt[i - 1]:g} s on line "
                       f"{int(lines[i - 1])})", path=table.path, line=int(lines[i]),
                       column=colname(table.header, time_j),
                       fix="remove the duplicated or out-of-order rows of that tag")
    return _Series(tt, values, lines, parsed.origin)


def _on_one_clock(cv: _Series, pv: _Series):
    """Both tags' times from the earlier of their two origins (when both are stamps)."""
    tc, tp = cv.time, pv.time
    if cv.origin is not None and pv.origin is not None:
        offset = (cv.origin[0] - pv.origin[0]) * SECONDS_PER_DAY + (cv.origin[1] - pv.origin[1])
        if offset >= 0:
            tc = tc + offset
        else:
            tp = tp - offset
    return replace(cv, time=tc), replace(pv, time=tp)


def _pivot(table: Table, cv: _Series, pv: _Series, cv_tag, notes):
    """The PV series from the first CV sample on, and the CV held at each PV stamp."""
    ok_cv = np.isfinite(cv.value)
    if not ok_cv.any():
        raise LogError(f"the CV tag {cv_tag!r} has no valid value", path=table.path, fix="check the tag")
    start = np.searchsorted(pv.time, cv.time[ok_cv][0], side="left")
    if start:
        notes.append(f"{start} PV sample(s) before the first CV sample dropped (CV unknown there)")
    pv = replace(pv, time=pv.time[start:], value=pv.value[start:], lines=pv.lines[start:])
    held = np.searchsorted(cv.time[ok_cv], pv.time, side="right") - 1
    return pv, cv.value[ok_cv][held]


def read_long(table: Table, columns, opts) -> list:
    """Pivot a long (tag, time, value) table into Log segments.

    Parameters
    ----------
    table : Table
    columns : dict
        ``cv_tag`` and ``pv_tag`` (required), and optionally the ``tag``, ``time`` and
        ``value`` columns (name or 0-based index; default by alias).
    opts : hotrod_nlp.io.options.ReadOptions

    Returns
    -------
    list of Log
    """
    cv_tag, pv_tag = columns["cv_tag"], columns["pv_tag"]
    if table.header is None:
        raise LogError("the first line has no column names", path=table.path, line=table.header_line,
                       fix="add a header line 'tag,time,value'")
    every = range(table.width)
    tag_j = resolve(table, columns.get("tag"), "tag", TAG_ALIASES, every, {})
    time_j = resolve(table, columns.get("time"), "time", TIME_ALIASES, every, {tag_j: "tag"})
    value_j = resolve(table, columns.get("value"), "value", VALUE_ALIASES, every, {tag_j: "tag", time_j: "time"})
    check_ragged(table)
    keys = [cells[tag_j].lower() for _, cells in table.rows]
    _require_tags(table, tag_j, keys, cv_tag, pv_tag)
    scale = time_scale(opts.time_unit, table.path)
    notes = list(table.notes)
    cv = _series(table, keys, cv_tag, "CV", time_j, value_j, scale, opts, notes)
    pv = _series(table, keys, pv_tag, "PV", time_j, value_j, scale, opts, notes)
    cv, pv = _on_one_clock(cv, pv)
    other = int(sum(1 for k in keys if k not in (str(cv_tag).lower(), str(pv_tag).lower())))
    pv, cv_on_pv = _pivot(table, cv, pv, cv_tag, notes)
    same = cv.time.size == pv.time.size and np.array_equal(cv.time, pv.time)
    notes.append(f"long export pivoted: PV tag {pv_tag!r} ({pv.time.size} rows) gives the time axis, CV tag "
                 f"{cv_tag!r} ({cv.time.size} rows) " + ("on the same stamps" if same else "held at its latest value")
                 + (f"; {other} row(s) of other tags ignored" if other else ""))
    names = (table.header[time_j], str(cv_tag), str(pv_tag))
    units = {"time": "s", "cv": None, "pv": None}
    return to_segments(table.path, pv.time, cv_on_pv, pv.value, pv.lines, names, units, notes, opts)
