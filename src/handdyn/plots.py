"""Figures shared by several commands (matplotlib, headless Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.parameters import DIGITS, JOINTS  # noqa: E402

JOINT_COLORS = {"mcp": "#1f77b4", "pip": "#d62728", "dip": "#2ca02c"}


def angles_and_torques(time, theta, tau, *, title: str = "", theta_raw=None, time_raw=None, digits=None):
    """4-column figure: joint angles (deg, top) and inverse-dynamics torques (N m, bottom) per digit."""
    digits = list(range(4)) if digits is None else digits
    fig, ax = plt.subplots(2, 4, figsize=(14, 6), sharex=True, constrained_layout=True)
    for i, d in enumerate(DIGITS):
        for k, j in enumerate(JOINTS):
            c = JOINT_COLORS[j]
            if theta_raw is not None:
                ax[0, i].plot(time_raw, np.degrees(theta_raw[:, i, k]), ".", ms=2, color=c, alpha=0.3)
            ax[0, i].plot(time, np.degrees(theta[:, i, k]), color=c, label=j.upper())
            if i in digits:
                ax[1, i].plot(time, tau[:, i, k] * 1e3, color=c, label=j.upper())
        ax[0, i].set_title(d)
        ax[1, i].set_xlabel("time (s)")
        ax[1, i].axhline(0, color="k", lw=0.5)
    ax[0, 0].set_ylabel("flexion (deg)")
    ax[1, 0].set_ylabel("torque (mN m)")
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
