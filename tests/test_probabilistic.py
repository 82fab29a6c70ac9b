"""Probabilistic model (issue 6): sampling, rejection accounting, reproducibility, the deterministic solution."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from handdyn.analysis.probabilistic import (PARAMETER_NAMES, MonteCarloTendonForces, ParameterDistribution,
                                            distribution_from_model, flexor_moment_arms, force_statistics,
                                            run_montecarlo, sample_parameters, switch_time,
                                            tendon_params_from_samples)
from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams, inverse_dynamics
from handdyn.core.parameters import load_model
from handdyn.errors import ModelFileError, NumericalError
from handdyn.stage2 import solve_tendon_forces, tendon_params
from handdyn.stage2.forces import INFEASIBLE, OPTIMAL

HL_MM = 185.0


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def dist(model):
    return distribution_from_model(model, hand_length_mm=HL_MM)


@pytest.fixture(scope="module")
def movement():
    """A short index flexion (12 frames at 120 Hz over 0.1 s of a 1 s half-cosine, PIP leading)."""
    t = np.arange(12) / 120.0 + 0.3
    amp = np.radians([50.0, 70.0, 35.0])
    lag = np.array([0.1, 0.0, 0.05])
    u = np.clip((t[:, None] - lag) / 0.9, 0, 1)
    th = amp * 0.5 * (1 - np.cos(np.pi * u)) + np.radians(5.0)
    w = np.pi / 0.9
    dth = amp * 0.5 * w * np.sin(np.pi * u) * ((u > 0) & (u < 1))
    ddth = amp * 0.5 * w ** 2 * np.cos(np.pi * u) * ((u > 0) & (u < 1))
    return t - t[0], th, dth, ddth


def one_param(mean, sd, nonphysical="reject", kind="normal", max_rounds=200):
    return ParameterDistribution(names=("fdp_pcsa",), mean=np.array([mean]), sd=np.array([sd]), kind=(kind,),
                                 low=np.array([0.0]), high=np.array([np.inf]), correlation=np.eye(1),
                                 nonphysical=nonphysical, max_rounds=max_rounds)


def test_declared_distribution_follows_model_and_source_spread(dist, model):
    assert dist.names == PARAMETER_NAMES and len(dist.names) == 20
    base = tendon_params(model).digit(0)
    i = dist.index("fdp_d_mcp")
    assert dist.mean[i] == pytest.approx(float(base.flex_d[0, 0, 0]) * 1e3)
    # SD = 0.1 |mean| (source Ch. IV), passive coefficients included
    for n in ("fdp_y_pip", "fds_pcsa", "te_r", "passive_a", "passive_d"):
        k = dist.index(n)
        assert dist.sd[k] == pytest.approx(0.1 * abs(dist.mean[k]))
    # hand size: centred on the trial, population CV and correlation
    il, ib = dist.index("hand_length"), dist.index("hand_breadth")
    assert dist.mean[il] == HL_MM
    assert dist.sd[il] / dist.mean[il] == pytest.approx(11.13 / 181.36)
    assert dist.correlation[il, ib] == pytest.approx(0.78)


def test_fixed_seed_is_bit_for_bit_reproducible_and_prefix_stable(dist):
    a = sample_parameters(dist, 300, seed=7)
    b = sample_parameters(dist, 300, seed=7)
    assert np.array_equal(a.values, b.values)
    # sample i depends only on (seed, i): a shorter run is a prefix of a longer one
    c = sample_parameters(dist, 120, seed=7)
    assert np.array_equal(c.values, a.values[:120])
    assert not np.array_equal(sample_parameters(dist, 300, seed=8).values, a.values)
    # a numpy Generator seed is reproducible too
    g1 = sample_parameters(dist, 10, seed=np.random.default_rng(3)).values
    g2 = sample_parameters(dist, 10, seed=np.random.default_rng(3)).values
    assert np.array_equal(g1, g2)


def test_sample_mean_within_monte_carlo_error_of_declared_mean(dist):
    n = 4000
    s = sample_parameters(dist, n, seed=11)
    m = s.values.mean(axis=0)
    sd = s.values.std(axis=0, ddof=1)
    se = dist.expected_sd() / math.sqrt(n)
    z = (m - dist.expected_mean()) / se
    # 20 parameters: |z| < 4 fails by chance with probability 20 * 6e-5
    assert np.all(np.abs(z) < 4.0), dict(zip(dist.names, np.round(z, 2)))
    # and the spread: relative SE of an SD is about 1 / sqrt(2 (n - 1))
    assert np.all(np.abs(sd / dist.expected_sd() - 1) < 4.0 / math.sqrt(2 * (n - 1)))
    # the hand length/breadth correlation is reproduced
    r = np.corrcoef(s.column("hand_length"), s.column("hand_breadth"))[0, 1]
    assert abs(r - 0.78) < 4 * (1 - 0.78 ** 2) / math.sqrt(n)
    assert s.rejected_draws == 0       # at CV 0.1 nothing is 10 SD below zero


def test_rejection_accounting_matches_known_probability():
    # N(1, 1) PCSA: P(draw <= 0) = Phi(-1) = 0.1587
    p = stats.norm.cdf(-1.0)
    n = 20000
    s = sample_parameters(one_param(1.0, 1.0), n, seed=5)
    assert np.all(s.values > 0)
    # rejected draws before each acceptance are geometric: mean p/(1-p), var p/(1-p)^2 per sample
    mean, sd = n * p / (1 - p), math.sqrt(n * p / (1 - p) ** 2)
    assert abs(s.rejected_draws - mean) < 5 * sd
    assert s.rejected_by_parameter[0] == s.rejected_draws
    assert s.counts()["rejected_draws"] == s.rejected_draws
    # accepted values follow the normal truncated at 0 (mean 1 + phi(1) / Phi(1))
    tmean = 1 + stats.norm.pdf(1.0) / stats.norm.cdf(1.0)
    tsd = stats.truncnorm.std(-1.0, np.inf, loc=1, scale=1)
    assert abs(s.values.mean() - tmean) < 5 * tsd / math.sqrt(n)
    # truncation: the count is binomial(n, p), clipped values sit just above the bound
    t = sample_parameters(one_param(1.0, 1.0, "truncate"), n, seed=5)
    assert abs(t.truncated[0] - n * p) < 5 * math.sqrt(n * p * (1 - p))
    assert t.rejected_draws == 0 and np.all(t.values > 0)
    assert np.sum(t.values < 1e-5) == t.truncated[0]
    # a distribution almost entirely below the bound is refused, not looped on forever
    with pytest.raises(NumericalError):
        sample_parameters(one_param(-5.0, 1.0, max_rounds=20), 50, seed=0)


def test_other_marginals_and_bad_declarations(model):
    n = 20000
    ln = sample_parameters(one_param(2.0, 0.5, kind="lognormal"), n, seed=2).values[:, 0]
    assert abs(ln.mean() - 2.0) < 5 * 0.5 / math.sqrt(n) and abs(ln.std() - 0.5) < 0.02
    d = one_param(2.0, 0.5, kind="uniform")
    d = ParameterDistribution(**{**d.__dict__, "low": np.array([1.0]), "high": np.array([3.0])})
    u = sample_parameters(d, n, seed=2).values[:, 0]
    assert u.min() >= 1.0 and u.max() <= 3.0 and abs(u.mean() - 2.0) < 0.02
    tn = sample_parameters(one_param(0.5, 1.0, kind="truncnorm"), n, seed=2)
    assert tn.rejected_draws == 0 and tn.values.min() >= 0
    assert abs(tn.values.mean() - one_param(0.5, 1.0, kind="truncnorm").expected_mean()[0]) < 0.03
    with pytest.raises(ModelFileError):
        distribution_from_model(load_model(overrides={"probabilistic": {"parameters": {
            "fdp_pcsa_distribution": "cauchy"}}}))
    with pytest.raises(ModelFileError):
        distribution_from_model(load_model(overrides={"probabilistic": {"parameters": {
            "correlations": [["fdp_pcsa", "fds_pcsa", 1.5]]}}}))
    # a declared correlation between the PCSAs is reproduced
    dc = distribution_from_model(load_model(overrides={"probabilistic": {"parameters": {
        "correlations": [["fdp_pcsa", "fds_pcsa", 0.6]]}}}))
    s = sample_parameters(dc, 4000, seed=1)
    assert abs(np.corrcoef(s.column("fdp_pcsa"), s.column("fds_pcsa"))[0, 1] - 0.6) < 0.05


def test_mean_parameters_rebuild_the_stage2_defaults(dist, model):
    base = tendon_params(model).digit(0)
    tp = tendon_params_from_samples(dist.mean[None], dist.names, base)
    for name, a, b in zip(base._fields, tp, base):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=0, err_msg=name)


def test_engine_deterministic_equals_stage2_and_reproducible_across_chunks(model, dist, movement):
    t, th, dth, ddth = movement
    kw = dict(n_samples=5, seed=3, passive=("with_passive",))
    r1 = run_montecarlo(th, dth, ddth, t, model, dist, chunk=5, **kw)
    r1b = run_montecarlo(th, dth, ddth, t, model, dist, chunk=5, **kw)
    r2 = run_montecarlo(th, dth, ddth, t, model, dist, chunk=2, **kw)
    assert r1.success, r1.message
    # same seed and chunk: bit for bit
    assert np.array_equal(r1.forces["with_passive"], r1b.forces["with_passive"])
    # other chunk: identical parameters and torques; forces agree to the Stage II solver's tolerance (its
    # printed-form search is not bitwise independent of the batch it is given)
    assert np.array_equal(r1.samples.values, r2.samples.values)
    assert np.array_equal(r1.tau, r2.tau)
    np.testing.assert_allclose(r1.forces["with_passive"], r2.forces["with_passive"], rtol=0, atol=1e-7)
    # the per-sample torque follows the sampled anthropometry (and differs between samples)
    assert np.ptp(r1.tau[:, :, 1], axis=0).max() > 0
    # deterministic solution = the Stage II solver with the default parameters and the trial's hand
    seg = hand_segments(model, HL_MM * 1e-3)
    tau = np.asarray(inverse_dynamics(th, dth, ddth, ChainParams.from_segments(seg).digit(0)))
    np.testing.assert_allclose(r1.deterministic_tau, tau, rtol=1e-10, atol=1e-14)
    ref = solve_tendon_forces(th, tau, tendon_params(model).digit(0), passive=True)
    assert ref.success
    # equal to the solver's tolerance: inputs equal to ~1e-14 move weakly determined forces (RI, EIP) by ~1e-8 N
    np.testing.assert_allclose(r1.deterministic["with_passive"], ref.forces, rtol=1e-6, atol=1e-7)
    # sample forces are the Stage II solutions of that sample's parameters and torques
    tp = tendon_params_from_samples(r1.samples.values[:1], dist.names, tendon_params(model).digit(0))
    one = solve_tendon_forces(th, r1.tau[0], type(tp)(*(np.asarray(f)[0] for f in tp)), passive=True)
    np.testing.assert_allclose(r1.forces["with_passive"][0], one.forces, rtol=0, atol=1e-7)


def test_switch_time_and_force_statistics():
    t = np.linspace(0, 1, 11)
    fdp = np.linspace(0, 2, 11)
    fds = np.linspace(1, 0, 11)          # crossing where 2t = 1 - t
    assert switch_time(t, fdp, fds) == pytest.approx(1 / 3)
    assert switch_time(t, fds + 5, fds) is None     # FDS never leads
    assert switch_time(t, fdp * 0, fds + 1) is None  # FDP never takes over
    S = 400
    rng = np.random.default_rng(0)
    f = np.zeros((S, t.size, 11))
    f[:, :, 0] = fdp
    f[:, :, 1] = np.where(rng.random((S, t.size)) < 0.3, 0.5, 0.0)
    f[0, 3] = np.nan                              # a failed frame is excluded, not counted as silent
    st = force_statistics(t, f, threshold=0.01)
    assert st.n_valid[3] == S - 1 and st.n_valid[0] == S
    assert np.all(np.abs(st.p_fds_active - 0.3) < 5 * math.sqrt(0.3 * 0.7 / S))
    assert st.force_range["FDP"] == (0.0, 2.0)


@pytest.mark.slow
def test_montecarlo_command_writes_every_output(cli, example_csv, tmp_path):
    import json

    import xarray as xr

    out = tmp_path / "mc"
    r = cli("montecarlo", example_csv, "-o", out, "--samples", "3", "--seed", "4", "--with-passive", "-q")
    assert r.code == 0, r.err
    for name in ("forces.nc", "summary.json", "force_statistics.csv", "table41_moment_arms.csv",
                 "force_distributions.csv", "forces_mean_sd.png", "moment_arms_posture.png",
                 "moment_arms_movement.png", "force_distributions.png", "p_fds_active.png"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["settings"]["samples"] == 3 and s["settings"]["seed"] == 4
    assert s["settings"]["passive"] == ["with_passive"]
    assert len(s["input"]["sha256"]) == 64 and s["handdyn_version"]
    assert s["nonphysical_draws"]["rejected_draws"] == 0
    res = s["results"]["with_passive"]
    assert set(res) >= {"force_range_N", "p_fds_active_range", "switch_time_s", "status_counts"}
    with xr.open_dataset(out / "forces.nc", engine="h5netcdf") as ds:
        assert ds["forces_with_passive"].dims == ("sample", "time", "tendon")
        assert ds.sizes["sample"] == 3 and ds.sizes["tendon"] == 11
        assert "forces_without_passive" not in ds
    # the results folder is never overwritten without --force, and bad options are one-line errors
    again = cli("montecarlo", example_csv, "-o", out, "--samples", "3")
    assert again.code != 0 and "exists" in again.err
    bad = cli("montecarlo", example_csv, "-o", tmp_path / "x", "--digit", "thumb")
    assert bad.code != 0 and "digit" in bad.err and not (tmp_path / "x").exists()


# --------------------------------------------------------------------------------------- failed frames (issue 24)
# SD of the passive MCP offset d (N m), about 16 times its mean: hands whose passive torque at the MCP
# exceeds what the extensors can balance within F_max exist in every sample of a few dozen, at some or all
# frames of a generated flexion (infeasible frames, and frames the solver does not settle).
WIDE_PASSIVE_D_SD = 0.25


@pytest.fixture(scope="module")
def wide_model():
    return load_model(overrides={"probabilistic": {"parameters": {"passive_d_sd": WIDE_PASSIVE_D_SD}}})


def _generated_index_flexion(seed, model, stride=4):
    """The index finger of a trial of the project's generator through the real-data smoothing path, every
    ``stride``-th frame (time s, angles rad, rad/s, rad/s^2; hand length mm)."""
    from handdyn.stage1.synthetic import make_synthetic_trials, synthetic_kinematics

    st = make_synthetic_trials(1, seed=seed)[0]
    kin = synthetic_kinematics(st, model)
    sl = slice(None, None, stride)
    return kin.time[sl], kin.theta[sl, 0], kin.dtheta[sl, 0], kin.ddtheta[sl, 0], st.trial.hand_length_m * 1e3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_failed_frames_are_results_and_statistics_use_the_complete_samples(wide_model, seed):
    t, th, dth, ddth, hl = _generated_index_flexion(seed, wide_model)
    S, thr = 40, 0.01
    est = MonteCarloTendonForces(wide_model, n_samples=S, seed=seed, chunk=S, passive=("with_passive",)).fit(
        t, th, dth, ddth, hand_length_mm=hl)
    res = est.result_
    st, F = res.status["with_passive"], res.forces["with_passive"]
    ok = np.all(st == OPTIMAL, axis=1)                       # the samples solved over the whole movement
    assert (st == INFEASIBLE).any() and ok.sum() >= 10 and not ok.all(), np.bincount(st.ravel())
    # failed frames are results: NaN forces exactly there, counted, and the run reports them
    np.testing.assert_array_equal(np.isfinite(F).all(axis=-1), st == OPTIMAL)
    fa = est.failures_["with_passive"]
    np.testing.assert_array_equal(fa.complete, ok)
    assert fa.n_complete == ok.sum() and fa.n_failed_samples == S - ok.sum()
    np.testing.assert_array_equal(fa.failed_per_frame, np.sum(st != OPTIMAL, axis=0))
    assert fa.status_counts == {"optimal": int(np.sum(st == 0)), "infeasible": int(np.sum(st == 1)),
                                "max_iter": int(np.sum(st == 2)), "inaccurate": int(np.sum(st == 3))}
    assert not res.success and f"{S - ok.sum()} of {S} samples have failed frames" in res.message
    assert est.score() == pytest.approx(ok.mean())

    # every statistic over the complete samples, against a direct computation
    Fc = F[ok][..., :2]
    sts = est.statistics_["with_passive"]
    assert sts.n_samples == ok.sum() and np.all(sts.n_valid == ok.sum())
    np.testing.assert_allclose(sts.mean, Fc.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sts.sd, Fc.std(axis=0, ddof=1), rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(sts.p_fds_active, np.mean(Fc[..., 1] > thr, axis=0))
    assert sts.force_range["FDP"] == (Fc[..., 0].min(), Fc[..., 0].max())
    assert sts.fdp_dominant_throughout == np.mean(np.all(Fc[..., 0] >= Fc[..., 1], axis=1))
    direct_switch = switch_time(t, Fc[..., 0].mean(axis=0), Fc[..., 1].mean(axis=0))
    assert (sts.switch_time_s is None) == (direct_switch is None)
    if direct_switch is not None:
        assert sts.switch_time_s == pytest.approx(direct_switch, rel=1e-9)
    arms = flexor_moment_arms(th, res.samples.values[ok], res.samples.names)
    for k, (m, s) in est.table41_["with_passive"].items():
        assert m == pytest.approx(arms[k].mean(), rel=1e-12) and s == pytest.approx(arms[k].std(ddof=1), rel=1e-10)
    # the per-frame variant: each frame over the samples solved there
    spf = est.statistics_per_frame_["with_passive"]
    np.testing.assert_array_equal(spf.n_valid, S - fa.failed_per_frame)
    i = int(np.argmax(fa.failed_per_frame))
    np.testing.assert_allclose(spf.mean[i], F[st[:, i] == OPTIMAL, i, :2].mean(axis=0), rtol=1e-12)

    # for which parameters: the offset d (a large positive passive torque) separates the failed hands
    d = fa.as_dict(t)
    assert list(d["parameters_failed_vs_complete"])[0] == "passive_d"
    a, b = res.samples.column("passive_d")[~ok], res.samples.column("passive_d")[ok]
    auc = np.mean(a[:, None] > b[None, :]) + 0.5 * np.mean(a[:, None] == b[None, :])
    assert fa.parameters["passive_d"].auc == pytest.approx(auc, rel=1e-12) and auc > 0.8
    # when: the frames with failures, their times and counts
    rows = d["failed_samples_per_frame"]
    assert [r["frame"] for r in rows] == list(np.flatnonzero(fa.failed_per_frame))
    assert d["failure_time_s"]["first"] == t[rows[0]["frame"]] and d["failed_samples"] == list(np.flatnonzero(~ok))


def test_a_chunk_breaking_the_solver_contract_is_a_bug_and_the_other_chunks_are_kept(model, dist, movement,
                                                                                      tmp_path, monkeypatch):
    from handdyn.analysis import probabilistic as P
    from handdyn.errors import InternalError

    t, th, dth, ddth = movement
    kw = dict(n_samples=4, seed=2, chunk=2, passive=("with_passive",), checkpoint=tmp_path / "ck")
    orig, calls = P._chunk_forces, []

    def second_chunk_broken(task):
        tau, forces, status = orig(task)
        calls.append(1)
        if len(calls) == 2:                       # an 'infeasible' frame that still has forces
            status = {k: np.where(np.arange(status[k].shape[1]) == 3, INFEASIBLE, status[k]) for k in status}
        return tau, forces, status

    monkeypatch.setattr(P, "_chunk_forces", second_chunk_broken)
    with pytest.raises(InternalError) as e:
        run_montecarlo(th, dth, ddth, t, model, dist, **kw)
    assert e.value.exit_code == 1 and "bug" in str(e.value) and "samples 2-3" in str(e.value)
    assert "frame 3 has status infeasible but finite forces" in str(e.value) and str(tmp_path / "ck") in str(e.value)
    assert [f.name for f in sorted((tmp_path / "ck").glob("chunk-*.h5"))] == ["chunk-0000000.h5"]
    monkeypatch.setattr(P, "_chunk_forces", lambda task: calls.append(1) or orig(task))
    r = run_montecarlo(th, dth, ddth, t, model, dist, **kw)
    assert len(calls) == 3 and r.success          # only the broken chunk was solved again


@pytest.mark.slow
def test_montecarlo_command_writes_failed_frames_with_fill_value_and_counts(cli, tmp_path, monkeypatch):
    """A generated trial file and a model file with a wide passive offset.  With the writer's fill value
    taken away (the bug of issue 24) the run stops with exit 1 saying it is a bug, keeping its solved
    chunks; the re-run resumes from them and writes the results: forces.nc masks the failed frames (declared
    _FillValue) and carries their status, summary.json counts them, and the written statistics are those of
    the complete samples."""
    import json

    import pandas as pd
    import xarray as xr

    from handdyn.analysis import probabilistic as P
    from handdyn.analysis.probabilistic import fit_gamma
    from handdyn.core import results
    from handdyn.core.io import write_trial_csv
    from handdyn.core.results import NETCDF_FILL_VALUE
    from handdyn.stage1.synthetic import make_synthetic_trials

    trial = tmp_path / "flex.csv"
    write_trial_csv(make_synthetic_trials(1, seed=1)[0].trial, trial)
    model = tmp_path / "wide.toml"
    model.write_text(f"[probabilistic.parameters]\npassive_d_sd = {WIDE_PASSIVE_D_SD}\n")
    out, ckpt = tmp_path / "mc", tmp_path / ".mc.montecarlo-checkpoint"
    args = ("montecarlo", trial, "-o", out, "--model", model, "--samples", "24", "--chunk", "12", "--seed", "1",
            "--with-passive", "-q")
    write_netcdf = results.OutputDir.write_netcdf
    with monkeypatch.context() as mp:       # the writer called without its fill value, as before the fix
        mp.setattr(results.OutputDir, "write_netcdf", lambda od, name, ds, fill_value=None: write_netcdf(od, name, ds))
        r = cli(*args)
    assert r.code == 1 and "internal error" in r.err and "bug" in r.err and str(ckpt) in r.err, r
    assert "forces_with_passive" in r.err and len(r.err.strip().splitlines()) == 1
    assert not out.exists() and len(list(ckpt.glob("chunk-*.h5"))) == 2
    calls = []
    orig = P._chunk_forces
    monkeypatch.setattr(P, "_chunk_forces", lambda task: calls.append(1) or orig(task))
    r = cli(*args)
    assert r.code == 0, r.err
    assert calls == [] and not ckpt.exists()          # resumed from the kept chunks, then tidied up
    s = json.loads((out / "summary.json").read_text())
    with xr.open_dataset(out / "forces.nc", engine="h5netcdf", mask_and_scale=False) as raw:
        st = raw["status_with_passive"].values
        assert raw["forces_with_passive"].attrs["_FillValue"] == NETCDF_FILL_VALUE
        np.testing.assert_array_equal(np.all(raw["forces_with_passive"].values == NETCDF_FILL_VALUE, axis=-1),
                                      st != OPTIMAL)
    with xr.open_dataset(out / "forces.nc", engine="h5netcdf") as ds:
        F = ds["forces_with_passive"].values
        complete = ds["complete_with_passive"].values.astype(bool)
    ok = np.all(st == OPTIMAL, axis=1)
    np.testing.assert_array_equal(complete, ok)
    assert (st == INFEASIBLE).any() and ok.sum() >= 5 and not ok.all()
    fj = s["results"]["with_passive"]["failures"]
    assert fj["samples_with_failed_frames"] == int((~ok).sum()) and fj["samples_used_by_statistics"] == ok.sum()
    assert fj["failed_sample_frames"] == int(np.sum(st != OPTIMAL))
    assert fj["failed_sample_frames_by_status"]["infeasible"] == int(np.sum(st == INFEASIBLE))
    assert s["results"]["with_passive"]["n_samples_used"] == ok.sum() and s["success"] is False
    assert s["table41_moment_arms_mm"]["with_passive"]["n_samples"] == ok.sum()
    # the written statistics are those of the complete samples (to the CSV's 10 digits)
    fs = pd.read_csv(out / "force_statistics.csv")
    np.testing.assert_allclose(fs["fdp_mean_with_passive"], F[ok, :, 0].mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fs["p_fds_active_with_passive"], np.mean(F[ok, :, 1] > 0.01, axis=0), rtol=1e-9)
    np.testing.assert_array_equal(fs["n_failed_with_passive"], np.sum(st != OPTIMAL, axis=0))
    np.testing.assert_array_equal(fs["n_valid_per_frame_with_passive"], np.sum(st == OPTIMAL, axis=0))
    gd = pd.read_csv(out / "force_distributions.csv")
    row = gd[gd["tendon"] == "FDP"].iloc[0]
    g = fit_gamma(F[ok, int(row["frame"]), 0])
    assert row["n_samples"] == ok.sum() and row["gamma_shape"] == pytest.approx(g.shape, rel=1e-8)
