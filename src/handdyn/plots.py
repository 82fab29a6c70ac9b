"""Figures shared by several commands (matplotlib, headless Agg backend)."""

from __future__ import annotations

import weakref

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.layout import SEED_LAYOUT  # noqa: E402

JOINT_COLORS = {"mcp": "#1f77b4", "pip": "#d62728", "dip": "#2ca02c"}


# matplotlib's cycle without the three seed colours (C0, C3, C2), for every other joint
_OTHER_COLORS = ("C1", "C4", "C5", "C6", "C8", "C9", "C7")


def joint_color(name: str, k: int) -> str:
    """The colour of joint ``name`` (slot ``k`` of its chain) in every figure: the seed's MCP, PIP, DIP
    colours, and for other joints (e.g. the thumb's CMC axes, an ab/adduction) matplotlib's cycle without those
    three, so no two joints of a chain share a colour."""
    return JOINT_COLORS.get(name, _OTHER_COLORS[k % len(_OTHER_COLORS)])


# figures laid out by fixed_margins (weak: a closed figure leaves the set)
_FIXED: "weakref.WeakSet" = weakref.WeakSet()


def fixed_margins(fig, *, title: bool, left: float = 0.75, right: float = 0.15, bottom: float = 0.55,
                  wspace: float = 0.3, hspace: float = 0.25) -> None:
    """Place a figure's subplots with fixed margins in inches (``left``, ``right``, ``bottom``; the top
    leaves room for a suptitle when ``title``) instead of a layout engine: matplotlib's constrained layout
    measures every tick label of every axes several times, which was most of a command's figure time
    (issue 22); fixed margins draw once.  ``wspace``, ``hspace``: gaps as fractions of the axes' size."""
    width, height = fig.get_size_inches()
    top = 0.62 if title else 0.35
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height, wspace=wspace, hspace=hspace)
    # Marked as laid out, so OutputDir.savefig does not crop it (cropping draws the figure once more).  Not
    # by a do-nothing layout engine: matplotlib's savefig draws a figure with any layout engine once before
    # printing it (measured: inverse's figure drawn twice, 0.2 s of a 1.05 s command).
    _FIXED.add(fig)


def has_fixed_margins(fig) -> bool:
    """Whether ``fig`` was laid out by :func:`fixed_margins` (then it needs no cropping when saved)."""
    return fig in _FIXED


def angles_and_torques(time, theta, tau, *, title: str = "", theta_raw=None, time_raw=None, digits=None,
                       layout=SEED_LAYOUT):
    """One column per chain of ``layout`` (the seed: 4 digits): joint angles (deg, top) and inverse-dynamics
    torques (N m, bottom); ``theta``, ``tau`` (n, C, J)."""
    C = layout.n_chains
    digits = list(range(C)) if digits is None else digits
    fig, ax = plt.subplots(2, C, figsize=(3.5 * max(C, 1), 6.0), sharex=True, squeeze=False)
    fixed_margins(fig, title=bool(title), hspace=0.1)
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
    for i in range(C):      # a legend wherever a chain's joints differ from the first chain's
        if i == 0 or layout.joints[i] != layout.joints[0]:
            ax[0, i].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
