"""Issue 26, items 1-2: the passive joint moments in Stage I, the same ones Stage II subtracts (``fit --passive``).

The chains carry the passive MCP cubic of ``[tendons.passive_mcp]`` (``SerialChain.passive``, built by
``Model.chain_groups(passive=...)`` from ``stage2.tendons.chain_passive_coefficients``), so the Stage I
simulation falls under it and the reference torque is the torque besides it (MuJoCo's convention for joint
springs).  Checked here: the passive moments enter inverse and forward dynamics consistently (numpy and JAX
paths); Stage I's chain moments are Stage II's ``passive_torque`` in the network's signs (one model, both
models); the Rosenbrock simulation under them agrees with Radau; a movement the actuator makes against them is
identified again with the complete-moments ceiling and not with the source's; ``fit --passive`` writes net
torques that ``forces --from-fit`` splits back into exactly the actuator's torque and the passive moment.
"""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import handdyn  # noqa: F401  (float64)
from handdyn.core.chain import SerialChain, bias_forces, cubic_moment, cubic_stiffness, inverse_dynamics as rnea
from handdyn.core.chain import passive_moments, passive_stiffness
from handdyn.core.dynamics import forward_dynamics
from handdyn.model import load_hand_model
from handdyn.stage1.config import stage1_config
from handdyn.stage1.simulate import Boundary, simulate
from handdyn.stage2.tendons import chain_passive_coefficients, network_chains, network_inputs, passive_torque
from handdyn.stage2.tendons import tendon_params
from stage1_reference import check_complete_ceiling_needed, reference

DT = 1.0 / 120.0
HL = 0.19


@pytest.fixture(scope="module")
def hands():
    return {"seed": load_hand_model(None), "whole-hand": load_hand_model("whole-hand")}


def _passive_groups(hand):
    return hand.chain_groups(HL, passive=chain_passive_coefficients(hand, range(hand.n_chains)))


def _index_chain(hand) -> SerialChain:
    """The seed hand's index finger (unbatched) with its passive MCP moment."""
    group = _passive_groups(hand)[0]
    return SerialChain(*(None if a is None else np.asarray(a)[0] for a in group.chain))


def test_passive_moments_enter_inverse_and_forward_dynamics(hands):
    rng = np.random.default_rng(11)
    for key, hand in hands.items():
        for g in _passive_groups(hand):
            assert isinstance(g.chain, SerialChain) and g.chain.passive.shape == (len(g.index), len(g.joint_names), 4)
            plain = g.chain._replace(passive=None)
            C, J = len(g.index), len(g.joint_names)
            q, dq, ddq = rng.uniform(-0.2, 1.4, (5, C, J)), rng.normal(size=(5, C, J)), rng.normal(size=(5, C, J))
            tp = passive_moments(q, g.chain)
            for qq in (q, jnp.asarray(q)):                     # the numpy path and the jitted JAX path
                # M q_dd + b = tau + tau_p: the torque besides the passive moment
                np.testing.assert_allclose(rnea(qq, dq, ddq, g.chain), rnea(q, dq, ddq, plain) - tp, rtol=1e-13,
                                           atol=1e-16, err_msg=key)
                np.testing.assert_allclose(bias_forces(qq, dq, g.chain), bias_forces(q, dq, plain) - tp,
                                           rtol=1e-13, atol=1e-16, err_msg=key)
                tau = rng.normal(size=(5, C, J)) * 1e-3
                acc = np.asarray(forward_dynamics(qq, dq, tau, g.chain))
                np.testing.assert_allclose(rnea(q, dq, acc, g.chain), tau, rtol=0, atol=1e-14, err_msg=key)
            # the stiffness is the derivative of the moment
            h = 1e-6
            fd = (cubic_moment(q + h, g.chain.passive) - cubic_moment(q - h, g.chain.passive)) / (2 * h)
            np.testing.assert_allclose(passive_stiffness(q, g.chain), fd, rtol=1e-7, atol=1e-10)
            np.testing.assert_allclose(cubic_stiffness(q, g.chain.passive), fd, rtol=1e-7, atol=1e-10)
    # without passive moments the seed hand keeps its closed form
    assert type(hands["seed"].chain_groups(HL)[0].chain).__name__ == "ChainParams"


def test_stage1_chains_carry_the_passive_moment_stage2_subtracts(hands):
    """One passive model in both stages: the chains' passive moments, taken into the network's axes and
    signs (network_inputs), are Stage II's passive_torque at the same angles.  The whole hand's fingers have
    ab/adduction joints and their own joint order, the seed hand's planar fingers the identity."""
    rng = np.random.default_rng(4)
    for key, hand in hands.items():
        params = tendon_params(hand.parameters)
        digits, _ = network_chains(hand, range(hand.n_chains))
        assert digits, key
        J_max = max(c.n_joints for c in hand.chains)
        theta = rng.uniform(-0.3, 1.5, (7, hand.n_chains, J_max))
        tau_p = np.zeros_like(theta)
        coef = chain_passive_coefficients(hand, range(hand.n_chains))
        assert sorted(coef) == sorted(digits), key
        for i, c in coef.items():
            J = c.shape[0]
            assert np.count_nonzero(np.any(c != 0, axis=1)) == 1, key        # the MCP flexion joint only
            tau_p[:, i, :J] = cubic_moment(theta[:, i, :J], c)
        th_n, tp_n, _ = network_inputs(hand, digits, theta, tau_p)
        names = [hand.chains[i].name for i in digits]
        from handdyn.stage2.tendons import chain_tendon_params
        want = np.asarray(passive_torque(th_n[..., :3], chain_tendon_params(params, names)))
        np.testing.assert_allclose(tp_n[..., :3], want, rtol=1e-14, atol=1e-17, err_msg=key)
        assert np.abs(want[..., 0]).max() > 1e-2                              # 1e-2..1e-1 N m at the MCP


_PARAMS = np.array([[0.3, 0.1, 0.05], [0.05, 0.03, 0.01], [0.01, 5e-3, 1e-3], [5e-3, 2e-3, 1e-3],
                    [10.0, 12.0, 14.0], [5.0, 4.0, 6.0]])     # gains N m/rad, N m s/rad; alpha 1/s; beta
_BOUNDARY = Boundary(np.radians([10.0, 10.0, 5.0]), np.zeros(3), np.radians([60.0, 60.0, 30.0]), np.zeros(3),
                     np.asarray(1.0))


def test_simulation_with_passive_moments_against_radau():
    """ROS34PW2 at the final metrics' 2 steps per frame with the passive MCP moment (stiffness 0.04-0.2 N
    m/rad, 4-20x the source's gain ceiling, in the implicit Jacobian): within 0.03 deg of Radau at rtol 1e-9
    (measured 0.015 deg, at the DIP in the first frames: the spring makes the chain's fastest mode faster; 0.002
    deg without it), converging at third order (0.003 deg at 4 steps per frame), where the passive moment
    moves the finger by degrees."""
    chain = _index_chain(load_hand_model(None))
    n = 121
    sim = simulate(_PARAMS, chain, _BOUNDARY, DT, n)
    fine = simulate(_PARAMS, chain, _BOUNDARY, DT, n, n_sub=4)
    free = simulate(_PARAMS, chain._replace(passive=None), _BOUNDARY, DT, n)
    ref = reference(_PARAMS, chain, _BOUNDARY, n, DT, rtol=1e-9, atol=1e-11)
    assert ref is not None
    err = np.degrees(np.abs(np.asarray(sim.theta) - ref)).max()
    err_fine = np.degrees(np.abs(np.asarray(fine.theta) - ref)).max()
    effect = np.degrees(np.abs(np.asarray(sim.theta) - np.asarray(free.theta))).max()
    assert err < 0.03, err
    assert err_fine < err / 4, (err, err_fine)
    assert effect > 1.0, effect


def test_identifies_a_movement_made_against_the_passive_moment():
    """A movement the actuator makes against the passive MCP moment (MCP gain 0.3 N m/rad) is identified
    again within 0.5 deg with the complete-moments ceiling; the source's 0.01 N m/rad cannot overcome the
    passive stiffness and misses it by several times more."""
    check_complete_ceiling_needed(_PARAMS, _index_chain(load_hand_model(None)), _BOUNDARY, 121, DT)


def test_fit_passive_writes_net_torques_that_forces_split_back(cli, tmp_path, example_csv):
    """``fit --passive``: summary.json records the passive model; tau = actuator + passive moment at the
    simulated angles and tau_star = the free torque at the measured ones, each with tau_passive_* beside;
    Stage II from that fit subtracts the same moment, so its tendon moments balance exactly the actuator's
    torque; --no-passive on such a fit and --passive with another controller are one-line errors."""
    out = tmp_path / "fit"
    r = cli("fit", example_csv, "-o", out, "--passive", "--quiet", "--no-figure")
    assert r.code == 0, r
    s = json.loads((out / "summary.json").read_text())
    rec = s["passive"]
    assert rec["stage1"] is True and rec["joints"] == {d: ["mcp"] for d in ("index", "middle", "ring", "little")}
    assert rec["stage1_gain_max"] == stage1_config().complete_moments.gain_max
    f = pd.read_csv(out / "simulated.csv")
    coef = chain_passive_coefficients(load_hand_model(None), range(4))
    for i, d in enumerate(("index", "middle", "ring", "little")):
        on = f[f"active_{d}"].to_numpy() > 0
        th = np.radians(f[f"{d}_mcp"].to_numpy())
        np.testing.assert_allclose(f[f"tau_passive_{d}_mcp"], cubic_moment(th, coef[i][0]), rtol=1e-8, atol=1e-11)
        assert rec["peak_abs_passive_torque_Nm"][f"{d}_mcp"] == pytest.approx(
            np.abs(f[f"tau_passive_{d}_mcp"]).max(), rel=1e-8)
        assert not any(c.startswith(f"tau_passive_{d}_") and not c.endswith("_mcp") and np.any(f[c] != 0)
                       for c in f.columns)
        assert np.abs(f.loc[on, f"tau_passive_{d}_mcp"]).max() > 1e-2      # the passive MCP moment: 1e-2 N m
    out2 = tmp_path / "forces"
    r = cli("forces", example_csv, "--from-fit", out, "-o", out2, "--quiet", "--no-figure")
    assert r.code == 0, r
    summ = json.loads((out2 / "summary.json").read_text())
    assert summ["settings"]["passive_in_stage1"] is True and summ["settings"]["passive_mcp_torque"] is True
    F, arms = pd.read_csv(out2 / "forces.csv"), pd.read_csv(out2 / "moment_arms.csv")
    assert (F["status"] == "optimal").all()
    sim = f.set_index("time")
    for j in ("mcp", "pip", "dip"):
        cols = [c for c in arms.columns if c.startswith("index_") and c.endswith(f"_{j}")]
        moment = sum(arms[c].to_numpy() * F[c[:-len(j) - 1]].to_numpy() for c in cols)
        actuator = (sim[f"tau_index_{j}"] - sim[f"tau_passive_index_{j}"]).reindex(F["time"]).to_numpy()
        np.testing.assert_allclose(moment, actuator, rtol=1e-6, atol=1e-6 * np.abs(actuator).max(), err_msg=j)
    # the library call is the command's fit
    import handdyn as hd
    hf = hd.fit(hd.read_trial(example_csv), passive=True)
    for i, d in enumerate(("index", "middle", "ring", "little")):
        np.testing.assert_allclose(hf.rmse_deg_[i], [s["rmse_deg"][d][j] for j in ("mcp", "pip", "dip")],
                                   rtol=1e-9)
    r = cli("forces", example_csv, "--from-fit", out, "-o", tmp_path / "f2", "--no-passive")
    assert r.code == 2 and "leave out --no-passive" in r.err and "Traceback" not in r.err
    folder = tmp_path / "trials"
    folder.mkdir()
    (folder / "a.csv").write_bytes(example_csv.read_bytes())
    r = cli("fit", folder, "-o", tmp_path / "f3", "--passive", "--controller", "minjerk", "--inputs", "2")
    assert r.code == 2 and "--passive needs torques" in r.err and "Traceback" not in r.err
    assert not (tmp_path / "f2").exists() and not (tmp_path / "f3").exists()


def _passive_columns_match(sim: pd.DataFrame, chains=("index", "middle", "ring", "little")) -> None:
    """tau_passive_* of a simulated.csv: the model's MCP cubic at the simulated angles, nothing elsewhere."""
    coef = chain_passive_coefficients(load_hand_model(None), range(4))
    for i, d in enumerate(chains):
        th = np.radians(sim[f"{d}_mcp"].to_numpy())
        np.testing.assert_allclose(sim[f"tau_passive_{d}_mcp"], cubic_moment(th, coef[i][0]), rtol=1e-8, atol=1e-11)
        assert np.all(sim[f"tau_passive_{d}_pip"] == 0) and np.all(sim[f"tau_passive_{d}_dip"] == 0)


def test_shared_timing_fit_under_the_passive_moment(cli, tmp_path, example_csv):
    """``fit --controller shared-timing --passive``: the hand is simulated under the passive MCP moment with
    the complete-moments gain ceiling (recorded), its net torques carry tau_passive_*, its angles are not the
    free fit's, and Stage II from it subtracts the same moment (refusing --no-passive)."""
    from conftest import FAST_LM_TOML

    (tmp_path / "fast.toml").write_text(FAST_LM_TOML)
    outs = {}
    for name, extra in (("free", []), ("passive", ["--passive"])):
        outs[name] = tmp_path / name
        r = cli("fit", example_csv, "-o", outs[name], "--controller", "shared-timing", "--model",
                tmp_path / "fast.toml", "--quiet", *extra)
        assert r.code == 0, r
    s = json.loads((outs["passive"] / "summary.json").read_text())
    ceiling = stage1_config().complete_moments.gain_max
    assert s["passive"]["stage1"] is True and s["gravity"]["stage1_gain_max"] == ceiling
    # the record describes the columns this controller writes (no tau_star)
    assert "tau_passive_" in s["passive"]["torques"] and "tau_star" not in s["passive"]["torques"]
    assert json.loads((outs["free"] / "summary.json").read_text())["gravity"]["stage1_gain_max"] == \
        stage1_config().gain_max
    gains = [s["params"][d][g][j] for d in s["params"] for g in ("kp_flex", "kp_ext", "kd_flex", "kd_ext")
             for j in ("mcp", "pip", "dip")]
    assert max(gains) <= ceiling * (1 + 1e-9) and max(gains) > stage1_config().gain_max   # it needs the room
    sim, free = pd.read_csv(outs["passive"] / "simulated.csv"), pd.read_csv(outs["free"] / "simulated.csv")
    _passive_columns_match(sim)
    assert not any(c.startswith("tau_passive_") for c in free.columns)
    assert np.max(np.abs(sim["index_mcp"] - free["index_mcp"])) > 0.1       # deg: the moment moves the finger
    r = cli("forces", example_csv, "--from-fit", outs["passive"], "-o", tmp_path / "forces", "--quiet",
            "--no-figure")
    assert r.code == 0, r
    assert json.loads((tmp_path / "forces" / "summary.json").read_text())["settings"]["passive_in_stage1"] is True
    r = cli("forces", example_csv, "--from-fit", outs["passive"], "-o", tmp_path / "f2", "--no-passive")
    assert r.code == 2 and "leave out --no-passive" in r.err


@pytest.mark.slow
def test_learned_central_controller_under_the_passive_moment(tmp_path):
    """A folder run of ``--controller learned --passive``: full fits, maps and k-input fits under the passive
    moment (the summary records it and the ceiling); the single-trial fit with the folder's map writes the
    net torques with tau_passive_*."""
    from conftest import FAST_LM_TOML

    from generated_models import synthetic_trial_folder
    from handdyn.commands.fit import run_fit

    (tmp_path / "fast.toml").write_text(FAST_LM_TOML)
    src = synthetic_trial_folder(tmp_path / "trials", 3)
    out = tmp_path / "out"
    run_fit(src, out, cut="none", controller="learned", inputs=1, model_path=tmp_path / "fast.toml", passive=True)
    summ = json.loads((out / "summary.json").read_text())
    ceiling = stage1_config().complete_moments.gain_max
    assert summ["settings"]["passive"]["stage1"] is True and summ["settings"]["gravity"]["stage1_gain_max"] == ceiling
    assert summ["central"]["n_trials"] == 3 and summ["central"]["digit_trials_not_finite"] == 0
    one = tmp_path / "one"
    f = sorted(src.glob("*.csv"))[0]
    run_fit(f, one, cut="none", controller="learned", inputs=1, map_path=out / "controller.json",
            model_path=tmp_path / "fast.toml", passive=True)
    s1 = json.loads((one / "summary.json").read_text())
    assert s1["passive"]["stage1"] is True and s1["gravity"]["stage1_gain_max"] == ceiling
    assert all(np.isfinite(v) for d in s1["rmse_deg"].values() for v in d.values())
    _passive_columns_match(pd.read_csv(one / "simulated.csv"))
