"""The whole hand through the reader and the commands (issue 20, items 1-2 of the delivery).

1. The trial reader, for the whole-hand model: a 23-channel file is read (the 20 joint columns; palm arch and
   wrist, which the model declares read but not modelled, accepted and named in ``extra``); a column nobody
   declares is still an error naming it; a joint's value outside the model's plausibility range
   (``range_deg``) is an error naming file, column and row; the seed's reader is unchanged (it rejects the
   glove's extra columns).
2. ``handdyn inverse``, ``fit`` (single actuator and ``--strokes auto``) and ``forces`` with
   ``--model whole-hand`` on a generated whole-hand trial (made here by
   :func:`handdyn.stage1.synthetic.make_model_trials`, 0.5 deg noise, written with all 23 columns): inverse
   equals the model's inverse dynamics; the single-actuator fit (default settings) follows the movement
   below 1 deg RMSE at every degree of freedom (the light variant of the acceptance check: one trial;
   ``benchmarks/whole_hand_synthetic.py`` fits 10); ``--strokes auto`` runs on every chain; forces
   solves digits 2-5 with their ab/adduction torque and reports the thumb "not computed" (no network).
3. The same commands on a real 23-channel reach-to-grasp recording (skipped without ../shared/data).

The stroke search and the real recording use fewer starts and iterations (set in the test's model file).
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from handdyn.core import dynamics
from handdyn.core.io import read_trial
from handdyn.core.parameters import bundled_model_path
from handdyn.core.signal import prepare_kinematics
from handdyn.errors import InputError
from handdyn.model import load_hand_model

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "reach-to-grasp-whole-hand"
# A whole-hand fit takes 3-5 min on 2 cores (20 DOF on the generic chain): the fit tests would add ~8 min to
# a 6.5 min suite, so they run on request; benchmarks/whole_hand_synthetic.py is the 10-trial check.
FITS = pytest.mark.skipif(os.environ.get("HANDDYN_WHOLE_HAND_FITS") != "1",
                          reason="whole-hand fits take minutes: set HANDDYN_WHOLE_HAND_FITS=1 to run them")
HAND_MM = 185.0
UNMODELLED = ("palm_arch", "wrist_pitch", "wrist_yaw")
FAST = {"stage1": {"pad_frames": 8, "lm": {"grid_alpha": 4, "grid_beta": 4, "n_starts": 2, "iterations": 10,
                                           "equation_error_candidates": 2},
                   "gps": {"max_onset_moves": 0}, "strokes": {"max_strokes": 2, "n_starts": 2, "iterations": 8}}}


def _toml(d: dict, prefix: str = "") -> str:
    """TOML text of a parsed model file (tables, strings, numbers, booleans, lists): enough for a model file."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    lines = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            lines += ["", f"[{name}]", _toml(v, name)]
    return "\n".join(lines)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


@pytest.fixture(scope="module")
def fast_model(tmp_path_factory):
    """The bundled whole-hand model file with the fast identification settings merged in."""
    raw = tomllib.loads(bundled_model_path("whole-hand").read_text(encoding="utf-8"))
    p = tmp_path_factory.mktemp("model") / "whole_fast.toml"
    p.write_text(_toml(_merge(raw, FAST)), encoding="utf-8")
    assert load_hand_model(p).chains == load_hand_model("whole-hand").chains
    return p


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """One generated whole-hand trial written as a 23-column glove file (+ sidecar): (path, SyntheticTrial)."""
    from handdyn.examples import make_whole_hand_trials

    hand = load_hand_model("whole-hand")
    st = make_whole_hand_trials(hand, 1, seed=7)[0]
    folder = tmp_path_factory.mktemp("trial")
    cols = st.trial.angles_deg_table()                      # as recorded (the model's signs undone)
    t = st.trial.time
    # the glove's other channels: slow made-up waves (read, not modelled)
    cols.update({c: 10 * np.sin(2 * np.pi * (0.3 + 0.1 * k) * t) for k, c in enumerate(UNMODELLED)})
    pd.DataFrame({"time": t, **cols}).to_csv(folder / "glove.csv", index=False, float_format="%.6f")
    (folder / "glove.json").write_text(json.dumps({"hand_length_mm": HAND_MM, "subject": "gen"}), encoding="utf-8")
    return folder / "glove.csv", st


# ------------------------------------------------------------------------------------------------- reader
def test_reader_accepts_the_unmodelled_columns(generated):
    path, st = generated
    hand = load_hand_model("whole-hand")
    tr = read_trial(path, layout=hand.layout)
    assert tr.angles.shape[1:] == (5, 4) and tr.present.all()
    assert tr.extra["unmodelled_columns"] == list(UNMODELLED)
    assert np.allclose(tr.angles, st.trial.angles, atol=1e-5)


def test_reader_still_rejects_unknown_columns_and_implausible_angles(generated, tmp_path):
    path, _ = generated
    hand = load_hand_model("whole-hand")
    df = pd.read_csv(path)
    df.assign(elbow_flexion=0.0).to_csv(tmp_path / "extra.csv", index=False)
    with pytest.raises(InputError) as e:
        read_trial(tmp_path / "extra.csv", hand_length_mm=HAND_MM, layout=hand.layout)
    assert "elbow_flexion" in str(e.value) and "unknown column" in str(e.value)
    bad = df.copy()
    bad.loc[5, "ring_abd"] = 75.0                           # the model's ab/adduction range is -60..60 deg
    bad.to_csv(tmp_path / "range.csv", index=False)
    with pytest.raises(InputError) as e:
        read_trial(tmp_path / "range.csv", hand_length_mm=HAND_MM, layout=hand.layout)
    msg = str(e.value)
    assert "ring_abd" in msg and "range.csv" in msg and "row 6" in msg and "-60..60" in msg
    # 75 deg is a plausible flexion: the seed's reader takes it (its range is -90..150 deg)
    seed_cols = ["time"] + list(load_hand_model().columns)
    ok = df[seed_cols].copy()
    ok.loc[5, "ring_pip"] = 75.0
    ok.to_csv(tmp_path / "seed.csv", index=False)
    read_trial(tmp_path / "seed.csv", hand_length_mm=HAND_MM)
    # and the seed rejects the glove's other columns, as before
    with pytest.raises(InputError) as e:
        read_trial(path, hand_length_mm=HAND_MM)
    assert "thumb_rot" in str(e.value)


# ----------------------------------------------------------------------------------------------- commands
def test_inverse_on_the_whole_hand(generated, tmp_path, cli):
    path, _ = generated
    out = tmp_path / "inv"
    r = cli("inverse", path, "--model", "whole-hand", "-o", out, "-q")
    assert r.code == 0, r
    hand = load_hand_model("whole-hand")
    lay = hand.layout
    trial = read_trial(path, layout=lay)
    kin = prepare_kinematics(trial, hand.parameters)
    tq = pd.read_csv(out / "torques.csv")
    labels = [lay.label(i, k) for i in range(5) for k in range(4)]
    assert list(tq.columns) == ["time"] + labels
    for i in range(5):
        tau = dynamics.inverse_dynamics(kin.theta[:, i], kin.dtheta[:, i], kin.ddtheta[:, i],
                                        hand.serial_chain(i, trial.hand_length_m))
        np.testing.assert_allclose(tq[labels[4 * i:4 * i + 4]].to_numpy(), tau, rtol=1e-8,
                                   atol=1e-9 * np.abs(tau).max())
    s = json.loads((out / "summary.json").read_text())
    assert s["digits_modelled"] == list(lay.chains)


def test_forces_balances_the_ab_adduction_torque_and_reports_the_thumb(generated, tmp_path, cli):
    """Stage II on the whole hand: digits 2-5 through the source's network with the MCP ab/adduction moment
    balancing the inverse-dynamics mcp_aa torque (sign -1: the network's ulnar +), the thumb not computed
    (no network); ``hd.forces`` gives the same forces and its moments balance the torques."""
    import handdyn as hd
    from handdyn.stage2.forces import NOT_COMPUTED, OPTIMAL
    from handdyn.stage2.tendons import chain_tendon_params, moment_arms, tendon_params

    path, _ = generated
    out = tmp_path / "forces"
    r = cli("forces", path, "--model", "whole-hand", "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    assert list(s["not_computed"]) == ["thumb"] and "tendon network" in s["not_computed"]["thumb"]["message"]
    assert s["settings"]["digits_modelled"] == ["index", "middle", "ring", "little"]
    f = pd.read_csv(out / "forces.csv")
    assert "index_fdp" in f.columns and not any(c.startswith("thumb") for c in f.columns)
    hand = load_hand_model("whole-hand")
    trial = read_trial(path, layout=hand.layout)
    res = hd.forces(trial, model=hand, passive=True)
    assert (res.status[:, 0] == NOT_COMPUTED).all() and np.isnan(res.forces[:, 0]).all()
    ok = res.status[:, 1:] == OPTIMAL
    assert ok.mean() > 0.9, ok.mean()
    inv = hd.inverse(trial, hand, cut="none")                 # hd.forces' torques
    th, tau = np.asarray(inv.kin.theta), np.asarray(inv.tau)
    params = tendon_params(hand.parameters)
    for i in range(1, 5):
        M = np.asarray(moment_arms(th[:, i, 1:4], chain_tendon_params(params, [hand.chains[i].name])))  # (n, 4, 11)
        mom = np.einsum("nrk,nk->nr", M, res.forces[:, i])
        g = ok[:, i - 1]
        # ab/adduction: the network's moment is -1 x the chain's mcp_aa torque (no passive term about it)
        np.testing.assert_allclose(mom[g, 3], -tau[g, i, 0], atol=1e-7)
        np.testing.assert_allclose(mom[g, 1:3], tau[g, i, 2:4], atol=1e-7)     # PIP, DIP: no passive torque


@pytest.mark.slow
@FITS
def test_fit_on_the_whole_hand_below_one_degree(generated, tmp_path, cli):
    """The single actuator with the default identification settings (the model file's): every degree of
    freedom of the generated trial within 1 deg RMSE of the smoothed measurement."""
    path, st = generated
    out = tmp_path / "fit"
    r = cli("fit", path, "--model", "whole-hand", "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    hand = load_hand_model("whole-hand")
    assert {c: set(v) for c, v in s["rmse_deg"].items()} == {c.name: set(c.joint_names) for c in hand.chains}
    worst = max(v for c in s["rmse_deg"].values() for v in c.values())
    assert worst < 1.0, s["rmse_deg"]
    sim = pd.read_csv(out / "simulated.csv")
    assert {"thumb_cmc_fe", "tau_thumb_cmc_aa", "index_mcp_aa", "active_little"} <= set(sim.columns)


@pytest.mark.slow
@FITS
def test_fit_strokes_auto_on_the_whole_hand(generated, fast_model, tmp_path, cli):
    """--strokes auto runs on every chain of the whole hand (fast settings: it is the single-actuator fit
    plus the stroke search, which the test above and the seed's stroke tests check for accuracy) and
    reports each chain's stroke count and finite per-joint RMSE."""
    path, _ = generated
    out = tmp_path / "fitauto"
    r = cli("fit", path, "--model", fast_model, "--strokes", "auto", "-o", out, "-q")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    assert set(s["strokes"]) == {"thumb", "index", "middle", "ring", "little"}, s["strokes"]
    assert all(np.isfinite(v) for c in s["rmse_deg"].values() for v in c.values())


@pytest.mark.slow
@FITS
def test_ten_generated_whole_hand_trials_below_one_degree():
    """The acceptance check on ten generated whole-hand trials (0.5 deg noise; about 15 s each on 2 cores):
    every degree of freedom of every trial within 1 deg RMSE of the smoothed measurement, with the default
    identification (``benchmarks/whole_hand_synthetic.py``'s fit, the model file's settings)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from whole_hand_synthetic import fit_one, generate

    hand = load_hand_model("whole-hand")
    trials = generate(hand, 10, seed=20)
    assert len(trials) == 10
    worst = [float(np.nanmax(fit_one(hand, st)[0])) for st in trials]
    assert max(worst) < 1.0, worst


@pytest.mark.slow
@FITS
def test_shared_timing_on_the_whole_hand(generated, tmp_path, cli):
    """``--controller shared-timing`` on the whole hand (issue 23): the thumb shares its time functions with the
    fingers by role (CMC flexion with the MCPs, CMC ab/adduction with the MCP ab/adductions, MCP with the
    PIPs, IP with the DIPs).  Generated hands whose chains share them so (0.5 deg noise) are tracked by 88
    fitted inputs (instead of 120), with the hand's onset searched (the whole hand's ``onset_search =
    "always"``): mean RMSE 0.44 and 0.60 deg, worst joint 0.95 and 1.59 deg (measured at stop 43; the second
    hand's fit ends in a local minimum, cost 438 against 86 when started at the generating parameters at the
    same onset); the hand generated with every chain's own timing is tracked markedly worse (1.13 deg mean:
    the hypothesis can lose)."""
    from handdyn.examples import glove_table, make_whole_hand_trials
    from handdyn.stage1.shared_timing import joint_roles

    hand = load_hand_model("whole-hand")
    roles, _ = joint_roles(hand)
    worst, means = [], []
    for seed in (1, 2):
        st = make_whole_hand_trials(hand, 1, seed=seed, timing_roles=roles, hand_length_mm=HAND_MM)[0]
        assert st.params[0, 4, 0] == st.params[1, 4, 1]          # thumb CMC FE and index MCP: one alpha
        src = tmp_path / f"shared{seed}"
        src.mkdir()
        pd.DataFrame(glove_table(st, seed)).to_csv(src / "glove.csv", index=False, float_format="%.6f")
        (src / "glove.json").write_text(json.dumps({"hand_length_mm": HAND_MM, "subject": "gen"}), encoding="utf-8")
        out = tmp_path / f"st{seed}"
        r = cli("fit", src / "glove.csv", "--model", "whole-hand", "--controller", "shared-timing", "-o", out,
                "-q", "--no-figure")
        assert r.code == 0, r
        s = json.loads((out / "summary.json").read_text())
        assert s["inputs"] == 174 and s["timing_roles"] == ["cmc_fe/mcp", "cmc_aa/mcp_aa", "mcp/pip", "ip/dip"]
        prm = s["params"]
        for f in ("index", "middle", "ring", "little"):
            for a, b in (("cmc_fe", "mcp"), ("cmc_aa", "mcp_aa"), ("mcp", "pip"), ("ip", "dip")):
                for row in ("alpha", "beta"):
                    assert prm["thumb"][row][a] == pytest.approx(prm[f][row][b], rel=1e-12)
        assert len(set(s["onset_s"].values())) == 1
        rm = [v for c in s["rmse_deg"].values() for v in c.values()]
        worst.append(max(rm)); means.append(float(np.mean(rm)))
    out = tmp_path / "own"
    r = cli("fit", generated[0], "--model", "whole-hand", "--controller", "shared-timing", "-o", out, "-q",
            "--no-figure")
    assert r.code == 0, r
    own = float(np.mean([v for c in json.loads((out / "summary.json").read_text())["rmse_deg"].values()
                         for v in c.values()]))
    print("whole-hand shared timing, RMSE deg: shared hands worst", np.round(worst, 3), "mean", np.round(means, 3),
          "; a hand of independent chains mean", round(own, 3))
    assert max(means) < 0.7 and max(worst) < 2.0              # the noise is 0.5 deg
    assert own > 1.5 * max(means)


# ---------------------------------------------------------------------------------------------- real data
@pytest.mark.slow
@pytest.mark.shared_data
@FITS
@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/reach-to-grasp-whole-hand not present")
def test_every_command_on_a_real_23_channel_recording(fast_model, tmp_path, cli):
    path = DATA / "s5_o2-ziptie_r1.csv"
    assert len(pd.read_csv(path, nrows=1).columns) == 24
    for cmd, extra in (("inverse", []), ("forces", []), ("fit", ["--model", str(fast_model)]),
                       ("fit", ["--model", str(fast_model), "--strokes", "auto"])):
        out = tmp_path / f"{cmd}{len(extra)}"
        args = [cmd, path, "--hand-length", "190", "-o", out, "-q"] + (extra or ["--model", "whole-hand"])
        r = cli(*args)
        assert r.code == 0, (cmd, r)
        s = json.loads((out / "summary.json").read_text())
        if cmd == "fit":
            assert set(s["rmse_deg"]) == {"thumb", "index", "middle", "ring", "little"}
            assert all(np.isfinite(v) for c in s["rmse_deg"].values() for v in c.values())
        if cmd == "forces":
            assert list(s["not_computed"]) == ["thumb"]


def test_montecarlo_refuses_a_whole_hand_finger(generated, tmp_path, cli):
    """The probabilistic model's priors are the planar finger's: a whole-hand finger (four joints, the
    finger-abduction network) is refused with one line naming the network, not solved on the wrong joints."""
    path, _ = generated
    r = cli("montecarlo", path, "--model", "whole-hand", "--digit", "index", "--samples", "4", "-o",
            tmp_path / "mc", "-q")
    assert r.code == 2 and "finger-abduction" in r.err and "Traceback" not in r.err, r
