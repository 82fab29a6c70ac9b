"""A population model of the hand's control learned through the simulation (the minimum-input controller).

Every hand i of a population is generated from k inputs z_i::

    x_i = clip(mu + W z_i, lo, hi)          x_i: the D digit vectors of a per-digit parameterisation

(the single actuator's 6 J log-parameters per digit, :class:`~handdyn.stage1.parameterisation.SingleActuator`;
with :class:`~handdyn.stage1.parameterisation.BoundaryInMap` also each digit's start and end posture, so the
map generates the whole movement and takes nothing from the recording but its timing).

**Why not PCA of fits.**  :class:`~handdyn.stage1.central.CentralMap` learns ``mu``/``W`` as the principal
components of individually fitted hands.  When the individual fits are weakly identified (many parameter
sets give the same movement), their spread lies mostly along the directions the data do not determine, and
PCA spends its components on that fitting noise.  :class:`PopulationMap` chooses ``mu``, ``W`` and every
training hand's ``z_i`` to minimise what the model is for, the tracking cost of all training hands
together (the Stage I residuals: kinematic error per angle scale, torque error per rms torque, the whole
analysis window)::

    min over mu, W, z_1..z_R of   sum_i 0.5 |r_i(clip(mu + W z_i))|^2

**The method** (a Levenberg-Marquardt loop whose step is the exact minimiser of the linearised problem):

1. linearise every digit's residual at its current vector (one batch of p + 1 simulations per digit, the
   forward differences of :func:`~handdyn.stage1.solvers.point_and_jacobian`) and keep only H = J^T J and
   g = J^T r: the digits are coupled only through z, so a hand's H is block-diagonal;
2. minimise the damped quadratic model over (mu, W, Z).  It is bilinear in (mu, W) and Z, so it is solved
   by alternating exact least squares (each z_i a k x k system, [mu W] one P (k + 1) system), which
   needs no simulation;
3. one simulation per digit at the new point: the step is kept when the total cost fell (damping / 3);
   otherwise the model is solved again from the same linearisation with damping x 4 (a rejected step
   costs one batch of single simulations, not a new Jacobian);
4. gauge: the representation (mu, W, Z) is fixed to z centred and uncorrelated over the training hands,
   W orthonormal and its columns ordered by the variance of z (as principal components are), which leaves
   every x_i unchanged.

Joint rather than pure alternation between hands and map: the map's step uses every hand's curvature at
once, and the z-solves inside the model are free, whereas alternating full identifications would cost a
whole Stage I fit of every hand per map update.

Held-out hands use the learned map exactly as a PCA map: :func:`~handdyn.stage1.central.fit_central` (or
:class:`~handdyn.stage1.central.CentralIdentifier`, for the single actuator) identifies their k inputs.

Units: z dimensionless (map units along the unit columns of W); x as its parameterisation (log of the
parameters of :data:`~handdyn.stage1.actuator.PARAM_UNITS`, rad for postures).
"""

from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit
from ..errors import InputError
from .central import digit_bounds
from .parameterisation import SINGLE, BoundaryInMap, SingleActuator, cost_batch
from .problem import FitData, padded_length, padded_length_classes
from .solvers import point_and_jacobian


@cached_jit(static_argnames=("digit", "n", "family", "n_sub", "n_grade"))
def digit_normal_equations(digit, x, data: FitData, hi, dt, angle_scale, torque_w, *, n: int, family: str,
                           n_sub: int, n_grade: int):
    """Gauss-Newton terms of U digits at their vectors ``x`` (U, p) (``data`` with leading axis U; ``hi`` (U, p)
    the upper bounds, where the difference step turns inwards): cost 0.5 |r|^2 (U,), H = J^T J (U, p, p) and
    g = J^T r (U, p), from one batch of p + 1 simulations per digit."""
    def one(xu, d, h):
        res = digit.residual(d, None, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub, n_grade=n_grade)
        r, J = point_and_jacobian(res, xu, h)
        return 0.5 * r @ r, J.T @ J, J.T @ r
    return jax.vmap(one)(x, data, hi)


def digit_blocks(flat: FitData, block_frames: int | None) -> list[tuple[np.ndarray, FitData]]:
    """The digits of ``flat`` (FitData with one leading axis U) grouped by their windows (the frames from
    the onset, ``mask``) rounded up to a multiple of ``block_frames``, each group cropped to that length:
    [(indices, FitData)], shortest first.  The simulation is causal and its step schedule is the same on
    every frame a shorter window keeps, so cropping changes a digit's residuals only by rounding, and it
    saves the simulation of the padding (the windows of one recording set span 1 to 4 s).  None: one block."""
    U, n = int(flat.theta.shape[0]), int(flat.theta.shape[1])
    if block_frames is None:
        return [(np.arange(U), flat)]
    lens = np.asarray(flat.mask).sum(axis=1)
    out = []
    for idx in padded_length_classes(lens, int(block_frames)):
        m = min(n, padded_length(int(lens[idx].max()), int(block_frames)))
        blk = jax.tree_util.tree_map(lambda a: a[idx], flat)
        blk = blk._replace(theta=blk.theta[:, :m], dtheta=blk.dtheta[:, :m], tau_star=blk.tau_star[:, :m],
                           mask=blk.mask[:, :m])
        out.append((idx, blk))
    return out


def principal_directions(X, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean (P,) and the first k principal directions (P, k) of vectors ``X`` (R, P) (the PCA map's, as
    :class:`~handdyn.stage1.central.CentralMap` learns it), completed by further orthonormal directions when
    the hands span fewer than k."""
    X = np.asarray(X, float)
    mu = X.mean(axis=0)
    _, _, vt = np.linalg.svd(X - mu, full_matrices=False)
    W = vt[:min(k, len(X) - 1)].T
    if W.shape[1] < k:
        W = np.linalg.qr(np.concatenate([W, np.eye(X.shape[1])], axis=1))[0][:, :k]
    return mu, W


def gauge_fix(mu, W, Z):
    """The same hands x_i = mu + W z_i in the canonical representation: z centred and uncorrelated over the
    hands, W orthonormal with columns ordered by the variance of z, each column's largest loading positive.
    Returns (mu, W, Z, variance of z along each column)."""
    mu, W, Z = np.array(mu, float), np.array(W, float), np.array(Z, float)
    k = W.shape[1]
    if k == 0:
        return mu, W, Z, np.zeros(0)
    c = Z.mean(axis=0)
    mu = mu + W @ c
    Z = Z - c
    Q, Rr = np.linalg.qr(W)
    W, Z = Q, Z @ Rr.T
    _, s, vt = np.linalg.svd(Z, full_matrices=False)
    V = vt.T
    if V.shape[1] < k:       # fewer hands than inputs: complete the basis
        V = np.linalg.qr(np.concatenate([V, np.eye(k)], axis=1))[0][:, :k]
        s = np.concatenate([s, np.zeros(k - len(s))])
    W, Z = W @ V, Z @ V
    sign = np.sign(W[np.argmax(np.abs(W), axis=0), np.arange(k)])
    sign[sign == 0] = 1.0
    W, Z = W * sign, Z * sign
    return mu, W, Z, s[:k] ** 2 / max(len(Z) - 1, 1)


def quadratic_model_step(mu, W, Z, X0, A, g, sweeps: int, ridge: float = 1e-9):
    """Minimise sum_i (x_i - X0_i)^T A_i (x_i - X0_i) + 2 g_i^T (x_i - X0_i) over x_i = mu + W z_i by
    ``sweeps`` alternating exact solves, Z given [mu W] then [mu W] given Z, starting from (mu, W, Z).
    ``X0`` (R, P) the linearisation points, ``A`` (R, P, P) the damped Gauss-Newton matrices, ``g`` (R, P) the
    gradients.  Returns (mu, W, Z); every sweep lowers the model's value (each solve is exact)."""
    R, P = X0.shape
    k = W.shape[1]
    b = np.einsum("ipq,iq->ip", A, X0) - g           # the model is x^T A x - 2 x^T b + const
    scale = max(float(np.mean(np.einsum("ipp->ip", A))), 1e-300)
    Ik = np.eye(k)
    for _ in range(int(sweeps)):
        if k:
            AW = np.einsum("ipq,qk->ipk", A, W)
            lhs = np.einsum("pk,ipl->ikl", W, AW) + ridge * scale * Ik
            rhs = np.einsum("pk,ip->ik", W, b - np.einsum("ipq,q->ip", A, mu))
            Z = np.linalg.solve(lhs, rhs[..., None])[..., 0]
        Zt = np.concatenate([np.ones((R, 1)), Z], axis=1)
        G = np.einsum("ia,ib,ipq->apbq", Zt, Zt, A, optimize=True).reshape((k + 1) * P, (k + 1) * P)
        rhs = np.einsum("ip,ia->ap", b, Zt).ravel()
        M = np.linalg.solve(G + ridge * scale * np.eye(len(G)), rhs).reshape(k + 1, P)
        mu, W = M[0], M[1:].T
    return mu, W, Z


class PopulationMap:
    """A k-input population map learned by the tracking cost of the training hands (scikit-learn-like).

    Parameters
    ----------
    n_inputs : k, the inputs per hand.
    digit : the per-digit parameterisation the map generates (``SINGLE``, or ``BoundaryInMap()``).
    iterations : the most linearisations (Jacobian batches); ``max_solves`` the most model solves.
    sweeps : alternating sweeps per model solve.
    block_frames : digits are simulated in blocks of windows rounded up to this many frames
        (:func:`digit_blocks`); None: all at the common padded length.
    initial_damping : Marquardt damping of the first step.
    tol : stop when an accepted step lowers the cost by less than this fraction.
    family : time-function family (default the model's).

    ``fit(data, dt, cfg, init)`` with ``data`` the training hands (FitData with leading axes (R, D)) and
    ``init`` starting digit vectors (R, P) of the hands (e.g. their individual fits: the start is their
    PCA), a map with ``mean_`` and ``weights(k)`` (the hands' inputs start at 0), or a tuple (mu (P,),
    W (P, k), Z (R, k)).  Learned:
    ``mean_`` (P,), ``components_`` (P, k), ``inputs_`` (R, k) the training hands' z, ``explained_variance_``
    (k,) the variance of z per input, ``cost_`` the training cost after each accepted step (``cost_[0]``
    at the start), ``n_iterations_``, ``n_solves_``, ``success_``, ``message_``, ``layout_`` (D, p, J).
    Duck-types :class:`~handdyn.stage1.central.CentralMap` (``mean_``, ``weights``, ``generate``,
    ``max_inputs``) so that the central identification takes either.
    """

    def __init__(self, n_inputs: int, *, digit=SINGLE, iterations: int = 12, max_solves: int | None = None,
                 sweeps: int = 6, initial_damping: float = 1e-2, tol: float = 1e-4, family: str | None = None,
                 block_frames: int | None = 120):
        self.n_inputs = int(n_inputs)
        self.digit = digit
        self.iterations = int(iterations)
        self.max_solves = max_solves
        self.sweeps = int(sweeps)
        self.initial_damping = float(initial_damping)
        self.tol = float(tol)
        self.family = family
        self.block_frames = block_frames

    # ---------------------------------------------------------------------------- CentralMap interface
    @property
    def max_inputs(self) -> int:
        return int(self.components_.shape[1])

    @property
    def n_params_(self) -> int:
        return int(self.mean_.shape[0])

    def weights(self, k: int | None = None) -> np.ndarray:
        k = self.max_inputs if k is None else int(k)
        if not 0 <= k <= self.max_inputs:
            raise InputError(f"this learned map has {self.max_inputs} inputs, not {k}")
        return self.components_[:, :k]

    def generate(self, z) -> np.ndarray:
        """Unclipped digit vectors (..., P) of inputs z (..., k)."""
        z = np.asarray(z, float)
        return self.mean_ + z @ self.weights(z.shape[-1]).T

    # ---------------------------------------------------------------------------------------- fitting
    def fit(self, data: FitData, dt: float, cfg: dict, init, *, callback: Callable | None = None) -> "PopulationMap":
        t0 = time.perf_counter()
        R, D, n, J = (int(v) for v in data.theta.shape)
        p = self.digit.size(J)
        P = D * p
        k = self.n_inputs
        if R < 2:
            raise InputError("a population map needs at least two training hands")
        dlo, dhi = digit_bounds(self.digit, cfg, J)
        lo, hi = np.tile(dlo, D), np.tile(dhi, D)
        family = self.family or cfg.get("family", "gamma")
        lmc = cfg["lm"]
        kw = dict(n=n, family=family, n_sub=int(cfg.get("fit_substeps", cfg["substeps"])),
                  n_grade=int(cfg["grade_steps"]))
        scale, tw = float(np.radians(float(lmc["angle_scale_deg"]))), float(lmc["torque_weight"])
        flat = jax.tree_util.tree_map(lambda a: a.reshape((R * D,) + a.shape[2:]), data)
        blocks = digit_blocks(flat, self.block_frames)
        his = [jnp.asarray(np.broadcast_to(dhi, (len(idx), p))) for idx, _ in blocks]

        if isinstance(init, tuple):
            mu, W, Z = (np.asarray(v, float) for v in init)
            if Z.shape != (R, k):
                raise InputError(f"the starting inputs must be {R} x {k}; got {Z.shape}")
        elif hasattr(init, "mean_"):
            mu, W, Z = np.asarray(init.mean_, float), np.asarray(init.weights(k), float), np.zeros((R, k))
        else:
            X = np.asarray(init, float).reshape(R, -1)
            if X.shape[1] != P or not np.isfinite(X).all():
                raise InputError(f"the starting digit vectors must be finite, {R} x {P}; got {X.shape}")
            mu, W = principal_directions(X, k)
            Z = (X - mu) @ W
        if mu.shape != (P,) or W.shape != (P, k):
            raise InputError(f"the starting map must have {P} outputs and {k} inputs; got {mu.shape}, {W.shape}")

        def clip(mu, W, Z):
            return np.clip(mu + Z @ W.T, lo, hi)

        def linearise(U):
            X = np.clip(U, lo, hi).reshape(R * D, p)
            c, Hb, gb = np.zeros(R * D), np.zeros((R * D, p, p)), np.zeros((R * D, p))
            for (idx, blk), h in zip(blocks, his):
                kw["n"] = int(blk.theta.shape[1])
                out = digit_normal_equations(self.digit, jnp.asarray(X[idx]), blk, h, dt, scale, tw, **kw)
                c[idx], Hb[idx], gb[idx] = (np.asarray(a) for a in out)
            Hb, gb = Hb.reshape(R, D, p, p), gb.reshape(R, D, p)
            # an output held at its bound does not move with mu, W or z: its derivative is 0
            free = ((U > lo) & (U < hi)).reshape(R, D, p).astype(float)
            Hb = Hb * free[..., :, None] * free[..., None, :]
            gb = gb * free
            Hh = np.zeros((R, P, P))
            for d in range(D):
                Hh[:, d * p:(d + 1) * p, d * p:(d + 1) * p] = Hb[:, d]
            return float(c.sum()), Hh, gb.reshape(R, P)

        def total_cost(X):
            X = X.reshape(R * D, p)
            c = 0.0
            for idx, blk in blocks:
                kw["n"] = int(blk.theta.shape[1])
                c += float(np.asarray(cost_batch(self.digit, jnp.asarray(X[idx]), blk, None, dt, scale, tw, **kw)).sum())
            return c

        mu, W, Z, var = gauge_fix(mu, W, Z)
        cost, H, g = linearise(mu + Z @ W.T)
        history = [cost]
        lam = self.initial_damping
        n_lin, n_solves, msg = 1, 0, ""
        max_solves = int(self.max_solves or 4 * self.iterations)
        success = bool(np.isfinite(cost))
        if not success:
            msg = "the starting map does not simulate to a finite cost"
        while success:
            if n_solves >= max_solves:
                msg = f"stopped after {n_solves} model solves"
                break
            dg = np.einsum("ipp->ip", H)
            floor = 1e-6 * max(float(dg.max()), 1e-300)
            A = H + lam * np.einsum("ip,pq->ipq", dg + floor, np.eye(P))
            X0 = mu + Z @ W.T
            mu_n, W_n, Z_n = quadratic_model_step(mu, W, Z, X0, A, g, self.sweeps)
            n_solves += 1
            c_new = total_cost(clip(mu_n, W_n, Z_n))
            if np.isfinite(c_new) and c_new < cost:
                rel = (cost - c_new) / max(cost, 1e-300)
                mu, W, Z, var = gauge_fix(mu_n, W_n, Z_n)
                lam = max(lam / 3.0, 1e-9)
                history.append(c_new)
                if callback is not None:
                    callback(len(history) - 1, c_new)
                if rel < self.tol:
                    cost = c_new
                    msg = f"converged: the last step lowered the cost by {rel:.1e} (< tol {self.tol:g})"
                    break
                if n_lin >= self.iterations:
                    cost = c_new
                    msg = f"stopped after {n_lin} linearisations"
                    break
                cost, H, g = linearise(mu + Z @ W.T)
                n_lin += 1
            else:
                lam *= 4.0
                if lam > 1e9:
                    msg = "converged: no step lowers the cost (damping at its limit)"
                    break
        self.mean_, self.components_, self.inputs_, self.explained_variance_ = mu, W, Z, var
        self.cost_ = np.asarray(history)
        self.n_iterations_, self.n_solves_ = n_lin, n_solves
        self.success_ = success
        self.message_ = msg
        self.layout_ = (D, p, J)
        self.n_samples_ = R
        self.wall_s_ = time.perf_counter() - t0
        return self

    @property
    def explained_variance_ratio_(self) -> np.ndarray:
        """Share of the training inputs' total variance carried by each input."""
        v = self.explained_variance_
        return v / max(float(v.sum()), 1e-300)

    def project(self, params, k: int | None = None) -> np.ndarray:
        """Least-squares inputs (..., k) of actuator parameters (..., D, 6, J) (single actuator maps only;
        the columns are orthonormal, so the projection is W^T (log p - mu))."""
        if not isinstance(self.digit, SingleActuator):
            raise InputError("only a map over the single actuator's parameters projects parameters")
        X = np.log(np.asarray(params, float)).reshape(-1, self.n_params_)
        return ((X - self.mean_) @ self.weights(k)).reshape(np.shape(params)[:-3] + (-1,))

    def to_dict(self) -> dict:
        """A JSON-able record; for the single actuator it reads back as a
        :class:`~handdyn.stage1.central.CentralMap` (``CentralMap.from_dict``), so that a learned map
        serves single-trial fits like a PCA map."""
        D, p, J = self.layout_
        d = {"kind": "population-map-learned-through-the-simulation", "digit": repr(self.digit),
             "n_samples": int(self.n_samples_), "mean": self.mean_.tolist(),
             "components": self.components_.tolist(), "explained_variance": self.explained_variance_.tolist(),
             "explained_variance_ratio": self.explained_variance_ratio_.tolist(),
             "training_cost": self.cost_.tolist(), "message": self.message_}
        if isinstance(self.digit, SingleActuator):
            d["shape"] = [D, 6, J]
        else:
            d["digit_vector"] = [D, p]
            if isinstance(self.digit, BoundaryInMap) and isinstance(self.digit.inner, SingleActuator):
                # rows: the 6 parameter rows, theta0, theta_end: it reads back as a CentralMap of that layout
                d["shape"] = [D, p // J, J]
        return d


__all__ = ["PopulationMap", "digit_normal_equations", "gauge_fix", "principal_directions", "quadratic_model_step", "digit_blocks"]
