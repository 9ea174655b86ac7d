"""Whether a file is a trend log at all, before any reader quotes a word of it.

A trend log has a header that names a time, CV or PV column (or a tag/value column of a
long export), or rows that hold numbers and time stamps.  A file with neither --
``/etc/passwd``, a README, a binary read as Latin-1 -- is refused by
:func:`require_log_like` with a message that says what was expected and quotes
nothing from the file: what such a file holds is nobody's business in a batch summary.
"""

from __future__ import annotations

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.columns import (CV_ALIASES, PV_ALIASES, TAG_ALIASES, TIME_ALIASES, VALUE_ALIASES, name_tokens,
                                   split_unit)
from hotrod_nlp.io.table import Table, is_number
from hotrod_nlp.io.timeparse import DATETIME, parse_clock

__all__ = ["require_log_like", "looks_like_log", "RECOGNISE_SAMPLE_ROWS", "MIN_VALUE_CELLS"]

#: Rows (after the header) looked at for numbers.
RECOGNISE_SAMPLE_ROWS = 50
#: A row of a trend log holds at least this many numbers or time stamps (time and a value).
MIN_VALUE_CELLS = 2
_ALIASES = frozenset(TIME_ALIASES + CV_ALIASES + PV_ALIASES + TAG_ALIASES + VALUE_ALIASES)


def _is_value(cell, decimal) -> bool:
    """A number, a date-time or a clock time."""
    return bool(cell) and (is_number(cell, decimal) or DATETIME.fullmatch(cell) is not None
                           or parse_clock(cell) is not None)


def _known_name(name) -> bool:
    """A column name a reader recognises: an alias, whole or as its first or last word."""
    base = split_unit(name)[0].lower()
    tokens = name_tokens(base)
    return base in _ALIASES or bool(tokens) and (tokens[0] in _ALIASES or tokens[-1] in _ALIASES)


def looks_like_log(table: Table) -> bool:
    """Whether ``table`` has a known column name or a row of :data:`MIN_VALUE_CELLS` numbers or stamps."""
    if table.header is not None and any(_known_name(h) for h in table.header):
        return True
    return any(sum(_is_value(c, table.decimal) for c in cells) >= MIN_VALUE_CELLS
               for _, cells in table.rows[:RECOGNISE_SAMPLE_ROWS])


def require_log_like(table: Table) -> None:
    """Refuse a file that is not a trend log, quoting nothing from it.

    Raises
    ------
    LogError
        Naming the file and what a log looks like.
    """
    if not looks_like_log(table):
        raise LogError("this is not a trend log: no column is named like time, CV or PV and no row holds "
                       f"{MIN_VALUE_CELLS} numbers or time stamps", path=table.path, line=table.header_line,
                       fix="pass a CSV/TSV trend export: a header line such as 'time,CV,PV' and one row of "
                           "numbers per sample")
