"""Cross-check of the closed-form chain dynamics against two independent engines (Pinocchio, MuJoCo).

SPEC section 4 / issue 2 item 5: torques, accelerations and the mass matrix must agree to 1e-9 relative on
random states; the chain builders live in ``benchmarks/peers.py`` (shared with the benchmark).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import (ChainParams, bias, forward_dynamics, inverse_dynamics, kinetic_energy,
                                   mass_matrix)
from handdyn.core.parameters import load_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers  # noqa: E402
from conftest import energy_rate_residual, integrate  # noqa: E402

RTOL = 1e-9
N_STATES = 150  # per digit and parameter set


def _relerr(a, b):
    """Largest error relative to the largest magnitude of the reference, per state (rows)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    return np.max(np.abs(a - b), axis=-1) / np.max(np.abs(b), axis=-1)


def _states(rng, n):
    q = np.deg2rad(rng.uniform(-30.0, 120.0, (n, 3)))
    v = rng.uniform(-20.0, 20.0, (n, 3))
    a = rng.uniform(-2000.0, 2000.0, (n, 3))
    return q, v, a


def _param_sets():
    """The default 190 mm hand, and a randomly distorted one (segment values scaled by 0.5-2 independently),
    so that agreement does not hinge on the anthropometric proportions."""
    base = ChainParams.from_segments(hand_segments(load_model(), 0.19))
    rng = np.random.default_rng(7)
    distorted = ChainParams(*[np.asarray(f) * rng.uniform(0.5, 2.0, (4, 3)) for f in base])
    # a COM must stay on its segment
    distorted = distorted._replace(com=np.minimum(distorted.com, 0.9 * distorted.length))
    return {"anthropometric": base, "distorted": distorted}


PARAMS = _param_sets()


def _digit(p, d):
    return ChainParams(*[jnp.asarray(np.asarray(f)[d]) for f in p])


@pytest.mark.parametrize("name", list(PARAMS))
def test_against_pinocchio(name):
    pytest.importorskip("pinocchio")
    rng = np.random.default_rng(11)
    p = PARAMS[name]
    for d in range(4):
        model, data = peers.pinocchio_chain(*peers.digit_params(p, d))
        pd = _digit(p, d)
        q, v, a = _states(rng, N_STATES)
        tau = np.asarray(inverse_dynamics(q, v, a, pd))
        tau_ref = np.array([peers.pin_inverse(model, data, *s) for s in zip(q, v, a)])
        assert _relerr(tau, tau_ref).max() < RTOL
        # forward dynamics with independent random torques of finger magnitude (N m)
        t_in = rng.uniform(-5e-3, 5e-3, (N_STATES, 3))
        acc = np.asarray(forward_dynamics(q, v, t_in, pd))
        acc_ref = np.array([peers.pin_forward(model, data, *s) for s in zip(q, v, t_in)])
        assert _relerr(acc, acc_ref).max() < RTOL
        m = np.asarray(mass_matrix(q, pd))
        m_ref = np.array([peers.pin_mass_matrix(model, data, qi) for qi in q])
        assert (np.abs(m - m_ref).max(axis=(-1, -2)) / np.abs(m_ref).max(axis=(-1, -2))).max() < RTOL
        # round trip: the accelerations that produced tau come back
        assert _relerr(np.asarray(forward_dynamics(q, v, tau, pd)), a).max() < RTOL


@pytest.mark.parametrize("name", list(PARAMS))
def test_against_mujoco(name):
    pytest.importorskip("mujoco")
    rng = np.random.default_rng(12)
    p = PARAMS[name]
    for d in range(4):
        model, data = peers.mujoco_chain(*peers.digit_params(p, d))
        pd = _digit(p, d)
        q, v, a = _states(rng, N_STATES)
        tau = np.asarray(inverse_dynamics(q, v, a, pd))
        tau_ref = np.array([peers.mj_inverse(model, data, *s) for s in zip(q, v, a)])
        assert _relerr(tau, tau_ref).max() < RTOL
        t_in = rng.uniform(-5e-3, 5e-3, (N_STATES, 3))
        acc = np.asarray(forward_dynamics(q, v, t_in, pd))
        acc_ref = np.array([peers.mj_forward(model, data, *s) for s in zip(q, v, t_in)])
        assert _relerr(acc, acc_ref).max() < RTOL


def test_mujoco_model_is_the_plain_chain():
    """No hidden damping, armature, gravity or contacts in the peer model (they would spoil the check)."""
    mujoco = pytest.importorskip("mujoco")
    model, _ = peers.mujoco_chain(*peers.digit_params(PARAMS["anthropometric"], 0), integrator="RK4",
                                  timestep=2e-4)
    assert model.nv == 3 and model.ngeom == 0
    assert np.all(model.dof_damping == 0) and np.all(model.dof_armature == 0)
    assert np.all(model.opt.gravity == 0)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and model.opt.timestep == 2e-4
    with pytest.raises(ValueError):
        peers.mujoco_mjcf([1, 1, 1], [1, 1, 1], [0.5, 0.5, 0.5], [1, 1, 1], integrator="leapfrog")


def test_energy_conserved_without_torque():
    """Zero torque, no gravity: the kinetic energy is a constant of the motion of M theta_dd = V.  Where no
    scipy integrator succeeds, the energy theorem is checked at the states of a random sample instead."""
    p = PARAMS["anthropometric"]
    f = jax.jit(lambda q, v: forward_dynamics(q, v, jnp.zeros_like(q), p))

    def rhs(_, y):
        y = y.reshape(2, 4, 3)
        return np.concatenate([y[1], np.asarray(f(y[0], y[1]))], axis=None)

    rng = np.random.default_rng(3)
    q0 = np.deg2rad(rng.uniform(-30, 120, (4, 3)))
    v0 = rng.uniform(-20, 20, (4, 3))
    sol = integrate(rhs, (0.0, 0.3), np.concatenate([q0, v0], axis=None), rtol=1e-13, atol=1e-14,
                    t_eval=np.linspace(0, 0.3, 31))
    if sol is None:
        warnings.warn("no scipy integrator succeeded: energy theorem checked at sampled states only")
        q, v, _ = _states(rng, 200)
        assert np.max(energy_rate_residual(q, v, _digit(p, 0))) < 1e-10
        return
    y = sol.y.T.reshape(-1, 2, 4, 3)
    energy = np.asarray(kinetic_energy(y[:, 0], y[:, 1], p))  # (time, digit)
    drift = np.abs(energy - energy[0]).max(axis=0) / energy[0]
    assert drift.max() < 1e-8
    # and the motion is not trivial: the joints really moved through large angles
    assert np.abs(y[-1, 0] - y[0, 0]).max() > 1.0


def test_batching_equals_per_element():
    """(sample, time, digit, 3) arrays in one call give what each (3,) state gives on its own."""
    p = PARAMS["distorted"]
    rng = np.random.default_rng(5)
    shape = (2, 5, 4)
    q = np.deg2rad(rng.uniform(-30, 120, shape + (3,)))
    v = rng.uniform(-20, 20, shape + (3,))
    a = rng.uniform(-2000, 2000, shape + (3,))
    tau = np.asarray(inverse_dynamics(q, v, a, p))
    acc = np.asarray(forward_dynamics(q, v, tau, p))
    ke = np.asarray(kinetic_energy(q, v, p))
    assert tau.shape == shape + (3,) and ke.shape == shape
    # numpy inputs run in numpy, JAX inputs in JAX: both paths give the same numbers
    pj = ChainParams(*[jnp.asarray(f) for f in p])
    np.testing.assert_allclose(inverse_dynamics(jnp.asarray(q), jnp.asarray(v), jnp.asarray(a), pj), tau,
                               rtol=1e-13)
    np.testing.assert_allclose(forward_dynamics(jnp.asarray(q), jnp.asarray(v), jnp.asarray(tau), pj), acc,
                               rtol=1e-12)
    for idx in np.ndindex(*shape):
        pd = _digit(p, idx[-1])
        np.testing.assert_allclose(tau[idx], inverse_dynamics(q[idx], v[idx], a[idx], pd), rtol=1e-13,
                                   atol=0)
        np.testing.assert_allclose(acc[idx], forward_dynamics(q[idx], v[idx], tau[idx], pd), rtol=1e-12)
        np.testing.assert_allclose(ke[idx], kinetic_energy(q[idx], v[idx], pd), rtol=1e-13)
    # per-sample parameters (a Monte-Carlo batch): params with a leading sample axis broadcast too
    p_s = ChainParams(*[np.stack([np.asarray(f), 1.3 * np.asarray(f)]) for f in p])  # (2, 4, 3)
    p_s_b = ChainParams(*[f[:, None] for f in p_s])  # (2, 1, 4, 3) against (2, 5, 4, 3) states
    tau_s = np.asarray(inverse_dynamics(q, v, a, p_s_b))
    np.testing.assert_allclose(tau_s[1], inverse_dynamics(q[1], v[1], a[1], ChainParams(*[f[1] for f in p_s])),
                               rtol=1e-13)


def test_jit_vmap_grad():
    p = PARAMS["anthropometric"]
    pd = _digit(p, 0)
    rng = np.random.default_rng(9)
    q, v, a = (jnp.asarray(x) for x in _states(rng, 8))
    # jit and vmap give the eager results
    tau = inverse_dynamics(q, v, a, pd)
    np.testing.assert_allclose(jax.jit(inverse_dynamics)(q, v, a, pd), tau, rtol=1e-13)
    np.testing.assert_allclose(jax.vmap(inverse_dynamics, in_axes=(0, 0, 0, None))(q, v, a, pd), tau,
                               rtol=1e-13)
    # grad of the kinetic energy with respect to the velocities is the generalized momentum M v
    g = jax.vmap(jax.grad(kinetic_energy, argnums=1), in_axes=(0, 0, None))(q, v, pd)
    np.testing.assert_allclose(g, jnp.einsum("nij,nj->ni", mass_matrix(q, pd), v), rtol=1e-12)
    # the Jacobian of the torque with respect to the accelerations is the mass matrix
    jac = jax.jacfwd(inverse_dynamics, argnums=2)(q[0], v[0], a[0], pd)
    np.testing.assert_allclose(jac, mass_matrix(q[0], pd), rtol=1e-13)
    # reverse mode through forward dynamics, against a central difference in the distal mass
    @jax.jit
    def loss(m3):
        pp = pd._replace(mass=pd.mass.at[2].set(m3))
        return jnp.sum(forward_dynamics(q, v, tau, pp) ** 2)

    m3 = pd.mass[2]
    h = 1e-6 * m3
    fd = (loss(m3 + h) - loss(m3 - h)) / (2 * h)
    gr = jax.jit(jax.grad(loss))(m3)
    assert np.isfinite(gr) and abs(gr - fd) <= 1e-5 * abs(fd)
    # V is quadratic in the velocities: V(q, s v) = s^2 V(q, v)
    np.testing.assert_allclose(bias(q, 3.0 * v, pd), 9.0 * bias(q, v, pd), rtol=1e-12)
