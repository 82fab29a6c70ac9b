"""Stage II solver: optimality against a multi-start SLSQP reference and a dual certificate, residuals,
statuses, batching."""

from __future__ import annotations

import numpy as np
import pytest

import handdyn
from handdyn.stage2 import forces as fz
from handdyn.stage2 import search
from handdyn.stage2.forces import INFEASIBLE, OPTIMAL, TendonForceSolver, solve_tendon_forces
from handdyn.stage2.reference import (ConvexQP, convex_form, dual_lower_bound, infeasibility, lift, scan_a_le,
                                      slsqp_reference)
from handdyn.stage2.tendons import N_TENDONS, TendonParams, tendon_params

MASK = np.array([1, 1, 0, 0, 0, 0, 1, 1, 1, 0, 1], bool)


def flexion_samples(params, T: int, S: int, seed: int):
    """An index flexion of T frames (minimum jerk to (60, 80, 50) deg, torques of free-flexion size) and S
    parameter samples (S, 1) scaled by 0.85-1.15: the Monte-Carlo layout."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0, 1, T)[:, None]
    th = np.radians([60.0, 80.0, 50.0]) * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
    tau = np.array([4e-3, 2e-3, 6e-4]) * (0.3 + np.sin(np.pi * u)) + rng.normal(0, 1e-5, (T, 3))
    p0 = TendonParams(*[np.asarray(f)[0] for f in params])
    fac = rng.uniform(0.85, 1.15, (S, 1))
    ps = p0._replace(flex_d=np.asarray(p0.flex_d) * fac[..., None, None], pcsa=np.asarray(p0.pcsa) * fac[..., None],
                     fmax=np.asarray(p0.fmax) * fac[..., None], chi_rb=np.full((S, 1), p0.chi_rb),
                     chi_ub=np.full((S, 1), p0.chi_ub), keps_ub=np.zeros((S, 1)), keps_rb=np.zeros((S, 1)),
                     passive=np.broadcast_to(p0.passive, (S, 1, 4)))
    return th, tau, ps


@pytest.fixture(scope="module")
def params():
    return tendon_params(handdyn.load_model())


def random_frames(n, seed):
    """n frames x 4 digits: postures over the active range, torques of free-flexion size, every sign."""
    rng = np.random.default_rng(seed)
    th = np.radians(rng.uniform([-10, 0, 0], [90, 100, 80], (n, 4, 3)))
    tau = rng.choice([-1.0, 1.0], (n, 4, 3)) * 10 ** rng.uniform(-5, np.log10(5e-3), (n, 4, 3))
    return th, tau


@pytest.fixture(scope="module")
def solved(params):
    th, tau = random_frames(250, seed=11)            # 1,000 digit-frames
    res = solve_tendon_forces(th, tau, params, passive=False)
    return th, tau, res


def check_against_references(fr, res, frames, *, variant, n_starts, max_ref_failures):
    """Check our optimum on each of ``frames`` (flat indices) two independent ways; return the frames on
    which the SLSQP reference failed.

    1. Certificate (needs no second solver to converge): our forces and alphas are a point of the lifted
       convex QP (the variant over a_LE in [0, 1]; the printed form at our a_LE), and the weak-duality
       bound of that QP (``dual_lower_bound``) equals our objective within 1e-6.  For the variant this is
       global optimality; for the printed form, optimality at our a_LE.
    2. The multi-start SLSQP reference on the original bilinear problem: no feasible point it finds may be
       better than ours by more than 1e-6, and it should reach ours within 1e-6.  Where it does not (it
       stops at spurious stationary points or finds no feasible point at all, SPEC 6: seen on a fresh
       install, issue 25), it gets 24 more starts; a frame it still misses is counted, never compared
       against, and for the printed form its a_LE dimension is checked by a 101-point scan of the convex
       QP instead (ours no worse than any scanned a_LE).  More than ``max_ref_failures`` such frames fail
       the test: a reference that misses that often no longer checks enough.
    """
    ours = res.objective.reshape(-1)
    F = res.forces.reshape(-1, N_TENDONS)
    alpha = res.alpha.reshape(-1, 3)
    failed = []
    for i in frames:
        args = (fr.M[i], fr.tau_net[i], fr.fmax[i], fr.weight[i], fr.params[i, 0], fr.params[i, 1])
        # an undefined a_LE (EDC and EIP silent) multiplies zero force: any a_LE holds our point
        a_le = None if variant else (alpha[i, 2] if np.isfinite(alpha[i, 2]) else 0.5)
        qp = convex_form(*args, variant=variant, a_le=a_le)
        z = lift(qp, F[i], alpha[i])
        # to the reference's own feasibility tolerance (scaled units), relative to the largest force
        assert infeasibility(qp, z) <= 1e-9 * max(1.0, np.max(z)), (i, infeasibility(qp, z))
        lb = dual_lower_bound(qp, z)
        assert abs(ours[i] - lb) <= 1e-6 * ours[i], (i, ours[i], lb, (ours[i] - lb) / ours[i])

        r = slsqp_reference(*args, variant=variant, n_starts=n_starts, seed=i)
        if not r.objective <= ours[i] * (1 + 1e-6):
            r2 = slsqp_reference(*args, variant=variant, n_starts=24, seed=1000 + i)
            r = min(r, r2, key=lambda q: q.objective)
        # a feasible point below our optimum would refute it (inf, no feasible point, refutes nothing)
        assert r.objective >= ours[i] * (1 - 1e-6), (i, ours[i], r)
        if r.objective > ours[i] * (1 + 1e-6):
            failed.append(i)
            if not variant:
                best = np.min(scan_a_le(*args))
                assert ours[i] <= best * (1 + 1e-6), (i, ours[i], best)
    assert len(failed) <= max_ref_failures, (len(failed), failed)
    return failed


@pytest.mark.slow
def test_optimality_against_multistart_slsqp(params, solved):
    th, tau, res = solved
    assert res.success, res.message
    fr, *_ = fz.flatten_frames(th, tau, params, False, MASK)
    assert res.objective.size >= 1000
    # ceiling: 1 % of the frames.  With scipy 1.17.1 the reference misses none after the retry (14 of
    # the 1,000 before it, 12 of them with no feasible start at all)
    check_against_references(fr, res, range(res.objective.size), variant=False, n_starts=4, max_ref_failures=10)


def test_residuals_bounds_and_certificates(params, solved):
    th, tau, res = solved
    F = res.forces
    assert np.all(np.isfinite(F)) and np.all(F >= 0)
    assert np.all(F <= np.asarray(params.fmax)[None] * (1 + 1e-12))
    assert np.max(res.residual) < 1e-9                      # N m / N
    # recompute the moment balance independently from the returned forces
    M = res.moment_arms
    mom = np.einsum("...ij,...j->...i", M, F)
    assert np.max(np.abs(mom[..., :3] - tau)) < 1e-9
    assert np.max(np.abs(mom[..., 3])) < 1e-9
    assert np.all(np.isfinite(res.certified_gap)) and np.all(res.certified_gap >= -1e-7)
    # virtual muscles of digits 3-4 stay silent
    assert np.max(F[:, 1:3, 10]) < 1e-6 * np.max(F[:, 1:3, :])
    # alpha only where its muscle is active, and inside [0, 1]
    a = res.alpha
    assert np.all((a[np.isfinite(a)] >= -1e-12) & (a[np.isfinite(a)] <= 1 + 1e-12))


def test_variant_is_one_convex_qp_and_matches_slsqp(params):
    th, tau = random_frames(30, seed=5)
    res = solve_tendon_forces(th, tau, params, passive=False, form="variant")
    assert res.success
    assert np.max(res.certified_gap) <= 1e-12               # the QP optimum is its own certificate
    fr, *_ = fz.flatten_frames(th, tau, params, False, MASK)
    # ceiling: 2 of the 40 frames.  On a fresh install (jax 0.10.2, numpy 2.4.6, scipy 1.17.1) 6 starts
    # find no feasible point on frame 69; the 24 of the retry do, so none is missed after it
    check_against_references(fr, res, range(0, res.objective.size, 3), variant=True, n_starts=6,
                             max_ref_failures=2)


def test_dual_certificate_on_a_known_qp():
    """min x0^2 + 2 x1^2 s.t. x0 + x1 + x2 = 1, x0 - x1 = 0.2, x >= 0 (x2 weightless, no upper bound given):
    the minimum is 0.04 at (0.2, 0, 0.8), x1 held at its bound by a positive multiplier."""
    qp = ConvexQP(np.array([1.0, 2.0, 0.0]), np.array([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]]), np.array([1.0, 0.2]),
                  np.zeros(3), np.full(3, np.inf), 1.0, 1.0, 0.5, False)
    best = np.array([0.2, 0.0, 0.8])
    assert infeasibility(qp, best) < 1e-15
    assert dual_lower_bound(qp, best) == pytest.approx(0.04, rel=1e-12)
    # from any other feasible point the estimated multipliers are wrong, but the bound stays a bound
    rng = np.random.default_rng(0)
    for t in rng.uniform(0.0, 0.4, 20):
        z = np.array([0.2 + t, t, 0.8 - 2 * t])
        assert infeasibility(qp, z) < 1e-15
        assert dual_lower_bound(qp, z) <= 0.04 * (1 + 1e-12)


def test_positive_homogeneity(params):
    th, tau = random_frames(8, seed=2)
    base = solve_tendon_forces(th, tau, params, passive=False)
    for s in (1e-3, 10.0):       # F_max does not bind at these sizes
        sc = solve_tendon_forces(th, tau * s, params, passive=False)
        assert np.allclose(sc.forces, base.forces * s, rtol=1e-6, atol=1e-9 * s * np.max(base.forces))


def test_infeasible_frames_are_reported_not_returned(params):
    th, tau = random_frames(3, seed=9)
    th, tau = th[:, 0], tau[:, 0].copy()                    # index finger only
    p0 = TendonParams(*[np.asarray(f)[0] for f in params])
    tau[1] = [500.0, 0.0, 0.0]                              # beyond every F_max x moment arm
    res = solve_tendon_forces(th, tau, p0, passive=False)
    assert res.status[0] == OPTIMAL and res.status[2] == OPTIMAL
    assert res.status[1] == INFEASIBLE and np.all(np.isnan(res.forces[1])) and np.isnan(res.objective[1])
    assert not res.success and "infeasible" in res.message
    # no non-negative forces at all: every MCP-crossing unit abducts the same way, so M4 F = 0 forces
    # them to zero, and then no muscle is left to balance an MCP torque
    abd = np.abs(np.asarray(p0.abd))
    p1 = p0._replace(abd=abd)
    res1 = solve_tendon_forces(th, np.array([[2e-3, 1e-3, 5e-4]] * 3), p1, passive=False)
    assert np.all(res1.status == INFEASIBLE)
    assert np.all(np.isnan(res1.forces))
    assert np.all(res1.residual > 1e-6)                     # the best point found is reported, not returned


def test_parameter_samples_are_batched_inputs(params):
    """Monte-Carlo layout: (S, 1) parameter samples against (1, T) frames equals a loop over samples."""
    rng = np.random.default_rng(4)
    T, S = 6, 3
    th = np.radians(rng.uniform([0, 0, 0], [80, 90, 60], (T, 3)))
    tau = np.abs(rng.normal(0, 1e-3, (T, 3)))
    p0 = TendonParams(*[np.asarray(f)[0] for f in params])
    fac = rng.uniform(0.8, 1.2, (S, 1))
    ps = p0._replace(flex_d=np.asarray(p0.flex_d) * fac[..., None, None],
                     flex_y=np.asarray(p0.flex_y) * fac[..., None, None],
                     pcsa=np.asarray(p0.pcsa) * fac[..., None], fmax=np.asarray(p0.fmax) * fac[..., None],
                     chi_rb=np.full((S, 1), p0.chi_rb), chi_ub=np.full((S, 1), p0.chi_ub),
                     keps_ub=np.zeros((S, 1)), keps_rb=np.zeros((S, 1)),
                     passive=np.broadcast_to(p0.passive, (S, 1, 4)))
    batch = solve_tendon_forces(th[None], tau[None], ps, passive=True)
    assert batch.forces.shape == (S, T, 11)
    for s in range(S):
        one = TendonParams(*[np.asarray(f)[s, 0] if np.ndim(f) >= 1 and np.shape(f)[0] == S else f for f in ps])
        single = solve_tendon_forces(th, tau, one, passive=True)
        assert np.allclose(batch.forces[s], single.forces, rtol=1e-7, atol=1e-12)


def test_estimator_interface(params):
    th, tau = random_frames(4, seed=1)
    est = TendonForceSolver(params, passive=False, compare_variant=True)
    assert est.fit(th, tau) is est
    assert est.forces_.shape == (4, 4, 11) and est.success_ and est.score() == 1.0
    assert est.form_gap_.shape == (4, 4)
    assert np.all(np.isfinite(est.variant_objective_))


def test_local_search_never_worse_than_grid_scan(params):
    """The default search from the relaxation's candidate finds at least the grid scan's minimum."""
    th, tau = random_frames(60, seed=21)                     # 240 digit-frames, ~half not settled by [0, 1]
    loc = solve_tendon_forces(th, tau, params, passive=False)
    grd = solve_tendon_forces(th, tau, params, passive=False, search="grid")
    assert loc.success and grd.success
    assert np.all(np.isfinite(loc.objective))
    rel = (loc.objective - grd.objective) / grd.objective
    assert np.max(rel) <= 1e-8, np.max(rel)
    # and it needs far fewer convex QPs
    assert loc.n_qp < 0.8 * grd.n_qp, (loc.n_qp, grd.n_qp)
    with pytest.raises(ValueError, match="search"):
        solve_tendon_forces(th, tau, params, passive=False, search="bisect")


def test_time_neighbour_phases_give_the_same_minima(params, monkeypatch):
    """The two-phase search along time (used from ``search.PHASED_MIN`` searched frames on) only changes where
    the a_LE search starts: forced on for a small movement it finds the single-phase minima."""
    T, S = 40, 3
    th, tau, ps = flexion_samples(params, T, S, seed=7)
    calls = []
    orig = search.search_local
    monkeypatch.setattr(search, "search_local", lambda *a, **k: calls.append(1) or orig(*a, **k))
    one = solve_tendon_forces(th[None], tau[None], ps)
    n_one = len(calls)
    monkeypatch.setattr(search, "PHASED_MIN", 0)
    two = solve_tendon_forces(th[None], tau[None], ps)
    assert (n_one, len(calls) - n_one) == (1, 2)          # one phase by default here, two when forced
    assert one.success and two.success
    rel = (two.objective - one.objective) / one.objective
    assert np.max(np.abs(rel)) <= 1e-8, np.max(np.abs(rel))


@pytest.mark.slow
def test_local_search_matches_a_dense_grid(params):
    """Against a 201-point scan over a_LE (each cell refined), on 2,000 random frames: within 1e-6.  Two kinds
    of minimum the search used to stop short of (up to 2.2e-5 above, 10 rounds spent): on a kink whose
    one side is nearly linear and the other strongly curved, and on the feasibility boundary of a_LE
    (docs/stage2.md).  Seed 5 of the same distribution holds one frame whose minimum lies in a basin
    between the anchors that the local search does not visit (1.1e-2 above); see docs/stage2.md."""
    th, tau = random_frames(500, seed=11)
    loc = solve_tendon_forces(th, tau, params, passive=False)
    dense = solve_tendon_forces(th, tau, params, passive=False, search="grid", grid=201)
    assert loc.success and dense.success
    rel = (loc.objective - dense.objective) / dense.objective
    assert np.max(rel) <= 1e-6, (np.max(rel), np.argmax(rel))


def test_api_forces_leaves_a_digit_with_a_missing_joint_not_computed():
    """issue 19: ``handdyn.forces`` used to turn the missing joint's NaN angles and torques into zeros, so the
    digit solved as an 'optimal' zero-torque movement.  It must come out as not computed, with its status."""
    from handdyn.core.io import trial_from_arrays
    from handdyn.examples import make_example_trial
    from handdyn.stage2.forces import NOT_COMPUTED, NOT_COMPUTED_NAME

    full = make_example_trial(duration_s=0.5)
    cols = {k: v for k, v in full.angles_deg_table().items() if k != "little_dip"}   # the little DIP unrecorded
    tr = trial_from_arrays(full.time, cols, hand_length_mm=full.hand_length_m * 1e3, name="no-little-dip")
    res = handdyn.forces(tr)
    n = res.status.shape[0]                                   # frames of the smoothed, resampled trial
    assert n > 10 and res.forces.shape == (n, 4, N_TENDONS)
    assert np.all(res.status[:, 3] == NOT_COMPUTED)
    assert np.isnan(res.forces[:, 3]).all() and np.isnan(res.objective[:, 3]).all()
    assert not res.kkt_ok[:, 3].any()
    assert res.status_counts()[NOT_COMPUTED_NAME] == n
    assert "not computed" in res.message and "[3]" in res.message
    # the recorded digits are exactly what the complete trial gives them
    ref = handdyn.forces(full)
    np.testing.assert_array_equal(res.status[:, :3], ref.status[:, :3])
    np.testing.assert_allclose(res.forces[:, :3], ref.forces[:, :3], rtol=1e-12, atol=1e-9)


def test_frame_blocks_cut_whole_rows():
    """The block rule: consecutive ranges covering every frame once, whole rows, at most ``block`` frames
    unless one row is longer."""
    from handdyn.stage2.batch import frame_blocks
    assert frame_blocks(10, 1, 100) == [(0, 10)]
    assert frame_blocks(0, 5, 100) == [(0, 0)]
    assert frame_blocks(300, 40, 100) == [(0, 80), (80, 160), (160, 240), (240, 300)]
    assert frame_blocks(300, 150, 100) == [(0, 150), (150, 300)]   # a row longer than a block stays whole
    for n, row, block in ((1000, 7, 64), (1001, 1, 1000), (4096, 150, 32768)):
        bl = frame_blocks(n, row, block)
        assert bl[0][0] == 0 and bl[-1][1] == n
        assert all(b0[1] == b1[0] for b0, b1 in zip(bl, bl[1:]))
        assert all(a % row == 0 and (b - a <= max(block, row)) for a, b in bl)


def test_blocked_solve_equals_one_block(params):
    """Cutting a large batch into blocks of whole movements (the default for > ``batch.FRAME_BLOCK`` frames)
    gives the one-block minima and counts every QP."""
    T, S = 30, 4
    th, tau, ps = flexion_samples(params, T, S, seed=8)
    one = solve_tendon_forces(th[None], tau[None], ps)
    blocked = solve_tendon_forces(th[None], tau[None], ps, block=2 * T)      # two movements per block
    assert one.success and blocked.success and blocked.forces.shape == one.forces.shape == (S, T, 11)
    rel = (blocked.objective - one.objective) / one.objective
    assert np.max(np.abs(rel)) <= 1e-8, np.max(np.abs(rel))
    assert np.allclose(blocked.alpha, one.alpha, atol=1e-6, equal_nan=True)
    assert np.allclose(blocked.forces, one.forces, rtol=1e-6, atol=1e-9)
    assert np.array_equal(blocked.status, one.status)
    assert blocked.n_qp > S * T                            # the relaxations of every block at least


def test_a_small_solve_pads_every_call_to_one_size(params, monkeypatch):
    """A solve that fits in one chunk loads few kernels (``batch.size_floor``): every compiled call of the
    search is padded to at least the size of its first (calls with several points per frame may be larger);
    a large solve keeps the small sizes for stragglers."""
    from handdyn.stage2 import batch
    assert batch.size_floor(240, 1024) == 256 and batch.size_floor(600, 1024) == 1024
    assert batch.size_floor(5000, 1024) == 0
    assert batch.bucket(3, 1024, 256) == 256 and batch.bucket(3, 1024) == 16 and batch.bucket(700, 1024, 256) == 1024
    sizes = []
    orig = batch.evaluate_packed
    monkeypatch.setattr(batch, "evaluate_packed", lambda sub, *a, **k: sizes.append(sub.shape[0]) or orig(sub, *a, **k))
    th, tau = random_frames(60, seed=21)                     # 240 digit-frames, about half searched
    res = solve_tendon_forces(th, tau, params, passive=False)
    assert res.success and len(sizes) > 5
    assert min(sizes) == 256 and len(set(sizes)) <= 2, sorted(set(sizes))


def test_the_preloaded_kernels_are_the_ones_a_small_solve_calls(params, monkeypatch):
    """``batch.preload`` (started by every solve, beside its first pass) builds its calls as ``run`` does:
    the same layouts, backends, argument structure, shapes, dtypes and array kinds, so that a fresh
    process's kernels load beside each other instead of one after another at their first calls (a
    preload of another signature would load a kernel nobody calls, silently)."""
    import jax
    from handdyn.stage2 import batch

    def signature(args, layout, backend):
        leaves, tree = jax.tree_util.tree_flatten(args)
        return (id(layout), type(backend).__name__, str(tree),
                tuple((type(x).__module__.split(".")[0], np.shape(x), np.asarray(x).dtype.str) for x in leaves))
    called, preloaded = set(), set()
    orig_eval, orig_pre = batch.evaluate_packed, batch.preload_packed

    def evaluate(*a, layout, backend, kappa):
        called.add(signature(a, layout, backend))
        return orig_eval(*a, layout=layout, backend=backend, kappa=kappa)

    def preload(*a, layout, backend):
        preloaded.add(signature(a, layout, backend))
        return orig_pre(*a, layout=layout, backend=backend)
    monkeypatch.setattr(batch, "evaluate_packed", evaluate)
    monkeypatch.setattr(batch, "preload_packed", preload)
    # run the preloads inline, so that the test does not depend on the machine's cores
    monkeypatch.setattr(batch, "in_background", lambda *tasks: [t() for t in tasks] and [])
    th, tau = random_frames(60, seed=21)                     # 240 digit-frames: calls of 256 problems
    res = solve_tendon_forces(th, tau, params, passive=False)
    assert res.success
    # every preload is used, and every call of the solve's size (256) was preloaded; the search's calls with
    # several points per frame may be larger (test_a_small_solve_pads_every_call_to_one_size) and load then
    at_floor = {c for c in called if c[3][0][1][0] == 256}
    assert len(preloaded) == 3 and at_floor == preloaded, (at_floor - preloaded, preloaded - at_floor)
