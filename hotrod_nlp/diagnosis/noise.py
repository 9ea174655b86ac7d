r"""How precisely the PV is known: its logging resolution, its white noise, and the floor no model beats.

A PV logged in steps of ``q`` carries rounding error uniform on :math:`[-q/2, q/2]`, variance
:math:`q^2/12` (Widrow & Kollár, *Quantization Noise*, 2008, ch. 4).  The white part of a model's
error is estimated from first differences, :math:`\hat\sigma^2 = \mathrm{var}(\Delta e)/2`, which
removes the slow model error (smooth at the sample rate) and keeps the white measurement noise and
rounding.  The floor used by the diagnosis is :math:`\max(\hat\sigma^2, q^2/12)`.

:func:`pv_resolution` is the one resolution estimator: the data checks
(:mod:`hotrod_nlp.diagnosis.checks`), the residual tests and the report all use it.
"""

from __future__ import annotations

import numpy as np

from hotrod_nlp.io import median, unique

__all__ = ["pv_resolution", "noise_variance", "noise_floor", "ON_GRID_FRACTION", "DISTINCT_FRACTION",
           "QUANTISED_NOISE_FRACTION"]

#: A resolution q is accepted when at least this fraction of the distinct values lie on its grid ...
ON_GRID_FRACTION = 0.99
#: ... and there are fewer distinct values than this fraction of the samples (continuous data have
#: about as many distinct values as samples on any grid of their smallest gap).
DISTINCT_FRACTION = 0.5
#: Noise at least this fraction of the PV resolution dithers the rounding: the MAD of the quantised
#: differences is biased and the plain variance is used (:func:`noise_variance`).
QUANTISED_NOISE_FRACTION = 0.5
#: Spacings below this are the same value (float noise in the export).
_SAME_VALUE = 1e-12
#: Relative tolerance of "an integer multiple of q".
_GRID_RTOL = 1e-6
#: Standard deviation per median absolute deviation of a normal distribution.
_MAD_TO_SD = 1.4826


def pv_resolution(pv) -> float:
    """The PV's logging resolution q, detected from the data (0 when it looks continuous).

    q is the smallest spacing between distinct PV values, accepted when (almost)
    every value is an integer multiple of it (a PLC logging whole degrees gives q = 1).
    """
    values = unique(np.asarray(pv, float))
    if values.size < 3:
        return 0.0
    gaps = np.diff(values)
    q = float(np.min(gaps[gaps > _SAME_VALUE])) if np.any(gaps > _SAME_VALUE) else 0.0
    if q <= 0:
        return 0.0
    ratio = values / q
    on_grid = np.abs(ratio - np.round(ratio)) < _GRID_RTOL * np.maximum(1.0, np.abs(ratio))
    return q if on_grid.mean() > ON_GRID_FRACTION and values.size < DISTINCT_FRACTION * len(pv) else 0.0


def noise_variance(residuals, resolution: float = 0.0) -> float:
    """White-noise variance of the error, var(diff(e)) / 2 (robust: from the median absolute deviation).

    On a PV logged in steps of ``resolution`` q whose noise is at least ``QUANTISED_NOISE_FRACTION`` q,
    the differences of the error take a few values on the grid and their MAD is quantised (on a
    closed-loop problem with sd 0.147 and q = 0.1 it gave 0.0153 for 0.0216); the noise then dithers
    the rounding, and the plain var(diff(e))/2 = sigma² + q²/12 is the floor itself: it is used.
    """
    d = np.diff(np.asarray(residuals, float))
    if d.size < 2:
        return float("nan")
    # the MAD is blind to the few large jumps where the model error moves fast
    mad = median(np.abs(d - median(d)))
    robust = (_MAD_TO_SD * mad) ** 2 / 2.0
    plain = float(np.var(d)) / 2.0
    # rounding noise on a whole-degree PV makes diff(e) take few values, so the MAD can be 0: use the plain estimate
    if robust == 0.0 or (resolution > 0 and np.sqrt(robust) >= QUANTISED_NOISE_FRACTION * resolution):
        return plain
    return min(robust, plain)


def noise_floor(pv, residuals) -> tuple[float, float, float]:
    """``(floor, q, sigma2)``: the floor max(sigma2, q^2/12), the resolution q and the noise estimate sigma2."""
    q = pv_resolution(pv)
    sigma2 = noise_variance(residuals, q)
    return max(sigma2, q * q / 12.0), q, sigma2
