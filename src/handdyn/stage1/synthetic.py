"""Synthetic trials for testing the identification: random plausible actuator parameters -> forward
simulation -> noise -> a :class:`~handdyn.core.trial.Trial` that goes through the same smoothing path as
real data.

'Plausible' is a documented filter, not a tuned set: gains are drawn through the closed-loop behaviour they
give at the end of the movement (natural frequency and damping ratio per joint, see :func:`_draw`, clipped
to the source's bounds), because gains drawn log-uniformly over the bounds almost never bring all three
joints to their target (about 1 % of draws); a draw is kept when the simulated movement

* flexes every joint by 10-90 deg net, in the right direction, and ends within ``END_TOL_DEG`` (0.25 deg)
  of its target at T with a velocity below ``END_VEL_DEG_S`` (3 deg/s) (the actuator's theta_end is then
  the measured end posture, as in the identification),
* never goes more than 10 deg against the flexion direction or overshoots the target by more than 10 deg.

The trial starts ``pre_s`` before the onset at rest (so the onset detection has something to find) and
runs ``post_s`` past T (the actuator holds the end posture); :func:`synthetic_kinematics` windows it to
[0, onset + T] after smoothing, like the flexion-phase window of a real recording.  Angles are sampled at ``fs`` Hz with Gaussian noise of ``noise_deg``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..core.anthropometry import hand_segments
from ..core.dynamics import ChainParams
from ..core.io import trial_from_arrays
from ..core.parameters import ModelParameters, load_model
from ..core.trial import Trial
from .actuator import bounds_array
from .config import stage1_config
from .identify import closed_loop_starts, effective_inertia  # noqa: F401  (effective_inertia re-exported)
from .problem import FitData
from .simulate import Boundary, simulate
from .strokes import simulate_strokes


class SyntheticTrial(NamedTuple):
    """A synthetic trial and its truth: params (4, 6, 3), onset (s, in trial time), movement time T (s),
    true angles (n_true, 4, 3) rad on the 120 Hz simulation grid from the onset, true torque (N m), and
    the extra sub-movements (4, K, 5) (:mod:`handdyn.stage1.strokes`; None for single-stroke trials)."""

    trial: Trial
    params: np.ndarray
    onset_s: float
    T: float
    theta_true: np.ndarray
    tau_true: np.ndarray
    dt: float
    strokes: np.ndarray | None = None


def _draw(rng, inertia_diag, T, omega_T=(8.0, 16.0), gain_bounds=(1e-6, 1e-2), shared_timing: bool = False,
          timing=None):
    """Parameters (..., 6, 3) drawn through closed-loop properties at the end of the movement: natural
    frequency omega in [8, 16] / T (rad/s; ``omega_T``) per digit, damping ratio zeta in [0.8, 2.5] per joint, split
    between the flexor and the extensor (q ~ 1 and s = beta at u = 1) by uniform fractions in [0.2, 0.95];
    alpha ~ U[6, 30] 1/s per digit; joints of a digit within +-20 % of the digit's omega and alpha;
    beta ~ U[1, 20] per joint; gains clipped to ``gain_bounds`` (the source's 1e-6..1e-2 N m/rad, N m s/rad).
    ``inertia_diag`` (..., 3) kg m^2 from :func:`effective_inertia`.  ``shared_timing``: alpha and beta of
    the first draw for every digit of the batch (per joint; :mod:`handdyn.stage1.shared_timing`).  ``timing``:
    (alpha, beta) given instead, each broadcast to (..., J) (1/s, 1)."""
    shape = inertia_diag.shape
    T = np.asarray(T)[..., None]
    # frequency and activation rate shared by the joints of a digit (within +-20 %): joints with very
    # different timing throw the distal segment backwards through the inertial coupling.
    jit = lambda: rng.uniform(0.8, 1.2, shape)
    omega = rng.uniform(*omega_T, shape[:-1] + (1,)) / T * jit()
    zeta = rng.uniform(0.8, 2.5, shape)
    alpha = rng.uniform(6.0, 30.0, shape[:-1] + (1,)) * jit()
    beta = rng.uniform(1.0, 20.0, shape)
    if shared_timing:
        first = (0,) * (len(shape) - 1)
        alpha, beta = (np.broadcast_to(a[first], shape) for a in (alpha, beta))
    if timing is not None:
        alpha, beta = (np.broadcast_to(np.asarray(a, float), shape) for a in timing)
    k = inertia_diag * omega**2
    d = 2.0 * zeta * np.sqrt(k * inertia_diag)
    f1, f2 = rng.uniform(0.2, 0.95, shape), rng.uniform(0.2, 0.95, shape)
    gains = np.stack([k * f1, k * (1 - f1) / beta, d * f2, d * (1 - f2) / beta], axis=-2)
    gains = np.clip(gains, *gain_bounds)
    return np.concatenate([gains, alpha[..., None, :], beta[..., None, :]], axis=-2)


# The identification takes theta_end and dtheta_end from the (smoothed) measured end of the movement, so
# a synthetic movement is only consistent with its own parameters if it really ends at its target: a 2 deg
# miss against gains near 1e-2 N m/rad changes the trajectory by several degrees.
END_TOL_DEG = 0.25
END_VEL_DEG_S = 3.0


def plausible(theta, dtheta, theta0, theta_end, n_T) -> np.ndarray:
    """The plausibility filter of the module docstring; theta/dtheta (..., n, 3) rad, rad/s; returns (...,)
    bool per digit."""
    th = np.degrees(theta)
    d0 = np.degrees(theta_end - theta0)[..., None, :]
    rel = (th - np.degrees(theta0)[..., None, :]) * np.sign(d0)
    end_err = np.abs(th[..., n_T - 1, :] - np.degrees(theta_end))
    end_vel = np.abs(np.degrees(dtheta[..., n_T - 1, :]))
    ok = (np.abs(d0[..., 0, :]) >= 10) & (np.abs(d0[..., 0, :]) <= 90)
    ok &= (end_err < END_TOL_DEG) & (end_vel < END_VEL_DEG_S)
    ok &= rel[..., :n_T, :].min(axis=-2) > -10.0
    ok &= rel[..., :n_T, :].max(axis=-2) < np.abs(d0[..., 0, :]) + 10.0
    return ok.all(axis=-1)


def make_synthetic_trials(n_trials: int, *, seed: int = 0, model: ModelParameters | None = None,
                          hand_length_mm: float = 190.0, noise_deg: float = 0.5, fs: float = 120.0,
                          pre_s: float = 0.3, post_s: float = 0.3, T_range=(0.8, 1.4), family: str = "gamma",
                          max_rounds: int = 40, sub_movements: int = 0,
                          shared_timing: bool = False) -> list[SyntheticTrial]:
    """``n_trials`` synthetic 4-digit trials (see the module docstring).  Deterministic for a ``seed``.

    ``sub_movements`` > 0 adds that many extra strokes per digit (:func:`draw_strokes`): the movement
    flexes in steps through intermediate target postures.  ``shared_timing``: the four digits of a trial
    share alpha and beta per joint (the shared-timing hypothesis, :mod:`handdyn.stage1.shared_timing`), and
    their extra strokes' onsets and durations."""
    model = model or load_model()
    rng = np.random.default_rng(seed)
    seg = hand_segments(model, hand_length_mm / 1e3)
    chain = ChainParams.from_segments(seg)
    dt = 1.0 / 120.0
    out: list[SyntheticTrial] = []
    batch = 256
    for _ in range(max_rounds):
        if len(out) >= n_trials:
            break
        T = float(np.round(rng.uniform(*T_range) * 120.0) / 120.0)
        n_T = int(round(T * 120)) + 1
        n = n_T + int(round(post_s * 120))          # the movement continues (held by the actuator) after T
        th0 = np.radians(rng.uniform(-5, 20, (batch, 4, 3)))
        th_end = th0 + np.radians(rng.uniform(25, 75, (batch, 4, 3)) * np.array([1.0, 1.0, 0.6]))
        params = _draw(rng, effective_inertia(chain, th0, th_end), np.full((batch, 4), T),
                       shared_timing=shared_timing)
        z = jnp.zeros_like(jnp.asarray(th0))
        bd = Boundary(jnp.asarray(th0), z, jnp.asarray(th_end), z, T)
        if sub_movements:
            strokes = draw_strokes(rng, th0, th_end, T, sub_movements, shared=shared_timing)
            sim = simulate_strokes(params, strokes, chain, bd, dt, n, family=family)
        else:
            strokes = None
            sim = simulate(params, chain, bd, dt, n, family=family)
        theta, dtheta, tau = (np.asarray(a) for a in (sim.theta, sim.dtheta, sim.tau))
        ok = plausible(theta, dtheta, th0, th_end, n_T)  # (batch, 4)
        pools = [np.flatnonzero(ok[:, d]) for d in range(4)]
        for k in range(min(len(p) for p in pools)):
            if len(out) >= n_trials:
                break
            idx = [pools[d][k] for d in range(4)]
            sel = lambda a: np.stack([a[idx[d], d] for d in range(4)])
            st = _to_trial(len(out), sel(theta), sel(tau), sel(params), T, dt, noise_deg, fs, pre_s,
                           post_s, hand_length_mm, rng, seed)
            out.append(st if strokes is None else st._replace(strokes=sel(strokes)))
    if len(out) < n_trials:
        raise RuntimeError(f"only {len(out)} plausible synthetic trials after {max_rounds} rounds")
    return out


def draw_strokes(rng, theta0, theta_end, T: float, K: int, shared: bool = False) -> np.ndarray:
    """Extra strokes (batch, 4, K, 5) for movements from ``theta0`` to ``theta_end`` (batch, 4, 3) rad in
    ``T`` s.  Stroke k + 1 (k = 1..K) starts at (0.25 + 0.5 (k - 1 + U[0.3, 0.6]) / K) T, lasts
    U[0.2, 0.35] T / K, and carries a fraction U[0.4, 0.6] / K of the net flexion (one fraction for a
    digit's joints, so the digit pauses as a whole): stroke 1 flexes to an intermediate posture, the later
    strokes complete the flexion after a pause, as in the two-peaked velocity profiles of real grasps.
    ``shared``: every digit of the batch gets the first draw's onsets and durations (trials are assembled
    from digits of different draws, as :func:`_draw`'s shared timing)."""
    B = theta0.shape[0]
    onset = (0.25 + 0.5 * (np.arange(K) + rng.uniform(0.3, 0.6, (B, 4, K))) / K) * T
    dur = rng.uniform(0.2, 0.35, (B, 4, K)) / K * T
    if shared:
        onset, dur = np.broadcast_to(onset[:1, :1], onset.shape), np.broadcast_to(dur[:1, :1], dur.shape)
    frac = rng.uniform(0.4, 0.6, (B, 4, K)) / K
    shift = -frac[..., None] * (np.asarray(theta_end) - np.asarray(theta0))[:, :, None, :]
    return np.concatenate([onset[..., None], dur[..., None], shift], axis=-1)


def _to_trial(k, theta, tau, params, T, dt, noise_deg, fs, pre_s, post_s, hand_length_mm, rng, seed) -> SyntheticTrial:
    # theta: (4, n_T, 3) on the simulation grid from the onset
    th = np.transpose(theta, (1, 0, 2))
    tq = np.transpose(tau, (1, 0, 2))
    t_sim = np.arange(th.shape[0]) * dt
    t_end = t_sim[-1]
    t_out = np.arange(-pre_s, t_end + 1e-9, 1.0 / fs)
    # rest before the onset, then the simulated movement (cubic interpolation of the 120 Hz solution)
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(t_sim, th, axis=0)
    ang = np.where(t_out[:, None, None] < 0, th[0][None], cs(np.clip(t_out, 0, t_end)))
    ang_deg = np.degrees(ang) + rng.normal(0.0, noise_deg, ang.shape)
    trial = trial_from_arrays(t_out - t_out[0], ang_deg.reshape(len(t_out), 12), hand_length_mm=hand_length_mm,
                              subject=f"synthetic-{seed}", movement="flexion", source="synthetic",
                              name=f"synthetic_{seed}_{k:03d}")
    n_T = int(round(T / dt)) + 1
    return SyntheticTrial(trial, params, pre_s, T, th[:n_T], tq[:n_T], dt)


def synthetic_kinematics(st: SyntheticTrial, model: ModelParameters | None = None):
    """Smoothed kinematics of a synthetic trial through the real-data path
    (:func:`handdyn.core.signal.prepare_kinematics`), windowed from the end of the filter's edge transient
    at the trial start (:func:`handdyn.core.signal.filter_edge_frames`, 0.1 s at 5 Hz; the trial starts
    ``pre_s`` before the onset) to the end of the movement T: the recording continues after T, as real
    recordings do, so neither end of the window carries filter edge effects (as a window cut from inside a
    real recording by :func:`handdyn.stage1.selection.flexion_window`)."""
    from ..core.signal import filter_edge_frames, prepare_kinematics
    from .selection import slice_kinematics

    kin = prepare_kinematics(st.trial, model or load_model())
    i1 = int(round((st.onset_s + st.T) * kin.fs))
    i0 = min(filter_edge_frames(kin.fs, float(kin.info["lowpass_hz"])), int(round(st.onset_s * kin.fs)))
    return slice_kinematics(kin, i0, min(i1, kin.time.size - 1))


# ------------------------------------------------------------------------- any model's hand
#: Start posture and net movement (deg, model angles) of a generated joint when the caller names none:
#: the seed's draws (start U[-5, 20]; net U[25, 75], the last joint of a chain x 0.6).
DEFAULT_START_DEG = (-5.0, 20.0)
DEFAULT_NET_DEG = (25.0, 75.0)


def make_model_trials(model, n_trials: int, *, seed: int = 0, hand_length_mm: float = 190.0,
                      noise_deg: float = 0.5, fs: float = 120.0, pre_s: float = 0.3, post_s: float = 0.3,
                      T_range=(0.8, 1.4), family: str = "gamma", start_deg=None, net_deg=None,
                      omega_T=(8.0, 16.0), max_rounds: int = 40, batch: int = 64,
                      timing_roles=None) -> list[SyntheticTrial]:
    """``n_trials`` synthetic trials of any :class:`handdyn.model.Model` (the whole hand, a user's chains):
    every chain of the model driven from rest by drawn actuator parameters (:func:`_draw`, the same
    closed-loop rule as :func:`make_synthetic_trials`), kept by the same :func:`plausible` filter, sampled at
    ``fs`` Hz with ``noise_deg`` of Gaussian noise and written under the model's columns as recorded
    (column = sign x model angle; the reader undoes the sign), ``pre_s`` s of rest before the onset and
    ``post_s`` s held after T.  Deterministic for a ``seed``.

    ``start_deg`` and ``net_deg`` map joint names to (low, high) deg: the start posture is U[low, high]; the
    net movement's magnitude is U[low, high] with the sign of ``high`` (both positive: flexion), or, for a
    name in ``net_deg`` with ``low < 0 < high``, a magnitude U[10, min(-low, high)] of random sign (a joint
    that moves either way, such as ab/adduction; 10 deg is the filter's least net movement).  Joints not
    named take :data:`DEFAULT_START_DEG` and :data:`DEFAULT_NET_DEG` (the last joint of a chain x 0.6).
    ``omega_T``: the range of natural frequency x T of :func:`_draw`; the gains are clipped to the model's
    ``[stage1]`` gain bounds (so that the identification can reach the truth).

    ``timing_roles`` (C, J) ints (:func:`handdyn.stage1.shared_timing.joint_roles`): the chains share their
    time functions by role, the shared-timing hypothesis of the whole hand: per round one alpha ~ U[6, 30]
    1/s and one beta ~ U[1, 20] per role, every joint of that role in every chain and draw taking them.

    Returns :class:`SyntheticTrial` s with ``params`` (C, 6, J), ``theta_true`` and ``tau_true`` (n_T, C, J)
    in the model's layout (NaN in the padding of shorter chains)."""
    start_deg, net_deg = dict(start_deg or {}), dict(net_deg or {})
    rng = np.random.default_rng(seed)
    lay = model.layout
    C, J = lay.shape
    groups = model.chain_groups(hand_length_mm / 1e3)
    cfg = stage1_config(model.parameters)        # the model file's bounds (its own default when it has none)
    gain_bounds = (cfg.gain_min, cfg.gain_max)
    dt = 1.0 / 120.0
    out: list[SyntheticTrial] = []
    for _ in range(max_rounds):
        if len(out) >= n_trials:
            break
        T = float(np.round(rng.uniform(*T_range) * 120.0) / 120.0)
        n_T = int(round(T * 120)) + 1
        n = n_T + int(round(post_s * 120))
        per_chain = {}
        if timing_roles is not None:
            roles = np.asarray(timing_roles, int)
            nr = int(roles.max()) + 1
            role_alpha, role_beta = rng.uniform(6.0, 30.0, nr), rng.uniform(1.0, 20.0, nr)
        for g in groups:
            Cg, Jg = len(g.index), g.n_joints
            lo0 = np.array([start_deg.get(j, DEFAULT_START_DEG)[0] for j in g.joint_names])
            hi0 = np.array([start_deg.get(j, DEFAULT_START_DEG)[1] for j in g.joint_names])
            th0 = np.radians(rng.uniform(lo0, hi0, (batch, Cg, Jg)))
            net = np.empty((batch, Cg, Jg))
            for k, j in enumerate(g.joint_names):
                lo, hi = net_deg.get(j, DEFAULT_NET_DEG)
                if lo < 0 < hi:
                    net[..., k] = rng.uniform(10.0, min(-lo, hi), (batch, Cg)) * rng.choice([-1.0, 1.0], (batch, Cg))
                else:
                    scale = 0.6 if (j not in net_deg and k == Jg - 1) else 1.0
                    net[..., k] = rng.uniform(abs(lo), abs(hi), (batch, Cg)) * np.sign(hi) * scale
            th_end = th0 + np.radians(net)
            timing = None
            if timing_roles is not None:
                r = roles[list(g.index)][None]                         # (1, Cg, Jg)
                timing = (role_alpha[r], role_beta[r])
            params = _draw(rng, effective_inertia(g.chain, th0, th_end), np.full((batch, Cg), T), omega_T,
                           gain_bounds, timing=timing)
            z = jnp.zeros_like(jnp.asarray(th0))
            sim = simulate(params, g.chain, Boundary(jnp.asarray(th0), z, jnp.asarray(th_end), z, T), dt, n,
                           family=family)
            theta, dtheta, tau = (np.asarray(a) for a in (sim.theta, sim.dtheta, sim.tau))
            ok = plausible(theta, dtheta, th0, th_end, n_T)            # (batch, Cg)
            for c_pos, i in enumerate(g.index):
                keep = np.flatnonzero(ok[:, c_pos])
                per_chain[i] = [(theta[b, c_pos], tau[b, c_pos], params[b, c_pos]) for b in keep]
        for k in range(min(len(v) for v in per_chain.values())):
            if len(out) >= n_trials:
                break
            th = np.full((C, n, J), np.nan)
            tq = np.full((C, n, J), np.nan)
            pr = np.full((C, 6, J), np.nan)
            for i, v in per_chain.items():
                Jg = v[k][0].shape[-1]
                th[i, :, :Jg], tq[i, :, :Jg], pr[i, :, :Jg] = v[k]
            out.append(_to_model_trial(len(out), lay, th, tq, pr, T, dt, noise_deg, fs, pre_s, hand_length_mm,
                                       rng, seed))
    if len(out) < n_trials:
        raise RuntimeError(f"only {len(out)} plausible synthetic trials after {max_rounds} rounds")
    return out


def _to_model_trial(k, lay, theta, tau, params, T, dt, noise_deg, fs, pre_s, hand_length_mm, rng, seed):
    from scipy.interpolate import CubicSpline

    th = np.transpose(theta, (1, 0, 2))                          # (n, C, J) model angles, rad
    tq = np.transpose(tau, (1, 0, 2))
    t_sim = np.arange(th.shape[0]) * dt
    t_out = np.arange(-pre_s, t_sim[-1] + 1e-9, 1.0 / fs)
    ex = lay.exists
    cs = CubicSpline(t_sim, th[:, ex], axis=0)
    ang = np.where(t_out[:, None] < 0, th[0, ex][None], cs(np.clip(t_out, 0, t_sim[-1])))
    signs = np.array([lay.sign(i, j) for i in range(lay.n_chains) for j in range(len(lay.joints[i]))], float)
    cols = signs * np.degrees(ang) + rng.normal(0.0, noise_deg, ang.shape)     # as a recording holds them
    trial = trial_from_arrays(t_out - t_out[0], cols, hand_length_mm=hand_length_mm, layout=lay,
                              subject=f"synthetic-{seed}", movement="flexion", source="synthetic",
                              name=f"synthetic_{seed}_{k:03d}")
    n_T = int(round(T / dt)) + 1
    return SyntheticTrial(trial, params, pre_s, T, th[:n_T], tq[:n_T], dt)


# ------------------------------------------------------------------------- latent (centralized) hands
class LatentHands(NamedTuple):
    """Generated hands whose 72 log-parameters lie on a known k-dimensional affine subspace (truth for the
    centralized controller, :mod:`handdyn.stage1.central`).

    population_log (n_pop, 72): log-parameters of the 'fitted' population (truth plus ``noise_log``);
    data: FitData of the test hands with leading axes (n_test, 4), simulated from params_true (n_test, 4, 6,
    3) plus angle noise; z_true (n_test, k); mu (72,), W (72, k) the generating map; dt (s)."""

    population_log: np.ndarray
    data: object
    params_true: np.ndarray
    z_true: np.ndarray
    mu: np.ndarray
    W: np.ndarray
    dt: float


def latent_hands(k_true: int, *, n_pop: int = 40, n_test: int = 2, seed: int = 0, scale: float = 0.5,
                 noise_log: float = 0.01, noise_deg: float = 0.2, T: float = 0.75, hand_length_mm: float = 190.0,
                 model: ModelParameters | None = None, pad: int = 48) -> LatentHands:
    """Hands generated by a k_true-input controller: log p = mu + W z, z ~ N(0, scale^2 I), W (72, k_true)
    random orthonormal.  ``mu`` is the closed-loop design of :func:`handdyn.stage1.identify.closed_loop_starts`
    (natural frequency 10/T rad/s, damping ratio 1.4, alpha 12 1/s, beta 5) for a 10 -> 55 deg (DIP 10 -> 37
    deg) flexion of every joint.  The test hands are simulated (120 Hz, ``T`` s, end posture as the
    actuator's target) and get Gaussian angle noise of ``noise_deg``; their torque 'measurement' is the
    simulated torque."""
    model = model or load_model()
    rng = np.random.default_rng(seed)
    chain = ChainParams.from_segments(hand_segments(model, hand_length_mm / 1e3))
    dt = 1.0 / 120.0
    n = int(round(T / dt)) + 1
    npad = int(np.ceil(n / pad) * pad)
    th0 = np.radians(np.full((4, 3), 10.0))
    the = th0 + np.radians(np.array([45.0, 45.0, 27.0]))[None]
    z3 = np.zeros((4, 3))
    bd = Boundary(jnp.asarray(th0), jnp.asarray(z3), jnp.asarray(the), jnp.asarray(z3), jnp.full(4, T))
    nominal = FitData(None, None, None, None, bd, chain, None, None, None)
    mu = np.log(closed_loop_starts(nominal, omegas=(10.0,), zetas=(1.4,), alphas=(12.0,))[:, 0]).ravel()
    lo, hi = bounds_array(stage1_config(model))
    llo, lhi = np.tile(np.log(lo).ravel(), 4), np.tile(np.log(hi).ravel(), 4)
    W = np.linalg.qr(rng.normal(size=(72, k_true)))[0]
    draw = lambda m: np.clip(mu + scale * rng.normal(size=(m, k_true)) @ W.T, llo, lhi)
    pop = draw(n_pop) + rng.normal(0.0, noise_log, (n_pop, 72))
    zt = scale * rng.normal(size=(n_test, k_true))
    logp = np.clip(mu + zt @ W.T, llo, lhi)
    params = np.exp(logp).reshape(n_test, 4, 6, 3)
    bdb = Boundary(*(jnp.broadcast_to(jnp.asarray(a), (n_test,) + jnp.shape(a)) for a in bd))
    chb = ChainParams(*(jnp.broadcast_to(jnp.asarray(a), (n_test, 4, 3)) for a in chain))
    sim = simulate(params, chb, bdb, dt, n)
    theta = np.asarray(sim.theta) + np.radians(noise_deg) * rng.normal(size=sim.theta.shape)

    def padded(a, hold):
        o = np.zeros(a.shape[:-2] + (npad, 3))
        o[..., :n, :] = a
        if hold:
            o[..., n:, :] = a[..., -1:, :]
        return jnp.asarray(o)

    mask = np.zeros((n_test, 4, npad)); mask[..., :n] = 1.0
    data = FitData(padded(theta, True), padded(np.asarray(sim.dtheta), False), padded(np.asarray(sim.tau), False),
                   jnp.asarray(mask), bdb, chb,
                   # the hands start at their onset: no frames before it
                   jnp.zeros((n_test, 4, 3)), jnp.zeros((n_test, 4, 3)), jnp.zeros((n_test, 4)))
    return LatentHands(pop, data, params, zt, mu, W, dt)


def with_strokes(L: LatentHands, strokes_rel, *, seed: int = 0, noise_deg: float = 0.2) -> LatentHands:
    """The test hands of ``L`` simulated again with sub-movements (:mod:`handdyn.stage1.strokes`):
    ``strokes_rel`` (n_test, 4, K, 2 + 3) per digit K strokes as :class:`~handdyn.stage1.parameterisation.
    RelativeStrokeActuator` holds them (onset and duration as fractions of the digit's movement time T, then
    the target shifts, rad); the same actuator parameters, boundary and windows, new Gaussian angle noise of
    ``noise_deg``; the torque 'measurement' is the simulated torque."""
    d = L.data
    R, D, npad, J = (int(v) for v in d.theta.shape)
    n = int(np.asarray(d.mask)[0, 0].sum())
    st = np.array(strokes_rel, float)
    T = np.asarray(d.boundary.T)
    st[..., 0] *= T[..., None]
    st[..., 1] *= T[..., None]
    sim = simulate(L.params_true, d.chain, d.boundary, L.dt, n, strokes=jnp.asarray(st))
    rng = np.random.default_rng(seed)
    theta = np.asarray(sim.theta) + np.radians(noise_deg) * rng.normal(size=sim.theta.shape)

    def padded(a, hold):
        o = np.zeros((R, D, npad, J))
        o[..., :n, :] = a
        if hold:
            o[..., n:, :] = a[..., -1:, :]
        return jnp.asarray(o)

    data = d._replace(theta=padded(theta, True), dtheta=padded(np.asarray(sim.dtheta), False),
                      tau_star=padded(np.asarray(sim.tau), False))
    return L._replace(data=data)


def weakly_identified_fits(x_true, H, *, rng, scale: float = 0.03, floor: float = 1e-3) -> np.ndarray:
    """'Individual fits' of units whose true vectors are ``x_true`` (U, p), drawn as a weakly identified
    identification scatters them: x_true + e with e ~ N(0, scale^2 (H_n + floor I)^-1), H_n the unit's
    Gauss-Newton matrix ``H`` (U, p, p) at the truth normalised to a unit mean diagonal.  Directions the
    movement determines (eigenvalues ~ 1) get the error ``scale``; directions it hardly sees (eigenvalues
    << ``floor``) get up to scale / sqrt(floor): different parameters, the same movement.  This is the
    population on which PCA of fits spends its components on fitting noise (:mod:`handdyn.stage1.population`)."""
    x_true = np.asarray(x_true, float)
    H = np.asarray(H, float)
    out = np.empty_like(x_true)
    p = x_true.shape[-1]
    for u in range(len(x_true)):
        Hn = H[u] / max(float(np.mean(np.diag(H[u]))), 1e-300)
        w, V = np.linalg.eigh(0.5 * (Hn + Hn.T))
        std = scale / np.sqrt(np.maximum(w, 0.0) + floor)
        out[u] = x_true[u] + V @ (std * rng.normal(size=p))
    return out
