"""Identification of the 6J actuator parameters of each digit (SPEC 5.2-5.4, source App. A).

A digit is a chain of J joints (the seed hand's: J = 3, 18 parameters), given as a
:class:`~handdyn.core.dynamics.ChainParams` (planar closed form) or a :class:`~handdyn.core.chain.SerialChain`
(any J); everything below is generic in J.  :meth:`ActuatorIdentifier.fit` takes a hand's kinematics (4
digits of 3 joints); :meth:`ActuatorIdentifier.fit_arrays` takes the angles, velocities and accelerations of
any chains directly.

Minimize the kinematic error of the forward simulation against the smoothed measurement, subject to the
torque tolerance NMSE = mean((tau - tau*)^2) / mean(tau*^2) < tol per joint, digits independently.

The methods share the data preparation (onset detection, the fit window, padding) and the metrics:

``"gps"`` -- the source's method: bounded generalized pattern search (Torczon 1997) as MATLAB's
    ``patternsearch`` was configured in App. A.2: complete poll of the N+1 positive basis [I, -1] (and its
    negation once, 'mesh rotate', before stopping on the mesh size), mesh expansion x2 on success and
    contraction x0.5 on failure (x0.25 once the mesh is small: 'mesh accelerator'), a cache of evaluated
    points, at most 150 iterations, TolMesh = TolX = TolFun = 1e-6, one fixed initial guess, and the
    source's stop when the L2 norm of the per-joint RMSEs is below 4 deg.  The objective is that norm
    (the source's ``objfun``).  After the search the torque NMSE is checked; while it exceeds the tolerance
    the onset is moved by one step and the search restarted from the best point, until nothing improves.
    Coordinates are normalized to the bounds in log space (the role of MATLAB's ScaleMesh; the source's
    parameters span four decades), infeasible poll points are projected onto the bounds.  The poll points
    of all digits are simulated as one batch per iteration.

``"lm"`` (default) -- the structure-exploiting method of SPEC 5.3: (1) equation-error initialization: for
    fixed alpha, beta the actuator torque along the measured trajectory is linear in the 4 gains of each
    joint, so a bound-constrained linear least-squares fit of tau to tau* on a grid of (alpha, beta) per
    joint gives gains and time constants without any simulation (solved exactly by enumerating the 81
    faces of the 4-D box); (2) the best grid points start a batched Levenberg-Marquardt on
    log-parameters through the differentiable simulation (Jacobian by forward mode), with residuals
    (theta - theta*) / angle_scale and sqrt(w) (tau - tau*) / rms(tau*) so the torque tolerance is kept as
    a soft constraint; the best start per digit wins.  The Jacobian is a batched forward difference (see
    :func:`~handdyn.stage1.solvers.forward_jacobian`); the simulation stays differentiable for other uses (``jax.grad``/``jacfwd``).

``"trf"`` -- the starts of ``"lm"`` solved by :class:`~handdyn.stage1.solvers.BoundedTrustRegion`
    (``scipy.optimize.least_squares``, trust-region reflective) over the same residuals: the least-squares
    solver is interchangeable (:func:`~handdyn.stage1.parameterisation.run_starts`), the rest of the
    identification (starts, onset search, metrics, covariance) is shared.

Uncertainty: the Gauss-Newton covariance s^2 (J^T J)^-1 of the log-parameters at the solution gives the
coefficient of variation of each parameter; residuals of smoothed data are serially correlated, so these
are lower bounds.  Parameters with CV above ``weak_cv`` or at a bound are flagged weakly identified.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit
from ..core.dynamics import (Chain, array_namespace, inverse_dynamics, mass_matrix, n_joints,
                             take_chains)
from ..core.layout import SEED_LAYOUT
from ..core.parameters import ModelParameters
from ..errors import InputError
from ..parallel import in_background
from .actuator import (PARAM_NAMES, bounds_array, get_family, joint_labels, n_params, params_table,
                       regressors)
from .onset import Onset, motion_limit, movement_onset, pre_onset_motion
from .problem import FitData, FitProblem
from .parameterisation import SINGLE, cost_batch, preload_starts, run_starts, simulate_actuator
from .simulate import simulate_one
from .solvers import BoundedTrustRegion, LevenbergMarquardt
from .config import METHODS, Stage1Config, stage1_config  # noqa: F401  (METHODS, stage1_config re-exported)
from .status import FitStatus, assess, is_success, worst



# ---------------------------------------------------------------------------------------- metrics
def fit_metrics(theta_sim, tau_sim, data: FitData):
    """Per-joint RMSE (deg) and torque NMSE over the whole analysis window: the simulated frames (from the
    onset, ``theta_sim``/``tau_sim`` (..., n, J) against ``data``) and the frames before the onset, where the
    model holds its initial posture with zero torque (``data.pre_*``); ``(..., n, J)``.  Returns (rmse, nmse)
    (..., J)."""
    xp = array_namespace(theta_sim, tau_sim, data)
    w = data.mask[..., None]
    cnt = xp.maximum(w.sum(axis=-2) + data.pre_n[..., None], 1.0)
    sse = ((theta_sim - data.theta) ** 2 * w).sum(axis=-2) + data.pre_sse
    rmse = xp.degrees(xp.sqrt(sse / cnt))
    tss = ((tau_sim - data.tau_star) ** 2 * w).sum(axis=-2) + data.pre_tau2
    nmse = tss / xp.maximum((data.tau_star**2 * w).sum(axis=-2) + data.pre_tau2, 1e-300)
    return rmse, nmse


def host_fit_metrics(theta_sim, tau_sim, data: FitData) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fit_metrics` of results outside any jit, computed in numpy on host copies: eager JAX compiled
    each of its operations anew in every process (about half a second of a ``handdyn fit``, issue 22).  A
    simulation that diverged gives infinite metrics, which the fit's status reports (not a numpy warning)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return fit_metrics(np.asarray(theta_sim), np.asarray(tau_sim), jax.tree.map(np.asarray, data))


@cached_jit(static_argnames=("n", "family", "n_sub", "n_grade"))
def evaluate_batch(params, data: FitData, dt, *, n: int, family: str, n_sub: int, n_grade: int):
    """Simulate parameter sets (D, P, 6, J) on the D digits of ``data``; returns rmse, nmse (D, P, J)."""
    def one_digit(ps, d):
        def one(p):
            s = simulate_actuator(p, d, dt, n, family, n_sub, n_grade)
            return fit_metrics(s.theta, s.tau, d)
        return jax.vmap(one)(ps)
    return jax.vmap(one_digit)(params, data)


def simulate_fit(params, data: FitData, dt, *, n: int, family: str, n_sub: int, n_grade: int,
                 preload: bool = False):
    """Simulate one parameter set per digit (D, 6, J), single stroke; returns the SimResult (D, n, J)
    fields (:func:`simulate_digits` without sub-movements).  ``preload``: only compile (load) the kernel of
    this call, without running it (``params``' values unused; returns None)."""
    D, J = params.shape[0], params.shape[-1]
    return (simulate_digits.preload if preload else simulate_digits)(
        params, jnp.zeros((D, 0, 2 + J)), data, dt, n=n, family=family, n_sub=n_sub, n_grade=n_grade)


@cached_jit(static_argnames=("n", "family", "n_sub", "n_grade"))
def simulate_digits(params, strokes, data: FitData, dt, *, n, family, n_sub, n_grade):
    """Forward simulation of the D digits of ``data`` with sub-movements (:mod:`handdyn.stage1.strokes`):
    ``params`` (D, 6, J), ``strokes`` (D, K, 2 + J) (K = 0: the single-stroke actuator), ``dt`` s, ``n``
    frames from each onset.  Returns the SimResult (D, n, J) fields."""
    K = strokes.shape[1]
    return jax.vmap(lambda p, st, d: simulate_one(p, d.chain, d.boundary, dt, n_frames=n, family=family,
                                                   n_sub=n_sub, n_grade=n_grade, strokes=st if K else None)
                    )(params, strokes, data)


# -------------------------------------------------------------------------------- equation error
def _faces() -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.arange(3)] * 4, indexing="ij"), axis=-1).reshape(-1, 4)
    return g  # 0 = at lower bound, 1 = at upper bound, 2 = free


_FACES = _faces()


def box_lsq(G, c, e, lo, hi):
    """Exact minimizer of ``x^T G x - 2 c^T x + e`` over the box lo <= x <= hi for 4 variables (batched over
    leading axes of G (..., 4, 4), c (..., 4)): the optimum lies in the relative interior of one of the 81
    faces, where it is the unconstrained minimizer on that face; the feasible candidate of least cost wins.
    Returns (x (..., 4), cost (...))."""
    faces = jnp.asarray(_FACES)
    free = faces == 2                                           # (81, 4)
    xc = jnp.where(faces == 1, hi, lo)                          # (81, 4)
    xc = jnp.where(free, 0.0, xc)
    Gb = G[..., None, :, :]
    both = free[:, :, None] & free[:, None, :]
    eye = jnp.eye(4, dtype=bool)
    Gm = jnp.where(both, Gb, jnp.where(eye, 1.0, 0.0))
    rhs = jnp.where(free, c[..., None, :] - jnp.einsum("...ij,fj->...fi", G, xc), xc)
    x = jnp.linalg.solve(Gm, rhs[..., None])[..., 0]
    tol = 1e-9 * (hi - lo)
    feas = jnp.all((x >= lo - tol) & (x <= hi + tol), axis=-1)
    x = jnp.clip(x, lo, hi)
    cost = jnp.einsum("...fi,...ij,...fj->...f", x, G, x) - 2 * jnp.einsum("...fi,...i->...f", x, c) + e[..., None]
    cost = jnp.where(feas, cost, jnp.inf)
    k = jnp.argmin(cost, axis=-1)
    return jnp.take_along_axis(x, k[..., None, None], axis=-2)[..., 0, :], jnp.take_along_axis(cost, k[..., None], -1)[..., 0]


def fit_gains(A, y, gmin, gmax):
    """The equation-error step shared by every start of Stage I (SPEC 5.3): the bound-constrained linear
    least-squares fit of each joint's 4 gains to the torque ``y`` (..., n, J) (N m, masked frames zero) given
    the actuator's regressors ``A`` (..., n, J, 4) (masked alike), gains within [gmin, gmax] (N m/rad, N m
    s/rad).  Solved on gains scaled by gmax (conditioning), exactly (:func:`box_lsq`).  Returns gains
    (..., J, 4) and the normalized torque misfit (..., J) = ||A g - y||^2 / ||y||^2."""
    A = A * gmax                                                          # scaled gains x = g / gmax
    G = jnp.einsum("...njk,...njl->...jkl", A, A)
    G = G + 1e-12 * jnp.trace(G, axis1=-2, axis2=-1)[..., None, None] * jnp.eye(4)
    c = jnp.einsum("...njk,...nj->...jk", A, y)
    e = jnp.einsum("...nj,...nj->...j", y, y)
    x, cost = box_lsq(G, c, e, gmin / gmax, 1.0)
    return x * gmax, cost / jnp.maximum(e, 1e-300)


@cached_jit(static_argnames=("family",))
def equation_error_grid(data: FitData, dt, alphas, betas, gmin, gmax, *, family: str):
    """Equation-error fit of each joint's 4 gains to tau* for every (alpha, beta) of the grid.

    Returns gains (D, A, B, J, 4) in N m/rad, N m s/rad (order Kp_f, Kp_e, Kd_f, Kd_e) and the normalized
    torque misfit (D, A, B, J) = ||A g - tau*||^2 / ||tau*||^2."""
    n = data.theta.shape[1]
    t = jnp.arange(n) * dt
    bd = data.boundary

    def per(alpha, beta):
        A = regressors(t[None, :, None], bd.T[:, None, None], data.theta, data.dtheta, bd.theta_end[:, None],
                       bd.dtheta_end[:, None], alpha, beta, family)        # (D, n, J, 4)
        return fit_gains(A * data.mask[..., None, None], data.tau_star * data.mask[..., None], gmin, gmax)

    f = jax.vmap(jax.vmap(per, in_axes=(None, 0)), in_axes=(0, None))
    g, c = f(alphas, betas)                                               # (A, B, D, J, 4), (A, B, D, J)
    return jnp.moveaxis(g, 2, 0), jnp.moveaxis(c, 2, 0)


def equation_error_starts(data: FitData, dt, cfg: dict, family: str, n_starts: int) -> tuple[np.ndarray, np.ndarray]:
    """Initial parameter sets (D, S, 6, J) from the equation-error grid (the S best grid points per joint)
    and their torque misfits (D, S, J)."""
    lm = cfg["lm"]
    # the grid on the host (numpy's linspace equals JAX's here; XLA's exp kept, since libm's differs by an
    # ulp): one small dispatch instead of eager JAX per grid value (~90 ms of a warm fit)
    alphas = np.asarray(jnp.exp(np.linspace(np.log(cfg["alpha_min"]), np.log(cfg["alpha_max"]), int(lm["grid_alpha"]))))
    betas = np.asarray(jnp.exp(np.linspace(np.log(cfg["beta_min"]), np.log(cfg["beta_max"]), int(lm["grid_beta"]))))
    gains, mis = equation_error_grid(data, dt, alphas, betas, float(cfg["gain_min"]), float(cfg["gain_max"]),
                                     family=family)
    gains, mis = np.asarray(gains), np.asarray(mis)
    D, J = gains.shape[0], gains.shape[-2]
    A, B = len(alphas), len(betas)
    flat = mis.reshape(D, A * B, J)
    order = np.argsort(flat, axis=1)[:, :n_starts, :]                      # (D, S, J)
    ai, bi = np.unravel_index(order, (A, B))
    out = np.zeros((D, n_starts, 6, J))
    mout = np.zeros((D, n_starts, J))
    for d in range(D):
        for s in range(n_starts):
            for j in range(J):
                a, b = ai[d, s, j], bi[d, s, j]
                out[d, s, :4, j] = gains[d, a, b, j]
                out[d, s, 4, j] = float(alphas[a])
                out[d, s, 5, j] = float(betas[b])
                mout[d, s, j] = mis[d, a, b, j]
    return out, mout


def effective_inertia(chain: Chain, theta0, theta_end) -> np.ndarray:
    """Inertia (kg m^2) each joint's actuator sees when all joints move together from ``theta0`` to
    ``theta_end`` (rad, (..., J)): (M(theta_end) dtheta)_j / dtheta_j, at least M_jj.  Distal joints see
    several times their own inertia through the coupling terms; gains sized on M_jj alone let the distal
    segment be thrown backwards by the proximal acceleration.  Used to design the closed-loop starts here and
    the synthetic trials' gains (:mod:`handdyn.stage1.synthetic`)."""
    d = np.asarray(theta_end) - np.asarray(theta0)
    m = np.asarray(mass_matrix(np.asarray(theta_end), jax.tree.map(np.asarray, chain)))   # numpy: no eager JAX
    eff = np.einsum("...ij,...j->...i", m, d) / d
    return np.maximum(eff, np.diagonal(m, axis1=-2, axis2=-1))


def closed_loop_starts(data: FitData, omegas, zetas, alphas, beta: float = 5.0,
                       flex_fraction: float = 0.6) -> np.ndarray:
    """Candidate starts (D, K, 6, J) from the measured movement alone: gains that give every joint, at the end
    of the movement, a natural frequency omega / T (rad/s) and damping ratio zeta on the inertia it sees
    when all joints move together (:func:`effective_inertia`), split ``flex_fraction`` flexor / rest
    extensor, for a small grid of (omega, zeta, alpha) (the identification's grid: ``[stage1.lm.closed_loop]``
    of the model file).  They complement the equation-error starts where tau*
    is too noisy to fit; the best candidates by simulated cost are kept."""
    bd = data.boundary
    th0, the = np.asarray(bd.theta0), np.asarray(bd.theta_end)
    d = the - th0
    the = np.where(np.abs(d) < 1e-3, th0 + 1e-3, the)
    I = effective_inertia(data.chain, th0, the)
    T = np.asarray(bd.T)[:, None]
    out = []
    for w_ in omegas:
        for z_ in zetas:
            for a_ in alphas:
                k = I * (w_ / T) ** 2
                c = 2 * z_ * np.sqrt(k * I)
                out.append(np.stack([flex_fraction * k, (1 - flex_fraction) * k / beta, flex_fraction * c,
                                     (1 - flex_fraction) * c / beta, np.full_like(k, a_), np.full_like(k, beta)], 1))
    return np.stack(out, axis=1)


# ------------------------------------------------------------------------------------------- GPS
def gps_batch(data: FitData, dt, x0, cfg: dict, *, n: int, family: str, n_sub: int, n_grade: int,
              active=None) -> dict:
    """Bounded GPS (see module docstring) for the D digits of ``data`` polled in lockstep.

    ``x0`` (D, 6, J) start.  Returns dict with x (D, 6, J), f (D,), rmse (D, J), nmse (D, J), iterations,
    n_simulations (cache misses), status and message per digit."""
    g = cfg["gps"]
    J = int(data.theta.shape[-1])
    lo, hi = bounds_array(cfg, J)
    llo, lhi = np.log(lo).ravel(), np.log(hi).ravel()
    to_x = lambda z: np.exp(llo + np.clip(z, 0, 1) * (lhi - llo)).reshape(z.shape[:-1] + (6, J))
    D = int(data.theta.shape[0])
    N = n_params(J)
    basis = np.concatenate([np.eye(N), -np.ones((1, N))], axis=0)         # GPSPositiveBasisNp1
    z = (np.log(np.clip(np.asarray(x0).reshape(D, N), lo.ravel(), hi.ravel())) - llo) / (lhi - llo)
    active = np.ones(D, bool) if active is None else np.asarray(active, bool).copy()
    mesh = np.full(D, float(g["initial_mesh"]))
    rotated = np.zeros(D, bool)
    sign = np.ones(D)
    iters = np.zeros(D, int)
    nsim = np.zeros(D, int)
    status = np.array(["max-iterations"] * D, dtype=object)
    cache = [dict() for _ in range(D)]
    key = lambda v: tuple(np.round(v * 1e9).astype(np.int64))

    def evaluate(zs):  # zs (D, P, N)
        rm, nm = evaluate_batch(jnp.asarray(to_x(zs)), data, dt, n=n, family=family, n_sub=n_sub, n_grade=n_grade)
        rm, nm = np.array(rm), np.array(nm)          # writable copies (updated in place below)
        f = np.linalg.norm(rm, axis=-1)
        return np.where(np.isfinite(f), f, np.inf), rm, nm

    f0, rm0, nm0 = evaluate(z[:, None])
    f, rm, nm = f0[:, 0].copy(), rm0[:, 0].copy(), nm0[:, 0].copy()
    for d in range(D):
        cache[d][key(z[d])] = (f[d], rm[d], nm[d])
    nsim += active
    stop = float(cfg["rmse_stop_deg"])
    for d in range(D):
        if active[d] and f[d] < stop:
            active[d] = False; status[d] = "rmse-below-stop"
    for it in range(int(g["max_iterations"])):
        if not active.any():
            break
        polls = np.clip(z[:, None, :] + (sign * mesh)[:, None, None] * basis[None], 0.0, 1.0)   # (D, N+1, N)
        pf, prm, pnm = evaluate(polls)
        for d in np.flatnonzero(active):
            iters[d] += 1
            for k in range(polls.shape[1]):
                kk = key(polls[d, k])
                if kk in cache[d]:
                    pf[d, k], prm[d, k], pnm[d, k] = cache[d][kk]
                else:
                    cache[d][kk] = (pf[d, k], prm[d, k], pnm[d, k])
                    nsim[d] += 1
            k = int(np.argmin(pf[d]))
            if pf[d, k] < f[d]:                                           # successful poll
                dz = np.linalg.norm(polls[d, k] - z[d]); dfv = f[d] - pf[d, k]
                z[d], f[d], rm[d], nm[d] = polls[d, k], pf[d, k], prm[d, k], pnm[d, k]
                mesh[d] *= float(g["expansion"])
                rotated[d] = False; sign[d] = 1.0
                if f[d] < stop:
                    active[d] = False; status[d] = "rmse-below-stop"
                elif dz < float(g["tol_x"]) and dfv < float(g["tol_fun"]):
                    active[d] = False; status[d] = "tolx-tolfun"
            else:
                small = mesh[d] < float(g["accelerator_fraction"]) * float(g["initial_mesh"])
                mesh[d] *= float(g["accelerated_contraction"] if small else g["contraction"])
                if mesh[d] < float(g["tol_mesh"]):
                    if not rotated[d]:                                      # MeshRotate: try -basis once
                        rotated[d] = True; sign[d] = -1.0
                        mesh[d] = float(g["tol_mesh"]) * float(g["rotate_mesh_factor"])
                    else:
                        active[d] = False; status[d] = "tolmesh"
    msgs = {"rmse-below-stop": "L2 norm of per-joint RMSEs below the stop threshold",
            "tolx-tolfun": "step and improvement below TolX and TolFun", "tolmesh": "mesh size below TolMesh",
            "max-iterations": "maximum number of iterations reached"}
    return {"x": to_x(z), "f": f, "rmse": rm, "nmse": nm, "iterations": iters, "n_simulations": nsim,
            "status": list(status), "message": [msgs[s] for s in status]}


# the pattern search's stops as FitStatus codes
GPS_CODES = {"rmse-below-stop": FitStatus.BELOW_STOP, "tolx-tolfun": FitStatus.CONVERGED,
             "tolmesh": FitStatus.CONVERGED, "max-iterations": FitStatus.MAX_ITERATIONS}


# -------------------------------------------------------------------------------------- results
class DigitFit(NamedTuple):
    """The identification of one digit (a chain of J joints).  params (6, J) in PARAM_NAMES order (units
    PARAM_UNITS); rmse_deg (J,) per joint; torque_nmse (J,); param_cv (6, J) coefficient of variation
    (Gauss-Newton, NaN where not estimated); weak (6, J) bool; onset_s (s from the start of the kinematics);
    n_simulations; n_jacobians (forward-mode Jacobians, each ~19 simulations of work); n_iterations;
    wall_time_s (this digit's share of a batched fit is the whole batch's time); success; status; message;
    window_frames (frames of the analysis window the metrics cover, onset or not); pre_onset_frames (those
    before the onset, where the model holds its initial posture); pre_onset_motion_deg (largest excursion of
    a joint from its window-start posture up to the onset, on the smoothed angles); torque_onset_s (the
    torque rule's onset, before the kinematic bound); joints (the J joint names of the result tables); code (the
    :class:`~handdyn.stage1.status.FitStatus`: ``success`` is :func:`~handdyn.stage1.status.is_success` of it).

    Every error here (``rmse_deg``, ``torque_nmse``) is over the whole analysis window: the frames before
    the onset are compared with the posture the model holds there (with zero torque)."""

    digit: str
    params: np.ndarray
    rmse_deg: np.ndarray
    torque_nmse: np.ndarray
    param_cv: np.ndarray
    weak: np.ndarray
    onset_s: float
    n_simulations: int
    n_jacobians: int
    n_iterations: int
    wall_time_s: float
    success: bool
    status: str
    message: str
    window_frames: int = 0
    pre_onset_frames: int = 0
    pre_onset_motion_deg: float = 0.0
    torque_onset_s: float = 0.0
    joints: tuple = SEED_LAYOUT.joints[0]
    code: FitStatus = FitStatus.CONVERGED

    def as_dict(self) -> dict:
        joints = self.joints
        return {"digit": self.digit, "params": params_table(self.params, joint_names=joints),
                "param_cv": {n: {j: _nan_none(self.param_cv[i, k]) for k, j in enumerate(joints)}
                             for i, n in enumerate(PARAM_NAMES)},
                "weakly_identified": [f"{n}_{j}" for i, n in enumerate(PARAM_NAMES) for k, j in enumerate(joints)
                                      if self.weak[i, k]],
                "rmse_deg": {j: float(v) for j, v in zip(joints, self.rmse_deg)},
                "torque_nmse": {j: float(v) for j, v in zip(joints, self.torque_nmse)},
                "onset_s": self.onset_s, "torque_onset_s": self.torque_onset_s,
                "window_frames": int(self.window_frames), "pre_onset_frames": int(self.pre_onset_frames),
                "pre_onset_motion_deg": float(self.pre_onset_motion_deg),
                "metrics_cover": "whole analysis window (frames before the onset against the held posture)",
                "n_simulations": int(self.n_simulations),
                "n_jacobians": int(self.n_jacobians), "n_iterations": int(self.n_iterations),
                "wall_time_s": self.wall_time_s, "success": bool(self.success),
                "status_code": FitStatus(self.code).name, "status": self.status,
                "message": self.message}


def _nan_none(v):
    v = float(v)
    return None if not np.isfinite(v) else v


class IdentificationResult(NamedTuple):
    """Per-digit fits (dict digit -> :class:`DigitFit`), the method, total wall time (s), and success
    (every digit within the torque tolerance with finite errors)."""

    digits: dict
    method: str
    wall_time_s: float
    success: bool
    message: str

    @property
    def n_simulations(self) -> int:
        return int(sum(f.n_simulations for f in self.digits.values()))

    @property
    def code(self) -> FitStatus:
        """The most severe :class:`~handdyn.stage1.status.FitStatus` of the digits."""
        return worst(f.code for f in self.digits.values())

    def rmse_table(self) -> dict:
        return {d: f.rmse_deg for d, f in self.digits.items()}


# ------------------------------------------------------------------------------------- estimator
class ActuatorIdentifier:
    """Identify Stage I actuator parameters per digit (scikit-learn-like).

    Parameters
    ----------
    method : "lm" (equation-error starts + batched Levenberg-Marquardt, default), "trf" (the same starts +
        scipy's bounded trust-region reflective least squares, start by start: slower, with convergence
        tests instead of a fixed iteration count) or "gps" (the source's pattern search).
    model : model parameters (the ``[stage1]`` table); default model if None.
    family : rising time functions (see :data:`handdyn.stage1.actuator.FAMILIES`), default from the model.
    n_starts, iterations : LM multi-start count and iterations (defaults from the model).
    gain_max : upper bound of the four gains (N m/rad and N m s/rad); None: the model's ``[stage1]
        gain_max`` (the source's 0.01).  A fit of the complete moments (chains under gravity,
        :meth:`handdyn.model.Model.chain_groups`) needs more: ``[stage1.complete_moments] gain_max``.

    ``fit(kin, chain)`` takes :class:`~handdyn.core.signal.Kinematics` (uniform grid; the fit window is the
    whole of it, the onset searched inside) and the hand's chains (a :class:`ChainParams` with (4, 3) fields,
    or a SerialChain of 3 joints with leading axis 4), fits every complete digit, and sets ``result_``
    (:class:`IdentificationResult`), ``params_`` (4, 6, 3) (NaN for digits not fitted), ``onset_index_``
    (4,), and the fit data for :func:`fit_hand`.

    ``fit_arrays(theta, dtheta, ddtheta, chain, dt)`` fits D chains of any number J of joints from their
    angles (rad), velocities (rad/s) and accelerations (rad/s^2), each (D, N, J) on one time grid of spacing
    ``dt`` s (frame 0 the window start), with ``chain`` the D chains (leading axis D); then ``params_`` is
    (D, 6, J), ``onset_index_`` (D,), and the result tables name the chains ``names`` and the joints
    ``joint_names``.
    """

    def __init__(self, method: str = "lm", *, model: ModelParameters | None = None, family: str | None = None,
                 n_starts: int | None = None, iterations: int | None = None, detect_onset: bool = True,
                 gain_max: float | None = None):
        if method not in METHODS:
            raise InputError(f"unknown identification method '{method}'", hint="use " + ", ".join(
                f"'{m}'" for m in METHODS))
        self.method = method
        self.model = model
        self.family = family
        self.n_starts = n_starts
        self.iterations = iterations
        self.detect_onset = detect_onset
        self.gain_max = gain_max

    def config(self) -> tuple[Stage1Config, str]:
        """(the model's checked ``[stage1]`` configuration with this identifier's ``gain_max``, the
        time-function family this identifier uses)."""
        cfg = stage1_config(self.model, self.gain_max)
        fam = self.family or cfg.get("family", "gamma")
        get_family(fam)
        return cfg, fam

    def fit(self, kin, chain: Chain, digits=None) -> "ActuatorIdentifier":
        fit_group([self], [kin], [chain], [digits])
        return self

    def fit_arrays(self, theta, dtheta, ddtheta, chain: Chain, dt: float, *, names=None,
                   joint_names=None) -> "ActuatorIdentifier":
        """Identify D chains of J joints from arrays (see the class docstring); ``names`` (D,) and
        ``joint_names`` (J,) label the result tables (defaults: :func:`chain_labels`,
        :func:`~handdyn.stage1.actuator.joint_labels`)."""
        cfg, _ = self.config()
        t0 = time.perf_counter()
        on = self.prepare_arrays(theta, dtheta, ddtheta, chain, dt, cfg, names=names, joint_names=joint_names)
        fit_prepared([self], [on], cfg, t0)
        return self

    def detect_onsets(self, kin, chain: Chain, digits=None) -> dict:
        """The onsets :meth:`fit` would start from, without fitting: digit name ->
        :class:`~handdyn.stage1.onset.Onset` (frame indices into ``kin``)."""
        cfg, _ = self.config()
        self.prepare(kin, chain, digits, cfg)
        return dict(self.onsets_)

    def prepare(self, kin, chain, digits, cfg, same_joints: bool = True) -> np.ndarray:
        """Prepare the fit without fitting: the chains ``digits`` (indices into ``kin.layout``'s chains;
        default every complete one) of ``kin`` under configuration ``cfg`` (:meth:`config`).  ``chain`` holds
        their dynamics with a leading chain axis: either every chain of the layout (the seed: 4 digits) or
        the chains ``digits`` in that order; the chains fitted together share the number of joints J and
        their names (a :class:`handdyn.model.ChainGroup`; with ``same_joints`` False only J: a controller that
        couples chains of different joints, such as a whole hand's shared timing).  Results are named by the
        layout's chain and joint names (the first fitted chain's joints).  Sets ``problem_`` (:class:`~handdyn.stage1.problem.FitProblem`), ``onsets_`` and ``digits_``;
        returns the onset frame index of each prepared digit."""
        lay = kin.layout
        dt = float(kin.time[1] - kin.time[0])
        digits = list(kin.complete_digits() if digits is None else digits)
        if not digits:
            raise InputError("no chain has all its joints recorded; nothing to identify")
        J = n_joints(chain)
        names = {lay.joints[i] if same_joints else len(lay.joints[i]) for i in digits}
        if len(names) != 1 or len(lay.joints[digits[0]]) != J:
            raise InputError(f"chains fitted together need the same {J} joints; chains "
                             f"{[lay.chains[i] for i in digits]} have {sorted(names)}")
        lead = int(np.shape(jax.tree.leaves(chain)[0])[0])
        if lead == lay.n_chains:
            chain = take_chains(chain, digits)
        elif lead != len(digits):
            raise InputError(f"{lead} chains given for {len(digits)} fitted chains of a layout of {lay.n_chains}")
        th = np.asarray(kin.theta)[:, digits, :J].transpose(1, 0, 2)
        dth = np.asarray(kin.dtheta)[:, digits, :J].transpose(1, 0, 2)
        ddth = np.asarray(kin.ddtheta)[:, digits, :J].transpose(1, 0, 2)
        return self._prepare(th, dth, ddth, chain, dt, cfg, digits, lay.chains, lay.joints[digits[0]])

    def prepare_arrays(self, theta, dtheta, ddtheta, chain: Chain, dt: float, cfg, *, names=None,
                       joint_names=None) -> np.ndarray:
        """:meth:`prepare` for D chains of J joints given as arrays (see :meth:`fit_arrays`); returns the
        onset frame index of each chain."""
        th, dth, ddth = (np.asarray(a, float) for a in (theta, dtheta, ddtheta))
        if th.ndim != 3 or th.shape != dth.shape or th.shape != ddth.shape:
            raise InputError(f"theta, dtheta and ddtheta must be (chains, frames, joints) arrays of one shape, "
                             f"not {th.shape}, {dth.shape}, {ddth.shape}")
        D, _, J = th.shape
        if n_joints(chain) != J:
            raise InputError(f"the chains have {n_joints(chain)} joints but the angles {J}")
        return self._prepare(th, dth, ddth, chain, float(dt), cfg, list(range(D)), chain_labels(D, names),
                             joint_labels(J, joint_names))

    def _prepare(self, th, dth, ddth, ch, dt, cfg, digits, names, joint_names) -> np.ndarray:
        """The shared preparation: ``th``/``dth``/``ddth`` (D, N, J) of the fitted digits, ``ch`` their chains
        (leading axis D), ``digits`` their slots among the result's ``names``."""
        if not (np.isfinite(th).all() and np.isfinite(dth).all() and np.isfinite(ddth).all()):
            raise InputError("the kinematics of a fitted digit contain NaN")
        # a time axis after the digit axis of every chain field, to broadcast against (D, N, J) states
        # numpy in, numpy out (core.dynamics): eager JAX on these arrays dispatched and compiled every
        # primitive anew, about a second of every fit command (issue 22)
        tau_star = np.asarray(inverse_dynamics(np.asarray(th), np.asarray(dth), np.asarray(ddth),
                                               jax.tree.map(lambda a: np.asarray(a)[:, None], ch)))
        N = th.shape[1]
        oc = cfg["onset"]
        tol = np.radians(float(oc["motion_tolerance_deg"]))
        if self.detect_onset:
            ons = [movement_onset(tau_star[k], th[k], dt, tol_rad=tol, torque_fraction=float(oc["torque_fraction"]),
                                  slope_fraction=float(oc["slope_fraction"])) for k in range(len(digits))]
        else:
            ons = [Onset(0, 0, motion_limit(th[k], tol), 0.0, False) for k in range(len(digits))]
        # a window needs a few frames to simulate; the kinematic limit (no motion skipped) wins over that
        onset = np.array([min(o.index, N - int(oc["min_simulated_frames"])) for o in ons])
        limit = np.array([o.limit for o in ons])
        self.problem_ = FitProblem(tuple(th), tuple(dth), tuple(tau_star), ch, dt, np.full(len(digits), N - 1),
                                   limit)
        self.digit_names_ = tuple(names)
        self.joint_names_ = tuple(joint_names)
        self.onsets_ = {self.digit_names_[di]: o for di, o in zip(digits, ons)}
        self.digits_ = digits
        return onset

    def _finish(self, cfg, out, wall):
        params, rmse, nmse, cv, onset, nsim, njac, nit, status, msg, codes = out
        digits = self.digits_
        names = self.digit_names_
        dt = self.problem_.dt
        J = self.problem_.n_joints
        lo, hi = bounds_array(cfg, J)
        tol = float(cfg["torque_nmse_tol"])
        tol_deg = float(cfg["onset"]["motion_tolerance_deg"])
        fits = {}
        for k, di in enumerate(digits):
            at_bound = (np.abs(np.log(params[k] / lo)) < 1e-3) | (np.abs(np.log(params[k] / hi)) < 1e-3)
            weak = at_bound | ~(cv[k] <= float(cfg["lm"]["weak_cv"]))
            finite = bool(np.isfinite(rmse[k]).all() and np.isfinite(nmse[k]).all())
            torque_ok = bool((nmse[k] < tol).all())
            ok = finite and torque_ok
            st = status[k] if ok else f"{status[k]}; torque-nmse-above-tol"
            ms = msg[k] if ok else f"{msg[k]}; torque NMSE {np.max(nmse[k]):.3f} above tolerance {tol}"
            th = self.problem_.theta[k]
            motion = float(np.degrees(pre_onset_motion(th, int(onset[k]))))
            motion_ok = not motion > tol_deg + 1e-9
            if not motion_ok:
                # cannot happen with the kinematic bound; kept as a check on onsets given from outside
                st = f"{st}; motion-before-onset"
                ms = f"{ms}; {motion:.1f} deg of motion before the onset (tolerance {tol_deg} deg)"
            code = assess(codes[k], finite, torque_ok, motion_ok)
            fits[names[di]] = DigitFit(names[di], params[k], rmse[k], nmse[k], cv[k], weak, float(onset[k] * dt),
                                       int(nsim[k]), int(njac[k]), int(nit[k]), wall, is_success(code), st, ms,
                                       int(len(th)), int(onset[k]), motion,
                                       float(self.onsets_[names[di]].torque_index * dt), self.joint_names_, code)
        success = all(f.success for f in fits.values())
        self.result_ = IdentificationResult(fits, self.method, wall, success,
                                            "all digits within the torque tolerance" if success else
                                            "some digits exceed the torque tolerance: " +
                                            ", ".join(d for d, f in fits.items() if not f.success))
        self.params_ = np.full((len(names), 6, J), np.nan)
        self.params_[digits] = params
        self.onset_index_ = np.zeros(len(names), int)
        self.onset_index_[digits] = onset


def chain_labels(n_chains: int, names=None) -> tuple[str, ...]:
    """Names of the chains of a fit from arrays in result tables: ``names`` when given, else the seed hand's
    digit names (:data:`~handdyn.core.layout.SEED_LAYOUT`) for 4 chains and ``chain0`` ... otherwise.  (A
    fit of kinematics takes its names from ``kin.layout``.)"""
    D = int(n_chains)
    if names is not None:
        names = tuple(str(n) for n in names)
        if len(names) != D or len(set(names)) != D:
            raise InputError(f"{D} distinct chain names needed, got {list(names)}")
        return names
    return SEED_LAYOUT.chains if D == SEED_LAYOUT.n_chains else tuple(f"chain{k}" for k in range(D))


def fit_group(idents, kins, chains, digit_lists):
    """Fit several trials' digits as one batch (digits are independent, so this is only a batching)."""
    cfg, _ = idents[0].config()
    t0 = time.perf_counter()
    onsets = [idf.prepare(k, c, dl, cfg) for idf, k, c, dl in zip(idents, kins, chains, digit_lists)]
    fit_prepared(idents, onsets, cfg, t0)


def fit_prepared(idents, onsets, cfg, t0=None):
    """Fit identifiers already prepared (:meth:`ActuatorIdentifier.prepare` or ``prepare_arrays``; onsets
    the returned onset indices) as one batch, under the first one's method and configuration ``cfg``.
    ``t0``: the ``time.perf_counter()`` at which the batch's preparation began (its wall time counts)."""
    ident = idents[0]
    _, fam = ident.config()
    t0 = time.perf_counter() if t0 is None else t0
    P = FitProblem.concat([idf.problem_ for idf in idents])
    onset = np.concatenate(onsets)
    sim_kw = dict(family=fam, n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    method = _fit_gps if ident.method == "gps" else _fit_least_squares
    out = P.by_padded_length(onset, int(cfg["pad_frames"]), lambda Ps, on, _: method(ident, Ps, cfg, on, sim_kw))
    wall = time.perf_counter() - t0
    k = 0
    for idf in idents:
        D = len(idf.digits_)
        idf._finish(cfg, tuple(o[k:k + D] for o in out), wall / len(idents))
        k += D


def fit_many(kins, chains, method: str = "lm", **kw) -> list[ActuatorIdentifier]:
    """Identify several trials in one batch (one compiled solve); returns one fitted identifier per trial.
    Each result's ``wall_time_s`` is the batch's wall time divided by the number of trials."""
    idents = [ActuatorIdentifier(method, **kw) for _ in kins]
    fit_group(idents, list(kins), list(chains), [None] * len(kins))
    return idents


def stage1_solver(method: str, cfg: dict, iterations: int | None = None):
    """The least-squares solver of ``method`` ("lm" or "trf") configured from the ``[stage1.lm]`` table and
    ``[stage1.lm.trf]`` (``iterations`` overrides the LM iteration count)."""
    lmc = cfg["lm"]
    if method == "lm":
        return LevenbergMarquardt(int(iterations or lmc["iterations"]), float(lmc["initial_damping"]))
    if method == "trf":
        tr = lmc["trf"]
        return BoundedTrustRegion(int(tr["max_evaluations"]), float(tr["ftol"]), float(tr["xtol"]),
                                  float(tr["gtol"]))
    raise InputError(f"unknown least-squares method '{method}'", hint="use 'lm' or 'trf'")


def screened_starts(data: FitData, dt: float, cfg: dict, n_keep: int, *, n: int, family: str, n_sub: int,
                    n_grade: int) -> tuple[np.ndarray, int]:
    """Starts of the least-squares identification of D digits (``data`` with leading axis D; SPEC 5.3): the
    equation-error grid's best points and (``[stage1.lm] closed_loop_start``) the closed-loop designs, each
    clipped into the bounds and screened by one simulation; the ``n_keep`` cheapest per digit.  Returns
    (log-parameters (D, n_keep, 6J), the number K of candidates screened per digit)."""
    lmc = cfg["lm"]
    J = int(data.theta.shape[-1])
    lo, hi = bounds_array(cfg, J)
    # Gains the equation-error fit puts at the lower bound have (almost) no effect on the simulation, so in
    # log-parameters their gradient vanishes and LM could never raise them: start them a little higher.
    floor = lo.copy(); floor[:4] = float(lmc["start_gain_floor"])
    # never below the lower bounds: LM keeps its start when no step is accepted, so a start outside the
    # bounds would be returned as the "identified" parameters
    floor = np.maximum(floor, lo)
    cands, _ = equation_error_starts(data, dt, cfg, family, int(lmc["equation_error_candidates"]))
    if bool(lmc["closed_loop_start"]):
        cl = lmc["closed_loop"]
        cands = np.concatenate([cands, closed_loop_starts(data, tuple(cl["omegas"]), tuple(cl["zetas"]),
                                                          tuple(cl["alphas"]), float(cl["beta"]),
                                                          float(cl["flex_fraction"]))], axis=1)
    D, K = cands.shape[:2]
    zc = np.log(np.clip(cands, floor, hi)).reshape(D, K, n_params(J))
    weights = (np.radians(float(lmc["angle_scale_deg"])), float(lmc["torque_weight"]))
    costs = np.asarray(cost_batch(SINGLE, jnp.asarray(zc), data, None, dt, *weights, n=n, family=family,
                                  n_sub=n_sub, n_grade=n_grade))
    pick = np.argsort(costs, axis=1)[:, :n_keep]
    return np.take_along_axis(zc, pick[:, :, None], axis=1), K


def _fit_least_squares(ident, P, cfg, onset, sim_kw):
    """The structure-exploiting identification (SPEC 5.3) with the identifier's least-squares solver:
    equation-error and closed-loop starts screened by one simulation each, the cheapest S solved, the best
    kept, then the onset search of SPEC 5.4."""
    lmc = cfg["lm"]
    S = int(ident.n_starts or lmc["n_starts"])
    solver = stage1_solver(ident.method, cfg, ident.iterations)
    dt = P.dt
    data = P.data(onset, int(cfg["pad_frames"]))
    n = int(data.theta.shape[1])
    fit_kw = dict(sim_kw, n_sub=int(cfg.get("fit_substeps", sim_kw["n_sub"])))
    J = P.n_joints
    npar = n_params(J)
    lo, hi = bounds_array(cfg, J)
    weights = (np.radians(float(lmc["angle_scale_deg"])), float(lmc["torque_weight"]))
    D = int(data.theta.shape[0])
    zlo, zhi = (np.broadcast_to(np.log(b).ravel(), (D, npar)) for b in (lo, hi))
    # the least-squares kernel and the final simulation's load from the persistent cache beside the
    # equation-error grid and the screening (0.1-0.2 s of CPU each in a fresh process; docs/latency.md)
    in_background(lambda: (preload_starts(solver, SINGLE, np.zeros((D, S, npar)), data, zlo, zhi, None, dt,
                                          *weights, n=n, **fit_kw),
                           _final_metrics(P, onset, np.zeros((D, 6, J)), cfg, sim_kw, preload=True)))
    z0, K = screened_starts(data, dt, cfg, S, n=n, **fit_kw)
    sol = run_starts(solver, SINGLE, z0, data, zlo, zhi, None, dt, *weights, n=n, **fit_kw)
    best = sol.best()
    ar = np.arange(D)
    zb, cb, Hb = sol.z[ar, best], sol.cost[ar, best], sol.jtj[ar, best]
    rmse, nmse = _final_metrics(P, onset, np.exp(zb).reshape(D, 6, J), cfg, sim_kw)
    # SPEC 5.4: while the torque NMSE exceeds the tolerance, move the onset and search again (or, with
    # [stage1.lm] onset_search = "always", for every digit)
    need = ~(nmse.max(axis=1) < float(cfg["torque_nmse_tol"])) | (lmc["onset_search"] == "always")
    onset, zb, cb, Hb, n_moves, spent, codes = _move_onsets(P, cfg, onset, zb, cb, Hb, sol.code[ar, best],
                                                     need, weights, solver, fit_kw)
    params = np.exp(zb).reshape(D, 6, J)
    if n_moves.any():
        rmse, nmse = _final_metrics(P, onset, params, cfg, sim_kw)
    # Gauss-Newton covariance of log-parameters: s^2 (J^T J)^-1, s^2 = ||r||^2 / (m - p), m the residuals of
    # the whole analysis window (2J per frame: the pre-onset frames enter the cost too)
    m = 2 * J * np.array([len(P.theta[d]) for d in range(D)])
    cv = np.zeros((D, 6, J))
    for d in range(D):
        s2 = 2 * cb[d] / max(m[d] - npar, 1)
        cov = s2 * np.linalg.pinv(Hb[d], rcond=1e-12)
        cv[d] = np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(6, J)
    # simulations: the screening, the solver's runs (each Jacobian npar + 1 simulations), those of the kept
    # onset moves, and the final metrics
    nsim = K + sol.n_evaluations.sum(axis=1) + 1 + spent[:, 0]
    njac = sol.n_jacobians.sum(axis=1) + spent[:, 1]
    nit = sol.n_iterations[ar, best] + spent[:, 2]
    status = [f"{ident.method}-done; onset moved {k}x" if k else f"{ident.method}-done" for k in n_moves]

    def runs(d):
        if ident.method == "lm":
            return f"{int(solver.iterations)} Levenberg-Marquardt iterations"
        return f"trust-region reflective (scipy.optimize.least_squares; best start: {sol.message[d][best[d]]})"
    msg = [f"{S} of {K} screened starts (equation-error grid and closed-loop) x {runs(d)}"
           + (f"; onset moved by {k} search(es) (SPEC 5.4)" if k else "") for d, k in enumerate(n_moves)]
    return params, rmse, nmse, cv, onset, nsim, njac, nit, status, msg, codes


def _final_metrics(P, onset, params, cfg, sim_kw, *, preload: bool = False):
    """Whole-window RMSE (deg) and torque NMSE (D, J) of ``params`` (D, 6, J) simulated on the digits of
    ``P`` from ``onset`` (D,), batched by padded window length (see :meth:`FitProblem.by_padded_length`).
    ``preload``: only compile (load) the simulation kernels (nothing returned)."""
    def run(Ps, on, idx):
        data = Ps.data(on, int(cfg["pad_frames"]))
        sim = simulate_fit(jnp.asarray(params[idx]), data, Ps.dt, n=int(data.theta.shape[1]), **sim_kw,
                           preload=preload)
        return () if preload else host_fit_metrics(sim.theta, sim.tau, data)
    return P.by_padded_length(onset, int(cfg["pad_frames"]), run)


def latest_onsets(P, cfg) -> np.ndarray:
    """The latest admissible onset (frame) of each digit of prepared data ``P``: before its first motion
    (``P.onset_limit``) and at least ``[stage1.onset] min_simulated_frames`` before the window's end, never
    below 0."""
    lens = P.frames
    return np.maximum(np.minimum(lens - int(cfg["onset"]["min_simulated_frames"]), np.asarray(P.onset_limit)), 0)


def onset_step(cfg, dt: float) -> int:
    """Frames of one onset move (``[stage1.gps] onset_step_s`` at the sampling interval ``dt`` s, at least 1)."""
    return max(1, int(round(float(cfg["gps"]["onset_step_s"]) / float(dt))))


def onset_candidates(onset: int, cfg, dt: float, latest: int) -> list[int]:
    """The onsets (frames) one search round tries from ``onset``: up to ``[stage1.gps] max_onset_moves``
    steps of :func:`onset_step` either way, within 0 ... ``latest``, without ``onset`` itself (SPEC 5.4)."""
    M = int(cfg["gps"]["max_onset_moves"])
    c = np.unique(np.clip(int(onset) + onset_step(cfg, dt) * np.r_[-M:0, 1:M + 1], 0, int(latest)))
    return [int(v) for v in c if v != int(onset)]


def _screen_one(Ps, on, z, cfg, weights, fit_kw):
    """Least-squares cost of one log-parameter set per digit (D, 6J) on prepared data ``Ps`` from onsets
    ``on``; ``weights`` (angle scale rad, torque weight)."""
    data = Ps.data(on, int(cfg["pad_frames"]))
    return np.asarray(cost_batch(SINGLE, jnp.asarray(z[:, None]), data, None, Ps.dt, *weights,
                                 n=int(data.theta.shape[1]), **fit_kw))[:, 0]


def _solve_one(Ps, on, z, cfg, zlo, zhi, weights, solver, fit_kw):
    """One run of ``solver`` per digit from ``z`` (D, 6J) on ``Ps`` from onsets ``on`` within log-bounds
    ``zlo``/``zhi`` (6J,); returns (z (D, 6J), cost (D,), J^T J (D, 6J, 6J), work (D, 3): simulations,
    Jacobians, iterations, the solver's FitStatus code (D,))."""
    data = Ps.data(on, int(cfg["pad_frames"]))
    D = z.shape[0]
    lo, hi = (np.broadcast_to(b, (D,) + b.shape) for b in (zlo, zhi))
    sol = run_starts(solver, SINGLE, z[:, None], data, lo, hi, None, Ps.dt, *weights,
                     n=int(data.theta.shape[1]), **fit_kw)
    work = np.stack([sol.n_evaluations[:, 0], sol.n_jacobians[:, 0], sol.n_iterations[:, 0]], axis=1)
    return sol.z[:, 0], sol.cost[:, 0], sol.jtj[:, 0], work, sol.code[:, 0]


def _move_onsets(P, cfg, onset, z, cost, H, code, need, weights, solver, fit_kw):
    """The onset search of SPEC 5.4 for the LM method: digits ``need`` (D,) whose torque NMSE exceeds the
    tolerance try onsets up to ``[stage1.gps] max_onset_moves`` steps of ``onset_step_s`` either way, never
    past their first motion (``P.onset_limit``).  The candidates are screened with one simulation of the
    current solution each; the Levenberg-Marquardt restarts from it at the cheapest one, and the move is
    kept when the whole-window cost falls (the cost includes the frames before the onset, so moving the
    onset later cannot gain by leaving motion out).  Repeated from a kept move, at most max_onset_moves
    times.  Returns (onset, z, cost, J^T J, accepted moves per digit, the solver work of the kept moves (D, 3):
    simulations, Jacobians, iterations, and the solver's FitStatus code of each digit's last kept run)."""
    g = cfg["gps"]
    dt = P.dt
    M = int(g["max_onset_moves"])
    latest = latest_onsets(P, cfg)
    lo, hi = bounds_array(cfg, P.n_joints)
    zlo, zhi = np.log(lo).ravel(), np.log(hi).ravel()
    onset, z, cost, H = np.array(onset), z.copy(), cost.copy(), H.copy()
    moves = np.zeros(len(onset), int)
    spent = np.zeros((len(onset), 3), int)
    codes = np.asarray(code, int).copy()
    active = np.asarray(need, bool).copy()
    for _ in range(M):
        if not active.any():
            break
        pairs = [(d, c) for d in np.flatnonzero(active) for c in onset_candidates(onset[d], cfg, dt, latest[d])]
        if not pairs:
            break
        ds = np.array([d for d, _ in pairs]); cs = np.array([c for _, c in pairs])
        screen = P.take(ds).by_padded_length(cs, int(cfg["pad_frames"]), lambda Ps, on, idx: (
            _screen_one(Ps, on, z[ds[idx]], cfg, weights, fit_kw),))[0]
        cand = {}
        for d, c, v in zip(ds, cs, screen):
            if np.isfinite(v) and (d not in cand or v < cand[d][1]):
                cand[d] = (c, v)
        if not cand:
            break
        dd = np.array(sorted(cand)); cc = np.array([cand[d][0] for d in dd])
        zn, cn, Hn, wn, kn = P.take(dd).by_padded_length(cc, int(cfg["pad_frames"]), lambda Ps, on, idx: _solve_one(
            Ps, on, z[dd[idx]], cfg, zlo, zhi, weights, solver, fit_kw))
        better = np.isfinite(cn) & (cn < cost[dd])
        active[:] = False
        for k, d in enumerate(dd):
            if better[k]:
                onset[d], z[d], cost[d], H[d] = cc[k], zn[k], cn[k], Hn[k]
                moves[d] += 1
                spent[d] += wn[k]
                codes[d] = kn[k]
                active[d] = True
    return onset, z, cost, H, moves, spent, codes


def _fit_gps(ident, P, cfg, onset, sim_kw):
    g = cfg["gps"]
    dt = P.dt
    ig = cfg["initial_guess"]
    J = P.n_joints
    x0 = np.array([[float(ig[nm])] * J for nm in PARAM_NAMES])
    D = len(onset)
    data = P.data(onset, int(cfg["pad_frames"]))
    n = int(data.theta.shape[1])
    r = gps_batch(data, dt, np.repeat(x0[None], D, 0), cfg, n=n, **sim_kw)
    nsim, nit = r["n_simulations"].copy(), r["iterations"].copy()
    tol = float(cfg["torque_nmse_tol"])
    step = onset_step(cfg, dt)
    # the source moves the onset while the torque NMSE is above the tolerance; never past the digit's first
    # motion (the metrics cover the whole window, so a later onset pays for what it leaves out anyway)
    latest = latest_onsets(P, cfg)
    for _ in range(int(g["max_onset_moves"])):
        need = r["nmse"].max(axis=1) >= tol
        if not need.any():
            break
        improved = np.zeros(D, bool)
        for direction in (+1, -1):
            new_on = np.where(need & ~improved, np.clip(onset + direction * step, 0, latest), onset)
            moved = new_on != onset
            if not moved.any():
                continue
            data2 = P.data(new_on, int(cfg["pad_frames"]))
            r2 = gps_batch(data2, dt, r["x"], cfg, n=int(data2.theta.shape[1]), active=moved, **sim_kw)
            nsim += r2["n_simulations"]; nit += r2["iterations"]
            better = moved & (r2["nmse"].max(axis=1) < r["nmse"].max(axis=1))
            for d in np.flatnonzero(better):
                for key_ in ("x", "f", "rmse", "nmse"):
                    r[key_][d] = r2[key_][d]
                r["status"][d] = r2["status"][d]; r["message"][d] = r2["message"][d]
            onset = np.where(better, new_on, onset)
            improved |= better
        if not improved.any():
            break
    cv = np.full((D, 6, J), np.nan)
    status = [f"gps:{s}" for s in r["status"]]
    codes = np.array([GPS_CODES[s] for s in r["status"]], int)
    return (r["x"], r["rmse"], r["nmse"], cv, onset, nsim, np.zeros(D, int), nit, status, r["message"], codes)


# -------------------------------------------------------------------------------------- hand-level
class HandFit(NamedTuple):
    """A fitted hand on the kinematics' time grid (n frames), D digits (4 for a hand) of J joints.

    theta_sim_ (n, D, J) rad (NaN before each digit's onset and for digits not fitted); tau_, tau_flex_,
    tau_ext_ (n, D, J) N m; tau_star_ (n, D, J) N m inverse dynamics of the smoothed measurement;
    theta_meas_ (n, D, J) rad the smoothed measurement;
    rmse_deg_ (D, J); torque_nmse_ (D, J); params_ (D, 6, J); onset_index_ (D,); result_
    (:class:`IdentificationResult`); time (n,) s."""

    time: np.ndarray
    theta_meas_: np.ndarray
    theta_sim_: np.ndarray
    tau_: np.ndarray
    tau_flex_: np.ndarray
    tau_ext_: np.ndarray
    tau_star_: np.ndarray
    rmse_deg_: np.ndarray
    torque_nmse_: np.ndarray
    params_: np.ndarray
    onset_index_: np.ndarray
    result_: IdentificationResult

    def whole_window(self, digits) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the model does over the whole analysis window for the fitted ``digits``: (theta, tau,
        tau_flex, tau_ext), each (n, 4, 3).  Before a digit's onset the model is not running: it holds the
        onset posture (rad) with zero torque (N m), the same convention the fit metrics use (FitData.pre_*).
        Digits not in ``digits`` stay NaN."""
        theta = np.array(self.theta_sim_, float, copy=True)
        torques = [np.array(a, float, copy=True) for a in (self.tau_, self.tau_flex_, self.tau_ext_)]
        for i in digits:
            on = int(self.onset_index_[i])
            theta[:on, i] = theta[on, i]
            for a in torques:
                a[:on, i] = 0.0
        return (theta, *torques)


def fit_hand(kin, chain: Chain, method: str = "lm", *, model: ModelParameters | None = None,
             family: str | None = None, **kw) -> HandFit:
    """Identify every complete digit of ``kin`` and return the fitted trajectories and torques."""
    ident = ActuatorIdentifier(method, model=model, family=family, **kw).fit(kin, chain)
    return hand_fit_from(ident, kin)


def hand_fit_from(ident: ActuatorIdentifier, kin) -> HandFit:
    """Simulate an identifier's parameters over its data and lay the results on the kinematics grid."""
    cfg, fam = ident.config()
    P = ident.problem_
    digits = ident.digits_
    onset = ident.onset_index_[digits]
    data = P.data(onset, int(cfg["pad_frames"]))
    n = int(data.theta.shape[1])
    strokes = getattr(ident, "strokes_", None)
    if strokes is not None and strokes.shape[1] > 0:
        # sub-movement fit (handdyn.stage1.strokes): null strokes of digits with fewer strokes change nothing
        sim = simulate_digits(jnp.asarray(ident.params_[digits]), jnp.asarray(strokes[digits]), data, P.dt,
                               n=n, family=fam, n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    else:
        sim = simulate_fit(jnp.asarray(ident.params_[digits]), data, P.dt, n=n, family=fam,
                           n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    N = int(P.frames.max())
    slots, J = len(ident.digit_names_), P.n_joints
    shape = (N, slots, J)
    out = {k: np.full(shape, np.nan) for k in ("theta", "tau", "tau_flex", "tau_ext")}
    ts_full = np.full(shape, np.nan)
    rmse = np.full((slots, J), np.nan); nmse = np.full((slots, J), np.nan)
    for k, di in enumerate(digits):
        L = N - onset[k]
        for key in out:
            out[key][onset[k]:, di] = np.asarray(getattr(sim, key))[k, :L]
        ts_full[:, di] = P.tau_star[k]
        f = ident.result_.digits[ident.digit_names_[di]]
        rmse[di], nmse[di] = f.rmse_deg, f.torque_nmse
    return HandFit(np.asarray(kin.time), np.asarray(kin.theta), out["theta"], out["tau"], out["tau_flex"], out["tau_ext"], ts_full,
                   rmse, nmse, ident.params_, ident.onset_index_, ident.result_)
