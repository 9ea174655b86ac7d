"""hotrod_nlp.io.sample_stats: numpy's median and distinct values, without numpy.ma.

Truth: numpy.median and numpy.unique themselves, to the last bit, on samples of every kind the fit
path takes them of (odd and even lengths, ties, integers, NaN, one value)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from hotrod_nlp.io import median, unique


def _samples():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 4, 5, 10, 11, 1318):
        yield rng.normal(size=n)
        yield np.round(rng.normal(size=n) * 3.0)                 # ties, as a whole-degree PV
        yield rng.integers(-5, 5, size=n)                         # integers
    yield np.array([1.0, np.nan, 3.0])
    yield np.array([np.nan, np.nan])
    yield np.array([2.0, -0.0, 0.0, 1e300, -1e300])
    yield np.full(6, 0.1)


SAMPLES = list(_samples())


@pytest.mark.parametrize("sample", SAMPLES)
def test_median_is_numpys_to_the_last_bit(sample):
    want, got = float(np.median(sample)), median(sample)
    # tolerance 0: the same bits (NaN where numpy gives NaN)
    assert (np.isnan(want) and np.isnan(got)) or np.float64(got).tobytes() == np.float64(want).tobytes()


@pytest.mark.parametrize("sample", SAMPLES)
def test_unique_is_numpys(sample):
    np.testing.assert_array_equal(unique(sample), np.unique(sample))    # tolerance 0, NaN equal to NaN


def test_median_of_nothing_is_numpys_nan_and_warning():
    # Truth: numpy's own behaviour on an empty sample (the CLI counts the RuntimeWarning)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert np.isnan(median(np.array([])))
    assert any(issubclass(w.category, RuntimeWarning) for w in caught)
