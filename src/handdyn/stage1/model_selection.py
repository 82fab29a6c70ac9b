"""Information criteria for Stage I models fitted to smoothed kinematics: time-function families, and the
full (72-parameter) against the centralized (k-input) controller.

The kinematic residuals of a fit are serially correlated: the measurement was low-pass filtered at
``f_c`` Hz (5 Hz by default) before fitting, so neighbouring frames at 120 Hz are not independent
observations.  We count the *effective* number of observations of one joint over a window of duration D
seconds as the number of samples at the Nyquist rate of the filtered signal, ``n_eff = 2 f_c D`` (at least
1), which is the number of degrees of freedom a band-limited signal of that duration carries (Shannon
sampling).  With a Gaussian likelihood of one error variance per digit (the mean of the joints' squared
RMSEs, maximized out), and dropping constants that cancel between models fitted to the same data::

    -2 log L = sum_d 3 n_eff,d ln(sigma_d^2),     sigma_d^2 = mean_j RMSE_dj^2   (rad^2)
    AIC = -2 log L + 2 p          BIC = -2 log L + p ln(sum_d 3 n_eff,d)

p is the number of fitted parameters (18 per fitted digit for the decentralized controller, k per hand for
the centralized one).  The likelihood is kinematic only; the torque misfit is reported beside it (NMSE),
not folded in.  Lower is better; only differences between models on the same trials are meaningful.
"""

from __future__ import annotations

import numpy as np


def effective_samples(duration_s, cutoff_hz: float) -> np.ndarray:
    """Effective independent samples per joint, 2 f_c D (>= 1), of windows of ``duration_s`` (s)."""
    return np.maximum(2.0 * float(cutoff_hz) * np.asarray(duration_s, float), 1.0)


def information_criteria(rmse_deg, duration_s, cutoff_hz: float, n_params: int) -> dict:
    """AIC and BIC of one fit: ``rmse_deg`` (D, 3) per digit and joint (deg), ``duration_s`` (D,) fit windows
    (s), ``cutoff_hz`` the smoothing cut-off, ``n_params`` fitted parameters.  Returns {"aic", "bic",
    "neg2_loglik", "n_eff", "n_params"}."""
    r = np.radians(np.asarray(rmse_deg, float)).reshape(-1, 3)
    ne = 3.0 * effective_samples(np.asarray(duration_s, float).reshape(-1), cutoff_hz)
    s2 = np.maximum(np.mean(r**2, axis=1), 1e-300)
    m2l = float(np.sum(ne * np.log(s2)))
    n = float(ne.sum())
    return {"aic": m2l + 2.0 * n_params, "bic": m2l + n_params * np.log(n), "neg2_loglik": m2l, "n_eff": n,
            "n_params": int(n_params)}
