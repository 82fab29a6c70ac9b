"""Kinematic synergies as the field computes them, over every recorded channel (issue 20, item 4).

Two conventions, selectable, both a principal-component analysis of joint angles in degrees (one unit, so
the covariance form: every channel weighs by its own variance):

* ``"postures"`` -- **PCA of static postures** (Santello, Flanders & Soechting 1998): one posture per
  repetition, the mean over its last ``hold_s`` seconds (the grasp's hold), stacked over the repetitions of
  a group (by default a subject: Santello's unit of analysis is one subject's postures over many objects)
  and centred.  What it weighs: only where the hand ends; the reach does not enter.
* ``"movements"`` -- **SVD of time-normalised movements** (West & Hogan's reach-to-grasp convention): each
  repetition resampled to ``n_samples`` samples over its whole duration, the repetitions of one group (by
  default a subject x object) concatenated and centred.  What it weighs: every phase in proportion to its
  share of the normalised time, so a long hold weighs the hold posture; a repetition's own duration does
  not enter (its time is normalised away).

**Derived channels.**  A channel computed from another (the CyberGlove's DIP columns are derived from the
PIP: the reach-to-grasp README) duplicates its source's variance and inflates the first component; leave
such channels out with ``exclude`` (``fnmatch`` patterns, e.g. ``"*_dip"``).

VAF (variance accounted for) of component i: ``s_i^2 / sum_j s_j^2`` of the centred matrix's singular
values (percent); the synergy vectors are the right singular vectors (unit norm, channel order of the
files, sign fixed so that the largest |loading| is positive).  A group needs at least two rows (postures)
and the matrix at least one non-constant channel.
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import pandas as pd

from ..errors import InputError

Convention = Literal["postures", "movements"]
CONVENTIONS: tuple[str, ...] = ("postures", "movements")
#: group labels of the conventions' usual unit of analysis
DEFAULT_GROUP = {"postures": ("subject",), "movements": ("subject", "object")}


@dataclass(frozen=True)
class Recording:
    """One repetition: ``time`` (n,) s, ``angles`` (n, C) deg of ``channels``, its ``labels``."""

    name: str
    time: np.ndarray
    angles: np.ndarray
    channels: tuple[str, ...]
    labels: dict = field(default_factory=dict)


def read_recording(path: str | Path, name_pattern: str | None = None) -> Recording:
    """Every numeric channel of a trial CSV (``time`` in s and angle columns in deg), labels from the file
    name (``name_pattern``: a regex with named groups, e.g. subject and object) and its JSON sidecar
    (``subject``, ``movement``).  A missing ``time``, a non-numeric or missing value, or a time that does not
    increase is an :class:`InputError` naming the file, the column and the row."""
    import json

    p = Path(path)
    try:
        df = pd.read_csv(p)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read the file: {e}", file=p) from None
    if "time" not in df.columns:
        raise InputError("no 'time' column", file=p)
    chans = [c for c in df.columns if c != "time"]
    if not chans:
        raise InputError("no channel besides 'time'", file=p)
    for c in ["time"] + chans:
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError("not a finite number", file=p, column=c, row=int(bad[0]) + 2)   # 1-based, header 1
    t = df["time"].to_numpy(float)
    step = np.flatnonzero(np.diff(t) <= 0)
    if step.size:
        raise InputError("time does not increase", file=p, column="time", row=int(step[0]) + 3)
    if t.size < 2:
        raise InputError("fewer than two samples", file=p)
    labels: dict = {}
    side = p.with_suffix(".json")
    if side.is_file():
        try:
            meta = json.loads(side.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"cannot read the sidecar: {e}", file=side) from None
        labels.update({k: str(meta[k]) for k in ("subject", "movement", "object") if meta.get(k) is not None})
    if name_pattern:
        m = re.search(name_pattern, p.stem)
        if m:
            labels.update({k: v for k, v in m.groupdict().items() if v is not None})
    return Recording(p.stem, t, df[chans].to_numpy(float), tuple(chans), labels)


def select_channels(channels: Sequence[str], exclude: Sequence[str] = ()) -> list[str]:
    """The channels left after the ``fnmatch`` patterns ``exclude``; an :class:`InputError` if none is."""
    keep = [c for c in channels if not any(fnmatch.fnmatchcase(c, pat) for pat in exclude)]
    if not keep:
        raise InputError(f"--exclude {', '.join(exclude)} leaves no channel")
    return keep


def posture_rows(rec: Recording, hold_s: float, channels: Sequence[str]) -> np.ndarray:
    """(1, C) the mean posture (deg) over the last ``hold_s`` s of a repetition (at least its last sample)."""
    idx = [rec.channels.index(c) for c in channels]
    last = rec.time >= rec.time[-1] - hold_s
    return rec.angles[last][:, idx].mean(axis=0, keepdims=True)


def movement_rows(rec: Recording, n_samples: int, channels: Sequence[str]) -> np.ndarray:
    """(n_samples, C) the repetition resampled (linear interpolation) to ``n_samples`` samples spread evenly
    over its whole duration, first and last sample included."""
    idx = [rec.channels.index(c) for c in channels]
    tn = np.linspace(rec.time[0], rec.time[-1], int(n_samples))
    return np.stack([np.interp(tn, rec.time, rec.angles[:, i]) for i in idx], axis=1)


@dataclass(frozen=True)
class SynergyResult:
    """Synergies of one group: ``vaf`` (K,) percent, ``vectors`` (K, C) unit rows over ``channels``,
    ``n_rows`` the matrix's rows, ``n_recordings`` the repetitions in it, ``dropped`` the constant channels
    (no variance: no loading defined), ``mean`` (C,) deg the centre."""

    group: tuple[str, ...]
    channels: tuple[str, ...]
    vaf: np.ndarray
    vectors: np.ndarray
    mean: np.ndarray
    n_rows: int
    n_recordings: int
    dropped: tuple[str, ...]

    def vaf_leading(self, k: int = 3) -> float:
        """Cumulative VAF (percent) of the first ``k`` components."""
        return float(np.sum(self.vaf[:k]))


def synergies(X: np.ndarray, channels: Sequence[str], group=(), n_recordings: int = 1) -> SynergyResult:
    """PCA (SVD of the centred matrix) of ``X`` (rows, C) deg over ``channels``.  Constant channels are left
    out of the vectors (and named in ``dropped``); they carry no variance either way."""
    X = np.asarray(X, float)
    if X.shape[0] < 2:
        raise InputError(f"group {'/'.join(group) or '(all)'}: a synergy analysis needs at least two rows, "
                         f"got {X.shape[0]}")
    mean = X.mean(axis=0)
    Xc = X - mean
    sd = Xc.std(axis=0)
    live = sd > 1e-12 * max(float(sd.max()), 1.0)
    if not live.any():
        raise InputError(f"group {'/'.join(group) or '(all)'}: every channel is constant")
    _, s, vt = np.linalg.svd(Xc[:, live], full_matrices=False)
    k = min(X.shape[0] - 1, int(live.sum()))
    s, vt = s[:k], vt[:k]
    vt = vt * np.sign(vt[np.arange(k), np.argmax(np.abs(vt), axis=1)])[:, None]
    vaf = 100.0 * s**2 / np.sum(s**2)
    ch = tuple(c for c, ok in zip(channels, live) if ok)
    return SynergyResult(tuple(group), ch, vaf, vt, mean[live], int(X.shape[0]), int(n_recordings),
                         tuple(c for c, ok in zip(channels, live) if not ok))


def group_synergies(recordings: Sequence[Recording], convention: Convention = "movements", *,
                    group_by: Sequence[str] | None = None, n_samples: int = 100, hold_s: float = 0.2,
                    exclude: Sequence[str] = ()) -> list[SynergyResult]:
    """Synergies per group of ``recordings`` under ``convention`` (module docstring): groups by the labels
    ``group_by`` (default :data:`DEFAULT_GROUP` of the convention; ``()`` pools everything), in sorted order.
    Every recording must carry the same channels and the grouping labels."""
    if convention not in CONVENTIONS:
        raise InputError(f"--convention must be one of {', '.join(CONVENTIONS)}, not {convention!r}")
    if not recordings:
        raise InputError("no recordings")
    if int(n_samples) < 2:
        raise InputError("--samples must be at least 2")
    if not hold_s > 0:
        raise InputError("--hold must be > 0 s")
    keys = tuple(DEFAULT_GROUP[convention] if group_by is None else group_by)
    ref = recordings[0].channels
    for r in recordings:
        if r.channels != ref:
            raise InputError(f"channels differ from {recordings[0].name}'s ({', '.join(ref)})", file=r.name)
        missing = [k for k in keys if k not in r.labels]
        if missing:
            raise InputError(f"no label {missing[0]!r} to group by", file=r.name,
                             hint="give --name-pattern with that named group, or --group")
    chans = select_channels(ref, exclude)
    groups: dict[tuple[str, ...], list[Recording]] = {}
    for r in recordings:
        groups.setdefault(tuple(str(r.labels[k]) for k in keys), []).append(r)
    out = []
    for g in sorted(groups):
        rs = groups[g]
        rows = [posture_rows(r, hold_s, chans) if convention == "postures" else movement_rows(r, n_samples, chans)
                for r in rs]
        out.append(synergies(np.concatenate(rows), chans, g, len(rs)))
    return out


def vaf_table(results: Sequence[SynergyResult], group_by: Sequence[str], k: int = 3) -> pd.DataFrame:
    """One row per group: its labels, recordings, rows, ``vaf1..vaf<k>`` and ``vaf_cum<k>`` (percent)."""
    rows = []
    for r in results:
        row = dict(zip(group_by, r.group))
        row.update(n_recordings=r.n_recordings, n_rows=r.n_rows)
        for i in range(k):
            row[f"vaf{i + 1}"] = float(r.vaf[i]) if i < r.vaf.size else float("nan")
        row[f"vaf_cum{k}"] = r.vaf_leading(k)
        rows.append(row)
    return pd.DataFrame(rows)


def vectors_table(results: Sequence[SynergyResult], group_by: Sequence[str], k: int = 3) -> pd.DataFrame:
    """Long table of the first ``k`` synergy vectors: labels, component, channel, loading."""
    rows = []
    for r in results:
        for i in range(min(k, r.vectors.shape[0])):
            for c, v in zip(r.channels, r.vectors[i]):
                rows.append({**dict(zip(group_by, r.group)), "component": i + 1, "channel": c,
                             "loading": float(v)})
    return pd.DataFrame(rows)


def synergy_figure(results: Sequence[SynergyResult], title: str = ""):
    """VAF per component over the groups (box plots, cumulative VAF line) and the groups' mean first three
    synergy vectors over the channels (loading signs as fixed per group)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    K = max(r.vaf.size for r in results)
    V = np.full((len(results), K), np.nan)
    for i, r in enumerate(results):
        V[i, :r.vaf.size] = r.vaf
    fig, ax = plt.subplots(1, 2, figsize=(13, 4))
    show = min(K, 10)
    ax[0].boxplot([v[np.isfinite(v)] for v in V[:, :show].T], showfliers=False)
    ax[0].plot(range(1, show + 1), np.nanmean(np.nancumsum(V, axis=1)[:, :show], axis=0), "k.-", label="cumulative (mean)")
    ax[0].set_xlabel("component"); ax[0].set_ylabel("VAF (%)"); ax[0].legend(fontsize=8)
    ax[0].set_title(f"variance accounted for ({len(results)} groups)")
    chans = list(dict.fromkeys(c for r in results for c in r.channels))
    for i in range(min(3, K)):
        L = np.full((len(results), len(chans)), np.nan)
        for g, r in enumerate(results):
            if i < r.vectors.shape[0]:
                for c, v in zip(r.channels, r.vectors[i]):
                    L[g, chans.index(c)] = v
        ax[1].plot(range(len(chans)), np.nanmean(L, axis=0), ".-", label=f"synergy {i + 1}")
    ax[1].set_xticks(range(len(chans)), chans, rotation=90, fontsize=7)
    ax[1].axhline(0, color="k", lw=0.6); ax[1].set_ylabel("loading (mean over groups)"); ax[1].legend(fontsize=8)
    ax[1].set_title("synergy vectors")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
