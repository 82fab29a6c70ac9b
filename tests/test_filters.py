"""``handdyn.core.filters`` (the numpy Butterworth, sosfiltfilt and PCHIP) against scipy's, which they
replace for import time: the same sections for orders 1-8, the same zero-phase output and the same
interpolant, to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PchipInterpolator
from scipy.signal import butter, sosfiltfilt as scipy_sosfiltfilt

from handdyn.core.filters import butter_lowpass_sos, find_peaks, pchip, sosfiltfilt


@pytest.mark.parametrize("order", range(1, 9))
@pytest.mark.parametrize("fc, fs", [(5.0, 120.0), (3.0, 66.0), (20.0, 120.0), (0.5, 1000.0)])
def test_butterworth_sections_equal_scipys(order, fc, fs):
    np.testing.assert_allclose(butter_lowpass_sos(order, fc, fs), butter(order, fc, fs=fs, output="sos"),
                               rtol=1e-12, atol=1e-15)


def test_cut_off_outside_the_band_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        butter_lowpass_sos(4, 70.0, 120.0)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(8, 400), k=st.integers(1, 4), order=st.integers(1, 6), seed=st.integers(0, 2 ** 31 - 1),
       frac=st.floats(0.0, 0.99))
def test_zero_phase_filter_equals_scipys(n, k, order, seed, frac):
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(size=(n, k)), axis=0)
    sos = butter(order, 5.0, fs=120.0, output="sos")
    padlen = int(frac * (n - 1))
    ours = sosfiltfilt(sos, x, padlen)
    theirs = scipy_sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=padlen)
    np.testing.assert_allclose(ours, theirs, rtol=1e-11, atol=1e-11 * np.abs(x).max())


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 2 ** 31 - 1), holds=st.booleans())
def test_pchip_equals_scipys(n, seed, holds):
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(0.01, 1.0, n))
    y = np.cumsum(rng.normal(size=n))
    if holds and n > 4:
        y[1:4] = y[1]                 # a held value: zero slopes, the shape-preserving branch
    xi = np.linspace(x[0] - 0.1, x[-1] + 0.1, 301)
    np.testing.assert_allclose(pchip(x, y, xi), PchipInterpolator(x, y)(xi), rtol=1e-10,
                               atol=1e-10 * max(np.abs(y).max(), 1.0))


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 2 ** 31 - 1), levels=st.sampled_from([0, 3, 12]),
       frac=st.floats(0.0, 0.9))
def test_find_peaks_equals_scipys(n, seed, levels, frac):
    """The selection rule's peaks: smooth, noisy and quantised signals (quantised: flat tops and plateaus at
    the ends), the rule's thresholds (a fraction of the maximum for both height and prominence)."""
    from scipy.signal import find_peaks as scipy_find_peaks

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    x = np.sin(2 * np.pi * rng.uniform(0.5, 6) * t) + rng.normal(0, rng.uniform(0, 0.5), n)
    if levels:
        x = np.round(x * levels) / levels            # plateaus and flat tops
    thr = frac * float(np.max(x))
    expected, _ = scipy_find_peaks(x, height=thr, prominence=thr)
    np.testing.assert_array_equal(find_peaks(x, thr, thr), expected)
