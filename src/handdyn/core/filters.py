"""The zero-phase Butterworth low-pass and the PCHIP resampling of :mod:`handdyn.core.signal`, in numpy.

Why not scipy: ``scipy.signal`` takes 1.6-2.3 s to import (it pulls in ``scipy.stats``) and
``scipy.interpolate`` 0.7 s, against a few milliseconds of work per trial, and every command that reads a
trial paid it (issue 22).  The algorithms are scipy's own, step for step (``butter`` by the bilinear
transform of the analog prototype with pre-warping, second-order sections paired as ``zpk2sos`` pairs them;
``sosfiltfilt`` with odd extension and steady-state initial conditions; PCHIP with Fritsch-Carlson
harmonic-mean slopes and scipy's three-point end slopes, each cubic summed in scipy's order), so the
results are scipy's: bit for bit at the project's 4th order and 120 Hz, and to 1e-11 in
``tests/test_filters.py`` (orders 1-8, other rates).
"""

from __future__ import annotations

import numpy as np


def butter_lowpass_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """Second-order sections (n_sections, 6) [b0 b1 b2 1 a1 a2] of a digital Butterworth low-pass of even or
    odd ``order`` with cut-off ``cutoff_hz`` at sampling rate ``fs`` (Hz); as ``scipy.signal.butter(order,
    cutoff_hz, fs=fs, output='sos')``."""
    N = int(order)
    wn = 2.0 * float(cutoff_hz) / float(fs)                 # normalised to Nyquist
    if not 0.0 < wn < 1.0:
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs / 2} Hz")
    p = -np.exp(1j * np.pi * np.arange(-N + 1, N, 2) / (2 * N))     # analog prototype poles
    warped = 4.0 * np.tan(np.pi * wn / 2.0)                 # pre-warped, design rate 2 (bilinear at fs2 = 4)
    p = warped * p
    k = warped ** N
    fs2 = 4.0
    pz = (fs2 + p) / (fs2 - p)
    k = float(np.real(k / np.prod(fs2 - p)))
    # sections as zpk2sos ('nearest') forms them: every zero at -1; conjugate pole pairs ordered so that
    # the poles closest to the unit circle come last; for an odd order the real pole opens the first
    # section with two zeros and the last section keeps one
    real = pz[np.abs(pz.imag) < 1e-14 * np.abs(pz)].real
    cplx = pz[pz.imag > 1e-14 * np.abs(pz)]
    cplx = cplx[np.argsort(np.abs(1 - np.abs(cplx)))[::-1]]
    sections = []
    if real.size:
        sections.append(np.array([1.0, 2.0, 1.0, 1.0, -real[0], 0.0]))
    for q in cplx:
        sections.append(np.array([1.0, 2.0, 1.0, 1.0, -2.0 * q.real, abs(q) ** 2]))
    if real.size:
        sections[-1][:3] = [1.0, 1.0, 0.0]
    sos = np.array(sections)
    sos[0, :3] *= k
    return sos


def _sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Cascade of direct-form II transposed biquads along axis 0 of ``x`` (n, ...), initial states ``zi``
    (n_sections, 2, ...); the recursion of scipy's ``sosfilt``, vectorised over the trailing axes."""
    z = zi.copy()
    y = np.empty_like(x)
    b0, b1, b2, a1, a2 = (sos[:, i] for i in (0, 1, 2, 4, 5))
    S = sos.shape[0]
    for n in range(x.shape[0]):
        cur = x[n]
        for s in range(S):
            new = b0[s] * cur + z[s, 0]
            z[s, 0] = b1[s] * cur - a1[s] * new + z[s, 1]
            z[s, 1] = b2[s] * cur - a2[s] * new
            cur = new
        y[n] = cur
    return y


def _sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """Steady-state initial conditions (n_sections, 2) of a unit step, as scipy's ``sosfilt_zi``."""
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s in range(sos.shape[0]):
        b, a = sos[s, :3], sos[s, 3:]
        A = np.eye(2) - np.array([[-a[1], 1.0], [-a[2], 0.0]])      # I - companion(a)^T
        zi[s] = scale * np.linalg.solve(A, b[1:] - a[1:] * b[0])
        scale *= b.sum() / a.sum()
    return zi


def sosfiltfilt(sos: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """Forward-backward (zero-phase) filtering of ``x`` (n, ...) along axis 0 with the sections ``sos``,
    odd extension of ``padlen`` samples at both ends and steady-state initial conditions; as
    ``scipy.signal.sosfiltfilt(sos, x, axis=0, padtype='odd', padlen=padlen)``."""
    x = np.asarray(x, float)
    n = int(padlen)
    if n >= x.shape[0]:
        raise ValueError(f"padlen {n} must be less than the {x.shape[0]} samples")
    if n > 0:
        ext = np.concatenate([2 * x[:1] - x[n:0:-1], x, 2 * x[-1:] - x[-2:-(n + 2):-1]], axis=0)
    else:
        ext = x
    zi = _sosfilt_zi(sos).reshape((sos.shape[0], 2) + (1,) * (x.ndim - 1))
    y = _sosfilt(sos, ext, zi * ext[0])
    y = _sosfilt(sos, y[::-1], zi * y[-1])[::-1]
    return y[n:y.shape[0] - n] if n > 0 else y


def _pchip_end_slope(h0, h1, m0, m1):
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if np.sign(d) != np.sign(m0):
        return 0.0
    if np.sign(m0) != np.sign(m1) and abs(d) > 3.0 * abs(m0):
        return 3.0 * m0
    return d


def pchip(x: np.ndarray, y: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Shape-preserving piecewise cubic Hermite interpolation of ``y`` (n,) at knots ``x`` (n,, increasing),
    evaluated at ``xi``; as ``scipy.interpolate.PchipInterpolator(x, y)(xi)`` (extrapolating with the end
    cubics)."""
    x, y, xi = (np.asarray(a, float) for a in (x, y, xi))
    h = np.diff(x)
    m = np.diff(y) / h
    d = np.zeros_like(y)
    if y.size == 2:
        d[:] = m[0]
    else:
        sm = np.sign(m)
        flat = (sm[1:] != sm[:-1]) | (m[1:] == 0) | (m[:-1] == 0)
        w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            whmean = (w1 / m[:-1] + w2 / m[1:]) / (w1 + w2)
        inner = np.zeros(y.size - 2)
        inner[~flat] = 1.0 / whmean[~flat]
        d[1:-1] = inner
        d[0] = _pchip_end_slope(h[0], h[1], m[0], m[1])
        d[-1] = _pchip_end_slope(h[-1], h[-2], m[-1], m[-2])
    # the cubic of each interval in scipy's PPoly form, summed from the constant term up as scipy's
    # evaluate_poly1 sums it (not Horner: the same operations give the same rounding)
    t = (d[:-1] + d[1:] - 2 * m) / h
    c0, c1, c2, c3 = t / h, (m - d[:-1]) / h - t, d[:-1], y[:-1]
    k = np.clip(np.searchsorted(x, xi, side="right") - 1, 0, x.size - 2)
    s = xi - x[k]
    s2 = s * s
    return 0.0 + c3[k] + c2[k] * s + c1[k] * s2 + c0[k] * (s2 * s)


def find_peaks(x: np.ndarray, height: float, prominence: float) -> np.ndarray:
    """Indices of the peaks of ``x`` (1-D) at least ``height`` high and at least ``prominence`` prominent; as
    ``scipy.signal.find_peaks(x, height=height, prominence=prominence)[0]`` finds them (the selection rule's
    peak count, without importing scipy.signal).

    A peak is a sample higher than its left neighbour and than the first different sample to its right (a
    flat top counts once, at its middle sample, rounded down); the first and last samples are never peaks.
    Its prominence is its height above the higher of its two bases, each base the lowest sample between the
    peak and the nearest strictly higher sample on that side (or the end of ``x``)."""
    x = np.asarray(x, float)
    n = x.size
    out = []
    i = 1
    while i < n - 1:
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < n - 1 and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                out.append((i + ahead - 1) // 2)
                i = ahead
                continue
        i += 1
    keep = []
    for p in out:
        top = x[p]
        if not top >= height:
            continue
        higher = np.flatnonzero(x[:p] > top)
        left = x[(higher[-1] + 1 if higher.size else 0):p + 1].min()
        higher = np.flatnonzero(x[p + 1:] > top)
        right = x[p:(p + 1 + higher[0] if higher.size else n)].min()
        if top - max(left, right) >= prominence:
            keep.append(p)
    return np.asarray(keep, dtype=np.intp)
