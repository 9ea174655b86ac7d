"""Stream hygiene: stdout carries only the command's output, stderr at most one line per numeric trouble.

Two leaks are closed here:

- a solver written in C (OSQP under cvxpy, IPOPT under CasADi) prints on the process's file
  descriptor 1 directly, bypassing :data:`sys.stdout`, so ``hotrod ... --json`` would no
  longer be valid JSON.  :func:`solver_output_to_stderr` points descriptor 1 at stderr around
  a solver call;
- numpy warns once per operation on an overflow or invalid value (``RuntimeWarning``), which
  on extreme data (a PV times 1e200) sprays stderr.  :func:`numeric_warnings_counted`
  collects them and reports them as one line.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import warnings

__all__ = ["solver_output_to_stderr", "numeric_warnings_counted", "NumericWarnings"]

#: The C library, to flush C stdio buffers (a solver's printf) before descriptor 1 is restored.
_LIBC = ctypes.CDLL(None)

#: Descriptors of the standard streams.
_STDOUT_FD, _STDERR_FD = 1, 2


def _flush_all():
    """Flush Python's and C's stdout/stderr buffers, ignoring a stream that cannot be flushed."""
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    _LIBC.fflush(None)


@contextlib.contextmanager
def solver_output_to_stderr():
    """Inside the block, whatever is written to file descriptor 1 goes to stderr (descriptor 2).

    For C solvers that print on stdout (OSQP's ``ERROR in validate_data``, IPOPT's banner):
    stdout then carries only the command's own output.  Both Python's and C's buffers are
    flushed on entry and exit, so nothing written inside leaks out later.  When descriptor 1
    or 2 is not open (a closed stream), the block runs unchanged.
    """
    _flush_all()
    try:
        saved = os.dup(_STDOUT_FD)
    except OSError:
        yield
        return
    try:
        try:
            os.dup2(_STDERR_FD, _STDOUT_FD)
        except OSError:
            yield
            return
        try:
            yield
        finally:
            _flush_all()
            os.dup2(saved, _STDOUT_FD)
    finally:
        os.close(saved)


class NumericWarnings:
    """What :func:`numeric_warnings_counted` collected: the count of numeric RuntimeWarnings and one example."""

    def __init__(self):
        self.count = 0
        self.example = None

    def line(self, prefix: str) -> str | None:
        """One stderr line naming the count and the first message, or None when there were none."""
        if not self.count:
            return None
        return (f"{prefix}: warning: {self.count} numeric warning(s) suppressed (first: {self.example}); "
                "the log may hold extreme values: check the units and the columns")


@contextlib.contextmanager
def numeric_warnings_counted():
    """Collect the ``RuntimeWarning`` s raised inside the block (numpy overflow, invalid value, ...).

    Yields a :class:`NumericWarnings`, filled when the block ends; other warning categories are
    shown as usual.  The caller prints :meth:`NumericWarnings.line` once.
    """
    found = NumericWarnings()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            yield found
        finally:
            others = []
            for w in caught:
                if issubclass(w.category, RuntimeWarning):
                    found.count += 1
                    if found.example is None:
                        found.example = " ".join(str(w.message).split())
                else:
                    others.append(w)
    for w in others:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
