"""The population map learned through the simulation (handdyn.stage1.population; issue 23)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from handdyn.core.parameters import load_model
from handdyn.stage1.central import digit_bounds, evaluate_hands, fit_central, hand_metrics, smallest_k
from handdyn.stage1.identify import stage1_config
from handdyn.stage1.parameterisation import SINGLE, BoundaryInMap, residual_batch
from handdyn.stage1.population import (PopulationMap, digit_normal_equations, gauge_fix, principal_directions,
                                       quadratic_model_step)
from handdyn.stage1.problem import build_fit_data
from handdyn.stage1.synthetic import latent_hands, weakly_identified_fits


@pytest.fixture(scope="module")
def cfg():
    return stage1_config(load_model())


def test_gauge_fix_keeps_the_hands_and_is_canonical():
    rng = np.random.default_rng(1)
    mu, W, Z = rng.normal(size=10), rng.normal(size=(10, 3)), rng.normal(size=(7, 3)) + 2.0
    X = mu + Z @ W.T
    m2, W2, Z2, var = gauge_fix(mu, W, Z)
    np.testing.assert_allclose(m2 + Z2 @ W2.T, X, atol=1e-12)
    np.testing.assert_allclose(W2.T @ W2, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Z2.mean(axis=0), 0.0, atol=1e-12)
    C = Z2.T @ Z2 / 6
    np.testing.assert_allclose(C, np.diag(var), atol=1e-10)
    assert np.all(np.diff(var) <= 0)


def test_quadratic_model_step_descends_to_the_weighted_optimum():
    rng = np.random.default_rng(2)
    R, P, k = 9, 6, 2
    B = rng.normal(size=(R, P, P))
    A = np.einsum("ipq,irq->ipr", B, B) + 0.1 * np.eye(P)
    X0, g = rng.normal(size=(R, P)), rng.normal(size=(R, P))
    target = X0 - np.linalg.solve(A, g[..., None])[..., 0]     # each hand's own optimum

    def value(mu, W, Z):
        d = mu + Z @ W.T - X0
        return float(np.einsum("ip,ipq,iq->", d, A, d) + 2 * np.einsum("ip,ip->", g, d))
    mu, W, Z = principal_directions(X0, k)[0], principal_directions(X0, k)[1], np.zeros((R, k))
    vals = [value(mu, W, Z)]
    for _ in range(5):
        mu, W, Z = quadratic_model_step(mu, W, Z, X0, A, g, 1)
        vals.append(value(mu, W, Z))
    assert all(b <= a + 1e-9 for a, b in zip(vals, vals[1:]))
    # k = 0: mu alone is the A-weighted mean of the hands' optima, in closed form
    mu0 = quadratic_model_step(np.zeros(P), np.zeros((P, 0)), np.zeros((R, 0)), X0, A, g, 1)[0]
    np.testing.assert_allclose(mu0, np.linalg.solve(A.sum(0), np.einsum("ipq,iq->p", A, target)), rtol=1e-8)


def _digits(rng, n_pre: int):
    """Two digits' windows with ``n_pre`` frames before the onset (still) and their FitData."""
    from handdyn.core.anthropometry import hand_segments
    from handdyn.core.dynamics import ChainParams
    seg = hand_segments(load_model(), 0.19)
    chain = ChainParams.from_segments(seg)
    N, dt = 90, 1 / 120
    t = np.arange(N) * dt
    th = [np.radians(10 + 40 * np.clip((t - n_pre * dt) / 0.5, 0, 1)[:, None] * np.ones(3)
                     + rng.normal(0, 0.3, (N, 3))) for _ in range(4)]
    dth = [np.gradient(a, dt, axis=0) for a in th]
    tau = [1e-3 * rng.normal(size=(N, 3)) for _ in range(4)]
    return build_fit_data(th, dth, tau, chain, np.full(4, n_pre), np.full(4, N - 1), dt, 48), dt


def test_boundary_in_map_is_the_single_actuator_at_the_recorded_boundary(cfg):
    """With the recording's postures (and rest velocities) BoundaryInMap's residuals are the single
    actuator's; with another start posture its pre-onset part is the direct sum of squares."""
    rng = np.random.default_rng(3)
    data, dt = _digits(rng, 12)
    data = data._replace(boundary=data.boundary._replace(dtheta0=0 * data.boundary.dtheta0,
                                                         dtheta_end=0 * data.boundary.dtheta_end))
    n = int(data.theta.shape[1])
    kw = dict(n=n, family="gamma", n_sub=1, n_grade=int(cfg["grade_steps"]))
    logp = np.log(np.tile(np.array([3e-3, 1e-3, 2e-4, 2e-4, 12.0, 5.0])[:, None], (4, 1, 3)).reshape(4, 18))
    r1 = np.asarray(residual_batch(SINGLE, jnp.asarray(logp), data, None, dt, 1.0, 1.0, **kw))
    th0, the = np.asarray(data.boundary.theta0), np.asarray(data.boundary.theta_end)
    xb = np.concatenate([logp, th0, the], axis=1)
    bim = BoundaryInMap()
    r2 = np.asarray(residual_batch(bim, jnp.asarray(xb), data, None, dt, 1.0, 1.0, **kw))
    np.testing.assert_allclose(r2, r1, rtol=1e-10, atol=1e-12)
    # another start posture: the pre-onset residual is sqrt of the direct squared distance
    shift = np.radians(3.0) * np.array([1.0, -2.0, 0.5])
    xs = xb.copy(); xs[:, 18:21] += shift
    r3 = np.asarray(residual_batch(bim, jnp.asarray(xs), data, None, dt, 1.0, 1.0, **kw))
    J = 3
    # sum over the pre-onset frames of (a - th0')^2 = sse + 2 e s1 + n e^2 (checked directly below)
    e = th0 - (th0 + shift)
    expect = np.sqrt(np.asarray(data.pre_sse) + 2 * e * np.asarray(data.pre_sum) + np.asarray(data.pre_n)[:, None] * e**2)
    np.testing.assert_allclose(r3[:, -2 * J:-J], expect, rtol=1e-10)


def test_pre_sum_makes_the_pre_onset_distance_exact(cfg):
    rng = np.random.default_rng(4)
    data, dt = _digits(rng, 15)
    # build_fit_data's sums against a direct computation of the distance from another held posture
    th = rng.normal(size=(30, 3))
    chain = data.chain
    d = build_fit_data([th] * 4, [th] * 4, [th] * 4, chain, np.full(4, 10), np.full(4, 29), dt, 48)
    post = rng.normal(size=3)
    direct = ((th[:10] - post) ** 2).sum(axis=0)
    e = th[10] - post
    via = np.asarray(d.pre_sse[0]) + 2 * e * np.asarray(d.pre_sum[0]) + 10 * e**2
    np.testing.assert_allclose(via, direct, rtol=1e-12)


def test_generic_metrics_equal_the_simulated_ones(cfg):
    L = latent_hands(1, n_pop=2, n_test=2, seed=5, T=0.5)
    logp = np.log(L.params_true).reshape(2, 72)
    a = evaluate_hands(L.params_true, L.data, L.dt, cfg)
    b = hand_metrics(logp, L.data, L.dt, cfg, "gamma", SINGLE)
    np.testing.assert_allclose(b[0], a[0], rtol=1e-9)
    np.testing.assert_allclose(b[1], a[1], rtol=1e-9, atol=1e-20)   # the torque "measurement" is the simulated one


@pytest.fixture(scope="module")
def weak_population(cfg):
    """12 training and 3 held-out hands generated by a 2-input map, and 'individual fits' of the training
    hands scattered along the directions their movements hardly determine."""
    k_true, R, R_test = 2, 12, 3
    L = latent_hands(k_true, n_pop=2, n_test=R + R_test, seed=3, T=0.6)
    train = jax.tree_util.tree_map(lambda a: a[:R], L.data)
    test = jax.tree_util.tree_map(lambda a: a[R:], L.data)
    X = np.log(L.params_true).reshape(R + R_test, 72)
    D, n = 4, int(train.theta.shape[2])
    flat = jax.tree_util.tree_map(lambda a: a.reshape((R * D,) + a.shape[2:]), train)
    _, hi = digit_bounds(SINGLE, cfg, 3)
    _, H, _ = digit_normal_equations(SINGLE, jnp.asarray(X[:R].reshape(R * D, 18)), flat,
                                     jnp.asarray(np.broadcast_to(hi, (R * D, 18))), L.dt, np.radians(1.0), 1.0, n=n,
                                     family="gamma", n_sub=1, n_grade=int(cfg["grade_steps"]))
    fits = weakly_identified_fits(X[:R].reshape(R * D, 18), np.asarray(H), rng=np.random.default_rng(0)).reshape(R, 72)
    return L, train, test, fits, k_true


def test_learned_map_recovers_true_k_and_beats_pca_of_weak_fits(cfg, weak_population):
    L, train, test, fits, k_true = weak_population
    # the case PCA of fits gets wrong: the fits' scatter exceeds the population's true spread many times over
    assert (fits - np.log(L.params_true[:len(fits)]).reshape(len(fits), 72)).std() > 4 * L.W.std() * 0.5
    R_test = int(test.theta.shape[0])
    learned, pca = {}, {}
    for k in (1, 2, 3):
        pm = PopulationMap(k, iterations=10).fit(train, L.dt, cfg, fits)
        assert pm.success_ and pm.cost_[-1] < pm.cost_[0]
        assert np.all(np.diff(pm.cost_) < 0)                 # accepted steps only lower the cost
        np.testing.assert_allclose(pm.components_.T @ pm.components_, np.eye(k), atol=1e-9)
        mu, W = principal_directions(fits, k)
        for out, (m, w) in ((learned, (pm.mean_, pm.weights())), (pca, (mu, W))):
            # padded to 3 inputs (zero columns keep their input at 0): one compiled solver for every k
            w3 = np.concatenate([w, np.zeros((72, 3 - k))], axis=1)
            out[k] = float(fit_central(test, L.dt, m, w3, cfg, starts=np.zeros((R_test, 1, 3)),
                                       iterations=12).rmse_deg.mean())
    # held-out RMSE against k: the smallest k within 0.1 deg of the best is the true one ...
    assert smallest_k(learned, min(learned.values()), 0.1) == k_true
    # ... at the noise level of the generated angles (0.2 deg), where the PCA map of the fits is far off
    assert learned[k_true] < 0.35
    assert pca[k_true] > 2 * learned[k_true]
    assert learned[k_true] < min(pca.values())


def test_learned_map_serves_the_central_identifier(cfg, weak_population):
    """The central identification takes a learned map like a PCA map (duck-typed mean_/weights)."""
    L, train, test, fits, _ = weak_population
    pm = PopulationMap(2, iterations=3).fit(train, L.dt, cfg, fits)
    x = pm.generate(np.zeros((1, 2)))[0]
    np.testing.assert_allclose(x, pm.mean_)
    assert pm.max_inputs == 2 and pm.weights(1).shape == (72, 1)
    d = pm.to_dict()
    assert d["shape"] == [4, 6, 3] and len(d["training_cost"]) == len(pm.cost_)
    from handdyn.stage1.central import CentralMap
    cm = CentralMap.from_dict(d)          # a learned map serves single-trial fits as a PCA map does
    np.testing.assert_allclose(cm.weights(2), pm.weights(2))
    np.testing.assert_allclose(pm.project(np.exp(pm.generate(np.array([[0.3, -0.2]]))).reshape(1, 4, 6, 3), 2),
                               [[0.3, -0.2]], atol=1e-9)


def test_minimum_jerk_synergies_recover_a_generated_hand():
    """Hands made exactly as the kinematic baseline describes them (postures in 2 synergies, one shared
    minimum-jerk timing) are recovered with k = 4 inputs; with k = 3 they are not."""
    from handdyn.analysis.kinematic_baseline import MinimumJerkSynergies, minimum_jerk_profile
    rng = np.random.default_rng(7)
    C = 12
    mean = rng.uniform(10, 50, 2 * C)
    V = np.linalg.qr(rng.normal(size=(2 * C, 2)))[0]
    dt = 1 / 120

    def hand(c, t0, T, N=130):
        post = mean + V @ c
        a, b = post[:C].reshape(4, 3), post[C:].reshape(4, 3)
        m = minimum_jerk_profile((np.arange(N) * dt - t0) / T)[:, None]
        return [np.radians(a[d] + (b[d] - a[d]) * m) for d in range(4)]
    train = [hand(rng.normal(0, 15, 2), 0.2, 0.6) for _ in range(10)]
    c, t0, T = np.array([12.0, -8.0]), 0.27, 0.55
    test = hand(c, t0, T)
    f4 = MinimumJerkSynergies(4).fit(train).fit_hand(test, dt)
    assert f4.rmse_deg.max() < 0.05
    np.testing.assert_allclose(f4.inputs[-2:], [t0, T], atol=2e-3)
    mj = MinimumJerkSynergies(4).fit(train)
    for a_, b_ in zip(mj.paths(f4.inputs, [len(w) for w in test], dt), f4.theta):   # the inputs alone make the path
        np.testing.assert_allclose(a_, b_, atol=1e-12)
    f3 = MinimumJerkSynergies(3).fit(train).fit_hand(test, dt)
    assert f3.rmse_deg.mean() > 1.0
    with pytest.raises(Exception):
        MinimumJerkSynergies(1)


def test_relative_strokes_are_the_stroke_actuator_in_window_units(cfg):
    """RelativeStrokeActuator's residuals are StrokeActuator's at the strokes' absolute timing (u T, v T), the
    two conversions are inverse, and its bounds do not depend on the window (a map over many hands needs
    that; StrokeActuator's are refused)."""
    from handdyn.errors import InputError
    from handdyn.stage1.parameterisation import RelativeStrokeActuator, StrokeActuator
    rng = np.random.default_rng(8)
    data, dt = _digits(rng, 6)
    n = int(data.theta.shape[1])
    kw = dict(n=n, family="gamma", n_sub=1, n_grade=int(cfg["grade_steps"]))
    logp = np.log(np.tile(np.array([3e-3, 1e-3, 2e-4, 2e-4, 12.0, 5.0])[:, None], (4, 1, 3)).reshape(4, 18))
    rel = RelativeStrokeActuator(2)
    st = np.array([[0.2, 0.4, 0.1, -0.2, 0.05], [0.5, 0.3, -0.1, 0.1, 0.0]])
    z = np.concatenate([logp, np.tile(st.ravel(), (4, 1))], axis=1)
    T = np.asarray(data.boundary.T)
    za = np.stack([rel.absolute(z[i], T[i], 3) for i in range(4)])
    np.testing.assert_allclose(za[:, 18 + 0], 0.2 * T)
    np.testing.assert_allclose(za[:, 18 + 6], 0.3 * T)
    np.testing.assert_allclose(np.stack([rel.relative(za[i], T[i], 3) for i in range(4)]), z, rtol=1e-14)
    r_rel = np.asarray(residual_batch(rel, jnp.asarray(z), data, None, dt, 1.0, 1.0, **kw))
    r_abs = np.asarray(residual_batch(StrokeActuator(2), jnp.asarray(za), data, None, dt, 1.0, 1.0, **kw))
    np.testing.assert_allclose(r_rel, r_abs, rtol=1e-12, atol=1e-14)
    lo, hi = digit_bounds(BoundaryInMap(rel), cfg, 3)
    assert lo.shape == hi.shape == (BoundaryInMap(rel).size(3),)
    np.testing.assert_allclose(lo[18:20], [0.0, rel.duration_min])
    np.testing.assert_allclose(hi[18:20], [1.0 - rel.duration_min, 1.0])
    np.testing.assert_allclose(hi[20:23], np.radians(cfg["strokes"]["max_shift_deg"]))
    with pytest.raises(InputError, match="depend on each window"):
        digit_bounds(StrokeActuator(1), cfg, 3)


def test_learned_stroke_map_finds_the_sub_movement_the_single_map_cannot(cfg):
    """Hands with a sub-movement (one stroke per digit at a common phase of the movement, 35 % to 75 % of
    T, whose size is a second latent input): the map learned over RelativeStrokeActuator vectors, started
    with a null stroke at another phase, finds the stroke's timing and size and fits held-out hands at the
    noise level with k = 2; the single actuator's learned map cannot, at any k."""
    from handdyn.stage1.parameterisation import RelativeStrokeActuator
    from handdyn.stage1.synthetic import with_strokes
    R, R_test = 12, 3
    L = latent_hands(1, n_pop=2, n_test=R + R_test, seed=3, T=0.6)
    amp = np.random.default_rng(5).normal(0, 1, R + R_test)
    base = np.radians(np.array([-12.0, -12.0, -8.0]))
    st = np.zeros((R + R_test, 4, 1, 5))
    st[..., 0, 0], st[..., 0, 1] = 0.35, 0.4
    st[..., 0, 2:] = base * (1.5 + 0.5 * amp)[:, None, None]
    S = with_strokes(L, st, seed=1)
    train = jax.tree_util.tree_map(lambda a: a[:R], S.data)
    test = jax.tree_util.tree_map(lambda a: a[R:], S.data)
    X = np.log(L.params_true).reshape(R + R_test, 4, 18)[:R]
    rel = RelativeStrokeActuator(1)
    null = np.broadcast_to(rel.null_strokes(3), (R, 4, 5))
    Xs = np.concatenate([X, null], axis=2).reshape(R, -1)
    rmse = {}
    for name, digit, Xi in (("single", SINGLE, X.reshape(R, -1)), ("strokes", rel, Xs)):
        for k in (1, 2):
            pm = PopulationMap(k, digit=digit, iterations=8).fit(train, L.dt, cfg, Xi)
            assert pm.success_ and np.all(np.diff(pm.cost_) < 0)
            rmse[name, k] = float(fit_central(test, L.dt, pm.mean_, pm.weights(), cfg, iterations=12,
                                              digit=digit).rmse_deg.mean())
            if name == "strokes":
                mean_stroke = pm.mean_.reshape(4, 23)[:, 18:]
                assert pm.to_dict()["digit_vector"] == [4, 23]
    # the stroke's phase and mean size come back (truth 0.35, 0.40; shifts 1.5 x base)
    np.testing.assert_allclose(mean_stroke[:, :2], [[0.35, 0.40]] * 4, atol=0.02)
    np.testing.assert_allclose(mean_stroke[:, 2:], np.tile(1.5 * base, (4, 1)), atol=np.radians(2.0))
    assert rmse["strokes", 2] < 0.3                     # the generated angles' noise is 0.2 deg
    assert rmse["strokes", 2] < 0.4 * min(rmse["single", 1], rmse["single", 2])
