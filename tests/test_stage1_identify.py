"""Stage I identification: the box-constrained LSQ, the pattern search, and the acceptance check on
synthetic trials (RMSE < 1 deg at every joint, torque NMSE < 0.10; issue 3)."""

import time

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import handdyn  # noqa: F401
from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams
from handdyn.core.parameters import load_model
from handdyn.core.signal import prepare_kinematics
from handdyn.stage1.identify import ActuatorIdentifier, box_lsq, fit_group, fit_many, hand_fit_from
from handdyn.stage1.onset import detect_onset
from handdyn.stage1.synthetic import make_synthetic_trials, synthetic_kinematics

N_SYNTHETIC = 20


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def synthetic(model):
    # one movement time for all, so the batch shares one compiled solver
    return make_synthetic_trials(N_SYNTHETIC, seed=7, T_range=(1.0, 1.0), model=model)


@pytest.fixture(scope="module")
def chain(model):
    return ChainParams.from_segments(hand_segments(model, 0.19))


def _box_gap(A, b, x, lo, hi):
    """Frank-Wolfe gap of ||A x - b||^2 over the box at x: an upper bound on cost(x) - min cost, by convexity
    (cost(x) - cost(y) <= g^T (x - y) for every y in the box, and the right side is largest at a vertex)."""
    g = 2 * A.T @ (A @ x - b)
    return float(np.sum(g * x - np.minimum(g * lo, g * hi)))


def test_box_lsq_matches_scipy():
    """Ours is optimal by its own certificate (the Frank-Wolfe gap: no second solver has to converge) and
    equals scipy's BVLS answer where that is certified too.  A BVLS answer that is not (status <= 0, or a
    gap above the tolerance) is retried with TRF; a case where neither is certified is counted, at most 2
    of the 20, and not compared against."""
    rng = np.random.default_rng(0)
    uncertified = 0
    for _ in range(20):
        A = rng.normal(size=(50, 4)) * rng.uniform(0.1, 10, 4)
        b = rng.normal(size=50)
        lo, hi = 1e-4, 0.3
        x, cost = box_lsq(jnp.asarray(A.T @ A), jnp.asarray(A.T @ b), jnp.asarray(b @ b), lo, hi)
        x = np.asarray(x)
        tol = 1e-12 * (b @ b)                       # of the cost's size (certified gaps here: <= 1e-13)
        assert np.all((x >= lo) & (x <= hi))
        assert _box_gap(A, b, x, lo, hi) <= tol, _box_gap(A, b, x, lo, hi)
        assert float(cost) == pytest.approx(np.sum((A @ x - b) ** 2), rel=1e-8, abs=1e-12)
        for method in ("bvls", "trf"):
            ref = lsq_linear(A, b, bounds=(lo, hi), method=method, tol=1e-14)
            if ref.status > 0 and _box_gap(A, b, ref.x, lo, hi) <= tol:
                break
        else:
            uncertified += 1
            continue
        np.testing.assert_allclose(x, ref.x, atol=1e-8)
        assert float(cost) == pytest.approx(np.sum((A @ ref.x - b) ** 2), rel=1e-8, abs=1e-12)
    assert uncertified <= 2, uncertified


def test_onset_is_found_near_the_true_onset(model, synthetic, chain):
    from handdyn.core.dynamics import inverse_dynamics

    errs = []
    for s in synthetic[:6]:
        kin = prepare_kinematics(s.trial, model)
        ts = np.asarray(inverse_dynamics(kin.theta, kin.dtheta, kin.ddtheta, chain))
        for d in range(4):
            errs.append(detect_onset(ts[:, d], 1 / 120) / 120 - s.onset_s)
    # 5 Hz smoothing spreads the torque rise by ~0.1 s; the onset must land within that, not at the record start
    assert np.median(np.abs(errs)) < 0.06 and np.max(np.abs(errs)) < 0.2


def test_synthetic_acceptance(model, synthetic, chain):
    kins = [synthetic_kinematics(s, model) for s in synthetic]
    t0 = time.perf_counter()
    ids = fit_many(kins, [chain] * len(kins), model=model)
    wall = time.perf_counter() - t0
    rmse = np.array([[f.rmse_deg for f in i.result_.digits.values()] for i in ids])      # (trials, 4, 3)
    nmse = np.array([[f.torque_nmse for f in i.result_.digits.values()] for i in ids])
    assert rmse.shape == (N_SYNTHETIC, 4, 3)
    print(f"\nsynthetic: {N_SYNTHETIC} trials in {wall:.1f} s; RMSE mean {rmse.mean():.3f} max {rmse.max():.3f} deg; "
          f"NMSE max {nmse.max():.3f}; digits with every joint < 1 deg: {(rmse.max(-1) < 1).mean():.0%}")
    assert np.all(rmse < 1.0), np.argwhere(rmse >= 1.0)
    assert np.all(nmse < 0.10), np.argwhere(nmse >= 0.10)
    # result objects carry their scores and status
    f = ids[0].result_.digits["index"]
    assert f.success and f.n_simulations > 0 and f.params.shape == (6, 3) and f.param_cv.shape == (6, 3)


def test_gps_behaviour(model, synthetic, chain):
    kin = synthetic_kinematics(synthetic[0], model)
    few = load_model(overrides={"stage1": {"gps": {"max_iterations": 6, "max_onset_moves": 0}}})
    idf = ActuatorIdentifier("gps", model=few).fit(kin, chain)
    r = idf.result_
    # from the fixed initial guess, each digit's objective (L2 norm of joint RMSEs) can only improve
    start = ActuatorIdentifier("gps", model=load_model(overrides={"stage1": {"gps": {"max_iterations": 0, "max_onset_moves": 0}}})).fit(kin, chain)
    for d, f in r.digits.items():
        assert np.linalg.norm(f.rmse_deg) <= np.linalg.norm(start.result_.digits[d].rmse_deg) + 1e-12
        assert 1 <= f.n_simulations <= 1 + 19 * f.n_iterations     # complete poll of N+1 = 19, cache hits free
        assert f.n_iterations <= 6 and f.status.startswith("gps:")
    # the source's stop rule: an L2 RMSE norm below the threshold ends the search at once
    easy = load_model(overrides={"stage1": {"rmse_stop_deg": 1e3}})
    e = ActuatorIdentifier("gps", model=easy).fit(kin, chain).result_
    assert all(f.status.startswith("gps:rmse-below-stop") and f.n_iterations == 0 for f in e.digits.values())


def test_hand_fit_layout(model, synthetic, chain):
    kin = synthetic_kinematics(synthetic[1], model)
    idf = ActuatorIdentifier("lm", model=model, iterations=2).fit(kin, chain, digits=[0, 2])
    hf = hand_fit_from(idf, kin)
    assert hf.theta_sim_.shape == (kin.time.size, 4, 3) == hf.tau_flex_.shape == hf.tau_star_.shape
    assert np.isnan(hf.theta_sim_[:, 1]).all() and np.isfinite(hf.theta_sim_[idf.onset_index_[0]:, 0]).all()
    on = idf.onset_index_[0]
    np.testing.assert_allclose(hf.tau_[on:, 0], hf.tau_flex_[on:, 0] + hf.tau_ext_[on:, 0], rtol=1e-10, atol=1e-18)
    assert set(idf.result_.digits) == {"index", "ring"}


def test_the_preloaded_kernels_are_the_ones_the_fit_calls(model, synthetic, chain, monkeypatch):
    """The least-squares fit preloads its LM kernel and its final simulation beside the screening of its
    starts (``parameterisation.preload_starts``, ``identify._final_metrics(preload=True)``); each preload
    must build the call the fit then makes (the same static arguments, argument structure, shapes, dtypes
    and array kinds), or it would load a kernel nobody calls, silently."""
    import jax
    from handdyn.stage1 import identify, parameterisation

    def signature(args, kwargs):
        statics = tuple(sorted((k, repr(v)) for k, v in kwargs.items()))
        leaves, tree = jax.tree_util.tree_flatten([a for a in args if not hasattr(a, "minimize")
                                                   and not hasattr(a, "residual")])
        objs = tuple(type(a).__name__ for a in args if hasattr(a, "minimize") or hasattr(a, "residual"))
        return (statics, objs, str(tree), tuple((type(x).__module__.split(".")[0], np.shape(x),
                                                 np.asarray(x).dtype.str) for x in leaves))

    class Recorder:
        def __init__(self, fn):
            self.fn, self.called, self.preloaded = fn, set(), set()

        def __call__(self, *a, **k):
            self.called.add(signature(a, k))
            return self.fn(*a, **k)

        def preload(self, *a, **k):
            self.preloaded.add(signature(a, k))
            return self.fn.preload(*a, **k)
    lm = Recorder(parameterisation.solve_batch)
    sim = Recorder(identify.simulate_digits)
    monkeypatch.setattr(parameterisation, "solve_batch", lm)
    monkeypatch.setattr(identify, "simulate_digits", sim)
    # the preloads inline, so that the test does not depend on the machine's cores
    monkeypatch.setattr(identify, "in_background", lambda *tasks: [t() for t in tasks] and [])
    kin = synthetic_kinematics(synthetic[1], model)
    ActuatorIdentifier("lm", model=model, iterations=2).fit(kin, chain, digits=[0, 2])
    assert len(lm.preloaded) == 1 and lm.preloaded <= lm.called
    assert len(sim.preloaded) >= 1 and sim.preloaded <= sim.called
