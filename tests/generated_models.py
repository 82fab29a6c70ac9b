"""Generated chains written as model-file text (handdyn.model), shared by the tests of the model file and of
Stage I on any chain.  Numbers are invented, not measured: they only need to be physical."""

import numpy as np

from handdyn.core.parameters import DIGITS

#: switches the default model's four fingers off, so that a file declares a hand of its own chains
DISABLE_SEED = "".join(f"[chains.{d}]\nenabled = false\n" for d in DIGITS)

PLANAR2 = """
[chains.two]
citation = "generated test chain"
joints = ["a", "b"]
segments = ["s0", "s1"]
columns = ["two_a", "two_b"]
axis = [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
length_m = [0.05, 0.03]
mass_kg = [0.02, 0.01]
com_m = [[0.022, 0.0, 0.0], [0.013, 0.0, 0.0]]
inertia_kgm2 = [[[1e-7, 0, 0], [0, 4e-6, 0], [0, 0, 4e-6]], [[5e-8, 0, 0], [0, 9e-7, 0], [0, 0, 9e-7]]]
"""

PLANAR4 = """
[chains.four]
citation = "generated test chain"
joints = ["a", "b", "c", "d"]
segments = ["s0", "s1", "s2", "s3"]
columns = ["four_a", "four_b", "four_c", "four_d"]
axis = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
sign = [1, 1, -1, 1]
length_m = [0.045, 0.03, 0.022, 0.018]
mass_kg = [0.016, 0.008, 0.005, 0.003]
com_m = [[0.02, 0.0, 0.0], [0.014, 0.0, 0.0], [0.01, 0.0, 0.0], [0.008, 0.0, 0.0]]
inertia_kgm2 = [[[2e-7, 0, 0], [0, 3e-6, 0], [0, 0, 3e-6]], [[1e-7, 0, 0], [0, 7e-7, 0], [0, 0, 7e-7]],
                [[5e-8, 0, 0], [0, 2.5e-7, 0], [0, 0, 2.5e-7]], [[3e-8, 0, 0], [0, 1e-7, 0], [0, 0, 1e-7]]]
"""

# a 2-axis base joint (ab/adduction about y, then flexion about -z at the same point), then two hinges
# with offset origins; one geometry, two sets of segments
_SPATIAL_GEOMETRY = """
[chains.thumbish]
citation = "generated test chain"
joints = ["abd", "flex", "mid", "tip"]
segments = ["knuckle", "s1", "s2", "s3"]
columns = ["t_abd", "t_flex", "t_mid", "t_tip"]
axis = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.2, -1.0], [0.1, 0.0, -1.0]]
origin_m = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.003, -0.002], [0.03, 0.0, 0.001]]
length_m = [0.0, 0.04, 0.03, 0.02]
com_m = [[0.0, 0.0, 0.0], [0.018, 0.001, 0.0], [0.013, 0.0, -0.0005], [0.009, 0.0, 0.0]]
"""

#: with a tilted (fixed-rotated) last two segments and full, off-diagonal inertia tensors
SPATIAL = _SPATIAL_GEOMETRY + """rotation_rpy_rad = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, -0.05, 0.2], [0.0, 0.3, 0.0]]
mass_kg = [0.002, 0.015, 0.008, 0.004]
inertia_kgm2 = [[[2e-8, 0, 0], [0, 2e-8, 0], [0, 0, 2e-8]],
                [[3e-7, 2e-8, 0], [2e-8, 2.5e-6, 1e-8], [0, 1e-8, 2.6e-6]],
                [[1e-7, 0, 1e-8], [0, 6e-7, 0], [1e-8, 0, 6.5e-7]],
                [[5e-8, 0, 0], [0, 2e-7, -1e-9], [0, -1e-9, 2.2e-7]]]
base_origin_m = [0.02, -0.01, 0.0]
"""

#: the same geometry with finger-sized (lighter) segments and no fixed rotations, for identification
#: (without rotations it shares the compiled kernels of the other 4-joint chains: about a minute less of cold CI)
SPATIAL_LIGHT = _SPATIAL_GEOMETRY + """mass_kg = [0.0002, 0.006, 0.004, 0.0025]
inertia_kgm2 = [[[1e-9, 0, 0], [0, 1e-9, 0], [0, 0, 1e-9]],
                [[1.2e-7, 8e-9, 0], [8e-9, 8e-7, 4e-9], [0, 4e-9, 8.4e-7]],
                [[4e-8, 0, 4e-9], [0, 2.4e-7, 0], [4e-9, 0, 2.6e-7]],
                [[2e-8, 0, 0], [0, 8e-8, -4e-10], [0, -4e-10, 8.8e-8]]]
"""


def batch_chain(chain):
    """A :class:`~handdyn.core.chain.SerialChain` with a leading chain (digit) axis of 1."""
    from handdyn.core.chain import SerialChain

    return SerialChain(*(None if a is None else np.asarray(a)[None] for a in chain))


def actuator_movement(chain, flex_deg, seed: int, T: float, dt: float):
    """Known actuator parameters and the movement they drive from rest on one unbatched serial chain of J
    joints (5 deg at every joint, then ``flex_deg`` (J,) more in ``T`` s), simulated with the production
    simulator on a grid of ``dt`` s; returns (params (1, 6, J), theta, dtheta, ddtheta (1, n, J)), the
    accelerations those of the simulated state (tau* by inverse dynamics is then the actuator's torque)."""
    from handdyn.core import dynamics
    from handdyn.core.chain import SerialChain
    from handdyn.core.parameters import load_model
    from handdyn.stage1.identify import closed_loop_starts
    from handdyn.stage1.problem import FitData
    from handdyn.stage1.simulate import Boundary, simulate

    chain1 = batch_chain(chain)
    J = dynamics.n_joints(chain)
    th0 = np.radians(np.full((1, J), 5.0))
    the = th0 + np.radians(np.asarray(flex_deg, float))[None]
    z = np.zeros((1, J))
    bd = Boundary(th0, z, the, z, np.full(1, T))
    nominal = FitData(None, None, None, None, bd, chain1, None, None, None)
    p = closed_loop_starts(nominal, omegas=(9.0,), zetas=(1.3,), alphas=(14.0,))[:, 0]
    # the truth is not one of the identification's closed-loop starts
    p = p * np.exp(np.random.default_rng(seed).normal(0.0, 0.15, p.shape))
    cfg = load_model().section("stage1")
    p[:, :4] = np.clip(p[:, :4], 1.5 * cfg["gain_min"], 0.9 * cfg["gain_max"])     # inside the bounds
    n = int(round(T / dt)) + 1
    sim = simulate(p, chain1, bd, dt, n)
    th, dth, tau = (np.asarray(a) for a in (sim.theta, sim.dtheta, sim.tau))
    ddth = dynamics.forward_dynamics(th, dth, tau, SerialChain(*(np.asarray(a)[:, None] for a in chain1[:5])))
    assert np.isfinite(th).all() and np.degrees(np.abs(th[0, -1] - th[0, 0])).min() > 5
    return p, th, dth, np.asarray(ddth)


def planar_serial(J):
    """A planar serial chain of J hinges about -z (flexion towards -y), finger-sized and tapering distally
    (built directly as a SerialChain, no model file)."""
    from handdyn.core.chain import SerialChain

    length = 0.03 * 0.8 ** np.arange(J)
    mass = 0.006 * 0.65 ** np.arange(J)
    prev = np.concatenate([[0.0], length[:-1]])
    zero = np.zeros(J)
    inertia = mass * length**2 / 12
    return SerialChain(origin=np.stack([prev, zero, zero], -1), axis=np.tile([0.0, 0.0, -1.0], (J, 1)),
                       mass=mass, com=np.stack([0.45 * length, zero, zero], -1),
                       inertia=np.stack([np.diag([0.1 * i, i, i]) for i in inertia]))


def synthetic_trial_folder(folder, n: int, seed: int = 11, **kw):
    """``folder`` (created) holding ``n`` generated synthetic trials of 1 s (``make_synthetic_trials``, options
    ``kw``) as CSV files named after the trials; returns the folder."""
    from handdyn.core.io import write_trial_csv
    from handdyn.stage1.synthetic import make_synthetic_trials

    folder.mkdir()
    for s in make_synthetic_trials(n, seed=seed, T_range=(1.0, 1.0), **kw):
        write_trial_csv(s.trial, folder / f"{s.trial.name}.csv")
    return folder
