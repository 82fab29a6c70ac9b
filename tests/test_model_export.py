"""Issue 21, items 1-2: the subject-scaled model out as MJCF, URDF and OpenSim .osim, checked with the real
tools (test extras: mujoco, pin, opensim).

1. ``handdyn model export`` writes each format for the seed's planar hand and the whole hand: bodies
   ``<chain>_<segment>``, joints ``<chain>_<joint>`` with their ranges, one torque actuator per degree of
   freedom in MJCF and .osim, the provenance in the file; it never overwrites without ``--force`` and names
   what is wrong with bad options.
2. Round trips: on a trial (the bundled example of each model, smoothed as ``handdyn inverse`` smooths it),
   MuJoCo's ``mj_inverse``, Pinocchio's ``rnea`` and OpenSim's ``InverseDynamicsSolver`` on the exported
   files give the torques of ``handdyn inverse`` to 1e-8 relative (largest difference over the largest
   torque, every frame and joint).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from handdyn.core.inverse import trial_inverse_dynamics
from handdyn.core.io import read_trial
from handdyn.model import load_hand_model

MODELS = {"seed": (None, "example_grasp.csv"), "whole-hand": ("whole-hand", "example_whole_hand.csv")}
REL = 1e-8


def _names(hand):
    return [f"{c.name}_{j.name}" for c in hand.chains for j in c.joints]


@pytest.fixture(scope="module", params=list(MODELS))
def case(request, tmp_path_factory):
    """(model key, Model, exported files by format, ours: (names, q, dq, ddq, tau) each (n, DOF))."""
    model_path, example = MODELS[request.param]
    hand = load_hand_model(model_path)
    trial = read_trial(resources.files("handdyn").joinpath("data", example), layout=hand.layout)
    res = trial_inverse_dynamics(trial, hand)
    kin = res.kin
    assert len(res.digits) == hand.n_chains
    cols = [(i, k) for i, c in enumerate(hand.chains) for k in range(c.n_joints)]
    take = lambda a: np.stack([np.asarray(a)[:, i, k] for i, k in cols], axis=1)
    ours = (_names(hand), take(kin.theta), take(kin.dtheta), take(kin.ddtheta), take(res.tau))
    from handdyn.cli import main  # noqa: F401  (the command below goes through the CLI's registration)
    from handdyn.commands.model import run_export

    folder = tmp_path_factory.mktemp(f"export-{request.param}")
    files = {}
    for fmt, suffix in (("mjcf", ".xml"), ("urdf", ".urdf"), ("osim", ".osim")):
        files[fmt] = run_export(folder / f"hand{suffix}", model_path=model_path,
                                hand_length=trial.hand_length_m * 1e3, hand_breadth=None)
    return request.param, hand, files, ours


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_files_name_every_joint_and_carry_their_provenance(case):
    key, hand, files, (names, *_) = case
    for fmt, path in files.items():
        text = Path(path).read_text()
        assert "written by handdyn" in text and "hand length" in text, fmt
        for n in names:
            assert f'"{n}"' in text, (fmt, n)
        if fmt != "urdf":
            assert text.count("_torque") >= len(names), fmt       # one torque actuator per DOF


def test_mujoco_mj_inverse_gives_our_torques(case):
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo (package mujoco) is not installed")
    _, hand, files, (names, q, dq, ddq, tau) = case
    m = mujoco.MjModel.from_xml_path(str(files["mjcf"]))
    d = mujoco.MjData(m)
    assert m.nu == len(names)
    adr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])
    qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])
    got = np.zeros_like(tau)
    for f in range(q.shape[0]):
        d.qpos[qadr], d.qvel[adr], d.qacc[adr] = q[f], dq[f], ddq[f]
        mujoco.mj_inverse(m, d)
        got[f] = d.qfrc_inverse[adr]
    assert _rel(got, tau) < REL
    # the motors act on their joints with gear 1: ctrl = the joint torque
    trn = np.array([m.actuator_trnid[a, 0] for a in range(m.nu)])
    assert sorted(trn) == sorted(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names)
    np.testing.assert_allclose(m.actuator_gear[:, 0], 1.0)


def test_pinocchio_rnea_gives_our_torques(case):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio (package pin) is not installed")
    _, hand, files, (names, q, dq, ddq, tau) = case
    pm = pin.buildModelFromUrdf(str(files["urdf"]))
    pm.gravity.linear[:] = 0.0          # URDF carries no gravity; Pinocchio's default is 9.81 m/s^2 down z
    pd_ = pm.createData()
    iq = np.array([pm.joints[pm.getJointId(n)].idx_q for n in names])
    iv = np.array([pm.joints[pm.getJointId(n)].idx_v for n in names])
    # limits from the model's ranges
    lo = np.array([np.radians(j.range_deg[0]) for c in hand.chains for j in c.joints])
    np.testing.assert_allclose(pm.lowerPositionLimit[iq], lo, rtol=1e-12)
    got = np.zeros_like(tau)
    for f in range(q.shape[0]):
        x, v, a = (np.zeros(pm.nv) for _ in range(3))
        x[iq], v[iv], a[iv] = q[f], dq[f], ddq[f]
        got[f] = pin.rnea(pm, pd_, x, v, a)[iv]
    assert _rel(got, tau) < REL


def test_opensim_inverse_dynamics_gives_our_torques(case):
    osim = pytest.importorskip("opensim", reason="the PyPI 'opensim' package (test extra) is not installed")
    _, hand, files, (names, q, dq, ddq, tau) = case
    om = osim.Model(str(files["osim"]))
    st = om.initSystem()
    cs = om.getCoordinateSet()
    assert sorted(cs.get(i).getName() for i in range(cs.getSize())) == sorted(names)
    assert om.getActuators().getSize() == len(names)
    # each coordinate's place in the system's mobility vector u
    u_index = {}
    for n in names:
        for m_ in names:
            cs.get(m_).setSpeedValue(st, 0.0)
        cs.get(n).setSpeedValue(st, 1.0)
        u = st.getU()
        u_index[n] = next(k for k in range(u.size()) if u.get(k) == 1.0)
    solver = osim.InverseDynamicsSolver(om)
    frames = np.linspace(0, q.shape[0] - 1, 25).astype(int)      # OpenSim per frame from Python: a subset
    got = np.zeros((frames.size, len(names)))
    for r, f in enumerate(frames):
        for k, n in enumerate(names):
            cs.get(n).setValue(st, float(q[f, k]), False)
            cs.get(n).setSpeedValue(st, float(dq[f, k]))
        om.realizeVelocity(st)
        udot = osim.Vector(len(names), 0.0)
        for k, n in enumerate(names):
            udot.set(u_index[n], float(ddq[f, k]))
        out = solver.solve(st, udot)
        got[r] = [out.get(u_index[n]) for n in names]
    assert _rel(got, tau[frames]) < REL


def test_export_refuses_to_overwrite_and_names_bad_options(cli, tmp_path):
    out = tmp_path / "hand.osim"
    assert cli("model", "export", "--hand-length", "185", "-o", out).code == 0
    r = cli("model", "export", "--hand-length", "185", "-o", out)
    assert r.code != 0 and "exists; use --force" in r.err
    assert cli("model", "export", "--hand-length", "185", "-o", out, "--force").code == 0
    r = cli("model", "export", "--hand-length", "185", "-o", tmp_path / "hand.txt")
    assert r.code != 0 and "suffix" in r.err
    r = cli("model", "export", "-o", tmp_path / "h.xml")
    assert r.code != 0 and "hand length" in r.err
    r = cli("model", "export", "--hand-length", "185", "--gravity", "0,-9.81", "-o", tmp_path / "h.xml")
    assert r.code != 0 and "three numbers" in r.err
    r = cli("model", "export", "--hand-length", "185", "--gravity", "0,0,-9.81", "-o", tmp_path / "h.urdf")
    assert r.code != 0 and "URDF has no gravity" in r.err
    assert not (tmp_path / "h.xml").exists() and not (tmp_path / "h.urdf").exists()


@pytest.mark.parametrize("model_path, example", list(MODELS.values()), ids=list(MODELS))
def test_stage1_fit_runs_inside_mujoco_as_the_actuator_law(model_path, example):
    """A Stage I fit (the bundled example, default identification; the whole hand's thumb and index finger)
    executed by MuJoCo on the exported MJCF
    with the actuator law itself (two affine-gain general actuators per joint, ctrl = the fitted q(t) and
    s(t)): RK4 at 10 us steps, ctrl held over each step at its midpoint value; every chain's trajectory
    within 0.1 deg of ours at every frame (measured: 0.02-0.04 deg, the hold's first-order error)."""
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo (package mujoco) is not installed")
    from mujoco import rollout

    import jax.numpy as jnp

    from handdyn.model.export import hand_to_mjcf, stage1_actuators_mjcf
    from handdyn.stage1.actuator import activations
    from handdyn.stage1.hand import fit_model_hand
    from handdyn.stage1.identify import ActuatorIdentifier, simulate_fit
    from handdyn.stage1.selection import fit_window

    h = 1e-5
    hand = load_hand_model(model_path)
    tr = read_trial(resources.files("handdyn").joinpath("data", example), layout=hand.layout)
    kin, _, _ = fit_window(tr, hand.parameters, "auto", None)
    groups = hand.chain_groups(tr.hand_length_m, tr.hand_breadth_m)
    # the whole hand: the thumb and the index finger (one chain of each kind, the two chain groups; the
    # other fingers are the index's chain with other numbers), to keep the suite's time
    chosen = kin.complete_digits() if model_path is None else [0, 1]
    fits = fit_model_hand(kin, groups, chosen, lambda: ActuatorIdentifier("lm", model=hand.parameters))
    base = hand_to_mjcf(hand, tr.hand_length_m).replace("<option ", f'<option timestep="{h}" integrator="RK4" ')
    worst = {}
    for _, idf in fits:
        cfg, fam = idf.config()
        P, digits = idf.problem_, idf.digits_
        data = P.data(idf.onset_index_[digits], int(cfg["pad_frames"]))
        params = np.asarray(idf.params_[digits])
        ours = np.asarray(simulate_fit(jnp.asarray(params), data, P.dt, n=int(data.theta.shape[1]), family=fam,
                                       n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"])).theta)
        for k, di in enumerate(digits):
            c = hand.chains[di]
            jn = [f"{c.name}_{j.name}" for j in c.joints]
            th0, dth0, the, dthe, T = (np.asarray(getattr(data.boundary, f))[k]
                                       for f in ("theta0", "dtheta0", "theta_end", "dtheta_end", "T"))
            m = mujoco.MjModel.from_xml_string(
                base.replace("</mujoco>", f"<actuator>{stage1_actuators_mjcf(jn, params[k], the, dthe)}</actuator></mujoco>"))
            d = mujoco.MjData(m)
            assert m.nu == 2 * len(jn)
            qa = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in jn]
            va = [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in jn]
            d.qpos[qa], d.qvel[va] = th0, dth0
            spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
            s0 = np.zeros(mujoco.mj_stateSize(m, spec))
            mujoco.mj_getState(m, d, s0, spec)
            nf = int((np.asarray(data.mask)[k] > 0).sum())
            steps = int(round(P.dt / h))
            t_mid = (np.arange((nf - 1) * steps) + 0.5) * h
            q, s = (np.asarray(a) for a in activations(jnp.asarray(t_mid)[:, None], T, jnp.asarray(params[k]), fam))
            ctrl = np.zeros((t_mid.size, m.nu))
            ctrl[:, 0::2], ctrl[:, 1::2] = q, s          # flexor, extensor per joint, in joint order
            state, _ = rollout.rollout(m, d, s0[None], ctrl[None])
            theta = np.concatenate([th0[None], state[0, steps - 1::steps, 1:1 + m.nq][:, qa]])   # time, qpos, ...
            worst[c.name] = float(np.degrees(np.abs(theta - ours[k, :nf])).max())
    assert set(worst) == {hand.chain_names[i] for i in chosen}
    assert max(worst.values()) < 0.1, worst


def test_a_handdyn_mot_plays_on_the_exported_osim(demo_run, tmp_path):
    """The demo's whole-hand ``simulated.mot`` on the exported .osim in OpenSim: every column is a coordinate
    of the model (the names match), and posing the model with the file's angles puts every joint where
    handdyn's forward kinematics puts it (1e-9 m)."""
    osim = pytest.importorskip("opensim", reason="the PyPI 'opensim' package (test extra) is not installed")
    from handdyn.commands.model import run_export
    from handdyn.model.kinematics import chain_points

    _, _, out = demo_run
    hand = load_hand_model("whole-hand")
    fit = out / "whole-hand" / "fit"
    import json

    hl = json.loads((fit / "summary.json").read_text())["input"]["hand_length_mm"]
    model_file = run_export(tmp_path / "hand.osim", model_path="whole-hand", hand_length=hl)
    om = osim.Model(str(model_file))
    st = om.initSystem()
    table = osim.TimeSeriesTable(str(fit / "simulated.mot"))
    labels = list(table.getColumnLabels())
    cs = om.getCoordinateSet()
    assert sorted(labels) == sorted(cs.get(i).getName() for i in range(cs.getSize()))
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    rows = np.linspace(0, table.getNumRows() - 1, 5).astype(int)
    for r in rows:
        row = table.getRowAtIndex(int(r))
        q = {lab: np.radians(row[k]) for k, lab in enumerate(labels)}
        for lab, v in q.items():
            cs.get(lab).setValue(st, float(v), False)
        om.realizePosition(st)
        for i, c in enumerate(hand.chains):
            pts = chain_points(hand, i, [q[f"{c.name}_{j.name}"] for j in c.joints], hl / 1e3)
            for k, sgt in enumerate(c.segments):
                p = om.getBodySet().get(f"{c.name}_{sgt.name}").getPositionInGround(st)
                np.testing.assert_allclose([p.get(0), p.get(1), p.get(2)], pts[k], atol=1e-9)
