"""Sub-movement (multi-stroke) actuator of Stage I (issue 10).

Real reach-to-grasp flexions are rarely one bell-shaped stroke: velocity has several peaks and the glove MCP
often extends before it flexes.  The source's actuator (:mod:`handdyn.stage1.actuator`) pulls every joint
toward one end posture.  Here a movement is a *sequence of N strokes per digit*: each stroke is the
source's two-component actuator pulling toward its own target posture from its own onset, and a new
stroke takes over from the previous one by moving the target with a minimum-jerk profile (Flash & Hogan
1985, J Neurosci 5:1688; the superposition of sub-movements in the equilibrium trajectory of Flash & Henis
1991, J Cogn Neurosci 3:220; Plamondon 1995, Biol Cybern 72:295 composes rapid movements of several
strokes the same way, one lognormal impulse per stroke).  For joint j::

    theta_ref(t)  = theta_end + sum_{k=2..N} Delta_k (1 - m(u_k)),     u_k = clip((t - t0_k) / D_k, 0, 1)
    dtheta_ref(t) = dtheta_end - sum_{k=2..N} Delta_k m'(u_k) / D_k,   m(u) = 10u^3 - 15u^4 + 6u^5
    tau = -q(t) [Kp_f (theta - theta_ref) + Kd_f (dtheta - dtheta_ref)]
          -s(t/T) [Kp_e (theta - theta_ref) + Kd_e (dtheta - dtheta_ref)]

so stroke 1 pulls from the onset toward ``theta_end + sum_k Delta_k``, stroke k (onset t0_k s after the
movement onset, duration D_k s) moves the target by ``-Delta_k``, and the last target is the measured end
posture.  With N = 1 there is no sum and the torque is the source's (the same compiled code:
:func:`handdyn.stage1.simulate._targets`).  The damping pulls toward the target's velocity, as a PD
controller tracking a virtual trajectory does.

Inputs: the strokes share the digit's gains and time functions (one actuator per joint whose target moves;
giving each stroke its own 18 parameters would cost 22 inputs per stroke and leave them unidentifiable
from one trajectory).  A stroke adds 5 inputs per digit -- onset t0 (s), duration D (s) and the target
shift Delta of each joint (rad) -- so a digit with N strokes uses ``18 + 5 (N - 1)`` free parameters
(:func:`n_inputs`).  Stroke parameters are held as (..., N - 1, 5) arrays in :data:`STROKE_FIELDS` order.
For a chain of J joints (any :class:`~handdyn.core.chain.SerialChain`) a stroke has 2 + J inputs (onset,
duration, one shift per joint) and a digit ``6 J + (2 + J) (N - 1)``; everything below is generic in J.

Identification reuses Stage I's: the N = 1 fit is :class:`~handdyn.stage1.identify.ActuatorIdentifier`
unchanged; stroke N + 1 is added to the N-stroke solution -- candidate (onset, duration) pairs on a grid,
the target shift of each one Gauss-Newton step from zero (the simulation is linear in a small shift) or a
fraction of the net movement (large shifts, which the local step misses), the cheapest candidates by
simulated cost start the same bounded Levenberg-Marquardt
(:class:`~handdyn.stage1.solvers.LevenbergMarquardt`) over all parameters, and the N-stroke solution with a null
stroke is kept when nothing beats it, so the fit never gets worse with N.

Choosing N: BIC = n_eff ln(MSE) + k ln(n_eff) (or AIC with 2k) on the kinematic residuals of the final
simulation over the whole analysis window, k = n_inputs, with the package's one definition of the criterion
and of the effective samples (:mod:`handdyn.stage1.model_selection`: the three joints of a digit are one
series, ``n_eff = frames x 2 f_c / f_s``, 12 for a 1.2 s movement at 5 Hz / 120 Hz).  With counts that small the
penalty of a stroke is large (5 ln n_eff ~ 12): a stroke must cut the MSE by a factor
exp(5 ln(n_eff) / n_eff) (about 2.8 at n_eff = 12) to be chosen.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit
from ..core.dynamics import Chain
from ..core.parameters import JOINTS, ModelParameters
from ..errors import InputError
from .actuator import (bounds_array, joint_labels, minimum_jerk, n_params, params_table,  # noqa: F401
                       reference, regressors)   # minimum_jerk, reference: re-exported (defined with the actuator)
from .identify import (ActuatorIdentifier, IdentificationResult, fit_gains, fit_group, host_fit_metrics,
                       simulate_digits, simulate_fit, stage1_solver)  # simulate_digits: re-exported
from .parameterisation import StrokeActuator, cost_batch, residual_function, run_starts
from .model_selection import effective_samples, information_criteria
from .problem import FitData, FitProblem
from .simulate import Boundary, SimResult, simulate
from .status import FitStatus, assess, is_success

STROKE_FIELDS = ("onset", "duration", "shift_mcp", "shift_pip", "shift_dip")
STROKE_UNITS = {"onset": "s", "duration": "s", "shift_mcp": "rad", "shift_pip": "rad", "shift_dip": "rad"}
INPUTS_PER_STROKE = len(STROKE_FIELDS)


def stroke_width(n_joints: int = 3) -> int:
    """Inputs of one extra stroke of a chain of ``n_joints`` joints: onset, duration, one shift per joint."""
    return 2 + int(n_joints)


def n_inputs(n_strokes: int, n_joints: int = 3) -> int:
    """Free parameters (inputs) of one digit of ``n_joints`` joints with ``n_strokes`` strokes:
    6 J + (2 + J) (N - 1) (18 + 5 (N - 1) for the seed's J = 3)."""
    return n_params(n_joints) + stroke_width(n_joints) * (int(n_strokes) - 1)


# ----------------------------------------------------------------------------------------------- model
def simulate_strokes(params, strokes, chain: Chain, boundary: Boundary, dt, n_frames: int, *,
                     family: str = "gamma", n_sub: int = 2, n_grade: int = 8) -> SimResult:
    """Forward simulation with sub-movements: :func:`handdyn.stage1.simulate.simulate` with extra
    ``strokes`` (..., K, 2 + J) (onset s, duration s, shifts rad) broadcast against ``params`` (..., 6, J).
    K = 0 gives the single-stroke simulation."""
    strokes = jnp.asarray(strokes, dtype=jnp.float64)
    params = jnp.asarray(params)
    if strokes.shape[-2] == 0:
        # the single-stroke simulation, broadcast over the leading axes the (empty) strokes carry
        batch = jnp.broadcast_shapes(params.shape[:-2], strokes.shape[:-2])
        params = jnp.broadcast_to(params, batch + params.shape[-2:])
    return simulate(params, chain, boundary, dt, n_frames, family=family, n_sub=n_sub, n_grade=n_grade,
                    strokes=strokes)


def stroke_targets(theta_end, strokes) -> np.ndarray:
    """Target posture of each stroke (N, J) rad: stroke 1 pulls toward theta_end + sum of all shifts, each
    later stroke (in order of onset) removes its own shift; the last target is ``theta_end`` (J,)."""
    st = np.asarray(strokes, float).reshape(-1, stroke_width(np.size(theta_end)))
    order = np.argsort(st[:, 0], kind="stable")
    out = [np.asarray(theta_end, float) + st[:, 2:].sum(0)]
    for k in order:
        out.append(out[-1] - st[k, 2:])
    return np.stack(out)


def strokes_table(strokes, theta_end, joint_names=None) -> list:
    """JSON-ready list of a digit's strokes: stroke 1 (onset 0, the source's actuator) then the extra ones,
    each with onset/duration (s) and the target posture (deg) it pulls toward; joints named ``joint_names``
    (default :func:`~handdyn.stage1.actuator.joint_labels`)."""
    J = int(np.size(theta_end))
    joints = joint_labels(J, joint_names)
    st = np.asarray(strokes, float).reshape(-1, stroke_width(J))
    tg = np.degrees(stroke_targets(theta_end, st))
    order = np.argsort(st[:, 0], kind="stable")
    rows = [{"stroke": 1, "onset_s": 0.0, "duration_s": None,
             "target_deg": {j: float(v) for j, v in zip(joints, tg[0])}}]
    for n, k in enumerate(order):
        rows.append({"stroke": n + 2, "onset_s": float(st[k, 0]), "duration_s": float(st[k, 1]),
                     "shift_deg": {j: float(np.degrees(v)) for j, v in zip(joints, st[k, 2:])},
                     "target_deg": {j: float(v) for j, v in zip(joints, tg[n + 1])}})
    return rows


# ---------------------------------------------------------------------------------------- criterion
# ---------------------------------------------------------------------------------------- fitting
@cached_jit(static_argnames=("n", "family", "n_sub", "n_grade", "n_extra"))
def _candidates(x, data: FitData, dt, onsets, durs, probe, angle_scale, torque_w, *, n, family, n_sub, n_grade,
                n_extra):
    """For each digit's current solution x (D, P) with its last stroke's shift 0, and candidate (onset,
    duration) (D, C): the Gauss-Newton shift of the new stroke from zero (3 probe simulations) and the
    cost 0.5 |r|^2 at that shift (J probe simulations for chains of J joints).  Returns (shifts (D, C, J),
    cost (D, C))."""
    def one_digit(xd, on, du, d):
        res = residual_function(d, dt, n, family, n_sub, n_grade, angle_scale, torque_w, n_extra)
        nj = d.theta.shape[-1]
        w = 2 + nj       # the last stroke: xd[-w] onset, xd[-w + 1] duration, xd[-nj:] shifts

        def one(o, u):
            xc = xd.at[-w].set(o).at[-w + 1].set(u)
            r0 = res(xc)
            R = jax.vmap(lambda e: res(xc.at[-nj:].add(e)))(jnp.eye(nj) * probe)
            J = ((R - r0[None]) / probe).T                                      # (m, J)
            H = J.T @ J
            dlt = -jnp.linalg.solve(H + 1e-6 * jnp.diag(jnp.diag(H) + 1e-30), J.T @ r0)
            r1 = res(xc.at[-nj:].set(dlt))
            c = 0.5 * r1 @ r1
            return dlt, jnp.where(jnp.isfinite(c), c, jnp.inf)
        return jax.vmap(one)(on, du)
    return jax.vmap(one_digit)(x, onsets, durs, data)


@cached_jit(static_argnames=("family",))
def equation_error_strokes(data: FitData, dt, cands, alphas, betas, gmin, gmax, *, family: str):
    """Equation-error initialization (SPEC 5.3) under sub-movements: for candidate strokes ``cands``
    (D, C, K, 2 + J) the target reference is fixed, so the actuator torque along the measured trajectory is
    again linear in each joint's 4 gains; the bound-constrained least-squares fit to tau* on the (alpha,
    beta) grid gives, per candidate, the actuator parameters (D, C, 6, J) of the best grid point per joint
    and its normalized torque misfit (D, C, J).  No simulation."""
    n = data.theta.shape[1]
    t = jnp.arange(n) * dt
    nA, nB = alphas.shape[0], betas.shape[0]
    nj = data.theta.shape[-1]

    def per_digit(th, dth, ts, mk, the, dthe, T, cs):
        y = ts * mk[:, None]

        def per_cand(st):
            ref, dref = reference(t[:, None], the, dthe, st)                      # (n, J)

            def per(alpha, beta):
                A = regressors(t[:, None], T, th, dth, ref, dref, alpha, beta, family) * mk[:, None, None]
                return fit_gains(A, y, gmin, gmax)

            g, c = jax.vmap(jax.vmap(per, in_axes=(None, 0)), in_axes=(0, None))(alphas, betas)
            flat = c.reshape(nA * nB, nj)
            k = jnp.argmin(flat, axis=0)                                           # (J,)
            j = jnp.arange(nj)
            gains = g.reshape(nA * nB, nj, 4)[k, j]                                # (J, 4)
            p = jnp.concatenate([gains.T, alphas[k // nB][None], betas[k % nB][None]], axis=0)
            return p, flat[k, j]
        return jax.vmap(per_cand)(cs)
    bd = data.boundary
    return jax.vmap(per_digit)(data.theta, data.dtheta, data.tau_star, data.mask, bd.theta_end, bd.dtheta_end,
                               bd.T, cands)


def _bounds(cfg, T, n_joints: int = 3):
    """Bounds (D, 2 + J) of one extra stroke of digits of ``n_joints`` joints with movement times T (D,) s:
    onset >= 0, duration in [min_duration_s, T], onset at most T - min_duration_s, target shifts within
    +-max_shift_deg (as rad)."""
    sc = cfg["strokes"]
    dmin = float(sc["min_duration_s"])
    smax = np.radians(float(sc["max_shift_deg"]))
    T = np.asarray(T, float)
    lo = np.stack([np.zeros_like(T), np.full_like(T, dmin)] + [np.full_like(T, -smax)] * int(n_joints), -1)
    # a stroke starts at least min_duration_s before the end of the window: one squeezed against the window
    # end only fits the last frames' smoothing error
    hi = np.stack([np.maximum(T - dmin, 0.0), np.maximum(T, dmin)] + [np.full_like(T, smax)] * int(n_joints), -1)
    return lo, hi


def vector_bounds(cfg, T, K, n_joints: int = 3):
    """Bounds (D, 6J + (2 + J) K) of the parameter vectors of digits with K extra strokes."""
    lo, hi = bounds_array(cfg, n_joints)
    slo, shi = _bounds(cfg, T, n_joints)
    D = len(T)
    xlo = np.concatenate([np.repeat(np.log(lo).ravel()[None], D, 0)] + [slo] * K, axis=1)
    xhi = np.concatenate([np.repeat(np.log(hi).ravel()[None], D, 0)] + [shi] * K, axis=1)
    return xlo, xhi


class StrokeFit(NamedTuple):
    """One digit's fit with N strokes (a chain of J joints): params (6, J) (the actuator, PARAM_NAMES order),
    strokes (N-1, 2 + J) (STROKE_FIELDS for J = 3: s and rad), rmse_deg (J,), torque_nmse (J,), mse_rad2
    (kinematic MSE over joints and frames), n_eff, bic, aic, n_inputs, lm_cost (the LM objective at
    fit_substeps), success (torque NMSE within the tolerance at every joint), joints (their names)."""

    n_strokes: int
    params: np.ndarray
    strokes: np.ndarray
    rmse_deg: np.ndarray
    torque_nmse: np.ndarray
    mse_rad2: float
    n_eff: float
    bic: float
    aic: float
    n_inputs: int
    lm_cost: float
    success: bool
    joints: tuple = JOINTS

    def as_dict(self, theta_end=None) -> dict:
        d = {"n_strokes": self.n_strokes, "n_inputs": self.n_inputs,
             "rmse_deg": {j: float(v) for j, v in zip(self.joints, self.rmse_deg)},
             "torque_nmse": {j: float(v) for j, v in zip(self.joints, self.torque_nmse)},
             "bic": float(self.bic), "aic": float(self.aic), "n_eff": float(self.n_eff),
             "success": bool(self.success), "params": params_table(self.params, joint_names=self.joints)}
        if theta_end is not None:
            d["strokes"] = strokes_table(self.strokes, theta_end, self.joints)
        return d


def add_strokes(P: FitProblem, onset, params1, cfg: dict, family: str, n_max: int, *, cutoff_hz: float,
                progress=None, joint_names=None, method: str = "lm") -> list:
    """Fit N = 1 .. ``n_max`` strokes to the digits of the problem ``P`` (``ActuatorIdentifier.problem_``,
    :meth:`FitProblem.concat`), starting from their single-stroke solution ``params1`` (D, 6, J) at ``onset`` (D,).

    ``joint_names`` label the joints of the results (default :func:`~handdyn.stage1.actuator.joint_labels`);
    ``method`` names the least-squares solver (:func:`~handdyn.stage1.identify.stage1_solver`: "lm" with
    ``[stage1.strokes] iterations``, or "trf").
    Returns, per digit, a list of :class:`StrokeFit` for N = 1 .. n_max (index N - 1)."""
    lmc, sc = cfg["lm"], cfg["strokes"]
    tol = float(cfg["torque_nmse_tol"])
    dt = P.dt
    data = P.data(onset, int(cfg["pad_frames"]))
    n = int(data.theta.shape[1])
    D = int(data.theta.shape[0])
    J = P.n_joints
    npar, sw = n_params(J), stroke_width(J)   # actuator parameters; inputs of one extra stroke
    joints = joint_labels(J, joint_names)
    T = np.asarray(data.boundary.T)
    # the criterion sees the whole analysis window, the frames before the onset (held posture) included
    frames = np.asarray(data.mask).sum(axis=1) + np.asarray(data.pre_n)
    n_eff = effective_samples(frames, dt, cutoff_hz)
    fit_sub = int(cfg.get("fit_substeps", cfg["substeps"]))
    kw_fit = dict(n=n, family=family, n_sub=fit_sub, n_grade=int(cfg["grade_steps"]))
    kw_sim = dict(n=n, family=family, n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    ascale = np.radians(float(lmc["angle_scale_deg"]))
    tw = float(lmc["torque_weight"])
    lo, hi = bounds_array(cfg, J)
    x = np.log(np.clip(np.asarray(params1, float), lo, hi)).reshape(D, npar)
    floor = lo.copy(); floor[:4] = float(lmc["start_gain_floor"])     # as the N = 1 starts
    ng = int(sc["grid"])
    alphas = jnp.exp(jnp.linspace(np.log(cfg["alpha_min"]), np.log(cfg["alpha_max"]), ng))
    betas = jnp.exp(jnp.linspace(np.log(cfg["beta_min"]), np.log(cfg["beta_max"]), ng))
    gmin, gmax = float(cfg["gain_min"]), float(cfg["gain_max"])
    out = [[] for _ in range(D)]
    solver = stage1_solver(method, cfg, int(sc["iterations"]))

    def record(x, K):
        params = np.exp(x[:, :npar]).reshape(D, 6, J)
        st = x[:, npar:].reshape(D, K, sw)
        sim = simulate_digits(jnp.asarray(params), jnp.asarray(st), data, dt, **kw_sim)
        rmse, nmse = host_fit_metrics(sim.theta, sim.tau, data)
        w = np.asarray(data.mask)[..., None]
        mse = (((np.asarray(sim.theta) - np.asarray(data.theta)) ** 2 * w).sum((1, 2))
               + np.asarray(data.pre_sse).sum(axis=1)) / (J * frames)
        ic = information_criteria(mse[:, None], n_eff[:, None], n_inputs(K + 1, J))  # each digit its own model
        cost = np.asarray(cost_batch(StrokeActuator(K), jnp.asarray(x), data, None, dt, ascale, tw, **kw_fit))
        for d in range(D):
            out[d].append(StrokeFit(K + 1, params[d], st[d], rmse[d], nmse[d], float(mse[d]), float(n_eff[d]),
                                    float(ic["bic"][d]), float(ic["aic"][d]), n_inputs(K + 1, J), float(cost[d]),
                                    bool(np.isfinite(rmse[d]).all() and (nmse[d] < tol).all()), joints))
        return cost

    cost = record(x, 0)
    og = np.asarray(sc["onset_grid"], float)
    dg = np.asarray(sc["duration_grid"], float)
    O, U = np.meshgrid(og, dg, indexing="ij")
    S = int(sc["n_starts"])
    for K in range(1, int(n_max)):
        slo, shi = _bounds(cfg, T, J)
        ons = np.clip(O.ravel()[None] * T[:, None], slo[:, :1], shi[:, :1])                 # (D, C)
        dus = np.clip(U.ravel()[None] * T[:, None], slo[:, 1:2], shi[:, 1:2])
        xz = np.concatenate([x, np.zeros((D, sw))], axis=1)
        shifts, ccost = (np.asarray(a) for a in _candidates(
            jnp.asarray(xz), data, dt, jnp.asarray(ons), jnp.asarray(dus), np.radians(float(sc["shift_probe_deg"])),
            ascale, tw, n_extra=K, **kw_fit))
        shifts = np.clip(shifts, slo[:, None, 2:], shi[:, None, 2:])
        # The Gauss-Newton shift is local: when the new stroke carries a large part of the movement (a pause
        # between two flexions, an extension before the flexion) the single-stroke solution it starts from
        # is far off.  Candidates that put the earlier target at fractions of the net movement cover that.
        net = np.asarray(data.boundary.theta_end) - np.asarray(data.boundary.theta0)       # (D, J)
        fr = np.asarray(sc["shift_fractions"], float)
        fshift = -fr[None, :, None, None] * net[:, None, None, :]                          # (D, F, 1, J)
        fshift = np.broadcast_to(fshift, (D, len(fr), ons.shape[1], J)).reshape(D, -1, J)
        xs = np.repeat(xz[:, None], fshift.shape[1], 1)
        xs[:, :, -sw] = np.tile(ons, (1, len(fr))); xs[:, :, -sw + 1] = np.tile(dus, (1, len(fr)))
        xs[:, :, -J:] = np.clip(fshift, slo[:, None, 2:], shi[:, None, 2:])
        fcost = np.asarray(cost_batch(StrokeActuator(K), jnp.asarray(xs), data, None, dt, ascale, tw, **kw_fit))
        xg = np.repeat(xz[:, None], ons.shape[1], 1)
        xg[:, :, -sw] = ons; xg[:, :, -sw + 1] = dus; xg[:, :, -J:] = shifts
        # ... and the actuator re-estimated for those strokes (equation error: the stroke-1 actuator of a
        # two-stroke movement is unlike the single-stroke compromise the warm start carries)
        cst = xs[:, :, npar:].reshape(D, xs.shape[1], K, sw)
        pe, _ = equation_error_strokes(data, dt, jnp.asarray(cst), alphas, betas, gmin, gmax,
                                       family=family)
        xe = xs.copy()
        xe[:, :, :npar] = np.log(np.clip(np.asarray(pe), floor, hi)).reshape(D, -1, npar)
        ecost = np.asarray(cost_batch(StrokeActuator(K), jnp.asarray(xe), data, None, dt, ascale, tw, **kw_fit))
        # the S starts are taken in turn from the three families, cheapest first: their costs are not
        # comparable guides to where the LM ends (a warm start is cheap but may sit in the wrong basin)
        fams = [(xg, ccost), (xs, fcost), (xe, ecost)]
        orders = [np.argsort(np.where(np.isfinite(c), c, np.inf), axis=1) for _, c in fams]
        starts = np.stack([fams[i % 3][0][np.arange(D), orders[i % 3][:, i // 3]] for i in range(S)], axis=1)
        xlo, xhi = vector_bounds(cfg, T, K, J)
        sol = run_starts(solver, StrokeActuator(K), starts, data, xlo, xhi, None, dt, ascale, tw, **kw_fit)
        z, c = sol.z, sol.cost
        c = np.where(np.isfinite(c), c, np.inf)
        b = np.argmin(c, axis=1)
        zb, cb = z[np.arange(D), b], c[np.arange(D), b]
        # nested models: the K-stroke solution with a null stroke (shift 0) is a valid (K+1)-stroke one
        null = xz.copy(); null[:, -sw] = 0.0; null[:, -sw + 1] = np.maximum(T, slo[:, 1])
        keep = ~(cb < cost)
        x = np.where(keep[:, None], null, zb)
        cost = record(x, K)
        if progress is not None:
            progress(K + 1)
    return out


def choose(fits: list, criterion: str = "bic") -> int:
    """Index (N - 1) of the fit with the least information criterion among a digit's fits."""
    v = np.array([getattr(f, criterion) for f in fits])
    v = np.where(np.isfinite(v), v, np.inf)
    return int(np.argmin(v))


# ------------------------------------------------------------------------------------------- estimator
class StrokeIdentifier(ActuatorIdentifier):
    """Identify the sub-movement actuator per digit (scikit-learn-like; see the module docstring).

    Parameters
    ----------
    strokes : "auto" (N chosen per digit by ``criterion`` among 1 .. ``max_strokes``) or an int N >= 1.
    method, model, family, n_starts, iterations, gain_max : as :class:`ActuatorIdentifier` (the N = 1 fit).
    max_strokes, criterion : defaults from the ``[stage1.strokes]`` model table.

    After ``fit`` the attributes of :class:`ActuatorIdentifier` hold the *chosen* N per digit
    (``result_`` digits' rmse/NMSE, ``params_`` (4, 6, 3)); in addition ``n_strokes_`` (4,) (0 = not
    fitted), ``strokes_`` (4, N_max - 1, 5) (unused strokes are null: shift 0; for chains of J joints
    fitted from arrays: (D, N_max - 1, 2 + J)), ``stroke_fits_`` (digit ->
    list of :class:`StrokeFit` for N = 1 .. N_max) and ``n_inputs_`` (digit -> free parameters used).
    ``fit(..., init=(params (D, 6, 3), onset_index (D,)))`` skips the N = 1 identification and starts from a
    given single-stroke solution of the fitted digits (e.g. stored results).
    """

    def __init__(self, strokes="auto", method: str = "lm", *, model: ModelParameters | None = None,
                 family: str | None = None, n_starts: int | None = None, iterations: int | None = None,
                 max_strokes: int | None = None, criterion: str | None = None, detect_onset: bool = True,
                 gain_max: float | None = None):
        super().__init__(method, model=model, family=family, n_starts=n_starts, iterations=iterations,
                         detect_onset=detect_onset, gain_max=gain_max)
        self.strokes = strokes
        self.max_strokes = max_strokes
        self.criterion = criterion

    def _plan(self, cfg):
        sc = cfg["strokes"]
        crit = self.criterion or sc.get("criterion", "bic")
        if crit not in ("bic", "aic"):
            raise InputError(f"unknown information criterion '{crit}'", hint="use 'bic' or 'aic'")
        s = self.strokes
        if isinstance(s, str) and s != "auto":
            try:
                s = int(s)
            except ValueError:
                raise InputError(f"--strokes must be 'auto' or a whole number >= 1, not {self.strokes!r}") from None
        if s == "auto":
            return int(self.max_strokes or sc["max_strokes"]), True, crit
        if int(s) < 1:
            raise InputError(f"--strokes must be 'auto' or a whole number >= 1, not {self.strokes!r}")
        return int(s), False, crit

    def fit(self, kin, chain: Chain, digits=None, init=None) -> "StrokeIdentifier":
        fit_strokes_group([self], [kin], [chain], [digits], [init])
        return self

    def fit_arrays(self, theta, dtheta, ddtheta, chain: Chain, dt: float, *, names=None, joint_names=None,
                   cutoff_hz: float = 5.0) -> "StrokeIdentifier":
        """Fit D chains of J joints from arrays (as :meth:`ActuatorIdentifier.fit_arrays`) with sub-movements;
        ``cutoff_hz`` is the low-pass cut-off (Hz) the angles were smoothed with, which sets the effective
        samples of the criterion (:func:`~handdyn.stage1.model_selection.effective_samples`)."""
        cfg, fam = self.config()
        plan = self._plan(cfg)
        super().fit_arrays(theta, dtheta, ddtheta, chain, dt, names=names, joint_names=joint_names)
        add_strokes_to([self], cfg, fam, *plan, cutoff_hz=float(cutoff_hz))
        return self

    def _finish_strokes(self, cfg, fits_per_digit, auto, crit, n_fixed, cutoff_hz, wall):
        r1 = self.result_
        K = max(len(f) for f in fits_per_digit) - 1 if fits_per_digit else 0
        slots, J = len(self.digit_names_), self.problem_.n_joints
        self.n_strokes_ = np.zeros(slots, int)
        self.strokes_ = np.zeros((slots, K, stroke_width(J)))
        self.stroke_fits_, self.n_inputs_, self.criterion_ = {}, {}, crit
        self.cutoff_hz_ = cutoff_hz
        digits_out = {}
        for k, di in enumerate(self.digits_):
            fl = fits_per_digit[k]
            i = choose(fl, crit) if auto else n_fixed - 1
            f = fl[i]
            name = self.digit_names_[di]
            self.stroke_fits_[name] = fl
            self.n_strokes_[di] = f.n_strokes
            self.n_inputs_[name] = f.n_inputs
            self.params_[di] = f.params
            if f.n_strokes > 1:
                self.strokes_[di, :f.n_strokes - 1] = f.strokes
            self.strokes_[di, f.n_strokes - 1:, 1] = 1.0          # null strokes: shift 0, any duration > 0
            base = r1.digits[name]
            tol = float(cfg["torque_nmse_tol"])
            st = f"{base.status}; strokes={f.n_strokes}" + ("" if f.success else "; torque-nmse-above-tol")
            ms = (f"{base.message}; {f.n_strokes} stroke(s) chosen by {crit.upper()}" if auto else
                  f"{base.message}; {f.n_strokes} stroke(s) fixed") + \
                ("" if f.success else f"; torque NMSE {np.max(f.torque_nmse):.3f} above tolerance {tol}")
            # the N-stroke search is the project's LM (a fixed iteration count: its own rule); the checks as N = 1
            code = assess(FitStatus.CONVERGED, bool(np.isfinite(f.rmse_deg).all() and np.isfinite(f.torque_nmse).all()),
                          bool((f.torque_nmse < tol).all()), base.code != FitStatus.MOTION_BEFORE_ONSET)
            digits_out[name] = base._replace(params=f.params, rmse_deg=f.rmse_deg, torque_nmse=f.torque_nmse,
                                             success=is_success(code), status=st, message=ms, code=code,
                                             wall_time_s=base.wall_time_s + wall)
        success = all(f.success for f in digits_out.values())
        self.result_ = IdentificationResult(digits_out, r1.method, r1.wall_time_s + wall, success,
                                            "all digits within the torque tolerance" if success else
                                            "some digits exceed the torque tolerance: " +
                                            ", ".join(d for d, f in digits_out.items() if not f.success))

    def strokes_summary(self) -> dict:
        """JSON-ready per-digit record: chosen N, inputs, criterion values per N, RMSE/NMSE per N, strokes."""
        P = self.problem_
        out = {}
        joints = self.joint_names_
        for k, di in enumerate(self.digits_):
            name = self.digit_names_[di]
            the = np.asarray(P.theta[k])[-1]
            fl = self.stroke_fits_[name]
            ch = self.n_strokes_[di]
            out[name] = {"n_strokes": int(ch), "n_inputs": int(self.n_inputs_[name]), "criterion": self.criterion_,
                         "criterion_values": {str(f.n_strokes): {"bic": f.bic, "aic": f.aic} for f in fl},
                         "n_eff": fl[0].n_eff,
                         "per_n": {str(f.n_strokes): {"n_inputs": f.n_inputs,
                                                      "rmse_deg": {j: float(v) for j, v in zip(joints, f.rmse_deg)},
                                                      "torque_nmse": {j: float(v) for j, v in zip(joints, f.torque_nmse)},
                                                      "success": f.success} for f in fl},
                         "strokes": strokes_table(fl[ch - 1].strokes, the, joints)}
        return out


def fit_strokes_group(idents, kins, chains, digit_lists, inits=None):
    """Fit several trials' digits with sub-movements as one batch (digits are independent: only a batching).
    ``inits``: per trial None (run the N = 1 identification) or (params (D, 6, 3), onset_index (D,)) of the
    trial's fitted digits."""
    ident = idents[0]
    cfg, fam = ident.config()
    inits = inits or [None] * len(idents)
    plans = {idf._plan(cfg) for idf in idents}
    if len(plans) != 1:
        raise InputError("trials fitted together must share one strokes setting")
    n_fit, auto, crit = plans.pop()
    todo = [i for i, z in enumerate(inits) if z is None]
    if todo:
        fit_group([idents[i] for i in todo], [kins[i] for i in todo], [chains[i] for i in todo],
                   [digit_lists[i] for i in todo])
    for i, z in enumerate(inits):
        if z is not None:
            _init_from(idents[i], kins[i], chains[i], digit_lists[i], z, cfg, fam)
    cutoff = float(kins[0].info.get("lowpass_hz", 5.0)) if hasattr(kins[0], "info") else 5.0
    return add_strokes_to(idents, cfg, fam, n_fit, auto, crit, cutoff_hz=cutoff)


def add_strokes_to(idents, cfg, fam: str, n_fit: int, auto: bool, crit: str, *, cutoff_hz: float):
    """The sub-movement stage for identifiers whose N = 1 identification is done (their ``problem_``,
    ``params_`` and ``onset_index_`` set), as one batch per padded window length; ``cutoff_hz`` the low-pass
    cut-off of the angles.  Sets each identifier's stroke results; returns ``idents``."""
    ident = idents[0]
    t0 = time.perf_counter()
    P = FitProblem.concat([idf.problem_ for idf in idents])
    onset = np.concatenate([idf.onset_index_[idf.digits_] for idf in idents])
    params1 = np.concatenate([idf.params_[idf.digits_] for idf in idents])
    # one batch per padded window length, as in Stage I (a digit's fit must not depend on its batch-mates)
    fits = P.by_padded_length(onset, int(cfg["pad_frames"]), lambda Ps, on, idx: (
        add_strokes(Ps, on, params1[idx], cfg, fam, n_fit, cutoff_hz=cutoff_hz, joint_names=ident.joint_names_,
                    method="lm" if ident.method == "gps" else ident.method),))[0]
    wall = (time.perf_counter() - t0) / len(idents)
    k = 0
    for idf in idents:
        Dn = len(idf.digits_)
        idf._finish_strokes(cfg, fits[k:k + Dn], auto, crit, n_fit, cutoff_hz, wall)
        k += Dn
    return idents


def _init_from(ident, kin, chain, digits, init, cfg, fam):
    """Set up ``ident`` as if its N = 1 identification had returned ``init`` = (params, onset)."""
    params, onset = (np.asarray(a) for a in init)
    t0 = time.perf_counter()
    ident.prepare(kin, chain, digits, cfg)
    if len(params) != len(ident.digits_) or len(onset) != len(ident.digits_):
        raise InputError("init must hold one parameter set and one onset per fitted digit")
    data = ident.problem_.data(onset, int(cfg["pad_frames"]))
    n = int(data.theta.shape[1])
    sim = simulate_fit(jnp.asarray(params), data, ident.problem_.dt, n=n, family=fam,
                       n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    rmse, nmse = host_fit_metrics(sim.theta, sim.tau, data)
    cv = np.full((len(onset), 6, ident.problem_.n_joints), np.nan)
    nz = np.zeros(len(onset), int)
    ident._finish(cfg, (params, rmse, nmse, cv, onset, nz + 1, nz, nz, ["init"] * len(onset),
                        ["single-stroke solution given (init)"] * len(onset), nz + FitStatus.CONVERGED),
                  time.perf_counter() - t0)
