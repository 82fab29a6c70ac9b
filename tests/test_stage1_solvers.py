"""Stage I's solvers and parameterisations as interfaces (issue 19, item 3).

1. The device solver :class:`LevenbergMarquardt` and the host solver :class:`BoundedTrustRegion` reach the
   optimum ``scipy.optimize.least_squares`` finds on an analytic bounded problem, with the bound active and
   inactive.
2. A parameterisation written outside the package (here: the single actuator with beta fixed, 5J
   parameters) is one class: :func:`run_starts` solves it with either solver and recovers a generated
   movement.
3. ``ActuatorIdentifier("trf")`` (the LM's starts, scipy's trust-region reflective solver) identifies a
   generated chain as the LM does, and reports its own status and work counts.
"""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

import handdyn  # noqa: F401  (configures JAX: float64)
from handdyn.core.parameters import load_model
from handdyn.stage1.identify import ActuatorIdentifier, fit_metrics
from handdyn.stage1.parameterisation import SINGLE, residual_function, run_starts, simulate_actuator
from handdyn.stage1.solvers import BoundedTrustRegion, LevenbergMarquardt

from generated_models import actuator_movement, batch_chain as batch, planar_serial as planar

DT = 1.0 / 120.0
T_MOVE = 0.5


def movement(chain, flex_deg, seed: int):
    return actuator_movement(chain, flex_deg, seed, T_MOVE, DT)

T = np.linspace(0.0, 1.0, 40)
Y = 2.0 * np.exp(-1.5 * T) + 0.01 * np.sin(17 * T)


def _res_np(z):
    return z[1] * np.exp(z[0] * T) - Y


def _res_jax(z):
    return z[1] * jnp.exp(z[0] * jnp.asarray(T)) - jnp.asarray(Y)


@pytest.mark.parametrize("hi1", [5.0, 1.5])           # the amplitude bound inactive, then active
def test_solvers_reach_scipys_optimum_on_an_analytic_problem(hi1):
    lo, hi = np.array([-5.0, 0.1]), np.array([5.0, hi1])
    z0 = np.array([0.5, 1.0])
    ref = least_squares(_res_np, z0, bounds=(lo, hi), method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    lm = jax.jit(lambda z: LevenbergMarquardt(iterations=60).minimize(_res_jax, z, jnp.asarray(lo),
                                                                     jnp.asarray(hi)))(jnp.asarray(z0))
    c_ref = 0.5 * ref.fun @ ref.fun
    assert int(lm.n_accepted) > 0 and np.asarray(lm.jtj).shape == (2, 2)
    assert np.all(np.asarray(lm.z) >= lo) and np.all(np.asarray(lm.z) <= hi)
    if hi1 > 2:
        np.testing.assert_allclose(np.asarray(lm.z), ref.x, rtol=0, atol=1e-6)
        assert float(lm.cost) == pytest.approx(c_ref, rel=1e-8)
    else:
        # The projected step (the full step, then clipped) converges slowly along a free coordinate coupled
        # to an active bound: measured 0.68 % above the optimum after 20 iterations, 0.21 % after 60, 0.03 %
        # after 200.  Recorded as the production solver's known limit (an active-set step would change
        # every fit with a parameter at a bound); the trust-region solver below reaches the optimum.
        assert c_ref <= float(lm.cost) < 1.005 * c_ref
    host = BoundedTrustRegion().minimize_host(lambda u, x: _res_np(x), lambda u, x: np.stack(
        [x[1] * T * np.exp(x[0] * T), np.exp(x[0] * T)], -1), z0[None], lo[None], hi[None])
    np.testing.assert_allclose(host.z[0, 0], ref.x, rtol=0, atol=1e-6)
    assert host.code[0, 0] == 0 and host.n_evaluations[0, 0] > 0 and host.message[0][0]
    if hi1 < 2:
        assert ref.x[1] == pytest.approx(hi1) and float(lm.z[1]) == pytest.approx(hi1)


@dataclass(frozen=True)
class FixedBeta:
    """The single actuator with each joint's beta fixed: z = the first 5 rows (5J log-parameters)."""

    log_beta: tuple

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        full = residual_function(d, dt, n, family, n_sub, n_grade, angle_scale, torque_w)
        tail = jnp.asarray(self.log_beta)
        return lambda z: full(jnp.concatenate([z, tail]))


def fixed_beta_problem(p, cfg):
    """Bounds (log), the :class:`FixedBeta` parameterisation at the generating betas and the true
    log-parameters of the generated movement's actuator ``p`` (1, 6, J)."""
    J = p.shape[-1]
    lo = np.log(np.array([cfg["gain_min"]] * 4 + [cfg["alpha_min"]]).repeat(J))
    hi = np.log(np.array([cfg["gain_max"]] * 4 + [cfg["alpha_max"]]).repeat(J))
    return lo, hi, FixedBeta(tuple(np.log(p[0, 5]))), np.log(p[0, :5]).ravel()


@pytest.fixture(scope="module")
def planar2():
    chain = planar(2)
    p, th, dth, ddth = movement(chain, (40.0, 30.0), seed=7)
    cfg = load_model(overrides={"stage1": {"pad_frames": 8}}).section("stage1")
    idf = ActuatorIdentifier("lm", detect_onset=False)
    on = idf.prepare_arrays(th, dth, ddth, batch(chain), DT, cfg)
    return p, th, dth, ddth, chain, idf.problem_.data(on, 8), cfg


@pytest.mark.parametrize("solver", [LevenbergMarquardt(iterations=25), BoundedTrustRegion(max_evaluations=60)],
                         ids=["lm", "trf"])
def test_a_parameterisation_from_outside_is_one_class(planar2, solver):
    p, th, *_, data, cfg = planar2
    J = p.shape[-1]
    lo, hi, param, z_true = fixed_beta_problem(p, cfg)
    z0 = np.clip(z_true + np.random.default_rng(1).normal(0.0, 0.3, z_true.shape), lo, hi)
    n = int(data.theta.shape[1])
    kw = dict(n=n, family="gamma", n_sub=1, n_grade=int(cfg["grade_steps"]))
    sol = run_starts(solver, param, z0[None, None], data, lo[None], hi[None], None, DT, np.radians(1.0), 1.0, **kw)
    assert sol.z.shape == (1, 1, 5 * J) and sol.n_evaluations[0, 0] > 0
    start = run_starts(LevenbergMarquardt(iterations=0), param, z0[None, None], data, lo[None], hi[None], None, DT,
                       np.radians(1.0), 1.0, **kw)
    assert sol.cost[0, 0] < 0.01 * start.cost[0, 0]
    params = np.exp(np.concatenate([sol.z[0, 0], np.log(p[0, 5])])).reshape(6, J)
    d1 = jax.tree_util.tree_map(lambda a: a[0], data)
    s = simulate_actuator(jnp.asarray(params), d1, DT, n, "gamma", 2, int(cfg["grade_steps"]))
    rmse, _ = fit_metrics(s.theta, s.tau, d1)
    assert np.all(np.asarray(rmse) < 0.5), rmse


def test_identifier_with_the_trust_region_solver(planar2):
    p, th, dth, ddth, chain, data, cfg = planar2
    fast = load_model(overrides={"stage1": {
        "pad_frames": 8, "lm": {"grid_alpha": 4, "grid_beta": 4, "n_starts": 1, "equation_error_candidates": 2,
                                "trf": {"citation": "test: a short run", "max_evaluations": 40}},
        "gps": {"max_onset_moves": 0}}})
    out = {}
    for method in ("lm", "trf"):
        idf = ActuatorIdentifier(method, model=fast, detect_onset=False).fit_arrays(
            th, dth, ddth, batch(chain), DT, names=["c"], joint_names=["a", "b"])
        out[method] = idf.result_.digits["c"]
    f = out["trf"]
    print(f"\nlm RMSE {np.round(out['lm'].rmse_deg, 4)}, trf RMSE {np.round(f.rmse_deg, 4)} deg; "
          f"trf {f.n_simulations} simulations, {f.n_iterations} iterations")
    assert f.status == "trf-done" and "trust-region reflective" in f.message
    assert np.all(f.rmse_deg < 0.5) and np.all(f.torque_nmse < 0.1)
    assert f.n_simulations > 0 and f.n_jacobians == f.n_iterations > 0
    # the same problem from the same start: the two solvers end near one optimum
    assert np.max(np.abs(f.rmse_deg - out["lm"].rmse_deg)) < 0.1


def test_fit_status_is_enumerated_and_ordered(planar2):
    """One success rule over one ordered code: a tolerance miss and an evaluation cap come out as codes."""
    from handdyn.stage1.status import FitStatus, assess, is_success, worst

    assert [is_success(c) for c in FitStatus] == [True, True, True, False, False, False, False]
    assert assess(FitStatus.MAX_ITERATIONS, True, False) == FitStatus.TORQUE_ABOVE_TOLERANCE
    assert assess(FitStatus.CONVERGED, False, False, False) == FitStatus.NON_FINITE
    assert assess(FitStatus.CONVERGED, True, False, False) == FitStatus.MOTION_BEFORE_ONSET
    assert worst([]) == FitStatus.CONVERGED and worst([0, 3, 2]) == FitStatus.TORQUE_ABOVE_TOLERANCE
    p, th, dth, ddth, chain, data, cfg = planar2
    base = {"pad_frames": 8, "lm": {"grid_alpha": 4, "grid_beta": 4, "n_starts": 1, "equation_error_candidates": 2,
                                    "trf": {"citation": "test: 3 evaluations", "max_evaluations": 3}},
            "gps": {"max_onset_moves": 0}}
    # a torque tolerance no fit can meet
    strict = load_model(overrides={"stage1": {**base, "torque_nmse_tol": 1e-12}})
    f = ActuatorIdentifier("lm", model=strict, detect_onset=False).fit_arrays(
        th, dth, ddth, batch(chain), DT, names=["c"]).result_.digits["c"]
    assert f.code == FitStatus.TORQUE_ABOVE_TOLERANCE and not f.success
    assert f.as_dict()["status_code"] == "TORQUE_ABOVE_TOLERANCE" and "torque-nmse-above-tol" in f.status
    # the trust-region solver stopped by its evaluation cap: a usable fit, reported as such
    capped = load_model(overrides={"stage1": base})
    idf = ActuatorIdentifier("trf", model=capped, detect_onset=False).fit_arrays(
        th, dth, ddth, batch(chain), DT, names=["c"])
    f = idf.result_.digits["c"]
    assert f.code == FitStatus.MAX_ITERATIONS and f.success == bool((f.torque_nmse < 0.1).all())
    assert idf.result_.code == FitStatus.MAX_ITERATIONS


def test_stroke_and_central_identifiers_take_arrays(planar2):
    """The N-stroke actuator and the central controller fit chains given as arrays (any J), as the single
    actuator does: a 2-joint chain with 2 strokes, and with a 1-input map learned from perturbed hands."""
    from handdyn.stage1.central import CentralIdentifier, CentralMap
    from handdyn.stage1.strokes import StrokeIdentifier

    p, th, dth, ddth, chain, data, cfg = planar2
    fast = load_model(overrides={"stage1": {
        "pad_frames": 8, "lm": {"grid_alpha": 4, "grid_beta": 4, "n_starts": 1, "equation_error_candidates": 2},
        "gps": {"max_onset_moves": 0},
        "strokes": {"grid": 2, "n_starts": 2, "iterations": 5, "onset_grid": [0.3, 0.6], "duration_grid": [0.5],
                    "shift_fractions": [0.5]}}})
    s = StrokeIdentifier(2, model=fast, detect_onset=False).fit_arrays(th, dth, ddth, batch(chain), DT,
                                                                       names=["c"], joint_names=["a", "b"])
    f1, f2 = s.stroke_fits_["c"]
    assert s.n_strokes_.tolist() == [2] and s.strokes_.shape == (1, 1, 4) and s.params_.shape == (1, 6, 2)
    assert f2.lm_cost <= f1.lm_cost and np.all(np.isfinite(s.result_.digits["c"].rmse_deg))
    hands = p[None] * np.exp(np.random.default_rng(2).normal(0.0, 0.2, (6,) + p.shape))    # (6, 1, 6, 2)
    cmap = CentralMap().fit(hands)
    assert cmap.layout_ == (1, 6, 2)
    c = CentralIdentifier(1, cmap, model=fast).fit_arrays(th, dth, ddth, batch(chain), DT)
    assert c.params_.shape == (1, 6, 2) and c.z_.shape == (1,) and np.isfinite(c.rmse_deg_).all()
    assert c.result_.code == 0



def test_unit_groups_cover_every_unit_once():
    from handdyn.stage1.parameterisation import unit_groups
    assert [g.tolist() for g in unit_groups(4, 2)] == [[0, 1], [2, 3]]
    assert [g.tolist() for g in unit_groups(5, 2)] == [[0, 1, 2], [3, 4, 3]]      # padded to one shape
    assert [g.tolist() for g in unit_groups(3, 8)] == [[0], [1], [2]]
    assert [g.tolist() for g in unit_groups(4, 1)] == [[0, 1, 2, 3]]


def _three_units(planar2):
    """Three units x two starts of the fixed-beta problem of ``planar2``: (solve_units args, kwargs)."""
    p, th, *_, data, cfg = planar2
    lo, hi, param, z_true = fixed_beta_problem(p, cfg)
    U = 3
    z0 = np.clip(z_true + np.random.default_rng(3).normal(0.0, 0.3, (U, 2, z_true.size)), lo, hi)
    dataU = jax.tree_util.tree_map(lambda a: np.repeat(np.asarray(a), U, axis=0), data)
    kw = dict(n=int(data.theta.shape[1]), family="gamma", n_sub=1, n_grade=int(cfg["grade_steps"]))
    return (param, LevenbergMarquardt(iterations=6), z0, dataU, np.tile(lo, (U, 1)), np.tile(hi, (U, 1)), None, DT,
            np.radians(1.0), 1.0), kw


def test_units_split_over_threads_give_the_one_batch_result(planar2):
    """Stage I's units run on several host threads (``solve_units``): the same solutions as one batch, also
    when the threads run many such kernels at once (the LAPACK LU the LM step once used deadlocked there)."""
    from concurrent.futures import ThreadPoolExecutor

    from handdyn.stage1.parameterisation import solve_units
    args, kw = _three_units(planar2)
    one = solve_units(*args, threads=1, **kw)
    split = solve_units(*args, threads=2, **kw)
    assert split[0].shape == one[0].shape == (3, 2, args[2].shape[-1])
    np.testing.assert_allclose(split[0], one[0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(split[1], one[1], rtol=1e-12, atol=0)
    np.testing.assert_allclose(split[3], one[3], rtol=1e-10, atol=1e-300)
    assert np.all(np.isfinite(one[1])) and np.all(one[1] > 0)
    # many threaded solves at once from several caller threads: all finish, each equal to the same split
    # run alone (groups of one unit compile to scalar code, whose rounding differs from a batch's)
    alone = solve_units(*args, threads=3, **kw)
    with ThreadPoolExecutor(4) as ex:
        again = list(ex.map(lambda _: solve_units(*args, threads=3, **kw), range(8)))
    for r in again:
        np.testing.assert_array_equal(r[1], alone[1])


@pytest.mark.parametrize("n_extra", [0, 2], ids=["single", "two-strokes"])
def test_the_threaded_lm_kernel_has_no_custom_call(planar2, n_extra):
    """The compiled LM batch runs on several host threads at once (``solve_units``).  A custom call in it that
    waits on XLA's own pool (LAPACK's batched LU did) can occupy every pool thread and deadlock, so the
    kernel is plain XLA code: its lowered text has no custom call, for the single actuator and for the
    sub-movement parameter vectors (the step's Cholesky has constant code size, whatever their length)."""
    p, th, *_, data, cfg = planar2
    d1 = jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), data)
    n = int(data.theta.shape[1])
    J = p.shape[-1]
    res = residual_function(d1, DT, n, "gamma", 1, int(cfg["grade_steps"]), np.radians(1.0), 1.0, n_extra)
    P = 6 * J + n_extra * (2 + J)
    lo, hi = jnp.full(P, -10.0), jnp.full(P, 10.0)
    batched = jax.vmap(lambda z: LevenbergMarquardt(iterations=2).minimize(res, z, lo, hi))
    text = jax.jit(batched).lower(jnp.zeros((2, P))).as_text()
    assert "custom_call" not in text, [ln for ln in text.splitlines() if "custom_call" in ln][:3]
