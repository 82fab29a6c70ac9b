"""Tendon-force figures: one digit's 11 tendons over time (like the source's Fig. 2.9) and the extrinsic
and intrinsic forces of all four digits side by side (like Fig. 3.4).  Forces in N, time in s."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..core.parameters import DIGITS  # noqa: E402
from ..plots import fixed_margins  # noqa: E402
from .tendons import tendon_names  # noqa: E402

_STYLE = {0: ("#d62728", "-"), 1: ("#ff7f0e", "-"), 2: ("#7f7f7f", ":"), 3: ("#8c564b", ":"), 4: ("#bcbd22", ":"),
          5: ("#17becf", ":"), 6: ("#9467bd", "--"), 7: ("#2ca02c", "--"), 8: ("#1f77b4", "--"), 9: ("#000000", "-"),
          10: ("#e377c2", "-")}


def digit_forces(time, forces, digit: int = 0, *, title: str = ""):
    """Fig. 2.9-like: the 11 tendon forces (N) of one digit against time (s); forces (n, 11)."""
    names = tendon_names(DIGITS[digit])
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.2))
    fixed_margins(fig, title=True, wspace=0.2)
    for k in range(11):
        c, ls = _STYLE[k]
        target = ax[0] if k in (0, 1, 9, 10) else ax[1]
        target.plot(time, forces[:, k], color=c, ls=ls, label=names[k].upper())
    ax[0].set_title("extrinsic muscles (FDP, FDS, EDC, 11th)")
    ax[1].set_title("extensor-mechanism bands and intrinsic muscles")
    for a in ax:
        a.set_xlabel("time (s)")
        a.set_ylabel("force (N)")
        a.legend(fontsize=8, ncol=2)
        a.axhline(0, color="k", lw=0.5)
    fig.suptitle(title or f"{DIGITS[digit]} finger tendon forces")
    return fig


def all_digit_forces(time, forces, digits=None, *, title: str = ""):
    """Fig. 3.4-like: per digit (columns) flexors FDP/FDS and extensor EDC (top), intrinsics (bottom);
    forces (n, 4, 11) N."""
    digits = list(range(4)) if digits is None else list(digits)
    fig, ax = plt.subplots(2, 4, figsize=(15, 6), sharex=True)
    fixed_margins(fig, title=bool(title), hspace=0.1)
    for i, dg in enumerate(DIGITS):
        names = tendon_names(dg)
        if i not in digits:
            ax[0, i].set_title(f"{dg} (not modelled)")
            continue
        for k in (0, 1, 9, 10):
            c, ls = _STYLE[k]
            ax[0, i].plot(time, forces[:, i, k], color=c, ls=ls, label=names[k].upper())
        for k in (6, 7, 8):
            c, ls = _STYLE[k]
            ax[1, i].plot(time, forces[:, i, k], color=c, ls=ls, label=names[k].upper())
        ax[0, i].set_title(dg)
        ax[1, i].set_xlabel("time (s)")
    ax[0, 0].set_ylabel("extrinsic force (N)")
    ax[1, 0].set_ylabel("intrinsic force (N)")
    ax[0, digits[0] if digits else 0].legend(fontsize=8)
    ax[1, digits[0] if digits else 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def alpha_profile(time, alpha, digit: int = 0):
    """The three extensor-mechanism coefficients of one digit (NaN where their muscle is silent)."""
    fig, ax = plt.subplots(figsize=(6, 3), constrained_layout=True)
    for k, nm in enumerate(("alpha_UI", "alpha_LUM", "alpha_LE")):
        ax.plot(time, alpha[:, digit, k], label=nm)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=8)
    ax.set_title(f"{DIGITS[digit]}: network coefficients")
    return fig
