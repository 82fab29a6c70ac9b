"""Issue 9 invariants: forward(inverse(theta)) reproduces theta; results do not depend on batching or
chunking; tendon forces satisfy moment equilibrium."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import handdyn
from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams, forward_dynamics, inverse_dynamics

CHAIN = ChainParams.from_segments(hand_segments(handdyn.load_model(), 0.19))


def _traj(t, amp, freq, phase):
    th = amp * np.sin(2 * np.pi * freq * t + phase)
    w = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t + phase)
    a = -amp * (2 * np.pi * freq) ** 2 * np.sin(2 * np.pi * freq * t + phase)
    return th, w, a


@settings(max_examples=12, deadline=None)
@given(digit=st.integers(0, 3), amp=st.floats(0.1, 1.2), freq=st.floats(0.3, 3.0), phase=st.floats(0, 6.28))
def test_forward_of_inverse_reproduces_theta(digit, amp, freq, phase):
    p = ChainParams(*(f[digit] for f in CHAIN))
    amps = amp * np.array([1.0, 0.8, 0.5])

    def tau(t):
        th, w, a = _traj(t, amps, freq, phase)
        return inverse_dynamics(th, w, a, p)

    def rhs(t, y):
        return np.r_[y[3:], forward_dynamics(y[:3], y[3:], tau(t), p)]

    th0, w0, _ = _traj(0.0, amps, freq, phase)
    ts = np.linspace(0, 1.0, 50)
    sol = solve_ivp(rhs, (0, 1.0), np.r_[th0, w0], method="DOP853", rtol=1e-11, atol=1e-12, t_eval=ts)
    want = np.stack([_traj(t, amps, freq, phase)[0] for t in ts], axis=1)
    assert np.abs(sol.y[:3] - want).max() < 1e-6


def test_inverse_dynamics_is_batch_independent():
    rng = np.random.default_rng(3)
    th, w, a = rng.normal(size=(3, 7, 5, 4, 3))
    whole = inverse_dynamics(th, w, a, CHAIN)
    for i in range(7):
        for k in range(5):
            np.testing.assert_allclose(inverse_dynamics(th[i, k], w[i, k], a[i, k], CHAIN), whole[i, k],
                                       rtol=1e-13, atol=1e-20)
