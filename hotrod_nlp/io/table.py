"""A log file as a :class:`Table` of cell strings: decoding, lines, separator, decimal mark, header.

:func:`read_table` reads the bytes, detects the encoding (UTF-8 with or without BOM,
UTF-16 with BOM, else Latin-1), splits the lines (LF, CRLF or CR; ``#`` comments and
blank lines skipped), detects the separator and the decimal mark, skips Mathcad's
matrix-display index row and column, and tells a header line from a data row.  Every
choice it makes that the user did not ask for goes to :attr:`Table.notes`.  No cell is
converted to a number here (:mod:`hotrod_nlp.io.cells` does that).
"""

from __future__ import annotations

import csv
import os
import re
import stat
from dataclasses import dataclass

from hotrod_nlp.errors import LogError
from hotrod_nlp.io.quoting import quote, quote_all, shorten

__all__ = ["Table", "read_table", "decode", "decode_text", "cells_of", "detect_delimiter", "is_number", "colname",
           "check_ragged",
           "NUMBER", "DECIMAL_COMMA", "DELIMITERS", "DELIMITER_SAMPLE_ROWS", "DECIMAL_SAMPLE_ROWS",
           "MATHCAD_MIN_COLUMNS", "SPLIT_CHUNK_ROWS"]

#: A number cell (decimal point).
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: A number cell written with a decimal comma.
DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+")
_DECIMAL_POINT = re.compile(r"[+-]?\d*\.\d+(?:[eE][+-]?\d+)?")
#: Column separators detected, in order of preference when several fit.
DELIMITERS = ("\t", ";", ",", "|")
#: Rows after the header on which a separator must agree with the header's count.
DELIMITER_SAMPLE_ROWS = 20
#: Rows whose cells decide the decimal mark.
DECIMAL_SAMPLE_ROWS = 50
#: Fewest columns of a Mathcad matrix display's index line (0 1 2 ...).
MATHCAD_MIN_COLUMNS = 3
#: Lines split into cells at a time (their text is released chunk by chunk).
SPLIT_CHUNK_ROWS = 65536

_WS_CELL = re.compile(r'"[^"]*"|\S+')
_QUOTED = re.compile(r'"[^"]*"')
_BOM_UTF16 = (b"\xff\xfe", b"\xfe\xff")
_BOM_UTF8 = b"\xef\xbb\xbf"


@dataclass(frozen=True)
class Table:
    """The cells of a log file, as strings.

    Attributes
    ----------
    path : str
        The file.
    header : list of str or None
        Column names, or None when the file has no header line.
    rows : list of (int, list of str)
        (file line number, cells) of each data row.
    delimiter : str or None
        The separator; None for runs of whitespace.
    decimal : str
        ``"."`` or ``","``.
    notes : list of str
        What reading the file involved (encoding, skipped lines, decimal commas...).
    header_line : int
        File line of the header (or of the first row without one).
    latin1 : bool
        The file was not valid UTF-8 and was read as Latin-1: messages quote only its
        ASCII characters as they are (:meth:`quote`).
    """

    path: str
    header: list | None
    rows: list
    delimiter: str | None
    decimal: str
    notes: list
    header_line: int = 1
    latin1: bool = False

    def quote(self, text) -> str:
        """``text`` from this file, quoted for a message (:func:`hotrod_nlp.io.quoting.quote`)."""
        return quote(text, ascii_only=self.latin1)

    def quote_all(self, texts) -> str:
        """Items from this file, listed for a message (:func:`hotrod_nlp.io.quoting.quote_all`)."""
        return quote_all(texts, ascii_only=self.latin1)

    @property
    def width(self) -> int:
        """Number of columns: of the header, else of the first row."""
        return len(self.header) if self.header is not None else len(self.rows[0][1])


def colname(header, j):
    """Column ``j``'s name for a message, or its 1-based number when it has none."""
    if header is not None and 0 <= j < len(header) and header[j]:
        return shorten(header[j])
    return j + 1


def is_number(cell, decimal) -> bool:
    """Whether ``cell`` is a number written with the ``decimal`` mark."""
    if decimal == ",":
        cell = cell.replace(",", ".")
    return NUMBER.fullmatch(cell) is not None


# ---------------------------------------------------------------------------------------------
# Bytes -> lines


def _file_kind(mode) -> str | None:
    """What a file that is not a regular file or a folder is, in words (None for a regular file)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _read_bytes(path) -> bytes:
    """The file's bytes; a missing file, a folder, a FIFO, a device or an unreadable file is refused.

    The kind is checked before the file is opened: opening a FIFO would wait for a writer
    forever, and a device may never end.
    """
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise LogError("file not found", path=path, fix="check the path") from None
    except OSError as exc:
        raise LogError(f"cannot read the file ({exc.strerror or exc})", path=path,
                       fix="check the path and permissions") from None
    if stat.S_ISDIR(mode):
        raise LogError("this is a folder, not a log file", path=path, fix="pass the log file itself")
    kind = _file_kind(mode)
    if kind is not None:
        raise LogError(f"this is {kind}, not a log file: the loader reads regular files only", path=path,
                       fix="save the trend log to a file and pass that file")
    try:
        with open(path, "rb") as fh:
            return fh.read()
    except FileNotFoundError:
        raise LogError("file not found", path=path, fix="check the path") from None
    except IsADirectoryError:
        raise LogError("this is a folder, not a log file", path=path, fix="pass the log file itself") from None
    except OSError as exc:
        raise LogError(f"cannot read the file ({exc.strerror or exc})", path=path,
                       fix="check the path and permissions") from None


def decode(raw: bytes, path, encoding):
    """The text of ``raw`` and a note on how it was decoded (:func:`decode_text` without its flag)."""
    text, notes, _ = decode_text(raw, path, encoding)
    return text, notes


def decode_text(raw: bytes, path, encoding):
    """The text of ``raw`` and a note on how it was decoded.

    ``encoding`` when given; else UTF-16 after its byte-order mark, UTF-8 (BOM skipped),
    or Latin-1 when it is not UTF-8.  Empty files and NUL bytes (binary, or UTF-16 without
    BOM) are refused.

    Returns
    -------
    text : str
    notes : list of str
    latin1 : bool
        Whether the text was read as Latin-1 because it is not UTF-8.
    """
    if not raw.strip():
        raise LogError("the file is empty", path=path, line=1,
                       fix="export the trend log with a header line and data rows")
    notes = []
    if encoding:
        try:
            return raw.decode(encoding).lstrip("\ufeff"), notes, False
        except (UnicodeDecodeError, LookupError) as exc:
            raise LogError(f"cannot decode the file as {encoding}: {exc}", path=path,
                           fix="pass the file's encoding") from None
    if raw.startswith(_BOM_UTF16):
        try:
            text = raw.decode("utf-16")
        except UnicodeDecodeError:
            raise LogError("the file has a UTF-16 byte-order mark but is not valid UTF-16", path=path,
                           fix="save the file as UTF-8") from None
        notes.append("decoded as UTF-16 (byte-order mark)")
        return text.lstrip("\ufeff"), notes, False
    if b"\x00" in raw:
        line = raw[: raw.index(b"\x00")].count(b"\n") + 1
        raise LogError("the file contains NUL bytes: it is binary or UTF-16 without a byte-order mark", path=path,
                       line=line, fix="export the trend as a text file (CSV/TSV, UTF-8)")
    if raw.startswith(_BOM_UTF8):
        raw = raw[len(_BOM_UTF8):]
        notes.append("UTF-8 byte-order mark skipped")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        text = raw.decode("latin-1")
        line = raw[: exc.start].count(b"\n") + 1
        notes.append(f"not UTF-8 (first odd byte on line {line}): read as Latin-1")
        return text, notes, True
    return text, notes, False


def _content_lines(text, path, notes):
    """(line number, text) of the lines that hold content; blank lines between rows noted."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    numbered = []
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
    return numbered


# ---------------------------------------------------------------------------------------------
# Lines -> cells


def _split_quoted(line, delimiter):
    try:
        return next(csv.reader([line], delimiter=delimiter, quotechar='"', skipinitialspace=True))
    except (csv.Error, StopIteration):
        return line.split(delimiter)


def cells_of(line, delimiter):
    """The cells of ``line`` split at ``delimiter`` (None: whitespace), unquoted and stripped."""
    if delimiter is None:
        cells = _WS_CELL.findall(line)
    elif '"' in line:
        cells = _split_quoted(line, delimiter)
    else:
        cells = line.split(delimiter)
        if "'" not in line and "\ufeff" not in line:
            return [c.strip() for c in cells]  # nothing to unquote: the common case, kept fast
    out = []
    for c in cells:
        c = c.strip().strip("\ufeff").strip()
        if len(c) >= 2 and c[0] == c[-1] and c[0] in "\"'":
            c = c[1:-1].strip()
        out.append(c)
    return out


def _unquoted(line):
    return _QUOTED.sub("x", line)


def detect_delimiter(header_line, sample_lines):
    """The separator of the :data:`DELIMITERS` that the header and ``sample_lines`` agree on.

    Returns None (whitespace) when the header has none of them.
    """
    head = _unquoted(header_line)
    counts = {d: head.count(d) for d in DELIMITERS}
    present = [d for d in counts if counts[d] > 0]
    if not present:
        return None
    consistent = [d for d in present
                  if sample_lines and all(_unquoted(s).count(d) == counts[d] for s in sample_lines)]
    for d in DELIMITERS:
        if d in consistent:
            return d
    # No separator agrees with the data: take the header's most frequent one and let the
    # ragged-row check report the first line that does not fit.
    return max(present, key=lambda d: counts[d])


def _skip_mathcad_index(header, header_number, rows, notes):
    """Mathcad's matrix display: a first line of column indices 0 1 2 ... and a row index in front.

    Returns the header, its line number and the rows without them (unchanged for other files).
    """
    index_line = header[1:] if header and header[0] == "" else header
    if (len(index_line) >= MATHCAD_MIN_COLUMNS and index_line == [str(i) for i in range(len(index_line))] and rows
            and len(rows[0][1]) == len(index_line) + 1 and rows[0][1][0] == "0"
            and not is_number(rows[0][1][1], ".")):
        notes.append("Mathcad matrix display: index row and index column skipped")
        return rows[0][1][1:], rows[0][0], [(number, cells[1:]) for number, cells in rows[1:]]
    return header, header_number, rows


def _detect_decimal(rows, header, header_number, delimiter, path, notes):
    """``","`` when the first rows write decimal commas (never with a comma separator), else ``"."``."""
    if delimiter == ",":
        return "."
    sample = [c for _, cells in rows[:DECIMAL_SAMPLE_ROWS] for c in cells]
    comma = sum(1 for c in sample if DECIMAL_COMMA.fullmatch(c))
    point = sum(1 for c in sample if _DECIMAL_POINT.fullmatch(c))
    if comma and point:
        bad = next(((n, j) for n, cells in rows[:DECIMAL_SAMPLE_ROWS] for j, c in enumerate(cells)
                    if DECIMAL_COMMA.fullmatch(c)), (header_number + 1, 0))
        raise LogError("the file mixes decimal commas and decimal points", path=path, line=bad[0],
                       column=colname(header, bad[1]),
                       fix="pass decimal=',' or decimal='.' (or export with one decimal mark)")
    if comma:
        notes.append("decimal commas read as decimal points")
        return ","
    return "."


def _split_rows(numbered, delimiter, plain):
    """(line number, cells) of the lines ``numbered[1:]`` (after the header); ``numbered`` is emptied.

    ``plain``: no data line holds a quote or a byte-order mark, so a separator's cells need
    only stripping -- the same cells as :func:`cells_of`, without a call per line (2 million
    rows: seconds).  The lines are split :data:`SPLIT_CHUNK_ROWS` at a time and each chunk's
    text is let go at once, so a large file is never held as lines and as cells together.
    """
    rows = []
    for start in range(1, len(numbered), SPLIT_CHUNK_ROWS):
        chunk = numbered[start:start + SPLIT_CHUNK_ROWS]
        numbered[start:start + SPLIT_CHUNK_ROWS] = [None] * len(chunk)
        if plain and delimiter is not None:
            rows.extend((number, [c.strip() for c in line.split(delimiter)]) for number, line in chunk)
        else:
            rows.extend((number, cells_of(line, delimiter)) for number, line in chunk)
    numbered.clear()
    return rows


def _one_field_header(header_line, data_lines, delimiter, notes):
    """A header that is one quoted field over delimited data, split into the data's column count.

    Hand-edited exports sometimes quote the whole header line (``"time CO   PV"``) over
    tab-separated rows.  When the sample ``data_lines`` all have the same number of cells
    (two or more) and the quoted text splits at the rows' separator (else at blanks) into
    as many names, those are the header.

    Returns
    -------
    (list of str, str or None) or None
        The names and the rows' separator; None when the header is not such a line.
    """
    text = header_line.strip()
    if len(text) < 2 or text[0] != '"' or text[-1] != '"' or '"' in text[1:-1] or not data_lines:
        return None
    row_delimiter = delimiter if delimiter is not None else detect_delimiter(data_lines[0], data_lines[1:])
    widths = {len(cells_of(line, row_delimiter)) for line in data_lines}
    if len(widths) != 1 or min(widths) < 2:
        return None
    inner = text[1:-1]
    names = inner.split(row_delimiter) if row_delimiter is not None and row_delimiter in inner else inner.split()
    names = [name.strip() for name in names]
    if len(names) != min(widths) or not all(names):
        return None
    notes.append(f"the header line is one quoted field: split into the {len(names)} columns of the data rows")
    return names, row_delimiter


def read_table(path, opts) -> Table:
    """Read ``path`` into a :class:`Table`.

    Parameters
    ----------
    path : str or path-like
    opts : hotrod_nlp.io.options.ReadOptions
        ``encoding``, ``delimiter`` and ``decimal`` override the detection.

    Raises
    ------
    LogError
        For a file that cannot be read, decoded or split into a header and data rows.
    """
    path = str(path)
    text, notes, latin1 = decode_text(_read_bytes(path), path, opts.encoding)
    numbered = _content_lines(text, path, notes)
    header_number, header_line = numbered[0]
    # quotes and byte-order marks, if any, only in the header (or comments: then the slow path)
    plain = all(text.count(mark) == header_line.count(mark) for mark in ('"', "'", "\ufeff"))
    del text  # the lines hold it now: a large log is not kept twice
    delimiter = opts.delimiter
    sample = [ln for _, ln in numbered[1:DELIMITER_SAMPLE_ROWS + 1]]
    if delimiter is None:
        delimiter = detect_delimiter(header_line, sample)
    one_field = _one_field_header(header_line, sample, opts.delimiter, notes)
    if one_field is not None:
        header, delimiter = one_field
    else:
        header = cells_of(header_line, delimiter)
    rows = _split_rows(numbered, delimiter, plain)
    del numbered
    header, header_number, rows = _skip_mathcad_index(header, header_number, rows, notes)
    decimal = opts.decimal
    if decimal is None:
        decimal = _detect_decimal(rows, header, header_number, delimiter, path, notes)
    if not any(c and not is_number(c, decimal) for c in header):
        rows = [(header_number, header)] + rows  # a first line of numbers is data: no header
        header = None
    if not rows:
        raise LogError("no data rows after the header", path=path, line=header_number,
                       fix="export the trend log with its data rows")
    return Table(path, header, rows, delimiter, decimal, notes, header_number, latin1)


def check_ragged(table: Table) -> None:
    """Refuse the first row whose number of cells differs from the header's (or the first row's)."""
    width = table.width
    for number, cells in table.rows:
        if len(cells) != width:
            what = f"ragged row: {len(cells)} cells, the header has {width}"
            column = colname(table.header, len(cells)) if len(cells) < width else width + 1
            fix = "every row needs one value per column"
            if table.delimiter == "," and len(cells) > width:
                fix += ("; if the file uses decimal commas, separate the columns with ';' or tab "
                        "(decimal commas cannot be told apart from comma separators)")
            raise LogError(what, path=table.path, line=number, column=column, fix=fix)
