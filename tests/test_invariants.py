"""Invariants analysis (SPEC section 7): PCA/PVAF/RV, the knee rule, cross-digit correlation and the ANOVA,
on constructed data whose answers are known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handdyn.analysis.invariants import (TENDONS, angle_features, anova, cross_digit_correlation, force_features,
                                         knee_of_residual_variance, pca, trial_invariants)
from handdyn.errors import InputError


def latent_data(rng, n, p, k, noise_sd, variance_ratio=4.0):
    """(n, p) data from k latent sources with known variances (max 1, min >= 1/variance_ratio): sources are
    smooth random signals made exactly orthonormal, mixed by orthonormal loadings, plus white noise."""
    t = np.linspace(0.0, 1.0, n)
    s = np.stack([np.sin(2 * np.pi * rng.uniform(0.3, 3.0) * t + rng.uniform(0, 2 * np.pi))
                  + rng.normal(0, 0.3) * t**2 for _ in range(k)], axis=1)
    s -= s.mean(axis=0)
    q, _ = np.linalg.qr(s)
    var = np.exp(rng.uniform(0.0, np.log(variance_ratio), k))
    var /= var.max()
    w, _ = np.linalg.qr(rng.normal(size=(p, k)))
    x = (q * np.sqrt((n - 1) * var)) @ w.T + noise_sd * rng.normal(size=(n, p))
    return x, np.sort(var)[::-1], w


# ---------------------------------------------------------------------------------------------- PCA / PVAF

def test_pvaf_and_rv_of_noise_free_sources_are_exact():
    rng = np.random.default_rng(0)
    x, var, w = latent_data(rng, 150, 12, 3, 0.0)
    x = x + 5.0  # an offset must not matter (centring)
    res = pca(x)
    np.testing.assert_allclose(res.pvaf_[:3], 100 * var / var.sum(), rtol=1e-10)
    np.testing.assert_allclose(res.pvaf_[3:], 0.0, atol=1e-10)
    np.testing.assert_allclose(res.pvaf_.sum(), 100.0, rtol=1e-12)
    np.testing.assert_allclose(res.residual_variance_, 1 - np.cumsum(res.pvaf_) / 100, atol=1e-12)
    np.testing.assert_allclose(res.explained_variance_[:3], var, rtol=1e-10)
    # the components span the loadings, and are unit vectors
    np.testing.assert_allclose(np.linalg.norm(res.components_, axis=1), 1.0, rtol=1e-12)
    proj = res.components_[:3] @ w
    np.testing.assert_allclose(np.linalg.svd(proj, compute_uv=False), 1.0, rtol=1e-9)
    assert res.n_invariants_ == 3 and res.knee_.found
    assert res.pvaf_leading(3) == pytest.approx(100.0)
    # transform: scores have the component variances
    scores = res.transform(x)
    np.testing.assert_allclose(scores.var(axis=0, ddof=1)[:3], var, rtol=1e-10)


def test_pvaf_matches_eigenvalues_of_covariance_and_correlation():
    rng = np.random.default_rng(1)
    x, _, _ = latent_data(rng, 200, 12, 4, 0.05)
    x[:, 0] *= 30.0  # one feature in other units: changes covariance PCA, not correlation PCA
    for form, mat in (("covariance", np.cov(x, rowvar=False)), ("correlation", np.corrcoef(x, rowvar=False))):
        ev = np.sort(np.linalg.eigvalsh(mat))[::-1]
        res = pca(x, standardize=form)
        np.testing.assert_allclose(res.pvaf_, 100 * ev / ev.sum(), rtol=1e-9, atol=1e-12)
    # a uniform change of unit (deg -> rad) leaves the covariance PVAF unchanged
    np.testing.assert_allclose(pca(np.deg2rad(x)).pvaf_, pca(x).pvaf_, rtol=1e-10, atol=1e-13)


def test_absent_and_constant_features_are_dropped_and_reported():
    rng = np.random.default_rng(2)
    angles = rng.normal(size=(80, 4, 3)).cumsum(axis=0)
    angles[:, 3, 2] = np.nan      # little DIP absent
    angles[:, 2, 2] = 7.0         # ring DIP constant
    x, names = angle_features(angles)
    assert names[:4] == ["index_mcp", "index_pip", "index_dip", "middle_mcp"] and len(names) == 12
    cov = pca(x, feature_names=names)
    assert cov.dropped_features_ == {"little_dip": "absent (all NaN)"} and len(cov.feature_names_) == 11
    cor = pca(x, feature_names=names, standardize="correlation")
    assert set(cor.dropped_features_) == {"little_dip", "ring_dip"} and len(cor.feature_names_) == 10
    x[5, 0] = np.nan
    with pytest.raises(InputError, match="index_mcp.*row 5"):
        pca(x, feature_names=names)
    with pytest.raises(InputError, match="no variance"):
        pca(np.ones((10, 3)))
    with pytest.raises(ValueError):
        pca(np.ones((10, 3)), standardize="zscore")


def test_force_features_names():
    x, names = force_features(np.zeros((5, 4, 11)))
    assert x.shape == (5, 44) and names[0] == "index_FDP" and names[11] == "middle_FDP"
    assert names[-1] == f"little_{TENDONS[-1]}"
    with pytest.raises(InputError):
        force_features(np.zeros((5, 4, 10)))


# ---------------------------------------------------------------------------------------------- knee rule

def test_knee_rule_on_hand_made_curves():
    # slopes (decades per component): 1.0, then 0.05 -> knee after 1, reduction factor 20
    rv = 10.0 ** -np.array([1.0, 1.05, 1.10, 1.15, 1.2, 2.0])
    k = knee_of_residual_variance(rv)
    assert (k.n_invariants, k.found) == (1, True) and k.ratio == pytest.approx(20.0)
    np.testing.assert_allclose(k.slopes, [1.0, 0.05, 0.05, 0.05, 0.05])  # RV_6 (last) is left out
    # three steep steps then flat: the largest reduction is after 3 even though the slopes vary before it
    rv = 10.0 ** -np.cumsum([0.3, 0.4, 0.8, 0.1, 0.1, 0.1, 0.1])
    rv[-1] = 0.0
    k = knee_of_residual_variance(rv)
    assert k.n_invariants == 3 and k.ratio == pytest.approx(8.0)
    # the largest reduction wins over an earlier, smaller one (0.6 -> 0.3 is a factor 2, 0.3 -> 0.02 is 15)
    rv = 10.0 ** -np.cumsum([0.6, 0.3, 0.02, 0.02, 0.02, 0.0])
    assert knee_of_residual_variance(rv).n_invariants == 2
    # min_ratio decides only whether it is called a knee: a factor 1.5 reduction is reported, not found
    rv = 10.0 ** -np.cumsum([0.3, 0.2, 0.2, 0.2, 0.0])
    k = knee_of_residual_variance(rv)
    assert (k.n_invariants, k.found) == (1, False) and "no clear knee" in k.message
    assert knee_of_residual_variance(rv, min_ratio=1.4).found
    # a straight line (geometric RV) has no knee
    assert not knee_of_residual_variance(10.0 ** -(0.2 * np.arange(1, 12))).found
    # exact low rank: RV reaches numerical zero; the floor keeps the logs finite and the knee is the rank
    k = knee_of_residual_variance(np.array([0.2, 0.05, 1e-17, 0.0, 0.0, 0.0]))
    assert k.n_invariants == 3 and np.isinf(k.ratio) and k.found
    # below rv_min the curve is not searched: a later numerical-zero drop does not make the knee
    rv = np.concatenate([10.0 ** -np.cumsum([1.5, 0.4, 0.45, 1.0, 1.0, 1.0]), [1e-20, 0.0, 0.0]])
    k = knee_of_residual_variance(rv)
    assert k.n_invariants == 1 and len(k.ratios) == 5        # candidates i with RV_{i-1} >= 1e-4
    assert knee_of_residual_variance(rv, rv_min=1e-12, rv_floor=1e-14).n_invariants == 7
    with pytest.raises(ValueError):
        knee_of_residual_variance(rv, min_ratio=0.5)
    assert knee_of_residual_variance(np.array([0.3, 0.0])).found is False   # p = 2: nothing to compare


@pytest.mark.parametrize("p", [12, 44])
@pytest.mark.parametrize("k", [1, 2, 3, 5])
@pytest.mark.parametrize("noise_sd", [0.0, 1e-3, 0.03, 0.1, 0.2])
def test_knee_finds_known_number_of_sources(p, k, noise_sd):
    """Inside the documented envelope (variance spread <= 4, weakest source variance >= 6x the noise variance
    per feature: at noise SD 0.2 the weakest source variance is >= 0.25 = 6.25 sigma^2), every case is right."""
    rng = np.random.default_rng(1000 * p + 10 * k + int(1000 * noise_sd))
    for _ in range(6):
        x, _, _ = latent_data(rng, 200, p, k, noise_sd)
        res = pca(x)
        assert res.n_invariants_ == k, (res.knee_.message, res.pvaf_[:k + 2])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), p=st.sampled_from([12, 44]), k=st.sampled_from([1, 2, 3, 5]),
       n=st.integers(100, 400), noise_sd=st.floats(0.0, 0.2), offset=st.floats(-50, 50))
def test_knee_hypothesis(seed, p, k, n, noise_sd, offset):
    rng = np.random.default_rng(seed)
    x, _, _ = latent_data(rng, n, p, k, noise_sd)
    res = pca(x + offset)
    assert res.n_invariants_ == k, res.knee_.message
    assert np.all(np.diff(res.residual_variance_) <= 1e-12)


def test_knee_fails_visibly_outside_envelope():
    """Pure isotropic noise has no low-dimensional structure: no knee may be claimed."""
    rng = np.random.default_rng(3)
    for p in (12, 44):
        for _ in range(5):
            res = pca(rng.normal(size=(300, p)))
            assert not res.knee_.found, res.knee_.message
            assert res.pvaf_leading(3) < 40  # and the PVAF shows it: three PCs explain little


# ---------------------------------------------------------------------------------------------- correlation

def _correlated_pair(rng, n, rho):
    a = rng.normal(size=n)
    a -= a.mean()
    e = rng.normal(size=n)
    e -= e.mean()
    e -= a * (e @ a) / (a @ a)                     # exactly orthogonal to a
    e *= np.linalg.norm(a) / np.linalg.norm(e)
    return a, rho * a + np.sqrt(1 - rho**2) * e    # Pearson r exactly rho


def test_cross_digit_correlation_known_values():
    rng = np.random.default_rng(4)
    n = 120
    base = rng.normal(size=(n, 3)).cumsum(axis=0)
    same = np.stack([base, 2 * base + 1, base - 3, 0.5 * base], axis=1)       # (n, 4, 3), every r = 1
    assert cross_digit_correlation(same).mean_abs_r == pytest.approx(1.0, abs=1e-12)
    flipped = same.copy()
    flipped[:, 1] *= -1                                                       # |r| counts anti-correlation
    assert cross_digit_correlation(flipped).mean_abs_r == pytest.approx(1.0, abs=1e-12)
    # exact r per pair: index and middle r = 0.6 on every joint, the others copies of index or middle
    x = np.zeros((n, 4, 3))
    for j in range(3):
        a, b = _correlated_pair(rng, n, 0.6)
        x[:, 0, j], x[:, 1, j], x[:, 2, j], x[:, 3, j] = a, b, a, b
    res = cross_digit_correlation(x, ["mcp", "pip", "dip"])
    pm = res.pair_means()
    # pairs: i-m 0.6, i-r 1, i-l 0.6, m-r 0.6, m-l 1, r-l 0.6
    assert pm["index-middle"] == pytest.approx(0.6) and pm["index-ring"] == pytest.approx(1.0)
    assert res.mean_abs_r == pytest.approx((4 * 0.6 + 2 * 1.0) / 6)
    assert res.n_defined == 18 and res.n_undefined == 0


def test_cross_digit_correlation_skips_undefined():
    rng = np.random.default_rng(5)
    f = np.abs(rng.normal(size=(100, 4, 11))).cumsum(axis=0)
    f[:, 1:3, 10] = 0.0          # virtual 11th muscle of middle and ring: silent
    f[:, 3, 2] = np.nan          # a missing series
    res = cross_digit_correlation(f, TENDONS)
    # undefined: tendon 11 for every pair touching middle or ring (5 pairs), tendon 3 for the 3 little pairs
    assert res.n_undefined == 5 + 3 and res.n_defined == 66 - 8
    assert np.isnan(res.pair_r[0, 10]) and np.isfinite(res.pair_r[2, 10])  # index-middle vs index-little
    ok = np.isfinite(res.pair_r)
    assert res.mean_abs_r == pytest.approx(np.mean(np.abs(res.pair_r[ok])))


def test_trial_invariants_record():
    rng = np.random.default_rng(6)
    x, _, _ = latent_data(rng, 150, 12, 1, 0.01)
    angles = x.reshape(150, 4, 3)
    f, _, _ = latent_data(rng, 150, 44, 3, 0.01)
    rec = trial_invariants(angles, f.reshape(150, 4, 11))
    assert rec["angles"]["n_invariants"] == 1 and rec["forces"]["n_invariants"] == 3
    assert rec["forces"]["pvaf_leading"] > 99 and len(rec["forces"]["pvaf"]) == 44
    assert set(rec["angles"]["mean_abs_r_pairs"]) == {"index-middle", "index-ring", "index-little",
                                                      "middle-ring", "middle-little", "ring-little"}
    import json
    json.dumps(rec)  # JSON-ready
    assert "forces" not in trial_invariants(angles)


# ---------------------------------------------------------------------------------------------- ANOVA

def _design(rng, effect, n_rep=3):
    rows = []
    for g, ge in zip(("grasp", "enslaving"), (0.0, effect)):
        for s in range(4):
            for _ in range(n_rep):
                rows.append(dict(movement=g, subject=f"s{s}", y=ge + 0.3 * s + rng.normal(0, 0.5), const=1.0))
    return pd.DataFrame(rows)


def test_anova_one_way_matches_scipy():
    from scipy.stats import f_oneway

    rng = np.random.default_rng(7)
    df = _design(rng, 0.8)
    tab = anova(df, ["y"], group="movement", subject=None)
    ref = f_oneway(*[g["y"].to_numpy() for _, g in df.groupby("movement")])
    row = tab[(tab.term == "movement")].iloc[0]
    assert row.F == pytest.approx(ref.statistic, rel=1e-10) and row.p == pytest.approx(ref.pvalue, rel=1e-8)
    assert list(tab.columns) == ["response", "term", "df", "sum_sq", "mean_sq", "F", "p", "n", "note"]


def test_anova_two_way_balanced_by_hand():
    rng = np.random.default_rng(8)
    df = _design(rng, 3.0)
    tab = anova(df, ["y", "const"], group="movement", subject="subject").set_index(["response", "term"])
    # balanced main-effects model: SS of each factor from the marginal means
    y, gm = df["y"], df["y"].mean()
    ss_g = sum(len(g) * (g["y"].mean() - gm) ** 2 for _, g in df.groupby("movement"))
    ss_s = sum(len(g) * (g["y"].mean() - gm) ** 2 for _, g in df.groupby("subject"))
    ss_e = ((y - gm) ** 2).sum() - ss_g - ss_s
    df_e = len(df) - 1 - 1 - 3
    assert tab.loc[("y", "movement"), "sum_sq"] == pytest.approx(ss_g, rel=1e-9)
    assert tab.loc[("y", "subject"), "df"] == 3 and tab.loc[("y", "Residual"), "df"] == df_e
    assert tab.loc[("y", "movement"), "F"] == pytest.approx(ss_g / (ss_e / df_e), rel=1e-9)
    assert tab.loc[("y", "movement"), "p"] < 1e-6          # a 3 SD effect is found
    assert np.isnan(tab.loc[("const", "movement"), "F"])   # a constant response: no test, and it says so
    assert "constant" in tab.loc[("const", "movement"), "note"]


def test_anova_single_level_and_missing_column():
    df = _design(np.random.default_rng(9), 0.0)
    one = df[df.movement == "grasp"]
    tab = anova(one, ["y"], group="movement", subject="subject")
    assert "movement" not in set(tab.term) and "one level" in tab.iloc[0].note
    with pytest.raises(InputError, match="object"):
        anova(df, ["y"], group="object")


# ---------------------------------------------------------------------------------------------- study tables

from handdyn.analysis import study  # noqa: E402
from handdyn.core.parameters import JOINT_COLUMNS  # noqa: E402
from handdyn.errors import OutputError  # noqa: E402


def _records(rng, n_per=4):
    """Generated per-trial records: two movement types x 2 subjects, 1-source angles, 3-source forces."""
    recs = []
    for mv in ("grasp", "enslaving"):
        for s in ("s1", "s2"):
            for r in range(n_per):
                x, _, _ = latent_data(rng, 120, 12, 1, 0.01)
                f, _, _ = latent_data(rng, 120, 44, 3, 0.01)
                inv = trial_invariants(x.reshape(120, 4, 3), f.reshape(120, 4, 11))
                rmse = {c: float(rng.uniform(0.5, 3.0)) for c in JOINT_COLUMNS}
                recs.append(dict(name=f"{s}_{mv}_r{r}", status="ok", message="", rmse_deg=rmse,
                                 labels={"subject": s, "movement": mv, "object": f"o{r % 2}"}, invariants=inv))
    recs.append(dict(name="s3_bad", status="failed", message="Stage I did not converge",
                     labels={"subject": "s3", "movement": "grasp"}))
    return recs


def test_atomic_json_and_store(tmp_path):
    p = study.atomic_write_json(tmp_path / "a" / "x.json", {"v": np.float64("nan"), "a": np.arange(3)})
    assert p.read_text().count("null") == 1 and list(p.parent.iterdir()) == [p]
    with pytest.raises(TypeError):
        study.atomic_write_json(p, {"bad": object()})
    assert '"a"' in p.read_text()                        # the old file survives a failed write

    store = study.TrialStore(tmp_path / "out", config_hash=study.config_fingerprint({"tol": 0.1}))
    names = ["s1/o1 r1", "s1_o1_r2", "s2_o1_r1"]
    assert store.pending(names) == names
    store.save({"name": names[0], "status": "ok", "x": 1.0})
    store.save({"name": names[1], "status": "failed", "message": "boom"})
    assert store.path(names[0]).name == "s1_o1_r1.json"
    assert store.pending(names) == [names[2]]                            # finished and failed are skipped
    assert study.TrialStore(tmp_path / "out", store.config_hash, retry_failed=True).pending(names) == names[1:]
    other = study.TrialStore(tmp_path / "out", study.config_fingerprint({"tol": 0.2}))
    assert other.pending(names) == names                                 # other settings: stale
    assert store.load(names[0])["x"] == 1.0 and len(store.records()) == 2
    (store.folder / "s2_o1_r1.json").write_text("{trunc")              # a torn file counts as not done
    assert store.pending(names) == [names[2]]
    with pytest.raises(OutputError):
        store.pending(["a b", "a_b"])                                    # names that collide on disk
    with pytest.raises(ValueError):
        store.save({"name": "x", "status": "running"})


def test_study_tables_from_generated_records():
    rng = np.random.default_rng(10)
    recs = _records(rng)
    per = study.per_trial_table(recs)
    assert len(per) == 17 and per.loc[per.status == "ok", "n_invariants_angles"].eq(1).all()
    assert per.loc[per.status == "ok", "n_invariants_forces"].eq(3).all()

    t31 = study.rmse_table(recs)
    assert len(t31) == 2 * 3 * 4 and list(t31.joint[:4]) == ["DIP"] * 4      # the source's row order
    ok = [r for r in recs if r["status"] == "ok" and r["labels"]["movement"] == "grasp"]
    v = np.array([r["rmse_deg"]["ring_pip"] for r in ok])
    row = t31[(t31.movement == "grasp") & (t31.joint == "PIP") & (t31.digit == "ring")].iloc[0]
    assert row.mean_deg == pytest.approx(v.mean()) and row.sd_deg == pytest.approx(v.std(ddof=1)) and row.n == 8
    wide = study.format_rmse_table(t31)
    assert wide.shape == (6, 6) and wide.iloc[0, 2].count("(") == 1

    t32 = study.invariants_table(recs)
    g = t32.set_index("movement")
    assert g.loc["grasp", "n"] == 8 and g.loc["grasp", "n_invariants_angles_mean"] == 1.0
    assert g.loc["enslaving", "n_invariants_forces_mean"] == 3.0
    assert g.loc["grasp", "pvaf_leading_forces_mean"] > 99
    assert study.format_invariants_table(t32).iloc[0]["joint angle"] == "1.00(0.00)"

    # any grouping column works, here the object
    assert set(study.invariants_table(recs, group="object").object) == {"o0", "o1"}

    summ = study.study_summary(recs)
    import json
    json.dumps(summ, allow_nan=False)
    assert summ["n_ok"] == 16 and summ["failed"][0]["name"] == "s3_bad"
    an = pd.DataFrame(summ["anova"])
    assert {"pvaf_leading_angles", "n_invariants_forces"} <= set(an.response)
    # the number of invariants is constant here: no F, and the note says why
    const = an[(an.response == "n_invariants_angles") & (an.term == "movement")].iloc[0]
    assert pd.isna(const.F) and "constant" in const.note


def test_figures(tmp_path):
    from handdyn.analysis.figures import correlation_figure, pvaf_figure, residual_variance_figure

    rng = np.random.default_rng(11)
    recs = [r for r in _records(rng, n_per=2) if r["status"] == "ok"]
    pv = study.pvaf_by_group(recs)
    assert set(pv) == {"angles", "forces"} and pv["forces"]["grasp"].shape == (4, 44)
    fig = pvaf_figure(pv)
    assert len(fig.axes) == 2 and len(fig.axes[0].patches) == 2 * 12
    x, _, _ = latent_data(rng, 150, 12, 2, 0.01)
    res = pca(x)
    fig2 = residual_variance_figure({"angles": res})
    ax = fig2.axes[0]
    assert ax.get_yscale() == "log" and "2 invariant" in ax.get_legend().get_texts()[0].get_text()
    fig3 = correlation_figure(x, [f"f{i}" for i in range(12)])
    for name, f in (("pvaf.png", fig), ("rv.png", fig2), ("corr.png", fig3)):
        f.savefig(tmp_path / name)
        assert (tmp_path / name).stat().st_size > 5000


# ---------------------------------------------------------------------------------------------- real data

@pytest.mark.shared_data
def test_real_reach_to_grasp_angle_invariants():
    """The analysis on measured kinematics (subject 1, first repetition of each object; smoothed, flexion
    phase cut): it runs on every trial, and the leading three PCs hold most of the variance, as the grasp
    synergy literature and the source (>= 94 %) lead one to expect (checked loosely here, >= 90 %)."""
    from pathlib import Path

    import handdyn
    from handdyn.core.io import read_trial
    from handdyn.core.signal import prepare_kinematics

    folder = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reach-to-grasp"
    if not folder.is_dir():
        pytest.skip(f"shared real data not available ({folder} is absent)")
    files = sorted(folder.glob("s1_o*_r1.csv"))
    assert len(files) == 5
    model = handdyn.load_model()
    for f in files:
        kin = prepare_kinematics(read_trial(f, hand_length_mm=181.4), model, cut="auto")
        rec = trial_invariants(np.rad2deg(kin.theta))["angles"]
        assert sum(rec["pvaf"]) == pytest.approx(100.0)
        assert 1 <= rec["n_invariants"] <= 10 and rec["knee_message"]
        assert np.all(np.diff(rec["residual_variance"]) <= 1e-12)
        assert rec["pvaf_leading"] >= 90.0, (f.name, rec["pvaf"][:3])
        assert 0.0 < rec["mean_abs_r"] <= 1.0 and rec["correlations_undefined"] == 0


def test_features_and_correlation_of_chains_with_their_own_joints():
    """A model whose chains differ (a 2-joint 'thumb' beside a 3-joint finger, padded to J = 3): the padding
    slot is no feature, and the cross-chain correlation pairs joints by name only."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(60, 3, 3)).cumsum(axis=0)
    x[:, 2, 2] = np.nan                                   # the thumb's padding slot
    x[:, 1, 0] = 2.0 * x[:, 0, 0] + 1.0                   # middle mcp follows index mcp exactly
    names = [["mcp", "pip", "dip"], ["mcp", "pip", "dip"], ["cmc", "ip"]]
    feats, cols = angle_features(x, names, ["index", "middle", "thumb"])
    assert cols == ["index_mcp", "index_pip", "index_dip", "middle_mcp", "middle_pip", "middle_dip",
                    "thumb_cmc", "thumb_ip"] and feats.shape == (60, 8) and np.isfinite(feats).all()
    c = cross_digit_correlation(x, names, ["index", "middle", "thumb"])
    assert c.features == ["mcp", "pip", "dip", "cmc", "ip"]
    assert c.n_defined == 3 and c.n_undefined == 0      # only index-middle shares joint names
    assert c.pair_r[0, 0] == pytest.approx(1.0, abs=1e-12) and np.isnan(c.pair_r[1:]).all()
    with pytest.raises(InputError):
        angle_features(x, names[:2], ["index", "middle", "thumb"])
    rec = trial_invariants(x, chain_names=["index", "middle", "thumb"], joint_names=names)
    assert len(rec["angles"]["pvaf"]) == 8 and not rec["angles"]["dropped_features"]
