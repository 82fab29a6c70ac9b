"""Issue 26, item 2: Stage I on the complete moments under gravity (``handdyn fit --gravity``).

The chains carry the hand's gravity in their own base frames (``SerialChain.gravity``, built by
``Model.chain_groups(gravity=...)``), so that every dynamics function and the Stage I simulation fall under
it.  Checked here: the carried gravity adds exactly the generalized gravity torques of the exported (placed)
chains; it is the same as passing the vector; the Rosenbrock simulation under gravity agrees with a
tight-tolerance Radau reference; a movement made by the actuator under gravity is identified again with the
complete-moments gain ceiling and not with the source's; ``fit --gravity`` compensated leaves the fit as it
is and adds the weight to its torques, which ``forces --from-fit`` then balances.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import handdyn  # noqa: F401  (float64)
from handdyn.core.chain import SerialChain, bias_forces, inverse_dynamics as rnea, potential_energy
from handdyn.core.dynamics import inverse_dynamics
from handdyn.core.gravity import ORIENTATIONS, gravity_torques
from handdyn.model import load_hand_model
from handdyn.stage1.config import stage1_config
from handdyn.stage1.identify import ActuatorIdentifier
from handdyn.stage1.simulate import Boundary, simulate
from stage1_reference import check_complete_ceiling_needed, reference

PALM_DOWN = np.asarray(ORIENTATIONS["palm-down"])
DT = 1.0 / 120.0
HL = 0.19


@pytest.fixture(scope="module")
def hands():
    return {"seed": load_hand_model(None), "whole-hand": load_hand_model("whole-hand")}


def _index_chain(hand, gravity=PALM_DOWN) -> SerialChain:
    """The seed hand's index finger (unbatched) as a serial chain under ``gravity`` (hand frame)."""
    (group,) = hand.chain_groups(HL, gravity=gravity)
    return SerialChain(*(None if a is None else np.asarray(a)[0] for a in group.chain))


def test_chain_groups_carry_the_hands_gravity_in_each_base_frame(hands):
    rng = np.random.default_rng(3)
    for key, hand in hands.items():
        free, heavy = hand.chain_groups(HL), hand.chain_groups(HL, gravity=PALM_DOWN)
        assert [g.index for g in heavy] == [g.index for g in free]
        J_max = max(c.n_joints for c in hand.chains)
        for g0, g1 in zip(free, heavy):
            assert isinstance(g1.chain, SerialChain) and g1.chain.gravity.shape == (len(g1.index), 3)
            np.testing.assert_allclose(np.linalg.norm(g1.chain.gravity, axis=-1), np.linalg.norm(PALM_DOWN))
            C, J = len(g1.index), len(g1.joint_names)
            th, w, a = rng.uniform(0, 1.2, (6, C, J)), rng.normal(size=(6, C, J)), rng.normal(size=(6, C, J))
            full = np.zeros((6, hand.n_chains, J_max))
            full[:, list(g1.index), :J] = th
            tg = gravity_torques(hand, full, g1.index, PALM_DOWN, HL)[:, list(g1.index), :J]
            assert np.abs(tg).max() > 1e-3, key              # a finger's weight on a few cm: 1e-3..1e-2 N m
            diff = inverse_dynamics(th, w, a, g1.chain) - inverse_dynamics(th, w, a, g0.chain)
            np.testing.assert_allclose(diff, tg, rtol=0, atol=1e-12 * np.abs(tg).max(), err_msg=key)
    # without gravity the groups are the seed's closed form, unchanged
    assert type(hands["seed"].chain_groups(HL, gravity=None)[0].chain).__name__ == "ChainParams"


def test_carried_gravity_is_the_gravity_argument():
    chain = _index_chain(load_hand_model(None))
    plain = chain._replace(gravity=None)
    rng = np.random.default_rng(5)
    q, dq, ddq = rng.uniform(0, 1, (4, 3)), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    g = chain.gravity
    for xp_q in (q, jnp.asarray(q)):          # the numpy path and the jitted JAX path
        np.testing.assert_allclose(rnea(xp_q, dq, ddq, chain), rnea(xp_q, dq, ddq, plain, g), rtol=1e-14, atol=1e-18)
        np.testing.assert_allclose(bias_forces(xp_q, dq, chain), bias_forces(xp_q, dq, plain, g), rtol=1e-14,
                                   atol=1e-18)
        np.testing.assert_allclose(potential_energy(xp_q, chain), potential_energy(xp_q, plain, g), rtol=1e-14)
    # an explicit argument overrides the chain's own: zero gravity gives the free torques
    np.testing.assert_allclose(rnea(q, dq, ddq, chain, np.zeros(3)), rnea(q, dq, ddq, plain), rtol=1e-14,
                               atol=1e-18)
    # g(q) = dU/dq with the carried gravity
    grad = jax.grad(lambda x: potential_energy(x, chain))(jnp.asarray(q[0]))
    np.testing.assert_allclose(grad, bias_forces(q[0], np.zeros(3), chain), rtol=1e-10)


_PARAMS = np.array([[0.3, 0.1, 0.05], [0.05, 0.03, 0.01], [0.01, 5e-3, 1e-3], [5e-3, 2e-3, 1e-3],
                    [10.0, 12.0, 14.0], [5.0, 4.0, 6.0]])     # gains N m/rad, N m s/rad; alpha 1/s; beta
_BOUNDARY = Boundary(np.radians([10.0, 10.0, 5.0]), np.zeros(3), np.radians([50.0, 60.0, 30.0]), np.zeros(3),
                     np.asarray(1.0))


def test_simulation_under_gravity_against_radau():
    """ROS34PW2 at the identification's steps under gravity: within 0.01 deg of Radau at rtol 1e-9; the
    weight moves the finger by degrees, so the check sees it."""
    chain = _index_chain(load_hand_model(None))
    n = 121
    sim = simulate(_PARAMS, chain, _BOUNDARY, DT, n)
    free = simulate(_PARAMS, chain._replace(gravity=None), _BOUNDARY, DT, n)
    ref = reference(_PARAMS, chain, _BOUNDARY, n, DT, rtol=1e-9, atol=1e-11)
    assert ref is not None
    err = np.degrees(np.abs(np.asarray(sim.theta) - ref)).max()
    effect = np.degrees(np.abs(np.asarray(sim.theta) - np.asarray(free.theta))).max()
    assert err < 0.01, err
    assert effect > 1.0, effect


def test_actuator_mode_identifies_a_movement_made_under_gravity():
    """A movement the actuator makes under gravity (palm down; MCP gain 0.3 N m/rad, above the source's
    ceiling) is identified again to within 0.5 deg with the complete-moments ceiling; the source's ceiling
    cannot hold the finger against its weight and misses it by several times more."""
    check_complete_ceiling_needed(_PARAMS, _index_chain(load_hand_model(None)), _BOUNDARY, 121, DT)


def test_fit_compensated_adds_the_weight_and_forces_balance_it(cli, tmp_path, example_csv):
    """Compensated (the default control): the identified actuator is the free-motion fit, bit for bit; the
    written torques add the segments' weight at the simulated posture; Stage II from that fit balances the
    complete torque and records the fit's gravity."""
    outs = {}
    for setting in ("none", "palm-down"):
        outs[setting] = tmp_path / f"fit-{setting}"
        r = cli("fit", example_csv, "-o", outs[setting], "--gravity", setting, "--quiet", "--no-figure")
        assert r.code == 0, r
    s0, s1 = (json.loads((outs[k] / "summary.json").read_text()) for k in ("none", "palm-down"))
    assert s0["gravity"]["setting"] == "none" and s0["gravity"]["control"] is None
    assert s1["gravity"]["setting"] == "palm-down" and s1["gravity"]["control"] == "compensated"
    assert s1["rmse_deg"] == s0["rmse_deg"] and s1["torque_nmse"] == s0["torque_nmse"]
    f0, f1 = (pd.read_csv(outs[k] / "simulated.csv") for k in ("none", "palm-down"))
    hand = load_hand_model(None)
    lab = [(i, d, k, j) for i, d in enumerate(("index", "middle", "ring", "little"))
           for k, j in enumerate(("mcp", "pip", "dip"))]
    theta = np.zeros((len(f1), 4, 3))
    for i, d, k, j in lab:
        theta[:, i, k] = np.radians(f1[f"{d}_{j}"])
    g = gravity_torques(hand, theta, range(4), PALM_DOWN, s1["input"]["hand_length_mm"] / 1e3)
    for i, d, k, j in lab:
        c = f"{d}_{j}"
        # the angles come back from the CSV at its 10 significant digits
        np.testing.assert_allclose(f1[f"tau_gravity_{c}"], g[:, i, k], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(f1[f"tau_{c}"], f0[f"tau_{c}"] + f1[f"tau_gravity_{c}"], rtol=0,
                                   atol=1e-9 * np.abs(f1[f"tau_{c}"]).max())   # 10 digits each
        assert s1["gravity"]["peak_abs_gravity_torque_Nm"][c] == pytest.approx(np.abs(g[:, i, k]).max())
    assert np.abs(f1["tau_gravity_index_mcp"]).max() > 10 * np.abs(f0["tau_index_mcp"]).max()
    out = tmp_path / "forces"
    r = cli("forces", example_csv, "--from-fit", outs["palm-down"], "-o", out, "--no-passive", "--quiet",
            "--no-figure")
    assert r.code == 0, r
    summ = json.loads((out / "summary.json").read_text())
    assert summ["settings"]["gravity"]["setting"] == "palm-down"
    assert summ["settings"]["gravity"]["control"] == "compensated"
    F, arms = pd.read_csv(out / "forces.csv"), pd.read_csv(out / "moment_arms.csv")
    for j in ("mcp", "pip", "dip"):
        cols = [c for c in arms.columns if c.startswith("index_") and c.endswith(f"_{j}")]
        moment = sum(arms[c].to_numpy() * F[c[:-len(j) - 1]].to_numpy() for c in cols)
        tau = f1.set_index("time")[f"tau_index_{j}"].reindex(F["time"]).to_numpy()
        np.testing.assert_allclose(moment, tau, rtol=1e-6, atol=1e-6 * np.abs(tau).max(), err_msg=j)
    r = cli("forces", example_csv, "--from-fit", outs["palm-down"], "-o", tmp_path / "ff", "--gravity", "palm-up")
    assert r.code == 2 and "carry the fit's own gravity" in r.err and "Traceback" not in r.err


def test_fit_names_gravity_settings_it_cannot_use(cli, tmp_path, example_csv):
    r = cli("fit", tmp_path, "-o", tmp_path / "e", "--gravity", "palm-down", "--controller", "minjerk",
            "--inputs", "4")
    assert r.code == 2 and "the kinematic baseline (--controller minjerk) has none" in r.err
    r = cli("fit", example_csv, "-o", tmp_path / "b", "--gravity", "palm-down", "--gravity-control", "muscles")
    assert r.code == 2 and "--gravity-control must be one of compensated, actuator" in r.err
    r = cli("fit", example_csv, "-o", tmp_path / "c", "--gravity", "sideways")
    assert r.code == 2 and "--gravity: 'sideways'" in r.err
    r = cli("fit", example_csv, "-o", tmp_path / "d", "--gravity-control", "actuator")
    assert r.code == 2 and "--gravity-control says how the weight is held: it needs --gravity" in r.err
    assert not any((tmp_path / k).exists() for k in "bcde")


def test_gain_ceiling_below_the_models_floor_is_named():
    """A model whose free-motion fits raise gain_min above the complete-moments ceiling stays loadable;
    the ceiling is checked where a fit uses it."""
    from handdyn.core.parameters import load_model
    from handdyn.errors import InputError

    model = load_model(overrides={"stage1": {"gain_min": 2.0, "gain_max": 100.0}})
    assert stage1_config(model).complete_moments.gain_max == 1.0
    with pytest.raises(InputError, match="gain_max 1.0 must exceed the model's gain_min 2.0"):
        ActuatorIdentifier(model=model, gain_max=stage1_config(model).complete_moments.gain_max).config()


def test_shared_timing_compensated_adds_the_weight(cli, tmp_path, example_csv):
    """The hand-as-a-whole controllers take compensated gravity too (here shared timing): the fit is the
    free one (same RMSE and NMSE), simulated.csv's torques gain the weight at the simulated angles, from the
    start (before a chain's onset the controller holds its posture), with tau_gravity_* beside them."""
    outs = {}
    for setting in ("none", "palm-down"):
        outs[setting] = tmp_path / f"st-{setting}"
        r = cli("fit", example_csv, "-o", outs[setting], "--controller", "shared-timing", "--gravity", setting,
                "--quiet")
        assert r.code == 0, r
    s0, s1 = (json.loads((outs[k] / "summary.json").read_text()) for k in ("none", "palm-down"))
    assert s1["gravity"]["setting"] == "palm-down" and s1["gravity"]["control"] == "compensated"
    assert s1["rmse_deg"] == s0["rmse_deg"] and s1["torque_nmse"] == s0["torque_nmse"]
    f0, f1 = (pd.read_csv(outs[k] / "simulated.csv") for k in ("none", "palm-down"))
    hand = load_hand_model(None)
    theta = np.zeros((len(f1), 4, 3))
    digits = ("index", "middle", "ring", "little")
    for i, d in enumerate(digits):
        for k, j in enumerate(("mcp", "pip", "dip")):
            theta[:, i, k] = np.radians(f1[f"{d}_{j}"])
    g = gravity_torques(hand, theta, range(4), PALM_DOWN, s1["input"]["hand_length_mm"] / 1e3)
    for i, d in enumerate(digits):
        for k, j in enumerate(("mcp", "pip", "dip")):
            c = f"{d}_{j}"
            np.testing.assert_allclose(f1[f"tau_gravity_{c}"], g[:, i, k], rtol=1e-8, atol=1e-12)
            np.testing.assert_allclose(f1[f"tau_{c}"], f0[f"tau_{c}"] + f1[f"tau_gravity_{c}"], rtol=0,
                                       atol=1e-9 * np.abs(f1[f"tau_{c}"]).max())
    assert "tau_gravity_index_mcp" not in f0
    assert np.abs(f1["tau_gravity_index_mcp"].iloc[0]) > 1e-3          # held before the onset


def test_shared_timing_with_the_actuator_holding_the_weight(cli, tmp_path, example_csv):
    """``--gravity-control actuator`` with a hand-as-a-whole controller (here shared timing): the chains are
    simulated under gravity and the actuator tracks the complete torque with the complete-moments ceiling,
    so the fit is not the free one; simulated.csv's torques are the actuator's alone (the weight is not
    added on top), with tau_gravity_* beside them."""
    outs = {}
    for name, extra in (("free", []), ("actuator", ["--gravity", "palm-down", "--gravity-control", "actuator"])):
        outs[name] = tmp_path / name
        r = cli("fit", example_csv, "-o", outs[name], "--controller", "shared-timing", "--quiet", *extra)
        assert r.code == 0, r
    s0, s1 = (json.loads((outs[k] / "summary.json").read_text()) for k in ("free", "actuator"))
    ceiling = stage1_config(load_hand_model(None).parameters).complete_moments.gain_max
    assert s1["gravity"]["control"] == "actuator" and s1["gravity"]["stage1_gain_max"] == ceiling
    assert s0["gravity"]["stage1_gain_max"] < ceiling
    r0, r1 = (np.array([[v for v in d.values()] for d in s["rmse_deg"].values()]) for s in (s0, s1))
    # the weight is in the simulation: as with the full controller, the source's actuator cannot hold it
    # (no holding term), and the angles miss by degrees where the free fit tracks within a fraction of one
    # (the higher ceiling alone would not make the fit worse)
    assert np.all(np.isfinite(r1)) and np.median(r1) > 5 * np.median(r0)
    f0, f1 = (pd.read_csv(outs[k] / "simulated.csv") for k in ("free", "actuator"))
    c = "index_mcp"
    assert f"tau_gravity_{c}" in f1 and np.max(np.abs(f1[f"tau_gravity_{c}"])) > 1e-3
    # the actuator's own torque holds the weight: it is not the free torque plus the weight
    assert not np.allclose(f1[f"tau_{c}"], f0[f"tau_{c}"] + f1[f"tau_gravity_{c}"], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_central_controller_with_the_actuator_holding_the_weight(tmp_path):
    """A folder run of ``--controller central --gravity palm-down --gravity-control actuator``: full fits,
    map and k-input fits under gravity with the complete-moments ceiling (recorded); the single-trial fit
    with the folder's map writes the actuator's torques with tau_gravity_* beside them."""
    from conftest import FAST_LM_TOML

    from generated_models import synthetic_trial_folder
    from handdyn.commands.fit import run_fit

    (tmp_path / "fast.toml").write_text(FAST_LM_TOML)
    src = synthetic_trial_folder(tmp_path / "trials", 3)
    kw = dict(cut="none", controller="central", inputs=1, model_path=tmp_path / "fast.toml", gravity="palm-down",
              gravity_control="actuator")
    run_fit(src, tmp_path / "out", **kw)
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())
    ceiling = stage1_config().complete_moments.gain_max
    g = summ["settings"]["gravity"]
    assert g["control"] == "actuator" and g["stage1_gain_max"] == ceiling
    assert summ["central"]["n_trials"] == 3 and summ["central"]["digit_trials_not_finite"] == 0
    f = sorted(src.glob("*.csv"))[0]
    run_fit(f, tmp_path / "one", map_path=tmp_path / "out" / "controller.json", **kw)
    s1 = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert s1["gravity"]["control"] == "actuator" and s1["gravity"]["stage1_gain_max"] == ceiling
    assert all(np.isfinite(v) for d in s1["rmse_deg"].values() for v in d.values())
    sim = pd.read_csv(tmp_path / "one" / "simulated.csv")
    assert any(c.startswith("tau_gravity_") for c in sim.columns)
