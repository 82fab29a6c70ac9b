"""The commands on a model file's own chains (issue 19): ``handdyn inverse|fit|forces --model my.toml``.

The model files are the generated chains of ``generated_models.py`` (a file that declares chains replaces the
seed's fingers); the trials are generated here: a known actuator drives the chain from rest (the production
simulator, ``generated_models.actuator_movement``), and the angles are written in degrees under the columns
the model file names (with their signs) into a trial CSV with its JSON sidecar.

1. ``handdyn inverse --model`` on a planar 2-joint and a planar 4-joint chain (one joint read with sign -1)
   writes the torques of :func:`handdyn.core.dynamics.inverse_dynamics` on the model's chain and the
   smoothed kinematics, labelled ``<chain>_<joint>``; the smoothed angles follow the generating movement.
   A hand of a seed finger and a generated chain (two chain groups) gives each chain its own dynamics.
2. ``handdyn fit --model`` recovers the generating movement (RMSE below 0.5 deg, in summary.json and
   against the generating angles) and names the model's chains and joints in summary.json and
   simulated.csv.
3. ``handdyn forces --model`` on a chain without a tendon network reports it "not computed" (exit 0, no
   zeros); beside a seed finger, the finger is solved and the other chain not computed (CLI and
   ``hd.forces``).  A trial without one of the model's columns is one error line naming the file and the
   column.

Kept fast: 1.2 s trials (0.6 s of movement), the 2-joint chain for the fit, few LM starts and iterations
(set in the model file itself).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from handdyn.core import dynamics
from handdyn.core.io import read_trial
from handdyn.core.signal import prepare_kinematics
from handdyn.model import load_hand_model

from generated_models import PLANAR2, PLANAR4, actuator_movement

DT = 1.0 / 120.0
T_MOVE, REST = 0.6, 0.3
HAND_MM = 180.0
# the identification's settings in the model file: small grids, few starts, no onset search (the seed's
# own tests use the defaults)
FAST = """
[stage1]
pad_frames = 8
[stage1.lm]
grid_alpha = 4
grid_beta = 4
n_starts = 2
iterations = 10
equation_error_candidates = 2
[stage1.gps]
max_onset_moves = 0
"""
# the seed's index finger, copied into a user's file beside a chain of its own
INDEX = """
[chains.index]
citation = "the seed's index finger (default model file)"
joints = ["mcp", "pip", "dip"]
segments = ["proximal", "middle", "distal"]
columns = ["index_mcp", "index_pip", "index_dip"]
axis = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
anthropometry = "index"
tendon_network = "finger"
"""
# a second chain with the planar 2-joint chain's joints (one chain group with it: the central controller's hand)
DUO = PLANAR2.replace("[chains.two]", "[chains.duo]").replace('"two_a", "two_b"', '"duo_a", "duo_b"')
CASES = {"planar2": (PLANAR2, [(40.0, 30.0)]), "planar4": (PLANAR4, [(35.0, 35.0, 25.0, 15.0)]),
         "index+planar2": (INDEX + PLANAR2, [(45.0, 45.0, 27.0), (40.0, 30.0)]),
         "two+duo": (PLANAR2 + DUO, [(40.0, 30.0), (30.0, 35.0)])}


def _serial(hand, i, hand_length_m):
    """Chain ``i`` of ``hand`` as one unbatched SerialChain (the generic form, also of a planar finger)."""
    from handdyn.core.chain import SerialChain, planar_chain

    if hand.chains[i].is_planar_three_link():
        pc = planar_chain(hand.planar_params(hand_length_m, 1.0, [i]))
        return SerialChain(*(None if a is None else np.asarray(a)[0] for a in pc))
    return hand.serial_chain(i, hand_length_m)


def write_case(folder, name: str, drop: str | None = None, scale: float = 1.0):
    """Model file, trial CSV (+ sidecar) of case ``name`` in ``folder``; ``drop``: a column left out;
    ``scale``: the case's flexions scaled (another movement of the same model).
    Returns (model path, trial path, generating angles per chain (n, J) rad in the model's convention)."""
    text, flex = CASES[name]
    flex = [tuple(scale * v for v in fl) for fl in flex]
    folder.mkdir(parents=True, exist_ok=True)
    mp = folder / "model.toml"
    mp.write_text(text + FAST, encoding="utf-8")
    hand = load_hand_model(mp)
    n0 = int(round(REST / DT))
    truth, cols = [], {}
    for i, (c, fl) in enumerate(zip(hand.chains, flex)):
        _, th, _, _ = actuator_movement(_serial(hand, i, HAND_MM * 1e-3), fl, 3 + i, T_MOVE, DT)
        th = np.concatenate([np.repeat(th[0, :1], n0, 0), th[0], np.repeat(th[0, -1:], n0, 0)])
        truth.append(th)
        for k, j in enumerate(c.joints):
            cols[j.column] = np.degrees(th[:, k]) * j.sign          # the file's column = sign x model angle
    t = np.arange(len(truth[0])) * DT
    tp = folder / "trial.csv"
    with open(tp, "w", encoding="utf-8") as f:
        names = ["time"] + [c for c in cols if c != drop]
        f.write(",".join(names) + "\n")
        for r in range(t.size):
            f.write(",".join(repr(float(t[r] if c == "time" else cols[c][r])) for c in names) + "\n")
    (folder / "trial.json").write_text(json.dumps({"hand_length_mm": HAND_MM, "subject": "gen"}), encoding="utf-8")
    return mp, tp, truth


@pytest.mark.parametrize("name", list(CASES))
def test_inverse_equals_inverse_dynamics_on_the_models_chains(name, tmp_path, cli):
    mp, tp, truth = write_case(tmp_path / name, name)
    r = cli("inverse", tp, "--model", mp, "-o", tmp_path / "inv", "-q")
    assert r.code == 0, r
    hand = load_hand_model(mp)
    lay = hand.layout
    trial = read_trial(tp, layout=lay)
    kin = prepare_kinematics(trial, hand.parameters)
    tq = pd.read_csv(tmp_path / "inv" / "torques.csv")
    ang = pd.read_csv(tmp_path / "inv" / "angles.csv")
    labels = [lay.label(i, k) for i in range(lay.n_chains) for k in range(len(lay.joints[i]))]
    assert list(tq.columns) == ["time"] + labels and list(ang.columns) == ["time"] + labels
    for i, c in enumerate(hand.chains):
        J = c.n_joints
        tau = dynamics.inverse_dynamics(kin.theta[:, i, :J], kin.dtheta[:, i, :J], kin.ddtheta[:, i, :J],
                                        _serial(hand, i, trial.hand_length_m))
        got = tq[[lay.label(i, k) for k in range(J)]].to_numpy()
        scale = np.abs(tau).max()
        assert scale > 0
        # the CSV keeps 10 significant digits
        np.testing.assert_allclose(got, tau, rtol=1e-8, atol=1e-9 * scale)
        # the smoothed angles are the generating movement's (the column signs undone)
        err = ang[[lay.label(i, k) for k in range(J)]].to_numpy() - np.degrees(truth[i])
        assert np.sqrt(np.mean(err**2)) < 0.5, np.sqrt(np.mean(err**2, axis=0))
    s = json.loads((tmp_path / "inv" / "summary.json").read_text())
    assert s["digits_modelled"] == list(lay.chains) and set(s["peak_abs_torque_Nm"]) == set(labels)
    assert {c: list(v) for c, v in s["segments"].items()} == {c.name: [g.name for g in c.segments]
                                                             for c in hand.chains}
    assert (tmp_path / "inv" / "angles_torques.png").is_file() and (tmp_path / "inv" / "kinematics.nc").is_file()


def test_fit_recovers_the_generating_actuator_and_names_the_joints(tmp_path, cli):
    mp, tp, truth = write_case(tmp_path / "case", "planar2")
    out = tmp_path / "fit"
    r = cli("fit", tp, "--model", mp, "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    assert set(s["rmse_deg"]) == {"two"} and set(s["rmse_deg"]["two"]) == {"a", "b"}
    assert all(v < 0.5 for v in s["rmse_deg"]["two"].values()), s["rmse_deg"]
    assert set(s["digits"]["two"]["params"]) and s["n_inputs"] == {"two": 12} and s["not_fitted"] == []
    assert s["settings"]["digits_fitted"] == ["two"] and s["success"], s["message"]
    sim = pd.read_csv(out / "simulated.csv")
    for c in ("active_two", "two_a", "two_b", "tau_two_a", "tau_flex_two_b", "tau_ext_two_a", "tau_star_two_b",
              "measured_two_a"):
        assert c in sim.columns, c
    assert not any(c.startswith(("index", "middle", "ring", "little")) for c in sim.columns)
    # the simulation follows the generating movement itself (the window is the whole record here)
    t_trial = np.arange(len(truth[0])) * DT
    for k, j in enumerate("ab"):
        want = np.interp(sim["time"].to_numpy(), t_trial, np.degrees(truth[0][:, k]))
        assert np.sqrt(np.mean((sim[f"two_{j}"].to_numpy() - want) ** 2)) < 0.5
    for f in ("simulated.mot", "torques.sto", "angles.png", "trajectories.png", "torque_components.png"):
        assert (out / f).is_file(), f
    assert "two_a_moment" in (out / "torques.sto").read_text()
    # the report animates the model's chain: measured and simulated, J + 1 points per chain and frame
    import re

    from handdyn.report import build_report

    page = build_report(out)
    anim = json.loads(re.search(r"<script type='application/json' id='anim-data'>(.*?)</script>", page).group(1))
    assert anim["digits"] == ["two"] and set(anim["series"]) == {"measured", "simulated"}
    pts = np.asarray(anim["series"]["simulated"])
    assert pts.shape == (len(anim["time"]), 1, 3, 2)
    reach = np.linalg.norm(pts[:, 0, -1], axis=-1)           # the tip's distance from the first joint (mm)
    assert reach.max() <= 80.0 + 1e-6 and reach.min() > 0      # segments 50 + 30 mm


def test_forces_reports_chains_without_a_tendon_network_not_computed(tmp_path, cli):
    mp, tp, _ = write_case(tmp_path / "case", "planar2")
    out = tmp_path / "forces"
    r = cli("forces", tp, "--model", mp, "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    assert s["not_computed"]["two"]["status"] == "not computed"
    assert "tendon network" in s["not_computed"]["two"]["message"]
    assert s["settings"]["digits_modelled"] == [] and s["success"] is False and "not computed" in s["status_counts"]
    f = pd.read_csv(out / "forces.csv")
    assert list(f.columns) == ["time", "status"] and set(f["status"]) == {"not computed"}     # no zero forces


def test_a_missing_model_column_is_one_error_naming_file_and_column(tmp_path, cli):
    mp, tp, _ = write_case(tmp_path / "case", "planar2", drop="two_b")
    for cmd in ("inverse", "fit", "forces"):
        r = cli(cmd, tp, "--model", mp, "-o", tmp_path / cmd, "-q")
        assert r.code == 2, r
        assert "trial.csv" in r.err and "two_b" in r.err and "Traceback" not in r.err and len(r.err.splitlines()) == 1
    # a seed-format trial read for the model: its first column the model does not know
    seed = tmp_path / "seed.csv"
    seed.write_text("time,index_mcp\n" + "".join(f"{k / 100},{k}\n" for k in range(20)), encoding="utf-8")
    (tmp_path / "seed.json").write_text(json.dumps({"hand_length_mm": HAND_MM}), encoding="utf-8")
    r = cli("inverse", seed, "--model", mp, "-o", tmp_path / "x", "-q")
    assert r.code == 2 and "index_mcp" in r.err and "seed.csv" in r.err, r


def test_forces_solves_the_finger_and_reports_the_other_chain(tmp_path, cli):
    """A seed finger beside a chain of the user's own: the finger's tendon forces are solved, the other chain
    is not computed, and hd.forces says the same (status NOT_COMPUTED, NaN forces)."""
    import handdyn as hd
    from handdyn.stage2.forces import NOT_COMPUTED, OPTIMAL

    mp, tp, _ = write_case(tmp_path / "case", "index+planar2")
    out = tmp_path / "forces"
    r = cli("forces", tp, "--model", mp, "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    assert s["settings"]["digits_modelled"] == ["index"] and list(s["not_computed"]) == ["two"]
    f = pd.read_csv(out / "forces.csv")
    assert "index_fdp" in f.columns and not any(c.startswith("two") for c in f.columns)
    hand = load_hand_model(mp)
    res = hd.forces(read_trial(tp, layout=hand.layout), model=hand)
    assert res.forces.shape[1:] == (2, 11) and (res.status[:, 1] == NOT_COMPUTED).all()
    assert np.isnan(res.forces[:, 1]).all() and (res.status[:, 0] == OPTIMAL).mean() > 0.9
    assert "two" in res.message


def test_study_runs_on_the_models_chains(tmp_path):
    """``handdyn study --model``: Stage I fits every chain, Stage II solves the finger and reports the other
    chain not computed, the angle invariants span every fitted joint of both chains, and Table 3.1 names the
    model's chains and joints."""
    from handdyn.commands.study import run_study

    folder = tmp_path / "trials"
    for k in range(2):
        mp, tp, _ = write_case(tmp_path / f"c{k}", "index+planar2")
        folder.mkdir(exist_ok=True)
        (folder / f"t{k}.csv").write_bytes(tp.read_bytes())
        (folder / f"t{k}.json").write_bytes(tp.with_suffix(".json").read_bytes())
    s = run_study(folder, tmp_path / "study", model_path=mp, cut="none", mode="quiet")
    assert s["n_ok"] == 2, s.get("failed")
    rec = json.loads((tmp_path / "study" / "trials" / "t0.json").read_text())
    assert rec["layout"] == {"chains": ["index", "two"], "joints": {"index": ["mcp", "pip", "dip"],
                                                                    "two": ["a", "b"]}}
    assert set(rec["rmse_deg"]) == {"index_mcp", "index_pip", "index_dip", "two_a", "two_b"}
    assert max(rec["rmse_deg"].values()) < 1.0, rec["rmse_deg"]
    assert "tendon network" in rec["force_not_computed"]["two"] and set(rec["peak_force_N"]) == {"index"}
    ang = rec["invariants"]["angles"]
    assert len(ang["pvaf"]) == 5 and not ang["dropped_features"]          # 3 + 2 joints, no padding slot
    assert ang["correlations_defined"] + ang["correlations_undefined"] == 0   # no joint name in common
    assert len(rec["invariants"]["forces"]["pvaf"]) >= 1
    t31 = pd.read_csv(tmp_path / "study" / "table_3_1_rmse.csv")
    assert list(t31.columns[-2:]) == ["digit 2 (index)", "two"]
    assert set(t31["joint"]) == {"DIP", "PIP", "MCP", "A", "B"}
    assert (t31.set_index("joint").loc["A", "digit 2 (index)"] == "-")        # the finger has no joint a


def test_compare_time_functions_on_the_models_chains(tmp_path, cli):
    """``handdyn compare-time-functions --model``: every chain of every family fitted, one row per chain with
    its own joints, the criteria counting 6 parameters per joint."""
    mp, tp, _ = write_case(tmp_path / "case", "index+planar2")
    out = tmp_path / "tf"
    r = cli("compare-time-functions", tp.parent, "--model", mp, "-o", out, "--families", "gamma,minjerk",
            "--cut", "none", "--all-digits", "-q")
    assert r.code == 0, r
    fits = pd.read_csv(out / "fits.csv")
    assert sorted(fits["digit"]) == ["index", "index", "two", "two"]
    two = fits[fits["digit"] == "two"]
    assert two[["rmse_a", "rmse_b"]].notna().all().all() and two[["rmse_mcp", "rmse_pip"]].isna().all().all()
    assert (two["rmse_mean"] < 1.0).all(), two
    tab = pd.read_csv(out / "table_time_functions.csv")
    assert list(tab["n_digit_trials"]) == [2, 2] and np.isfinite(tab["torque_nmse_median"]).all()
    # 6 parameters per joint: BIC - AIC = p (ln n_eff - 2) with p = 12 for the 2-joint chain, 18 for the finger
    # (the CSV keeps 10 significant digits)
    g = fits[fits["family"] == "gamma"].set_index("digit")
    for c, p in (("two", 12), ("index", 18)):
        assert g.loc[c, "bic"] - g.loc[c, "aic"] == pytest.approx(p * (np.log(g.loc[c, "n_eff"]) - 2), rel=1e-7)


def test_central_controller_on_the_models_chains(tmp_path):
    """``handdyn fit --controller central`` on a model whose two chains share their joints (one chain
    group): maps learned leave-one-trial-out over the model's 2 x 6 x 2 = 24 parameters, fits named by the
    model's chains; a single trial with the folder's map; a hand of two groups is refused."""
    from handdyn.commands.fit import run_fit
    from handdyn.errors import InputError

    folder = tmp_path / "trials"
    folder.mkdir()
    for k, sc in enumerate((0.8, 1.0, 1.2)):
        mp, tp, _ = write_case(tmp_path / f"c{k}", "two+duo", scale=sc)
        (folder / f"t{k}.csv").write_bytes(tp.read_bytes())
        (folder / f"t{k}.json").write_bytes(tp.with_suffix(".json").read_bytes())
    out = tmp_path / "central"
    run_fit(folder, out, cut="none", controller="central", inputs=1, model_path=mp)
    s = json.loads((out / "summary.json").read_text())
    assert s["central"]["n_trials"] == 3 and s["central"]["cross_validation"] == "leave-one-trial-out"
    df = pd.read_csv(out / "central" / "fits.csv")
    assert sorted(set(df["digit"])) == ["duo", "two"] and len(df) == 6
    assert np.isfinite(df[["rmse_a", "rmse_b"]].to_numpy()).all()
    ctl = json.loads((out / "controller.json").read_text())
    assert len(ctl["map"]["mean"]) == 24 and ctl["chains"] == ["two", "duo"] and ctl["joints"] == ["a", "b"]
    one = tmp_path / "one"
    run_fit(folder / "t1.csv", one, cut="none", controller="central", inputs=1, map_path=out / "controller.json",
            model_path=mp)
    s1 = json.loads((one / "summary.json").read_text())
    assert set(s1["rmse_deg"]) == {"two", "duo"} and set(s1["rmse_deg"]["two"]) == {"a", "b"}
    assert {"two_a", "tau_duo_b", "measured_two_b"} <= set(pd.read_csv(one / "simulated.csv").columns)
    # a map of another hand (the seed's 72 parameters) is refused for this model
    bad = tmp_path / "seedmap.json"
    bad.write_text(json.dumps({"map": {**ctl["map"], "shape": [4, 6, 3], "mean": [0.0] * 72,
                                       "components": [[0.0]] * 72}}))
    with pytest.raises(InputError, match="2 chains x 2 joints"):
        run_fit(folder / "t1.csv", tmp_path / "x", cut="none", controller="central", inputs=1, map_path=bad,
                model_path=mp)
    mp2, _, _ = write_case(tmp_path / "mixed", "index+planar2")
    with pytest.raises(InputError, match="one chain group"):
        run_fit(folder, tmp_path / "y", cut="none", controller="central", inputs=1, model_path=mp2)
