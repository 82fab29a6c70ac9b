"""Invariants of multi-fingered movement (SPEC section 7, source Ch. III): PCA, PVAF, residual variance, the
number of invariants, cross-digit correlation and the ANOVA of movement type and subject.

Inputs are per-trial time series: the 12 joint angles ``(n, 4, 3)`` and the 44 tendon forces ``(n, 4, 11)``,
flattened digit-major into ``(n, features)`` matrices by :func:`angle_features` / :func:`force_features`.

Definitions (the source's eq. 3.8 and the sentence after it):

* PCA of the ``(n, p)`` matrix ``X``.  ``standardize="covariance"`` (default) centres each column;
  ``"correlation"`` also divides each column by its standard deviation.  The source does not say which it
  used; it ran MATLAB, whose ``princomp``/``pca`` works on the covariance matrix unless told otherwise, so the
  covariance form is the default.  It is also the right one for these data: all joint angles share a unit and
  a physical meaning, and for forces the correlation form would inflate silent muscles (virtual muscles,
  LUM; variance ~0) to unit variance, making the noise of near-zero forces as important as FDP.  PVAF is
  invariant to the unit of ``X`` (deg or rad, N or mN) in the covariance form.
* ``PVAF_i = Var(PC_i) / sum_j Var(PC_j) * 100`` (percent), ``i = 1..p``.
* ``RV_i = 1 - sum_{j<=i} PVAF_j / 100`` (a fraction; the source writes ``1 - sum PVAF`` with PVAF in percent,
  which only makes sense in fractions), ``RV_0 = 1``, ``RV_p = 0``.
* Number of invariants: the knee ("slope-reduction point", Daffertshofer et al. 2004) of ``log10 RV_i`` against
  ``i``.  Rule, written so that it can be tested (:func:`knee_of_residual_variance`)::

      d_i     = log10 RV_{i-1} - log10 RV_i      i = 1 .. p-1  (decades of RV per component; RV_0 = 1,
                                                               RV clipped below at rv_floor = 1e-12)
      ratio_i = d_i / d_{i+1}                    the slope reduction after component i
      n       = argmax ratio_i over i = 1 .. p-2 with RV_{i-1} >= rv_min   (smallest i on ties)
      found   = ratio_n >= min_ratio

  i.e. the component after which the log-RV curve flattens the most.  ``rv_min`` (default 1e-4, a residual
  RMS of 1 % of the signal's) stops the search where the curve is below any measurement resolution: there
  its wiggles mean nothing, and tendon forces have an exactly rank-deficient covariance (the
  extensor-mechanism equations are linear relations among them), whose drop to numerical zero would
  otherwise always win.  ``min_ratio`` (default 2: the slope at least halves) does not change ``n``; it
  says whether the reduction is strong enough to call it a knee (``found``), so a curve without a knee is
  reported, not hidden.  Why the largest reduction and not the first one below a fixed threshold: real,
  low-pass-filtered kinematics have no white-noise floor and their spectrum decays steadily, and a "first
  flattening to <= 1/4 of the previous slope" rule (this module's first version) never fired on the
  reach-to-grasp trials tried (slope ratios 0.27-0.35 after the first component) and then ran on to the
  numerical rank of the forces.  A two-segment line fit (the other common reading) was not adopted because
  its answer depends on how much of the curved noise tail it is given.  Envelope, measured on orthogonal
  latent sources mixed into 12 or 44 features with white noise (n = 200, 40 random cases per cell): right in
  every case for 1, 2, 3 and 5 sources when the source variances are within a factor 4 of each other and the
  weakest is at least ~3x the per-feature noise variance; with a factor 10 spread it starts to miss at a
  weakest-source SNR of ~2.5 (88-100 % right), with a factor 30 at ~1.5 (53-90 % for 2-5 sources); the misses are always undercounts (a weak source taken for noise, as the
  eye would on the plot).  A single source is found in every case tried.  ``tests/test_invariants.py``
  checks 1, 2, 3 and 5 latent sources at several noise levels and on hypothesis-drawn cases.
* Mean absolute cross-digit correlation (:func:`cross_digit_correlation`): for each of the 6 digit pairs and
  each matching feature (the same joint, or the same tendon position F1..F11), the Pearson r of the two time
  series; the result is the mean of ``|r|`` over all pairs and features where r is defined (both series
  non-constant and present).  Undefined entries are counted and left out, never set to 0.
"""

from __future__ import annotations

from itertools import combinations
from typing import Literal, NamedTuple, Sequence

import numpy as np
import pandas as pd

from ..core.parameters import DIGITS, JOINTS
from ..errors import InputError

Standardize = Literal["covariance", "correlation"]

# Tendon order within a digit (SPEC section 1, source Table 2.1, F1..F11).  For the middle and ring fingers the
# 11th is virtual, for the little finger the 9th is ADQ and the 11th EDQ; matching across digits is by position.
TENDONS: tuple[str, ...] = ("FDP", "FDS", "TE", "ES", "UB", "RB", "LUM", "RI", "UI", "EDC", "EIP")

DEFAULT_MIN_RATIO = 2.0
DEFAULT_RV_MIN = 1e-4
DEFAULT_RV_FLOOR = 1e-12
_CONSTANT_RTOL = 1e-9  # a column whose SD is below this fraction of the largest SD counts as constant


# --------------------------------------------------------------------------------------------------------
# feature matrices

FeatureNames = Sequence[str] | Sequence[Sequence[str]]


def _per_chain(feature_names: FeatureNames, n_chains: int, m: int) -> list[list[str]]:
    """Per-chain feature names from ``feature_names``: one sequence shared by every chain (its length is the
    array's last axis) or one sequence per chain (a chain with fewer names than ``m`` has padding slots)."""
    names = list(feature_names)
    if names and not isinstance(names[0], str):
        per = [list(f) for f in names]
        if len(per) != n_chains or any(len(f) > m for f in per):
            raise InputError(f"per-chain feature names must be {n_chains} lists of at most {m} names")
        return per
    if len(names) != m:
        raise InputError(f"expected {m} feature names, got {len(names)}")
    return [names] * n_chains


def chain_major_features(x: np.ndarray, feature_names: FeatureNames,
                         chain_names: Sequence[str] = DIGITS) -> tuple[np.ndarray, list[str]]:
    """Flatten ``x`` of shape ``(n, C, m)`` into ``(n, p)`` with columns ``<chain>_<feature>``, chain-major.

    ``feature_names``: the m names every chain shares (the seed's fingers: joints or tendons), or per chain
    its own names (a model whose chains differ, e.g. a thumb beside fingers); a chain's slots beyond its own
    names are layout padding, not features, and are left out (so p = the sum of the chains' names)."""
    x = np.asarray(x, dtype=float)
    C = len(chain_names)
    if x.ndim != 3 or x.shape[1] != C:
        raise InputError(f"expected an array of shape (n, {C}, m), got {x.shape}")
    per = _per_chain(feature_names, C, x.shape[2])
    cols = [(i, k) for i, f in enumerate(per) for k in range(len(f))]
    names = [f"{chain_names[i]}_{per[i][k]}" for i, k in cols]
    if len(cols) == C * x.shape[2]:
        return x.reshape(x.shape[0], -1), names
    return np.stack([x[:, i, k] for i, k in cols], axis=1), names


def angle_features(angles: np.ndarray, joint_names: FeatureNames = JOINTS,
                   chain_names: Sequence[str] = DIGITS) -> tuple[np.ndarray, list[str]]:
    """Joint-angle matrix ``(n, p)`` and its column names (``index_mcp`` ...) from angles ``(n, C, J)`` (any
    angle unit; PVAF does not depend on it); the seed's hand: ``(n, 4, 3)`` -> ``(n, 12)``.  Absent joints
    (all-NaN columns) are kept here and dropped by :func:`pca`."""
    return chain_major_features(angles, joint_names, chain_names)


def force_features(forces: np.ndarray, tendon_names: FeatureNames = TENDONS,
                   chain_names: Sequence[str] = DIGITS) -> tuple[np.ndarray, list[str]]:
    """Tendon-force matrix (columns ``index_FDP`` ...) from forces ``(n, C, T)`` (N); the seed's hand:
    ``(n, 4, 11)`` -> ``(n, 44)``."""
    return chain_major_features(forces, tendon_names, chain_names)


# --------------------------------------------------------------------------------------------------------
# knee rule

class KneeResult(NamedTuple):
    """Outcome of :func:`knee_of_residual_variance`.

    n_invariants: number of components before the knee (>= 1).  found: whether the slope reduction there is
    at least ``min_ratio``.  slopes: ``d_i`` for i = 1..p-1 (decades of RV per component).  ratios:
    ``d_i / d_{i+1}`` for the candidates i = 1..len(ratios) (inf where the curve drops to numerical zero).
    ratio: the ratio at the knee (NaN if there was no candidate).  message: a human-readable account.
    """

    n_invariants: int
    found: bool
    slopes: np.ndarray
    ratios: np.ndarray
    ratio: float
    message: str


def knee_of_residual_variance(residual_variance: np.ndarray, min_ratio: float = DEFAULT_MIN_RATIO,
                              rv_min: float = DEFAULT_RV_MIN, rv_floor: float = DEFAULT_RV_FLOOR) -> KneeResult:
    """Knee of the linear-log residual-variance curve: the component after which the slope of log10 RV drops
    by the largest factor (module docstring for the rule and its envelope).

    ``residual_variance``: ``RV_1 .. RV_p`` (fractions, non-increasing; ``RV_p`` is not used).
    ``min_ratio`` (> 1): the slope reduction that counts as a knee (``found``).  ``rv_min``: the search stops
    at the first component that starts below this residual variance.  ``rv_floor``: RV below it is numerical
    zero (clipped, so that the logarithm stays finite).
    """
    if not min_ratio > 1.0:
        raise ValueError(f"min_ratio must exceed 1, got {min_ratio}")
    if not 0.0 < rv_floor < rv_min < 1.0:
        raise ValueError("need 0 < rv_floor < rv_min < 1")
    rv = np.asarray(residual_variance, dtype=float)
    if rv.ndim != 1 or rv.size < 1 or not np.all(np.isfinite(rv)):
        raise ValueError("residual_variance must be a finite 1-D array")
    p = rv.size
    before = np.concatenate([[1.0], rv[:-1]])                       # RV_0 .. RV_{p-1}
    logs = np.log10(np.maximum(before, rv_floor))
    d = logs[:-1] - logs[1:]                                        # d_1 .. d_{p-1}
    ratios = []
    for i in range(1, d.size):                                      # candidate i: d_i = d[i-1], d_{i+1} = d[i]
        if before[i - 1] < rv_min:
            break
        di, dn = d[i - 1], d[i]
        ratios.append(0.0 if di <= 0 else (np.inf if dn <= 0 else di / dn))
    ratios = np.asarray(ratios)
    if ratios.size == 0:
        why = (f"{p} feature(s): too few components" if p <= 2 else
               f"RV_1 = {rv[0]:.3g} is already below rv_min = {rv_min:g}")
        return KneeResult(1, False, d, ratios, float("nan"), f"{why}; 1 reported, no knee")
    i = int(np.argmax(ratios)) + 1
    r = float(ratios[i - 1])
    found = r >= min_ratio
    text = (f"knee after component {i}: the slope of log10 RV drops from {d[i - 1]:.3g} to {d[i]:.3g} "
            f"decades per component (factor {r:.3g}")
    text += f" >= {min_ratio:g})" if found else f" < {min_ratio:g}: no clear knee, the largest reduction is reported)"
    return KneeResult(i, found, d, ratios, r, text)


# --------------------------------------------------------------------------------------------------------
# PCA

class PCAResult(NamedTuple):
    """PCA of one ``(n, p)`` data matrix, scikit-learn-like names (learned values end in ``_``).

    components_: (k, p_used) unit principal directions (rows), sign fixed so that each row's largest-magnitude
    loading is positive; k = min(n - 1, p_used).  explained_variance_: (k,) variance of each PC's scores (unit
    of X squared; dimensionless in the correlation form).  explained_variance_ratio_: (k,) fractions.
    pvaf_: (k,) percent (eq. 3.8).  residual_variance_: (k,) RV_1..RV_k, fractions.  n_invariants_: knee of
    RV.  knee_: the full :class:`KneeResult`.  mean_, scale_: (p_used,) centring and scaling applied (scale 1
    in the covariance form).  feature_names_: the columns used; dropped_features_: {name: reason}.
    standardize: the form used.  n_samples_: rows used.
    """

    components_: np.ndarray
    explained_variance_: np.ndarray
    explained_variance_ratio_: np.ndarray
    pvaf_: np.ndarray
    residual_variance_: np.ndarray
    n_invariants_: int
    knee_: KneeResult
    mean_: np.ndarray
    scale_: np.ndarray
    feature_names_: list[str]
    dropped_features_: dict[str, str]
    standardize: str
    n_samples_: int

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Scores ``(n, k)`` of the rows of ``x``, which holds the used columns (``feature_names_``, in that
        order), in the units given to :func:`pca`."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != len(self.feature_names_):
            raise ValueError("transform needs the used feature columns; select them with feature_names_")
        return ((x - self.mean_) / self.scale_) @ self.components_.T

    def pvaf_leading(self, k: int = 3) -> float:
        """Total PVAF (percent) of the ``k`` leading components."""
        return float(np.sum(self.pvaf_[:k]))


def pca(x: np.ndarray, *, standardize: Standardize = "covariance", feature_names: Sequence[str] | None = None,
        min_ratio: float = DEFAULT_MIN_RATIO, rv_min: float = DEFAULT_RV_MIN) -> PCAResult:
    """PCA of the ``(n, p)`` time-by-feature matrix ``x`` with PVAF, residual variance and the number of
    invariants (module docstring for the definitions).

    Columns that are entirely NaN (absent joints) are dropped; in the correlation form constant columns
    (silent muscles) are dropped too, since they have no correlation.  Both are reported in
    ``dropped_features_``.  A NaN inside a used column is an :class:`InputError` (fill or cut gaps first).
    """
    if standardize not in ("covariance", "correlation"):
        raise ValueError(f"standardize must be 'covariance' or 'correlation', got {standardize!r}")
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise InputError(f"PCA needs a (time, features) matrix, got shape {x.shape}")
    names = list(feature_names) if feature_names is not None else [f"f{j}" for j in range(x.shape[1])]
    if len(names) != x.shape[1]:
        raise ValueError("feature_names must name every column")
    dropped: dict[str, str] = {}
    keep = []
    for j, name in enumerate(names):
        col = x[:, j]
        if np.all(np.isnan(col)):
            dropped[name] = "absent (all NaN)"
        elif np.any(~np.isfinite(col)):
            row = int(np.flatnonzero(~np.isfinite(col))[0])
            raise InputError("NaN or infinite value in a PCA feature", column=name, row=row,
                             hint="fill or cut gaps before the analysis")
        else:
            keep.append(j)
    n = x.shape[0]
    if n < 3:
        raise InputError(f"PCA needs at least 3 samples, got {n}")
    x = x[:, keep]
    used = [names[j] for j in keep]
    mean = x.mean(axis=0)
    xc = x - mean
    sd = xc.std(axis=0, ddof=1) if x.shape[1] else np.zeros(0)
    if x.shape[1] == 0 or not np.any(sd > 0):
        raise InputError("PCA input has no variance (all features absent or constant)")
    scale = np.ones_like(sd)
    if standardize == "correlation":
        const = sd <= _CONSTANT_RTOL * sd.max()
        for j in np.flatnonzero(const):
            dropped[used[j]] = "constant (no correlation defined)"
        sel = ~const
        xc, mean, sd, used = xc[:, sel], mean[sel], sd[sel], [u for u, s in zip(used, sel) if s]
        scale = sd
        xc = xc / scale
    # SVD of the centred (scaled) matrix: eigen-decomposition of the covariance without forming it.
    _, s, vt = np.linalg.svd(xc, full_matrices=False)
    k = min(n - 1, xc.shape[1])
    s, vt = s[:k], vt[:k]
    # deterministic signs: largest |loading| of each component positive
    flip = np.sign(vt[np.arange(k), np.argmax(np.abs(vt), axis=1)])
    vt = vt * flip[:, None]
    var = s**2 / (n - 1)
    total = float(np.sum(xc**2) / (n - 1))   # = trace of the covariance, includes components beyond k (none)
    ratio = var / total
    rv = np.clip(1.0 - np.cumsum(ratio), 0.0, 1.0)
    knee = knee_of_residual_variance(rv, min_ratio, rv_min)
    return PCAResult(vt, var, ratio, 100.0 * ratio, rv, knee.n_invariants, knee, mean, scale, used, dropped,
                     standardize, n)


# --------------------------------------------------------------------------------------------------------
# cross-digit correlation

class CrossDigitCorrelation(NamedTuple):
    """Mean absolute correlation across digits.

    mean_abs_r: mean of |r| over all defined (digit pair, matching feature) entries (NaN if none).
    pair_r: (6, m) Pearson r per digit pair (rows in ``pairs`` order) and feature (NaN where undefined).
    pairs: the 6 digit pairs (names).  features: the m matching-feature names.  n_defined, n_undefined: counts.
    """

    mean_abs_r: float
    pair_r: np.ndarray
    pairs: list[tuple[str, str]]
    features: list[str]
    n_defined: int
    n_undefined: int

    def pair_means(self) -> dict[str, float]:
        """Mean |r| per digit pair, ``"index-middle"`` etc. (NaN where nothing is defined)."""
        out = {}
        for (a, b), row in zip(self.pairs, self.pair_r):
            ok = np.isfinite(row)
            out[f"{a}-{b}"] = float(np.mean(np.abs(row[ok]))) if ok.any() else float("nan")
        return out


def cross_digit_correlation(x: np.ndarray, feature_names: FeatureNames | None = None,
                            chain_names: Sequence[str] = DIGITS) -> CrossDigitCorrelation:
    """Mean |r| across the chain pairs of ``x`` ``(n, C, m)`` (the seed's hand: the 6 pairs of 4 digits;
    angles m = 3 joints, forces m = 11 tendons), matching the same feature in both chains.  With per-chain
    ``feature_names`` a feature matches the one of the same name in the other chain (a thumb's joints match
    no finger's unless named alike); shared names match by position.  A series that is absent (NaN) or
    constant has no correlation; such entries are undefined and left out of the mean.  ``pair_r`` has one
    column per name of the union (first-seen order)."""
    x = np.asarray(x, dtype=float)
    C = len(chain_names)
    if x.ndim != 3 or x.shape[1] != C:
        raise InputError(f"expected an array of shape (n, {C}, m), got {x.shape}")
    m = x.shape[2]
    per = _per_chain(feature_names if feature_names is not None else [str(j) for j in range(m)], C, m)
    feats = list(dict.fromkeys(f for names in per for f in names))
    finite = np.all(np.isfinite(x), axis=0)                          # (C, m) usable series
    sd = np.zeros(finite.shape)
    sd[finite] = x[:, finite].std(axis=0)
    usable = finite & (sd > _CONSTANT_RTOL * (sd.max() if sd.size and sd.max() > 0 else 1.0))
    slot = [{f: k for k, f in enumerate(names)} for names in per]
    pairs = list(combinations(range(C), 2))
    r = np.full((len(pairs), len(feats)), np.nan)
    for row, (a, b) in enumerate(pairs):
        for j, f in enumerate(feats):
            ka, kb = slot[a].get(f), slot[b].get(f)
            if ka is None or kb is None:
                continue   # not a feature of both chains: no pair entry, neither defined nor undefined
            if usable[a, ka] and usable[b, kb]:
                r[row, j] = np.corrcoef(x[:, a, ka], x[:, b, kb])[0, 1]
    ok = np.isfinite(r)
    both = np.array([[f in slot[a] and f in slot[b] for f in feats] for a, b in pairs], bool).reshape(r.shape)
    mean = float(np.mean(np.abs(r[ok]))) if ok.any() else float("nan")
    return CrossDigitCorrelation(mean, r, [(chain_names[a], chain_names[b]) for a, b in pairs], feats,
                                 int(ok.sum()), int((both & ~ok).sum()))


# --------------------------------------------------------------------------------------------------------
# one trial

def trial_invariants(angles: np.ndarray, forces: np.ndarray | None = None, *,
                     standardize: Standardize = "covariance", min_ratio: float = DEFAULT_MIN_RATIO,
                     n_leading: int = 3, chain_names: Sequence[str] = DIGITS, joint_names: FeatureNames = JOINTS,
                     force_chain_names: Sequence[str] | None = None,
                     tendon_names: FeatureNames = TENDONS) -> dict:
    """JSON-ready invariants of one trial from its angles ``(n, C, J)`` (any unit; chains ``chain_names``,
    joints ``joint_names`` shared or per chain; the seed's hand ``(n, 4, 3)``) and optional tendon forces
    ``(n, C', T)`` (N; chains ``force_chain_names``, default ``chain_names``; tendons ``tendon_names``): for
    each level ``"angles"``/``"forces"``: ``pvaf`` (percent, per component), ``residual_variance``,
    ``n_invariants``, ``knee_found``, ``knee_message``, ``pvaf_leading`` (sum of the ``n_leading`` first),
    ``mean_abs_r`` (cross-chain), ``dropped_features``, ``standardize``."""
    out: dict = {}
    levels = [("angles", angles, joint_names, chain_names)]
    if forces is not None:
        levels.append(("forces", forces, tendon_names,
                       chain_names if force_chain_names is None else force_chain_names))
    for level, arr, feats, chains in levels:
        x, names = chain_major_features(arr, feats, chains)
        res = pca(x, standardize=standardize, feature_names=names, min_ratio=min_ratio)
        corr = cross_digit_correlation(arr, feats, chains)
        out[level] = {
            "pvaf": [float(v) for v in res.pvaf_],
            "residual_variance": [float(v) for v in res.residual_variance_],
            "n_invariants": int(res.n_invariants_),
            "knee_found": bool(res.knee_.found),
            "knee_message": res.knee_.message,
            "pvaf_leading": res.pvaf_leading(n_leading),
            "n_leading": n_leading,
            "mean_abs_r": None if not np.isfinite(corr.mean_abs_r) else corr.mean_abs_r,
            "mean_abs_r_pairs": {k: (None if not np.isfinite(v) else v) for k, v in corr.pair_means().items()},
            "correlations_defined": corr.n_defined,
            "correlations_undefined": corr.n_undefined,
            "dropped_features": res.dropped_features_,
            "standardize": standardize,
            "knee_ratio": None if not np.isfinite(res.knee_.ratio) else res.knee_.ratio,
            "min_ratio": min_ratio,
        }
    return out


# --------------------------------------------------------------------------------------------------------
# ANOVA

def anova(data: pd.DataFrame, responses: Sequence[str], group: str = "movement", subject: str | None = "subject",
          *, typ: int = 2, interaction: bool = False) -> pd.DataFrame:
    """Two-way ANOVA (ordinary least squares, statsmodels ``anova_lm``) of each response column on the
    grouping factor ``group`` (movement type, object, ...) and ``subject`` (None: one-way).

    ``data`` is tidy: one row per trial.  Returns a tidy table with one row per (response, term): columns
    ``response, term, df, sum_sq, mean_sq, F, p, n, note``; ``term`` is the factor name or ``Residual``.
    Type II sums of squares by default (main effects, as the source's SAS GLM with two factors and no
    replication structure given); ``interaction=True`` adds ``group:subject`` (needs replicates per cell).
    A factor with a single level cannot be tested and is left out (``note`` says so); a constant response
    gives F = p = NaN with a note, never a fake significance.
    """
    try:
        import statsmodels.formula.api as smf
        from statsmodels.stats.anova import anova_lm
    except ImportError as exc:  # pragma: no cover - statsmodels is a declared dependency
        raise ImportError("the ANOVA needs statsmodels (pip install statsmodels)") from exc

    factors = [f for f in (group, subject) if f is not None]
    for col in list(responses) + factors:
        if col not in data.columns:
            raise InputError(f"no column '{col}' in the per-trial table", column=col)
    rows = []
    for resp in responses:
        df = data[[resp] + factors].dropna()
        df = df.rename(columns={resp: "_y", **{f: f"_f{i}" for i, f in enumerate(factors)}})
        notes = []
        terms = []
        for i, f in enumerate(factors):
            if df[f"_f{i}"].nunique() > 1:
                terms.append((f, f"C(_f{i})"))
            else:
                notes.append(f"'{f}' has one level: not tested")
        n = len(df)
        if not terms or n < 3:
            rows.append(dict(response=resp, term="(none)", df=np.nan, sum_sq=np.nan, mean_sq=np.nan, F=np.nan,
                             p=np.nan, n=n, note="; ".join(notes + ["nothing to test"])))
            continue
        rhs = " + ".join(t for _, t in terms)
        if interaction and len(terms) == 2:
            rhs += f" + {terms[0][1]}:{terms[1][1]}"
        levels = [df[f"_f{factors.index(f)}"].nunique() for f, _ in terms]
        n_par = 1 + sum(k - 1 for k in levels)
        if interaction and len(terms) == 2:
            n_par += (levels[0] - 1) * (levels[1] - 1)
        if n_par >= n:
            # e.g. one trial per subject with one movement type: no residual degrees of freedom to test with
            rows.append(dict(response=resp, term="(none)", df=np.nan, sum_sq=np.nan, mean_sq=np.nan, F=np.nan,
                             p=np.nan, n=n, note="; ".join(notes + [f"{n_par} parameters for {n} trials: no "
                                                                    "residual degrees of freedom, nothing tested"])))
            continue
        fit = smf.ols(f"_y ~ {rhs}", data=df.astype({"_y": float})).fit()
        table = anova_lm(fit, typ=typ)
        constant = float(np.ptp(df["_y"].to_numpy(float))) == 0.0
        label = {t: f for f, t in terms}
        if interaction and len(terms) == 2:
            label[f"{terms[0][1]}:{terms[1][1]}"] = f"{terms[0][0]}:{terms[1][0]}"
        for term, r in table.iterrows():
            dfree = float(r["df"])
            ss = float(r["sum_sq"])
            F = float(r.get("F", np.nan))
            p = float(r.get("PR(>F)", np.nan))
            note = list(notes)
            if constant:
                F, p = np.nan, np.nan
                note.append("response is constant: no variance to explain")
            rows.append(dict(response=resp, term=label.get(term, "Residual" if term == "Residual" else term),
                             df=dfree, sum_sq=ss, mean_sq=ss / dfree if dfree > 0 else np.nan, F=F, p=p, n=n,
                             note="; ".join(note)))
    return pd.DataFrame(rows, columns=["response", "term", "df", "sum_sq", "mean_sq", "F", "p", "n", "note"])
