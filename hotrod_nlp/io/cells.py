"""Cells to numbers: one column of a :class:`~hotrod_nlp.io.table.Table` as floats.

A cell that is not a finite number is refused with a message that says what it is
(blank, ``NaN``, ``inf``, historian status text such as ``Bad Input``, a decimal comma,
other text), or, when the caller masks bad cells, becomes NaN (a gap).
"""

from __future__ import annotations

import re

import numpy as np

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.table import DECIMAL_COMMA, NUMBER, Table, colname

__all__ = ["numbers", "bad_cell", "STATUS_TEXT", "MISSING_TEXT"]

#: Status text historians write in a value cell (compared case-insensitively).
STATUS_TEXT = ("bad input", "i/o timeout", "#n/a", "n/a", "comm fail", "no data", "shutdown", "bad",
               "bad data", "calc failed", "scan off", "over range", "under range", "invalid",
               "not connected", "error", "timeout", "pt created", "no sample")
#: Text that means "no value" (compared case-insensitively).
MISSING_TEXT = ("nan", "na", "null", "none", "-nan", "#nan", "nan%")
_INFINITY = ("inf", "infinity")
#: What Python's float() (and numpy's conversion of a str) accepts beyond a NUMBER cell, apart from
#: nan and inf: whitespace around or inside the digits and "_" between them.
_BEYOND_NUMBER = re.compile(r"[\s_]")
_MASK_HINT = " or mask such cells as gaps with --mask-bad-cells (mask_bad_cells=True) and --max-gap S"


def bad_cell(table: Table, number, j, cell, *, can_mask) -> LogError:
    """The error for ``cell`` on file line ``number`` of column ``j``, which is not a finite number.

    ``can_mask``: the fix may suggest masking such cells as gaps.
    """
    name = colname(table.header, j)
    low = cell.strip().lower()
    mask_hint = _MASK_HINT if can_mask else ""
    if cell == "":
        what, fix = "blank cell", "fill in the value or delete the row" + mask_hint
    elif low in MISSING_TEXT:
        what, fix = f"missing value {table.quote(cell)}", "fill in the value or delete the row" + mask_hint
    elif low.lstrip("+-") in _INFINITY:
        what, fix = f"infinite value {table.quote(cell)}", "replace it with a number or delete the row" + mask_hint
    elif low in STATUS_TEXT:
        what, fix = f"status text {table.quote(cell)} instead of a number", "delete the row" + mask_hint
    elif table.decimal == "." and DECIMAL_COMMA.fullmatch(cell):
        what, fix = f"decimal comma in {table.quote(cell)}", "pass decimal=',' (and use ';' or tab between columns)"
    else:
        what, fix = f"non-numeric value {table.quote(cell)}", "correct the cell or delete the row" + mask_hint
    return LogError(what, path=table.path, line=number, column=name, fix=fix)


def _plain_numbers(cells):
    """``cells`` as floats when each is a finite :data:`NUMBER` cell, else None (the caller looks closer).

    The fast path of :func:`numbers` for a clean column (a million cells: 0.1 s instead of 0.35 s): numpy
    converts every cell as float() does, which accepts exactly the NUMBER cells, NaN and infinity in any
    case, whitespace and "_" between digits.  So the values are those of the NUMBER check when every
    value is finite and no cell holds whitespace or "_" (one search over the joined column); anything
    else goes the exact way, with its messages.
    """
    if not cells or _BEYOND_NUMBER.search("|".join(cells)) is not None:
        return None
    try:
        values = np.array(cells, dtype=float)
    except ValueError:
        return None
    return values if bool(np.isfinite(values).all()) else None


def numbers(table: Table, j, *, can_mask, mask):
    """Column ``j`` as floats.

    Parameters
    ----------
    table : Table
    j : int
        0-based column.
    can_mask : bool
        The error's fix may suggest masking.
    mask : bool
        Bad cells become NaN instead of being refused.

    Returns
    -------
    values : numpy.ndarray
    bad : numpy.ndarray of bool or None
        Which cells were masked; None when every cell is a number.

    Raises
    ------
    LogError
        At the first cell that is not a finite number (unless ``mask``), or a number
        out of the floating-point range (always).
    """
    cells = [cells[j] for _, cells in table.rows]
    if table.decimal == ",":
        cells = [c.replace(",", ".") for c in cells]
    plain = _plain_numbers(cells)
    if plain is not None:
        return plain, None
    match = NUMBER.fullmatch
    if all(map(match, cells)):
        values = np.array(cells, dtype=float)
        if np.all(np.isfinite(values)):
            return values, None
        i = int(np.flatnonzero(~np.isfinite(values))[0])
        raise LogError(f"number {table.quote(table.rows[i][1][j])} is out of the floating-point range", path=table.path,
                       line=table.rows[i][0], column=colname(table.header, j), fix="correct the cell")
    values = np.empty(len(cells))
    bad = np.zeros(len(cells), dtype=bool)
    for i, c in enumerate(cells):
        if match(c) and np.isfinite(float(c)):
            values[i] = float(c)
        elif mask:
            values[i] = np.nan
            bad[i] = True
        else:
            raise bad_cell(table, table.rows[i][0], j, table.rows[i][1][j], can_mask=can_mask)
    return values, bad
