"""Movement onset from the inverse-dynamics torque (SPEC 5.4, source App. A.1).

The actuator's torque starts from zero (q(0) = 0 and, for beta > 1, s(0) = 0), whereas a measured
trajectory cut at an arbitrary sample may already carry torque.  Smoothed inverse-dynamics torques
of a resting hand are not zero (noise through two derivatives), so the rule looks back from the torque
peak: the last sample before the peak where |tau*| (norm over the three joints) falls below
``torque_fraction`` of its peak, moved back to the local minimum of |tau*| there (where its derivative is
near zero).  If |tau*| never falls that low, the sample before the peak where |tau*| and |dtau*/dt| (each
normalized by its peak) sum to the least.

That rule alone can skip motion: it looks back from the *largest* torque, so when a movement has more
than one stroke (a grasp that opens before it closes, a second flexion after a pause) or its biggest
torque comes late, the sample it finds lies after the earlier motion, and a fit from there never sees it.
:func:`movement_onset` therefore bounds the rule by the kinematics: the onset is never later than the
last sample before any joint has moved more than a stated tolerance from its posture at the window start
(:func:`motion_limit`), measured on the smoothed angles the fit sees (the zero-phase filter smears motion
backward, so the smoothed signal is what the held posture is compared with).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def detect_onset(tau_star: np.ndarray, dt: float, *, torque_fraction: float = 0.05,
                 slope_fraction: float = 0.10) -> int:
    """Index of the onset in ``tau_star`` ((n, 3) N m on a uniform grid of spacing ``dt`` s)."""
    tau = np.asarray(tau_star, float)
    mag = np.linalg.norm(tau, axis=-1)
    slope = np.linalg.norm(np.gradient(tau, dt, axis=0), axis=-1)
    n = mag.size
    if n < 3 or not np.isfinite(mag).all() or mag.max() <= 0:
        return 0
    ipk = int(np.argmax(mag))
    a = mag[: ipk + 1] / mag.max()
    b = slope[: ipk + 1] / max(slope.max(), 1e-300)
    below = np.flatnonzero(a <= torque_fraction)
    if below.size == 0:
        return int(np.argmin(a + b))
    # the crossing nearest the peak, then back to the local minimum of |tau*| (slope ~ 0) before it
    i = int(below[-1])
    while i > 0 and a[i - 1] < a[i] and b[i] > slope_fraction:
        i -= 1
    while i > 0 and a[i - 1] < a[i] and a[i - 1] <= torque_fraction:
        i -= 1
    return i


def motion_limit(theta: np.ndarray, tol_rad: float) -> int:
    """Last index ``i`` of ``theta`` ((n, J) rad) such that no joint is farther than ``tol_rad`` from its
    value at index 0 on any frame 0..i (n - 1 when it never moves that far)."""
    th = np.asarray(theta, float)
    dev = np.max(np.abs(th - th[:1]), axis=-1)
    out = np.flatnonzero(~(dev <= tol_rad))           # NaN counts as moved
    return int(th.shape[0] - 1 if out.size == 0 else max(int(out[0]) - 1, 0))


def pre_onset_motion(theta: np.ndarray, onset: int) -> float:
    """Largest excursion (rad) of any joint of ``theta`` ((n, J) rad) from its window-start value over the
    frames 0..``onset``: the motion a fit starting at ``onset`` leaves to the posture it holds."""
    th = np.asarray(theta, float)[: int(onset) + 1]
    return float(np.max(np.abs(th - th[:1]))) if th.size else 0.0


class Onset(NamedTuple):
    """A digit's movement onset (frame indices into its window).

    index: the onset used; torque_index: the torque rule's (:func:`detect_onset`); limit: the latest
    admissible onset (:func:`motion_limit`); motion_rad: the excursion before ``index``
    (:func:`pre_onset_motion`); moved_earlier: the torque rule's onset was later than the limit and was
    moved back to it."""

    index: int
    torque_index: int
    limit: int
    motion_rad: float
    moved_earlier: bool


def movement_onset(tau_star: np.ndarray, theta: np.ndarray, dt: float, *, tol_rad: float,
                   torque_fraction: float = 0.05, slope_fraction: float = 0.10) -> Onset:
    """The onset of one digit: the torque rule (:func:`detect_onset` on ``tau_star`` (n, 3) N m) bounded by
    the kinematic limit (:func:`motion_limit` of ``theta`` (n, 3) rad, tolerance ``tol_rad``), so that the
    window from the onset holds all motion beyond the tolerance."""
    i_tau = detect_onset(tau_star, dt, torque_fraction=torque_fraction, slope_fraction=slope_fraction)
    lim = motion_limit(theta, tol_rad)
    i = min(i_tau, lim)
    return Onset(int(i), int(i_tau), int(lim), pre_onset_motion(theta, i), bool(i_tau > lim))
