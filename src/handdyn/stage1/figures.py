"""Stage I figures (matplotlib, Agg): finger trajectories in the flexion plane, measured vs simulated
(like the source's Fig. 2.3-2.5), angles over time, and the flexor / extensor torque components (Fig. 2.7)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core.dynamics import joint_positions  # noqa: E402
from ..core.parameters import DIGITS, JOINTS  # noqa: E402


def trajectories_figure(hf, lengths, *, title: str = "", every: int = 6):
    """Stick figures of each fitted digit in the flexion plane (m): measured (grey) vs simulated (colour),
    every ``every`` frames from the onset.  ``lengths`` (4, 3) m."""
    digits = [i for i in range(4) if np.isfinite(hf.theta_sim_[:, i]).any()]
    fig, axes = plt.subplots(1, max(len(digits), 1), figsize=(3.2 * max(len(digits), 1), 3.4), squeeze=False)
    for ax, i in zip(axes[0], digits):
        on = int(hf.onset_index_[i])
        frames = np.arange(on, hf.time.size, every)
        meas = np.asarray(joint_positions(np.asarray(hf.theta_meas_)[frames, i], np.asarray(lengths)[i]))
        sim = np.asarray(joint_positions(hf.theta_sim_[frames, i], np.asarray(lengths)[i]))
        cols = plt.cm.viridis(np.linspace(0, 1, frames.size))
        for k in range(frames.size):
            ax.plot(meas[k, :, 0] * 1e3, meas[k, :, 1] * 1e3, color="0.6", lw=1)
            ax.plot(sim[k, :, 0] * 1e3, sim[k, :, 1] * 1e3, color=cols[k], lw=1, ls="--")
        ax.plot(meas[:, -1, 0] * 1e3, meas[:, -1, 1] * 1e3, "k.", ms=3, label="measured tip")
        ax.plot(sim[:, -1, 0] * 1e3, sim[:, -1, 1] * 1e3, "r.", ms=3, label="simulated tip")
        ax.set_aspect("equal"); ax.set_title(DIGITS[i]); ax.set_xlabel("x (mm)")
    axes[0][0].set_ylabel("y (mm)"); axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title or "flexion-plane trajectories: measured (grey) vs simulated (dashed)")
    fig.tight_layout()
    return fig


def angles_figure(hf, *, title: str = ""):
    """Measured (smoothed) vs simulated joint angles (deg) over time (s), one panel per digit."""
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.2), sharey=True)
    for i, ax in enumerate(axes):
        for k, j in enumerate(JOINTS):
            c = f"C{k}"
            ax.plot(hf.time, np.degrees(hf.theta_meas_[:, i, k]), color=c, lw=1, alpha=0.6, label=f"{j} measured")
            ax.plot(hf.time, np.degrees(hf.theta_sim_[:, i, k]), color=c, lw=1.5, ls="--", label=f"{j} simulated")
        ax.set_title(f"{DIGITS[i]}  RMSE " + "/".join(f"{v:.1f}" for v in hf.rmse_deg_[i]) + " deg")
        ax.set_xlabel("time (s)")
    axes[0].set_ylabel("flexion (deg)"); axes[0].legend(fontsize=6)
    fig.suptitle(title or "joint angles"); fig.tight_layout()
    return fig


def torque_components_figure(hf, *, title: str = ""):
    """Net, flexor and extensor actuator torques (N m) beside tau* for every fitted digit and joint."""
    fig, axes = plt.subplots(3, 4, figsize=(13, 7), sharex=True)
    for i in range(4):
        for k, j in enumerate(JOINTS):
            ax = axes[k, i]
            ax.plot(hf.time, hf.tau_star_[:, i, k], color="0.5", lw=1, label="tau* (inverse dynamics)")
            ax.plot(hf.time, hf.tau_[:, i, k], "k", lw=1.2, label="net")
            ax.plot(hf.time, hf.tau_flex_[:, i, k], "C3", lw=1, label="flexor")
            ax.plot(hf.time, hf.tau_ext_[:, i, k], "C0", lw=1, label="extensor")
            ax.set_title(f"{DIGITS[i]} {j}", fontsize=8)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for ax in axes[:, 0]:
        ax.set_ylabel("torque (N m)")
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(title or "actuator torque components"); fig.tight_layout()
    return fig
