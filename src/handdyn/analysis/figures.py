"""Figures of the invariants analysis (source Fig. 3.6 and the RV and correlation plots).

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot (no global state, Agg-safe);
save it with ``fig.savefig`` or ``OutputDir.savefig``.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from .invariants import PCAResult


def pvaf_figure(pvaf: Mapping[str, Mapping[str, np.ndarray]], *, n_show: int | None = 12,
                title: str | None = None) -> Figure:
    """Mean (+- SD across trials) PVAF per principal component, one panel per level, one bar series per group,
    like the source's Fig. 3.6.

    ``pvaf`` maps a level (``"angles"``, ``"forces"``) to ``{group: array (n_trials, n_components)}`` of PVAF in
    percent; ``n_show`` limits the components drawn (None: all).  Groups with different component counts are
    padded with NaN.
    """
    levels = list(pvaf)
    fig = Figure(figsize=(5.5 * max(len(levels), 1), 3.8), layout="constrained")
    axes = fig.subplots(1, max(len(levels), 1), squeeze=False)[0]
    for ax, level in zip(axes, levels):
        groups = pvaf[level]
        width = 0.8 / max(len(groups), 1)
        kmax = 0
        for g, (name, arr) in enumerate(groups.items()):
            arr = np.atleast_2d(np.asarray(arr, dtype=float))
            k = arr.shape[1] if n_show is None else min(n_show, arr.shape[1])
            kmax = max(kmax, k)
            mean = np.nanmean(arr[:, :k], axis=0)
            sd = np.nanstd(arr[:, :k], axis=0, ddof=1) if arr.shape[0] > 1 else np.zeros(k)
            x = np.arange(1, k + 1) + (g - (len(groups) - 1) / 2) * width
            ax.bar(x, mean, width=width, yerr=sd, capsize=2, label=f"{name} (n={arr.shape[0]})")
        ax.set_xticks(np.arange(1, kmax + 1))
        ax.set_xlabel("principal component")
        ax.set_ylabel("PVAF (%)")
        ax.set_title(f"PVAF of {level}")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def residual_variance_figure(results: Mapping[str, PCAResult], *, title: str | None = None) -> Figure:
    """Residual variance RV_i (log axis) against i (linear), one curve per named PCA result, with the knee
    (the number of invariants) marked; ``RV_0 = 1`` is drawn, ``RV_p = 0`` cannot be."""
    fig = Figure(figsize=(5.5, 3.8), layout="constrained")
    ax = fig.subplots()
    for name, res in results.items():
        rv = np.concatenate([[1.0], np.asarray(res.residual_variance_, dtype=float)])
        i = np.arange(rv.size)
        ok = rv > 0
        (line,) = ax.semilogy(i[ok], rv[ok], "o-", ms=3, label=f"{name}: {res.n_invariants_} invariant(s)")
        n = res.n_invariants_
        ax.semilogy([n], [rv[n]], marker="s", ms=9, mfc="none", color=line.get_color())
    ax.set_xlabel("number of components i")
    ax.set_ylabel("residual variance RV_i")
    ax.set_title(title or "residual variance (knee = number of invariants)")
    ax.legend(fontsize=8)
    return fig


def correlation_figure(x: np.ndarray, names: Sequence[str], *, title: str | None = None) -> Figure:
    """Pearson correlation matrix of the columns of ``x`` (time, features) as a heat map (-1 .. 1); constant or
    absent columns show as blank."""
    x = np.asarray(x, dtype=float)
    p = x.shape[1]
    sd = np.nanstd(x, axis=0)
    ok = np.isfinite(sd) & (sd > 0)
    r = np.full((p, p), np.nan)
    if ok.sum() >= 1:
        r[np.ix_(ok, ok)] = np.atleast_2d(np.corrcoef(x[:, ok], rowvar=False))
    size = 4.0 + 0.12 * p
    fig = Figure(figsize=(size + 1.0, size), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(r, vmin=-1, vmax=1, cmap="RdBu_r", interpolation="nearest")
    ax.set_xticks(range(p))
    ax.set_yticks(range(p))
    fs = 7 if p <= 12 else 4
    ax.set_xticklabels(names, rotation=90, fontsize=fs)
    ax.set_yticklabels(names, fontsize=fs)
    fig.colorbar(im, ax=ax, shrink=0.8, label="r")
    ax.set_title(title or "correlation matrix")
    return fig
