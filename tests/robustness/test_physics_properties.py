"""Issue 9 invariants: forward(inverse(theta)) reproduces theta; results do not depend on batching or
chunking; tendon forces satisfy moment equilibrium."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from conftest import integrate
from hypothesis import strategies as st

import handdyn
from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams, forward_dynamics, inverse_dynamics

CHAIN = ChainParams.from_segments(hand_segments(handdyn.load_model(), 0.19))


def _traj(t, amp, freq, phase):
    th = amp * np.sin(2 * np.pi * freq * t + phase)
    w = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t + phase)
    a = -amp * (2 * np.pi * freq) ** 2 * np.sin(2 * np.pi * freq * t + phase)
    return th, w, a


def test_forward_of_inverse_reproduces_theta():
    """Integrating forward dynamics under the inverse-dynamics torque of a known motion gives that motion
    back.  A case no scipy integrator solves is checked at points instead (forward(inverse) returns the
    motion's acceleration at the sample times) and counted: at most 3 of the 12."""
    unsolved = []

    @settings(max_examples=12, deadline=None)
    @given(digit=st.integers(0, 3), amp=st.floats(0.1, 1.2), freq=st.floats(0.3, 3.0), phase=st.floats(0, 6.28))
    def check(digit, amp, freq, phase):
        p = ChainParams(*(f[digit] for f in CHAIN))
        amps = amp * np.array([1.0, 0.8, 0.5])

        def tau(t):
            th, w, a = _traj(t, amps, freq, phase)
            return inverse_dynamics(th, w, a, p)

        def rhs(t, y):
            return np.r_[y[3:], forward_dynamics(y[:3], y[3:], tau(t), p)]

        th0, w0, _ = _traj(0.0, amps, freq, phase)
        ts = np.linspace(0, 1.0, 50)
        sol = integrate(rhs, (0, 1.0), np.r_[th0, w0], rtol=1e-11, atol=1e-12, t_eval=ts)
        if sol is None:
            unsolved.append((digit, amp, freq, phase))
            th, w, a = _traj(ts[:, None], amps, freq, phase)
            acc = np.asarray(forward_dynamics(th, w, inverse_dynamics(th, w, a, p), p))
            assert np.abs(acc - a).max() <= 1e-9 * np.abs(a).max()
            return
        want = np.stack([_traj(t, amps, freq, phase)[0] for t in ts], axis=1)
        assert np.abs(sol.y[:3] - want).max() < 1e-6

    check()
    assert len(unsolved) <= 3, unsolved


def test_inverse_dynamics_is_batch_independent():
    rng = np.random.default_rng(3)
    th, w, a = rng.normal(size=(3, 7, 5, 4, 3))
    whole = inverse_dynamics(th, w, a, CHAIN)
    for i in range(7):
        for k in range(5):
            np.testing.assert_allclose(inverse_dynamics(th[i, k], w[i, k], a[i, k], CHAIN), whole[i, k],
                                       rtol=1e-13, atol=1e-20)


def test_tendon_forces_do_not_depend_on_chunking_and_satisfy_equilibrium():
    from handdyn.stage2.forces import solve_tendon_forces
    from handdyn.stage2.tendons import tendon_params

    model = handdyn.load_model()
    params = tendon_params(model)
    rng = np.random.default_rng(0)
    n = 40
    theta = np.radians(rng.uniform([0, 0, 0], [80, 90, 60], size=(n, 4, 3)))
    tau = rng.uniform(-2e-3, 3e-3, size=(n, 4, 3))
    a = solve_tendon_forces(theta, tau, params, passive=True, chunk=4096)
    b = solve_tendon_forces(theta, tau, params, passive=True, chunk=16)
    ok = np.asarray(a.status) == 0
    assert ok.mean() > 0.5
    # Chunking changes array shapes and so the last bits of XLA's arithmetic, and the interior-point solver
    # stops at its tolerance: forces agree to the solver's accuracy (1e-6 relative objective), far below
    # any physiological resolution, and the status of every frame is the same.
    assert (np.asarray(a.status) == np.asarray(b.status)).all()
    np.testing.assert_allclose(np.asarray(a.forces)[ok], np.asarray(b.forces)[ok], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(a.objective)[ok], np.asarray(b.objective)[ok], rtol=1e-6)
    assert (np.asarray(a.residual)[ok] < 1e-9).all()
    F = np.asarray(a.forces)[ok]
    assert (F >= -1e-12).all() and np.isfinite(F).all()
    # moments: the returned moment arms times forces plus passive equal the net torque
    m = np.asarray(a.moment_arms)[ok][..., :3, :]  # rows MCP, PIP, DIP flexion
    tp = np.asarray(a.tau_passive)[ok]
    np.testing.assert_allclose(np.einsum("...jk,...k->...j", m, F) + tp, tau[ok], atol=1e-9)


def test_a_trial_fits_the_same_alone_and_beside_a_longer_one():
    """A digit's identification must not depend on its batch-mates: a batch is padded to its longest
    window, which changes the rounding of the time reductions, and the multi-start LM could then end in
    another local minimum (found on real data: 5.6x parameter differences on one digit)."""
    from conftest import FAST_LM_TOML

    from handdyn.core.anthropometry import hand_segments
    from handdyn.core.dynamics import ChainParams
    from handdyn.core.parameters import load_model
    from handdyn.stage1.identify import fit_many
    from handdyn.stage1.synthetic import make_synthetic_trials, synthetic_kinematics
    import tomllib

    model = load_model(overrides=tomllib.loads(FAST_LM_TOML))
    chain = ChainParams.from_segments(hand_segments(model, 0.19))
    a = make_synthetic_trials(1, seed=7, T_range=(0.8, 0.8), model=model)[0]
    b = make_synthetic_trials(1, seed=8, T_range=(1.4, 1.4), model=model)[0]
    ka, kb = synthetic_kinematics(a, model), synthetic_kinematics(b, model)
    alone = fit_many([ka], [chain], model=model)[0]
    pair = fit_many([ka, kb], [chain, chain], model=model)[0]
    for d, f in alone.result_.digits.items():
        assert np.array_equal(f.params, pair.result_.digits[d].params), d
        assert np.array_equal(f.rmse_deg, pair.result_.digits[d].rmse_deg), d
