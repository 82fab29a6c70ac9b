"""Generated chains and the movements known actuators drive on them (shared by the Stage I tests of any
chain and of the solvers): the truth a test identifies is the project's own simulation, never a recording."""

import numpy as np

from handdyn.core import dynamics
from handdyn.core.chain import SerialChain
from handdyn.core.parameters import load_model
from handdyn.stage1.identify import closed_loop_starts
from handdyn.stage1.problem import FitData
from handdyn.stage1.simulate import Boundary, simulate

DT = 1.0 / 120.0
T_MOVE = 0.5


def planar(J) -> SerialChain:
    """A planar chain of J hinges about -z (flexion towards -y), finger-sized and tapering distally."""
    length = 0.03 * 0.8 ** np.arange(J)
    mass = 0.006 * 0.65 ** np.arange(J)
    prev = np.concatenate([[0.0], length[:-1]])
    zero = np.zeros(J)
    inertia = mass * length**2 / 12
    return SerialChain(origin=np.stack([prev, zero, zero], -1), axis=np.tile([0.0, 0.0, -1.0], (J, 1)),
                       mass=mass, com=np.stack([0.45 * length, zero, zero], -1),
                       inertia=np.stack([np.diag([0.1 * i, i, i]) for i in inertia]))


def batch(chain: SerialChain) -> SerialChain:
    """A leading chain (digit) axis of 1."""
    return SerialChain(*(None if a is None else np.asarray(a)[None] for a in chain))


def movement(chain: SerialChain, flex_deg, seed: int):
    """Known actuator parameters and the movement they drive from rest, simulated with the production
    simulator; returns (params (1, 6, J), theta, dtheta, ddtheta (1, n, J))."""
    chain1 = batch(chain)
    J = dynamics.n_joints(chain)
    th0 = np.radians(np.full((1, J), 5.0))
    the = th0 + np.radians(np.asarray(flex_deg, float))[None]
    z = np.zeros((1, J))
    bd = Boundary(th0, z, the, z, np.full(1, T_MOVE))
    nominal = FitData(None, None, None, None, bd, chain1, None, None, None)
    p = closed_loop_starts(nominal, omegas=(9.0,), zetas=(1.3,), alphas=(14.0,))[:, 0]
    # the truth is not one of the identification's closed-loop starts
    p = p * np.exp(np.random.default_rng(seed).normal(0.0, 0.15, p.shape))
    cfg = load_model().section("stage1")
    p[:, :4] = np.clip(p[:, :4], 1.5 * cfg["gain_min"], 0.9 * cfg["gain_max"])     # inside the bounds
    n = int(round(T_MOVE / DT)) + 1
    sim = simulate(p, chain1, bd, DT, n)
    th, dth, tau = (np.asarray(a) for a in (sim.theta, sim.dtheta, sim.tau))
    # the accelerations of the simulated state: tau* (inverse dynamics inside the fit) is then the actuator's
    ddth = dynamics.forward_dynamics(th, dth, tau, SerialChain(*(np.asarray(a)[:, None] for a in chain1[:5])))
    assert np.isfinite(th).all() and np.degrees(np.abs(th[0, -1] - th[0, 0])).min() > 5
    return p, th, dth, np.asarray(ddth)
