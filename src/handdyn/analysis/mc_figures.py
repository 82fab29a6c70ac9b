"""Figures of the probabilistic model (source Fig. 4.3-4.6), drawn from a Monte-Carlo result.

Each function returns a matplotlib Figure (Agg backend; the caller saves it).  Forces in N, moment arms in
mm, time in s.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from .probabilistic import fit_gamma  # noqa: E402

_LABEL = {"with_passive": "with passive MCP torque", "without_passive": "without passive torque"}
_MA_ORDER = ("FDP_MCP", "FDS_MCP", "FDP_PIP", "FDS_PIP", "ES_PIP", "FDP_DIP", "TE_DIP")


def force_profiles(time, statistics: dict, deterministic: dict):
    """Fig. 4.5: time-varying mean +- 1 SD of FDP and FDS per passive setting (rows), the deterministic
    (mean-parameter) solution dashed, the FDS-to-FDP switch time as a vertical line."""
    keys = list(statistics)
    fig, axes = plt.subplots(len(keys), 2, figsize=(10, 3.2 * len(keys)), squeeze=False, sharex=True)
    for r, k in enumerate(keys):
        st = statistics[k]
        for c, nm in enumerate(("FDP", "FDS")):
            ax = axes[r, c]
            m, s = st.mean[:, c], st.sd[:, c]
            ax.plot(time, m, "k-", lw=1.5, label="MC mean")
            ax.plot(time, m + s, "k-.", lw=0.8, label="mean +- SD")
            ax.plot(time, np.maximum(m - s, 0), "k-.", lw=0.8)
            ax.plot(time, deterministic[k][:, c], "r--", lw=1.2, label="deterministic")
            if st.switch_time_s is not None:
                ax.axvline(st.switch_time_s, color="b", lw=1, label="FDS -> FDP switch")
            ax.set_title(f"{nm}, {_LABEL.get(k, k)}")
            ax.set_ylabel("force (N)")
            if r == len(keys) - 1:
                ax.set_xlabel("time (s)")
            if r == 0 and c == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def moment_arm_histograms(arms: dict, title: str, bins: int = 40):
    """Fig. 4.3 / 4.4: histograms of the moment arms (mm) with fitted normals.

    arms: {group label: {moment arm: flat array}}, e.g. one group per passive setting (its complete
    samples); each group is one outline (density) with its normal, labelled with its mean (SD) and N."""
    groups = list(arms)
    first = arms[groups[0]] if groups else {}
    names = [n for n in _MA_ORDER if n in first]
    fig, axes = plt.subplots(3, 3, figsize=(10, 8))
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    for ax, nm in zip(axes.ravel(), names):
        for g, color in zip(groups, ("0.3", "tab:blue", "tab:orange", "tab:green")):
            v = np.asarray(arms[g][nm]).ravel()
            if v.size == 0:
                continue
            mu, sd = float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0
            ax.hist(v, bins=bins, density=True, histtype="step", color=color, lw=0.9,
                    label=f"{g}: {mu:.2f} ({sd:.2f}) mm")
            if sd > 0:
                x = np.linspace(v.min(), v.max(), 200)
                ax.plot(x, stats.norm.pdf(x, mu, sd), "--", color=color, lw=0.8)
        ax.set_title(nm.replace("_", " at "), fontsize=9)
        ax.set_xlabel("moment arm (mm)", fontsize=8)
        ax.legend(fontsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def force_distributions(forces: dict, time, frames, bins: int = 40):
    """Fig. 4.6: FDP and FDS force histograms at the chosen frames, with the fitted gamma densities.

    forces: {setting: (S, T, 11)}; frames: frame indices.  Rows: setting x muscle; columns: postures."""
    keys = list(forces)
    rows = [(k, c) for k in keys for c in (0, 1)]
    fig, axes = plt.subplots(len(rows), len(frames), figsize=(3.2 * len(frames), 2.4 * len(rows)), squeeze=False)
    for r, (k, c) in enumerate(rows):
        for j, fi in enumerate(frames):
            ax = axes[r, j]
            v = np.asarray(forces[k])[:, fi, c]
            v = v[np.isfinite(v)]
            ax.hist(v, bins=bins, density=True, color="0.75", edgecolor="0.5", lw=0.3)
            g = fit_gamma(v)
            if g is not None:
                x = np.linspace(max(v[v > 1e-9].min(), 1e-12), v.max(), 200)
                ax.plot(x, (1 - g.zero_fraction) * stats.gamma.pdf(x, g.shape, 0, g.scale), "r-", lw=1.2)
                ax.text(0.97, 0.95, f"k={g.shape:.2f}\ntheta={g.scale:.3g} N", transform=ax.transAxes,
                        ha="right", va="top", fontsize=7)
            ax.set_title(f"{'FDP' if c == 0 else 'FDS'}, t={time[fi]:.2f} s, {_LABEL.get(k, k)}", fontsize=8)
            ax.set_xlabel("force (N)", fontsize=8)
    fig.tight_layout()
    return fig


def fds_active_probability(time, statistics: dict, threshold: float):
    """P(FDS > threshold) over time, per passive setting."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k, st in statistics.items():
        ax.plot(time, 100 * st.p_fds_active, label=_LABEL.get(k, k))
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"P(FDS > {threshold:g} N) (%)")
    ax.set_ylim(-2, 102)
    ax.legend()
    fig.tight_layout()
    return fig


__all__ = ["force_profiles", "moment_arm_histograms", "force_distributions", "fds_active_probability"]
