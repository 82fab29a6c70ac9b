"""Figures shared by several commands (matplotlib, headless Agg backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.layout import SEED_LAYOUT  # noqa: E402

JOINT_COLORS = {"mcp": "#1f77b4", "pip": "#d62728", "dip": "#2ca02c"}


def joint_color(name: str, k: int) -> str:
    """The colour of joint ``name`` (slot ``k`` of its chain) in every figure: the seed's MCP, PIP, DIP
    colours, matplotlib's cycle for other joints."""
    return JOINT_COLORS.get(name, f"C{k}")


def angles_and_torques(time, theta, tau, *, title: str = "", theta_raw=None, time_raw=None, digits=None,
                       layout=SEED_LAYOUT):
    """One column per chain of ``layout`` (the seed: 4 digits): joint angles (deg, top) and inverse-dynamics
    torques (N m, bottom); ``theta``, ``tau`` (n, C, J)."""
    C = layout.n_chains
    digits = list(range(C)) if digits is None else digits
    fig, ax = plt.subplots(2, C, figsize=(3.5 * max(C, 1), 6), sharex=True,
                           constrained_layout=True, squeeze=False)
    for i, d in enumerate(layout.chains):
        for k, j in enumerate(layout.joints[i]):
            c = joint_color(j, k)
            if theta_raw is not None:
                ax[0, i].plot(time_raw, np.degrees(theta_raw[:, i, k]), ".", ms=2, color=c, alpha=0.3)
            ax[0, i].plot(time, np.degrees(theta[:, i, k]), color=c, label=j.upper())
            if i in digits:
                ax[1, i].plot(time, tau[:, i, k] * 1e3, color=c, label=j.upper())
        ax[0, i].set_title(d)
        ax[1, i].set_xlabel("time (s)")
        ax[1, i].axhline(0, color="k", lw=0.5)
    ax[0, 0].set_ylabel("angle (deg)" if layout != SEED_LAYOUT else "flexion (deg)")
    ax[1, 0].set_ylabel("torque (mN m)")
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
