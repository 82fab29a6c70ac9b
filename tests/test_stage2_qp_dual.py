"""The warm-startable dual Newton QP solver of Stage II: its exact line search and its warm Farkas check."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from handdyn.stage2 import qp


def _phi(c, e, ht, bd, t):
    """The dual along the direction, up to a constant: t b^T dl - 1/2 sum ht x(t)^2 (x(t) = max(0, (c + t e) / ht))."""
    x = np.maximum(0.0, (c[:, None] + t[None] * e[:, None]) / ht[:, None])
    return bd * t - 0.5 * np.sum(ht[:, None] * x * x, axis=0)


def test_exact_step_maximises_the_piecewise_quadratic_dual():
    rng = np.random.default_rng(3)
    n, B = 15, 400
    c = rng.normal(size=(n, B))
    e = rng.normal(size=(n, B))
    ht = 10 ** rng.uniform(-3, 1, (n, B))
    # an ascent direction at t = 0 (as a Newton direction is): b^T dl above the slope of the quadratic part
    bd = np.sum(e * np.maximum(0.0, c / ht), axis=0) + rng.uniform(0.01, 5.0, B)
    # and a quarter still rising at t = 1 (phi' is non-increasing, so rising on all of [0, 1])
    q = B // 4
    bd[:q] = np.sum(e * np.maximum(0.0, (c + e) / ht), axis=0)[:q] + rng.uniform(0.01, 5.0, q)
    t = np.asarray(qp._exact_step(jnp.asarray(c), jnp.asarray(e), jnp.asarray(ht), jnp.asarray(bd)))
    assert np.all((t >= 0) & (t <= 1))
    grid = np.linspace(0.0, 1.0, 20001)
    for j in range(B):
        f = _phi(c[:, j], e[:, j], ht[:, j], bd[j], grid)
        best = f.max()
        ft = _phi(c[:, j], e[:, j], ht[:, j], bd[j], np.array([t[j]]))[0]
        # the step is the maximiser: no grid point is better (beyond rounding)
        assert ft >= best - 1e-12 * (1 + abs(best)), (j, ft, best)
    # and the full Newton step where phi is still rising at t = 1
    rising = bd - np.sum(e * np.maximum(0.0, (c + e) / ht), axis=0) > 0
    assert rising.sum() >= B // 4 and np.all(t[rising] == 1.0)


def _problem():
    # x1 + x2 = b0, x1 - x2 = b1, x >= 0 (h = 1): feasible for b = (1, 0.2), infeasible for b = (1, 3)
    st = qp.structure([(0, 0), (0, 1), (1, 0), (1, 1)], n=2, m=2)
    a = jnp.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
    b = jnp.array([[1.0, 1.0], [0.2, 3.0]])
    h = jnp.ones((2, 2))
    u = jnp.full((2, 2), jnp.inf)
    return st, qp.QPBatch(h, a, b, u)


def test_dual_solves_the_feasible_problem_and_certifies_the_infeasible_one():
    st, batch = _problem()
    sol, state, infeasible = qp.solve_batch_dual(st, batch, None, max_iter=40)
    assert bool(sol.converged[0]) and not bool(infeasible[0])
    np.testing.assert_allclose(np.asarray(sol.x[:, 0]), [0.6, 0.4], atol=1e-9)
    assert bool(infeasible[1]) and not bool(sol.converged[1])
    # a warm start from an infeasible problem's multipliers is a Farkas direction: with no step allowed
    # the certificate still holds (checked before the first step), and a feasible problem is never flagged
    sol0, _, inf0 = qp.solve_batch_dual(st, batch, qp.DualState(state.lam[:, [1, 1]], state.xbar[:, [1, 1]]),
                                        max_iter=0)
    assert bool(inf0[1])
    sol_f, _, inf_f = qp.solve_batch_dual(st, batch._replace(b=batch.b[:, [0, 0]]),
                                          qp.DualState(state.lam[:, [1, 1]], state.xbar[:, [1, 1]]), max_iter=40)
    assert not np.any(np.asarray(inf_f)) and np.all(np.asarray(sol_f.converged))
    np.testing.assert_allclose(np.asarray(sol_f.x), [[0.6, 0.6], [0.4, 0.4]], atol=1e-9)
