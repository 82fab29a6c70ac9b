"""``handdyn fit --controller central --inputs K`` on a folder of synthetic trials (maps learned without the
trial), then on one trial with the folder's controller.json; bad input exits 2 with one line."""

import json

import numpy as np
import pandas as pd
import pytest

import handdyn  # noqa: F401
from conftest import FAST_LM_TOML, run_main
from generated_models import synthetic_trial_folder

from handdyn.commands.fit import run_fit
from handdyn.core.io import write_trial_csv
from handdyn.stage1.synthetic import make_synthetic_trials


def run_fit_code(trial, out, *, controller, map_path, model_path) -> int:
    """``handdyn fit`` through the entry point with one input; its exit code."""
    return run_main("fit", trial, "-o", out, "--cut", "none", "--controller", controller, "--inputs", "1",
                    "--map", map_path, "--model", model_path, "--quiet")


# FAST_LM_TOML: this test checks the plumbing (maps, outputs, the single-trial path); the identification
# itself is tested in test_stage1_central.py.


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["central", "learned", "central-boundary", "learned-boundary",
                                        "learned-strokes"])
def test_fit_central_folder_then_file(tmp_path, controller):
    (tmp_path / "fast.toml").write_text(FAST_LM_TOML)
    src = synthetic_trial_folder(tmp_path / "trials", 3)
    out = tmp_path / "out"
    strokes = controller == "learned-strokes"
    # the strokes map with three strokes per chain (two generated sub-movements: the general case; the
    # default is two strokes); the single trial below takes the count from its map
    run_fit(src, out, cut="none", controller=controller, inputs=1, model_path=tmp_path / "fast.toml",
            strokes="3" if strokes else "1")
    summ = json.loads((out / "summary.json").read_text())
    c = summ["central"]
    assert summ["controller"] == controller and c["inputs"] == 1 and c["n_trials"] == 3
    boundary = controller.endswith("-boundary") or strokes
    assert ("learned" in c["map"]) == controller.startswith("learned")
    assert ("postures generated" in c["map"]) == boundary
    assert ("sub-movement" in c["map"]) == strokes
    assert c["cross_validation"] == "leave-one-trial-out"      # synthetic trials share one subject label
    df = pd.read_csv(out / "central" / "fits.csv")
    assert len(df) == 12 and np.isfinite(df.filter(like="rmse_").to_numpy()).all()
    ctl = json.loads((out / "controller.json").read_text())
    # the boundary maps generate 6 parameters and 2 postures per joint: 4 digits x 8 x 3; the strokes map
    # two strokes per digit too (each onset, duration, 3 shifts): 4 x 34
    p = 34 if strokes else 24 if boundary else 18
    assert ctl["inputs"] == 1 and len(ctl["map"]["mean"]) == 4 * p and len(ctl["trials"]) == 3
    assert ctl["controller"] == controller and ctl.get("n_strokes") == (3 if strokes else None)
    one = tmp_path / "one"
    f = sorted(src.glob("*.csv"))[0]
    run_fit(f, one, cut="none", controller=controller, inputs=1, map_path=out / "controller.json",
            model_path=tmp_path / "fast.toml")
    s1 = json.loads((one / "summary.json").read_text())
    assert s1["controller"] == controller and len(s1["z"]) == 1
    assert set(s1["rmse_deg"]) == {"index", "middle", "ring", "little"}
    assert all(np.isfinite(v) for d in s1["rmse_deg"].values() for v in d.values())
    sim = pd.read_csv(one / "simulated.csv")
    assert {"time", "index_mcp", "tau_little_dip", "measured_ring_pip"} <= set(sim.columns)
    if boundary:
        # the simulation starts at the generated posture: the first simulated frame is the map's theta0
        mu = np.asarray(ctl["map"]["mean"]).reshape(4, p)
        W = np.asarray(ctl["map"]["components"])[:, :1].reshape(4, p)
        th0 = np.degrees(mu[0, p - 6:p - 3] + W[0, p - 6:p - 3] * s1["z"][0])
        np.testing.assert_allclose(sim[["index_mcp", "index_pip", "index_dip"]].to_numpy()[0], th0, atol=1e-6)
        if strokes:
            # the generated stroke, in seconds of the window: (onset, duration) fractions times T
            assert len(s1["strokes"]["index"]) == 2
            for st in s1["strokes"]["index"]:
                assert 0 <= st["onset_s"] and 0 < st["duration_s"] and set(st["shift_deg"]) == {"mcp", "pip", "dip"}
        # a map of the other kind is refused with one line
        other = {"central-boundary": "central", "learned-strokes": "learned-boundary"}.get(controller, "learned")
        r = run_fit_code(f, tmp_path / "other", controller=other, map_path=out / "controller.json",
                         model_path=tmp_path / "fast.toml")
        assert r == 2


@pytest.mark.slow
def test_fit_shared_timing_folder_and_file(tmp_path, cli):
    """``--controller shared-timing``: each hand on its own (no map), one onset for all its chains, alpha and
    beta shared; a folder gets one subfolder per trial and a table; the inputs are counted in the summary."""
    (tmp_path / "fast.toml").write_text(FAST_LM_TOML)
    src = synthetic_trial_folder(tmp_path / "trials", 2, shared_timing=True)
    out = tmp_path / "out"
    run_fit(src, out, cut="none", controller="shared-timing", model_path=tmp_path / "fast.toml")
    df = pd.read_csv(out / "shared_timing.csv")
    assert len(df) == 2 * 12 and np.isfinite(df[["rmse_deg", "torque_nmse"]].to_numpy()).all()
    for f in sorted(src.glob("*.csv")):
        s1 = json.loads((out / f.stem / "summary.json").read_text())
        assert s1["controller"] == "shared-timing" and len(s1["z"]) == 54
        assert s1["inputs"] == 54 + 1 + 4 + 48 and "shared onset" in s1["inputs_counted"]
        assert len(set(s1["onset_s"].values())) == 1
        alphas = {d: s1["params"][d]["alpha"]["mcp"] for d in s1["params"]}
        assert len(set(alphas.values())) == 1, alphas
        sim = pd.read_csv(out / f.stem / "simulated.csv")
        assert {"time", "index_mcp", "tau_little_dip", "measured_ring_pip"} <= set(sim.columns)
    one = tmp_path / "one"
    r = cli("fit", sorted(src.glob("*.csv"))[0], "-o", one, "--cut", "none", "--controller", "shared-timing",
            "--model", tmp_path / "fast.toml", "--quiet")
    assert r.code == 0, r
    assert json.loads((one / "summary.json").read_text())["controller"] == "shared-timing"
    r = cli("fit", sorted(src.glob("*.csv"))[0], "-o", tmp_path / "bad", "--controller", "shared-timing",
            "--inputs", "3")
    assert r.code == 2 and "shared-timing" in r.err and "Traceback" not in r.err
    r = cli("fit", sorted(src.glob("*.csv"))[0], "-o", tmp_path / "bad2", "--controller", "shared-timing",
            "--strokes", "auto")
    assert r.code == 2 and "--strokes auto" in r.err and "Traceback" not in r.err
    # two strokes: the extra stroke's onset and duration shared by the chains, counted as inputs
    two = tmp_path / "two"
    r = cli("fit", sorted(src.glob("*.csv"))[0], "-o", two, "--cut", "none", "--controller", "shared-timing",
            "--strokes", "2", "--model", tmp_path / "fast.toml", "--quiet")
    assert r.code == 0, r
    s2 = json.loads((two / "summary.json").read_text())
    assert s2["n_strokes"] == 2 and s2["inputs"] == 54 + 2 + 12 + 1 + 4 + 48 and len(s2["z"]) == 68
    st = [s2["strokes"][d][0] for d in ("index", "middle", "ring", "little")]
    assert len({(x["onset_s"], x["duration_s"]) for x in st}) == 1      # shared by the chains
    assert np.isfinite(pd.read_csv(two / "simulated.csv")["index_mcp"]).all()


def test_fit_minjerk_folder(tmp_path, cli):
    """``--controller minjerk --inputs K``: the kinematic baseline from the command line, held out trial by
    trial (synthetic trials share one subject label), K numbers per hand, paths and RMSE written."""
    src = synthetic_trial_folder(tmp_path / "trials", 4)
    out = tmp_path / "out"
    r = cli("fit", src, "-o", out, "--cut", "none", "--controller", "minjerk", "--inputs", "3", "--quiet")
    assert r.code == 0, r
    summ = json.loads((out / "summary.json").read_text())
    assert summ["controller"] == "minjerk" and summ["inputs"] == 3 and summ["n_trials"] == 4
    assert summ["cross_validation"] == "leave-one-trial-out"
    assert all(len(v) == 3 for v in summ["inputs_per_trial"].values())
    df = pd.read_csv(out / "minjerk" / "fits.csv")
    assert len(df) == 4 * 12 and np.isfinite(df["rmse_deg"]).all()
    # the command is the library's baseline on Stage I's windows, trial held out (here: the first trial)
    from handdyn.analysis.kinematic_baseline import MinimumJerkSynergies
    from handdyn.core.anthropometry import trial_chain
    from handdyn.core.io import read_trial
    from handdyn.core.parameters import load_model
    from handdyn.stage1.central import prepare_each
    from handdyn.stage1.selection import fit_window

    model = load_model()
    files = sorted(src.glob("*.csv"))
    trs = [read_trial(f) for f in files]
    kins = [fit_window(t, model, "none", None)[0] for t in trs]
    preps, _, _ = prepare_each(kins, [trial_chain(model, t)[1] for t in trs], model)
    win = [[np.asarray(p.theta[d])[:int(p.end[d]) + 1] for d in range(4)] for p in preps]
    f0 = MinimumJerkSynergies(3).fit(win[1:]).fit_hand(win[0], preps[0].dt)
    np.testing.assert_allclose(summ["inputs_per_trial"][files[0].stem], f0.inputs, rtol=1e-9)
    np.testing.assert_allclose(df[df.trial == files[0].stem]["rmse_deg"], np.ravel(f0.rmse_deg), rtol=1e-9)
    assert summ["grand_mean_rmse_deg"] > 0
    # --glob picks the folder's trials (here 3 of the 4)
    r = cli("fit", src, "-o", tmp_path / "glob", "--cut", "none", "--controller", "minjerk", "--inputs", "2",
            "--glob", "synthetic_11_00[012].csv", "--quiet")
    assert r.code == 0, r
    assert json.loads((tmp_path / "glob" / "summary.json").read_text())["n_trials"] == 3
    sim = pd.read_csv(out / "minjerk" / "simulated" / f"{sorted(src.glob('*.csv'))[0].stem}.csv")
    assert {"time", "index_mcp", "little_dip"} <= set(sim.columns)
    one = sorted(src.glob("*.csv"))[0]
    for args, msg in ((["--inputs", "1"], "K >= 2"), ([], "K >= 2")):
        r = cli("fit", one, "-o", tmp_path / "bad", "--controller", "minjerk", *args)
        assert r.code == 2 and msg in r.err and "Traceback" not in r.err, r
    r = cli("fit", one, "-o", tmp_path / "bad", "--controller", "minjerk", "--inputs", "3")
    assert r.code == 2 and "needs a folder" in r.err, r


def test_fit_central_bad_input(cli, tmp_path):
    s = make_synthetic_trials(1, seed=3, T_range=(1.0, 1.0))[0]
    write_trial_csv(s.trial, tmp_path / "syn.csv")
    for args, msg in ((["--controller", "central"], "--inputs"),
                      (["--controller", "central", "--inputs", "2"], "--map"),
                      (["--inputs", "2"], "learned only"),
                      (["--controller", "middle"], "--controller"),
                      (["--controller", "central", "--inputs", "2", "--map", str(tmp_path / "nope.json")], "map"),
                      (["--controller", "central", "--inputs", "2", "--strokes", "2"], "--controller central"),
                      (["--controller", "learned-strokes", "--inputs", "2", "--strokes", "auto"], "N >= 2")):
        r = cli("fit", str(tmp_path / "syn.csv"), "-o", str(tmp_path / "o"), *args)
        assert r.code == 2 and msg in r.err and "Traceback" not in r.err, (args, r)


def test_study_opt_in_analyses_are_wired(tmp_path, monkeypatch):
    """``handdyn study --time-functions --central-inputs K`` runs both analyses into OUT/time_functions and
    OUT/central and copies their tables into the study summary (the analyses are tested above)."""
    import handdyn.commands.compare_time_functions as ctf
    import handdyn.commands.fit as fit
    from handdyn.commands.study import _extra_analyses

    calls = {}

    def fake_compare(folder, out, **kw):
        calls["tf"] = (out, kw)
        return {"table": [{"family": "gamma", "rmse_mean_deg": 2.0}]}

    def fake_fit(folder, out, **kw):
        calls["central"] = (out, kw)
        out.mkdir(parents=True)
        (out / "summary.json").write_text(json.dumps({"grand_mean_rmse_deg": 2.0, "central": {
            "inputs": kw["inputs"], "grand_mean_rmse_deg": 2.5, "inputs_per_trial": {"a": [0.1]}}}))
        return out

    monkeypatch.setattr(ctf, "run_compare", fake_compare)
    monkeypatch.setattr(fit, "run_fit", fake_fit)
    assert _extra_analyses(tmp_path, tmp_path, model_path=None, cut="auto", hand_length=None, glob="*", limit=None,
                           time_functions=False, central_inputs=None) == {}
    ex = _extra_analyses(tmp_path, tmp_path, model_path=None, cut="auto", hand_length=181.4, glob="s1*", limit=3,
                         time_functions=True, central_inputs=4)
    assert calls["tf"][0] == tmp_path / "time_functions" and calls["tf"][1]["glob"] == "s1*"
    assert calls["central"][1]["controller"] == "central" and calls["central"][1]["inputs"] == 4
    assert ex["time_functions"]["table"][0]["family"] == "gamma"
    assert ex["central"]["grand_mean_rmse_deg"] == 2.5 and ex["central"]["full_grand_mean_rmse_deg"] == 2.0
    assert "inputs_per_trial" not in ex["central"]
