"""The median and the distinct values of a sample, as ``numpy.median`` and ``numpy.unique`` give them,
without importing ``numpy.ma``.

Both numpy functions reach for ``numpy.ma`` (the median to check its result for NaN, ``unique`` to refuse
a masked array), and its import is 10-14 ms: a thirtieth of a whole ``hotrod fit`` of the Hot Rod, which
takes medians and distinct values to read its grid and to check its data (issue 13, measured with
``time.perf_counter`` around ``import numpy.ma``).  ``tests/test_architecture.py`` checks that a whole
fit never imports it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["median", "unique"]


def median(values) -> float:
    """The median of ``values`` (flattened): the middle order statistic, or the mean of the two middle
    ones, NaN if any value is NaN.

    The same number as ``float(numpy.median(values))`` to the last bit: the same order statistics
    (``numpy.partition``), and the mean of two numbers is their sum halved, which is what
    ``numpy.mean`` computes for two.  An empty sample is numpy's own case (NaN with its
    RuntimeWarning, which the CLI counts).
    """
    a = np.asarray(values, dtype=float).ravel()
    n = a.size
    if n == 0:
        return float(np.median(a))
    half = n // 2
    # the last position too: NaN sorts last, so the largest value says whether there is one
    part = np.partition(a, [half - 1, half, n - 1] if n % 2 == 0 else [half, n - 1])
    if np.isnan(part[-1]):
        return float("nan")
    return float(part[half]) if n % 2 else float((part[half - 1] + part[half]) / 2.0)


def unique(values) -> np.ndarray:
    """The distinct values of ``values`` (flattened), sorted: ``numpy.unique(values)``.

    numpy's own function, asked for the counts too: that way takes its sorting path, which never
    looks for a masked array, and gives the same sorted values."""
    return np.unique(values, return_counts=True)[0]
