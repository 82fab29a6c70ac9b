"""Stage I and the dynamics on any serial chain, not only the seed hand's planar 3-joint digits (issue 19,
items 2 and 3).

1. The dispatch layer :mod:`handdyn.core.dynamics` gives the same inverse dynamics, mass matrix and bias
   for the seed digits whether the chain is the closed form (:class:`ChainParams`) or the generic
   :class:`SerialChain` built from it (:func:`planar_chain`), to 1e-12 relative.
2. The production forward simulation (ROS34PW2) of the seed digits through the generic path equals the
   closed-form path to 1e-9 rad.
3. Generated chains built directly as :class:`SerialChain` -- planar with 2 and with 4 joints, and a 3-D
   chain whose base is a 2-axis joint (two joints at one origin with orthogonal axes) followed by two
   hinges -- are driven by known actuator parameters from rest (the production simulator); the simulated
   angles are the measurement, tau* its inverse dynamics through the same chain (inside
   :meth:`ActuatorIdentifier.fit_arrays`), and the production LM identification recovers the movement
   with an RMSE below 0.5 deg at every joint.
   A fourth, 3-D chain (2-axis base, offset origins, non-parallel axes) is declared as model-file text and
   built by handdyn.model.
4. The central controller's map takes its size from the hands it is given (6 x D x J, not 72).

Kept fast: 0.5 s movements, a 4 x 4 equation-error grid, 2 LM starts of 10 iterations, no onset search;
the two 4-joint chains share one set of compiled kernels (same shapes).
"""

import jax
import numpy as np
import pytest

import handdyn  # noqa: F401  (configures JAX: float64)
from handdyn.core import dynamics
from handdyn.core.anthropometry import hand_segments
from handdyn.core.chain import SerialChain, planar_chain
from handdyn.core.dynamics import ChainParams
from handdyn.core.parameters import load_model
from handdyn.stage1.central import CentralMap
from handdyn.stage1.identify import ActuatorIdentifier, closed_loop_starts
from handdyn.stage1.problem import FitData
from handdyn.stage1.simulate import Boundary, rk4_replay, simulate

from generated_models import DISABLE_SEED, SPATIAL_LIGHT, actuator_movement, batch_chain, planar_serial as _planar

DT = 1.0 / 120.0
T_MOVE = 0.5


@pytest.fixture(scope="module")
def seed_chain():
    return ChainParams.from_segments(hand_segments(load_model(), 0.19))


@pytest.fixture(scope="module")
def fast_model():
    # small grids, few starts and iterations, no onset search: the point is the generic pipeline, not the
    # last 0.01 deg (the seed hand's own tests use the defaults)
    return load_model(overrides={"stage1": {
        "pad_frames": 8,
        "lm": {"grid_alpha": 4, "grid_beta": 4, "n_starts": 2, "iterations": 10, "equation_error_candidates": 2},
        "gps": {"max_onset_moves": 0}}})


def _state(rng, shape):
    q = rng.uniform(-0.3, 1.4, shape)
    return q, rng.normal(0, 3.0, shape), rng.normal(0, 40.0, shape)


# ------------------------------------------------------------------------------------- the dispatch layer
def test_generic_dynamics_equal_closed_form_on_seed_digits(seed_chain):
    rng = np.random.default_rng(0)
    q, dq, ddq = _state(rng, (50, 4, 3))
    gen = jax.tree.map(np.asarray, planar_chain(seed_chain))     # numpy fields: numpy results
    assert dynamics.n_joints(gen) == dynamics.n_joints(seed_chain) == 3
    closed = dynamics.inverse_dynamics(q, dq, ddq, seed_chain)
    generic = dynamics.inverse_dynamics(q, dq, ddq, gen)
    assert isinstance(closed, np.ndarray) and isinstance(generic, np.ndarray)   # numpy in, numpy out
    scale = np.abs(closed).max()
    np.testing.assert_allclose(generic, closed, rtol=0, atol=1e-12 * scale)
    m_c, m_g = dynamics.mass_matrix(q, seed_chain), dynamics.mass_matrix(q, gen)
    np.testing.assert_allclose(m_g, m_c, rtol=0, atol=1e-12 * np.abs(m_c).max())
    v_c, v_g = dynamics.bias(q, dq, seed_chain), dynamics.bias(q, dq, gen)
    np.testing.assert_allclose(v_g, v_c, rtol=0, atol=1e-12 * np.abs(v_c).max())
    mm, vv = dynamics.mass_and_bias(q, dq, gen)
    np.testing.assert_allclose(mm, m_g, rtol=0, atol=1e-15 * np.abs(m_c).max())
    np.testing.assert_allclose(vv, v_g, rtol=0, atol=1e-15 * np.abs(v_c).max())
    # the n x n solve (Cholesky) agrees with the 3x3 cofactor solve
    rhs = rng.normal(size=(50, 4, 3))
    x3 = dynamics.solve(m_c, rhs)
    m4 = np.zeros((50, 4, 4, 4)); m4[..., :3, :3] = m_c; m4[..., 3, 3] = 1.0
    x4 = dynamics.solve(m4, np.concatenate([rhs, np.ones((50, 4, 1))], axis=-1))
    np.testing.assert_allclose(x4[..., :3], x3, rtol=1e-9, atol=0)


def test_forward_simulation_generic_equals_closed_form(seed_chain):
    """The production simulator on the seed digits, closed form against planar_chain (generic path)."""
    th0 = np.radians(np.full((4, 3), 10.0))
    the = th0 + np.radians(np.array([45.0, 45.0, 27.0]))[None]
    z = np.zeros((4, 3))
    bd = Boundary(th0, z, the, z, np.full(4, T_MOVE))
    nominal = FitData(None, None, None, None, bd, seed_chain, None, None, None)
    params = closed_loop_starts(nominal, omegas=(10.0,), zetas=(1.4,), alphas=(12.0,))[:, 0]     # (4, 6, 3)
    n = int(round(T_MOVE / DT)) + 1
    a = simulate(params, seed_chain, bd, DT, n)
    b = simulate(params, planar_chain(seed_chain), bd, DT, n)
    assert np.degrees(np.ptp(np.asarray(a.theta), axis=-2)).min() > 10        # a real movement
    np.testing.assert_allclose(np.asarray(b.theta), np.asarray(a.theta), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=0,
                               atol=1e-9 * np.abs(np.asarray(a.tau)).max())
    # the open-loop replay of the simulated torque, both paths
    ra = rk4_replay(a.tau[0], seed_chain.digit(0), th0[0], z[0], DT)
    rb = rk4_replay(a.tau[0], planar_chain(seed_chain.digit(0)), th0[0], z[0], DT)
    np.testing.assert_allclose(np.asarray(rb), np.asarray(ra), rtol=0, atol=1e-9)


# -------------------------------------------------------------------------------------- generated chains
def _spatial() -> SerialChain:
    """A 3-D chain of 4 joints: a 2-axis base (flexion about -z, then abduction about +y at the same origin,
    through a light virtual segment) followed by two flexion hinges; full (non-diagonal) inertia tensors."""
    # joint k sits near the distal end of segment k - 1 (small offsets: the axes need not intersect)
    origin = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.03, 0.002, 0], [0.024, 0, -0.001]])
    axis = np.array([[0.0, 0, -1], [0.0, 1, 0], [0.0, 0.1, -1], [0.0, 0, -1]])
    mass = np.array([1e-4, 0.006, 0.004, 0.0025])
    com = np.array([[0.0, 0, 0], [0.0135, 0.001, 0], [0.011, 0, 0.0005], [0.0085, 0, 0]])
    lengths = np.array([0.005, 0.03, 0.024, 0.019])
    inertia = []
    rng = np.random.default_rng(3)
    for m, l in zip(mass, lengths):
        i = m * l**2 / 12
        base = np.diag([0.15 * i, i, 1.05 * i])
        q, _ = np.linalg.qr(np.eye(3) + 0.2 * rng.normal(size=(3, 3)))
        inertia.append(q @ base @ q.T)
    return SerialChain(origin, axis, mass, com, np.stack(inertia))


# a 3-D chain declared as model-file text (handdyn.model): the path a user's own model takes
MODEL_FILE_CHAIN = DISABLE_SEED + SPATIAL_LIGHT


def _from_model_file() -> SerialChain:
    import tempfile
    from pathlib import Path

    from handdyn.model import load_hand_model

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "model.toml"
        p.write_text(MODEL_FILE_CHAIN, encoding="utf-8")
        m = load_hand_model(p)
    assert m.chain_names == ("thumbish",) and not m.is_planar()
    return m.serial_chain("thumbish", 0.18)


CHAINS = {
    "planar2": (lambda: _planar(2), (40.0, 30.0), ("mcp", "pip")),
    "model_file4": (_from_model_file, (12.0, 40.0, 35.0, 20.0), ("abd", "flex", "mid", "tip")),
    "planar4": (lambda: _planar(4), (35.0, 35.0, 25.0, 15.0), ("j0", "j1", "j2", "j3")),
    "spatial4": (_spatial, (40.0, 12.0, 35.0, 20.0), ("flex", "abd", "pip", "dip")),
}


@pytest.mark.parametrize("name", list(CHAINS))
def test_lm_identification_recovers_movement_of_any_chain(name, fast_model):
    build, flex, joints = CHAINS[name]
    chain = build()
    J = dynamics.n_joints(chain)
    p_true, th, dth, ddth = actuator_movement(chain, flex, len(name), T_MOVE, DT)
    idf = ActuatorIdentifier("lm", model=fast_model, detect_onset=False).fit_arrays(
        th, dth, ddth, batch_chain(chain), DT, names=[name], joint_names=joints)
    f = idf.result_.digits[name]
    assert idf.params_.shape == (1, 6, J) and f.params.shape == (6, J) and f.rmse_deg.shape == (J,)
    assert f.param_cv.shape == (6, J) and f.joints == joints
    assert set(f.as_dict()["rmse_deg"]) == set(joints)
    print(f"\n{name}: RMSE {np.round(f.rmse_deg, 4)} deg, torque NMSE {np.round(f.torque_nmse, 5)}")
    assert np.all(f.rmse_deg < 0.5), (name, f.rmse_deg, f.torque_nmse)
    assert np.all(f.torque_nmse < 0.1), (name, f.torque_nmse)
    # the identified parameters reproduce the measurement in an independent simulation
    bd = Boundary(th[:, 0], dth[:, 0], th[:, -1], dth[:, -1], np.full(1, (th.shape[1] - 1) * DT))
    sim = simulate(idf.params_, batch_chain(chain), bd, DT, th.shape[1])
    err = np.degrees(np.sqrt(np.mean((np.asarray(sim.theta) - th) ** 2, axis=1)))[0]
    np.testing.assert_allclose(err, f.rmse_deg, rtol=1e-6, atol=1e-9)


def test_central_map_takes_its_size_from_the_hands():
    rng = np.random.default_rng(1)
    params = np.exp(rng.normal(-6, 0.3, (10, 2, 6, 4)))        # hands of 2 chains x 4 joints: 48 parameters
    cm = CentralMap().fit(params)
    assert cm.mean_.shape == (48,) and cm.components_.shape == (48, 9) and cm.layout_ == (2, 6, 4)
    assert cm.generate(np.zeros((3, 2))).shape == (3, 2, 6, 4)
    back = CentralMap.from_dict(cm.to_dict())
    np.testing.assert_array_equal(back.generate(np.ones(2)), cm.generate(np.ones(2)))
    np.testing.assert_allclose(cm.reconstruction_error(params, 9), 0.0, atol=1e-12)
