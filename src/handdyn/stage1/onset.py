"""Movement onset from the inverse-dynamics torque (SPEC 5.4, source App. A.1).

The actuator's torque starts from zero (q(0) = 0 and, for beta > 1, s(0) = 0), whereas a measured
trajectory cut at an arbitrary sample may already carry torque.  Smoothed inverse-dynamics torques
of a resting hand are not zero (noise through two derivatives), so the rule looks back from the torque
peak: the last sample before the peak where |tau*| (norm over the three joints) falls below
``torque_fraction`` of its peak, moved back to the local minimum of |tau*| there (where its derivative is
near zero).  If |tau*| never falls that low, the sample before the peak where |tau*| and |dtau*/dt| (each
normalized by its peak) sum to the least.
"""

from __future__ import annotations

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
