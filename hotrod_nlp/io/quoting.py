"""File content quoted in a message: short, on one line, and never raw bytes.

An error names the cell or the column name it could not read.  What it quotes comes
from the file, which may hold a 5 MB line or binary garbage, so :func:`quote` shows at
most :data:`QUOTE_LIMIT` characters (and says how long the whole is) and escapes every
character that is not printable (``\\x00``, ``\\x1b``, ``\\t``...) the way Python writes
it in a string literal.  For a file that was not UTF-8 (read as Latin-1, see
:func:`hotrod_nlp.io.table.decode`) only printable ASCII is shown as it is: its other
bytes are as likely garbage as letters.
"""

from __future__ import annotations

__all__ = ["quote", "quote_all", "shorten", "QUOTE_LIMIT", "LIST_LIMIT", "ELLIPSIS"]

#: Most characters of file content a message shows (escapes counted as written).
QUOTE_LIMIT = 80
#: Most items (column names, tags) a message lists; the rest are counted.
LIST_LIMIT = 12
#: What stands for the rest of a longer text.
ELLIPSIS = "..."
_ASCII_PRINTABLE = (0x20, 0x7E)


def _escaped(c: str, ascii_only: bool) -> str:
    """``c`` as it is written inside a single-quoted Python string literal."""
    if c == "\\":
        return "\\\\"
    if c == "'":
        return "\\'"
    code = ord(c)
    if _ASCII_PRINTABLE[0] <= code <= _ASCII_PRINTABLE[1]:
        return c
    if c.isprintable() and not ascii_only:
        return c
    return ascii(c)[1:-1]  # \t, \x00, \x81, \u2028, \U0001f600


def _clip(text: str, ascii_only: bool) -> tuple:
    """The escaped text cut to at most :data:`QUOTE_LIMIT` characters, and whether it was cut."""
    parts = []
    size = 0
    for c in text:
        piece = _escaped(c, ascii_only)
        if size + len(piece) > QUOTE_LIMIT:
            return "".join(parts), True
        parts.append(piece)
        size += len(piece)
    return "".join(parts), False


def quote(text, *, ascii_only: bool = False) -> str:
    """``text`` in single quotes for a message: at most :data:`QUOTE_LIMIT` characters, escaped.

    Parameters
    ----------
    text : object
        The file content (its ``str()``).
    ascii_only : bool
        Escape every non-ASCII character too (for a file that was not valid UTF-8).

    Returns
    -------
    str
        ``'abc'``; a longer text as ``'abc...' (5000000 characters)``.

    Examples
    --------
    >>> quote("Bad Input")
    "'Bad Input'"
    >>> quote("a\\x00b")
    "'a\\\\x00b'"
    """
    text = str(text)
    shown, cut = _clip(text, ascii_only)
    if cut:
        return f"'{shown}{ELLIPSIS}' ({len(text)} characters)"
    return f"'{shown}'"


def quote_all(texts, *, ascii_only: bool = False) -> str:
    """The first :data:`LIST_LIMIT` of ``texts``, each quoted by :func:`quote`, comma-separated; the rest counted.

    Examples
    --------
    >>> quote_all(["time", "CO", "PV"])
    "'time', 'CO', 'PV'"
    """
    texts = list(texts)
    shown = ", ".join(quote(t, ascii_only=ascii_only) for t in texts[:LIST_LIMIT])
    rest = len(texts) - LIST_LIMIT
    return shown + (f" and {rest} more" if rest > 0 else "")


def shorten(text) -> str:
    """``text`` cut to :data:`QUOTE_LIMIT` characters (with :data:`ELLIPSIS`), not escaped nor quoted.

    For a name that a :class:`~hotrod_nlp.errors.LogError` quotes itself (its ``column``).
    """
    text = str(text)
    if len(text) <= QUOTE_LIMIT:
        return text
    return text[:QUOTE_LIMIT - len(ELLIPSIS)] + ELLIPSIS
