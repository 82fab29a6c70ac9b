"""A centralized, minimum-input controller for the chains of a hand (source Ch. V, "future work").

The source's Stage I is decentralized: 6 parameters per joint, 18 per digit, 72 per hand, every digit
identified on its own.  Here all 72 parameters of a hand are generated from k inputs ``z``::

    log p = clip(mu + W z, log lo, log hi),    p = 72 actuator parameters (4 digits x 6 x 3 joints)

``mu`` (72,) and ``W`` (72, k) are learned across a population of fitted trials as the mean and the first k
principal directions of the log-parameters (:class:`CentralMap`).  Why PCA of log-parameters:

* the parameters are positive and span four decades (gains 1e-6 ... 1e-2), and the identification already
  works in log space (:mod:`handdyn.stage1.identify`), so a unit in log space means the same relative change
  for every parameter and needs no further scaling;
* among all affine rank-k maps, the truncated principal components minimize the squared reconstruction
  error of the population (Eckart & Young 1936), the components are nested (the k-input controller contains
  the (k-1)-input one, so a fit for k can start from the fit for k-1), and the map is fitted in closed form,
  from the few tens of hands that are available (a nonlinear map -- an autoencoder -- would need far more);
* the latent coordinates are ordered by how much of the population's variation they carry, which is the
  natural order for a "minimum input" search over k.

The k inputs are identified with the machinery of Stage I: the parameterisation
:class:`~handdyn.stage1.parameterisation.CentralInputs` (the digits' residuals of
:func:`~handdyn.stage1.parameterisation.residual_function`, kinematic error per angle scale and torque error
per rms torque, all four digits together since they are coupled through ``z``) minimized by
:class:`~handdyn.stage1.solvers.LevenbergMarquardt`, the Jacobian a forward difference computed
as one batch of k perturbed simulations of the four digits.

Any chains: a hand of D digits (chains) of J joints each has P = 6 D J parameters (72 for the seed hand's
4 digits of 3 joints); the map learns P from the parameters it is given and the identification from the
data (FitData with leading axes (R, D) and J-joint chains of either type).

Units: ``z`` is dimensionless (log-parameter units along unit principal directions); parameters as in
:data:`handdyn.stage1.actuator.PARAM_UNITS`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .actuator import bounds_array
from .identify import ActuatorIdentifier, host_fit_metrics, simulate_fit, stage1_config
from .parameterisation import (SINGLE, BoundaryInMap, CentralInputs, RelativeStrokeActuator, SingleActuator,
                               residual_batch, solve_units)
from .solvers import LevenbergMarquardt
from .status import FitStatus
from .problem import FitData, FitProblem, padded_length, padded_length_classes

N_HAND = 72  # the seed hand: 4 digits x 6 parameters x 3 joints (the default layout of a stored map)
SEED_LAYOUT = (4, 6, 3)
#: rad, the clip of a generated start or end posture: a numerical guard against runaway maps, wider than
#: any finger joint's range (-90 ... 150 deg)
POSTURE_BOUNDS_RAD = (-np.pi / 2, 5 * np.pi / 6)


def hand_layout(data: FitData) -> tuple[int, int, int]:
    """(D, 6, J): the parameter layout of one hand of ``data`` (FitData with leading axes (R, D), J joints)."""
    return int(data.theta.shape[1]), 6, int(data.theta.shape[-1])


# ------------------------------------------------------------------------------------------- the map
class CentralMap:
    """PCA of hand log-parameters: ``fit(params)`` with params (N, D, 6, J) (D digits of J joints; the seed
    hand's (N, 4, 6, 3)), or flat (log-)parameters (N, P) (``log=True``: logarithms) with ``layout``
    (D, 6, J) (default the seed's (4, 6, 3)), learns ``layout_``, ``mean_`` (P,), ``components_`` (P, K) orthonormal columns in
    decreasing order of ``explained_variance_`` (K,) (log-units squared), K = min(N - 1, P), P = 6 D J.
    ``generate(z)`` gives parameters (..., D, 6, J) for inputs z (..., k) with k <= K; ``project(params, k)``
    the least-squares inputs."""

    def __init__(self, n_inputs: int | None = None):
        self.n_inputs = n_inputs

    @property
    def n_params_(self) -> int:
        """P, the log-parameters of one hand."""
        return int(np.prod(self.layout_))

    def fit(self, params, log: bool = False, layout=None) -> "CentralMap":
        params = np.asarray(params, float)
        if layout is None:
            # (hands, digits, 6, joints) carries its layout; flat hands are the seed's unless told otherwise
            layout = params.shape[1:] if params.ndim == 4 and params.shape[2] == 6 else SEED_LAYOUT
        X = params.reshape(len(params), -1)
        P = int(np.prod(layout))
        if X.shape[1] != P:
            raise InputError(f"a central map of layout {tuple(layout)} needs {P} parameters per hand, got {X.shape[1]}")
        self.layout_ = tuple(int(v) for v in layout)
        if not log:
            if not (X > 0).all():
                raise InputError("hand parameters for a central map must be positive and finite")
            X = np.log(X)
        if not np.isfinite(X).all():
            raise InputError("hand parameters for a central map contain NaN (fit every digit first)")
        if len(X) < 2:
            raise InputError("a central map needs at least two fitted hands")
        self.mean_ = X.mean(axis=0)
        _, s, vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        K = min(len(X) - 1, P)
        self.components_ = vt[:K].T
        self.explained_variance_ = s[:K] ** 2 / (len(X) - 1)
        total = float(np.sum(s**2) / (len(X) - 1))
        self.explained_variance_ratio_ = self.explained_variance_ / max(total, 1e-300)
        self.n_samples_ = len(X)
        return self

    @property
    def max_inputs(self) -> int:
        return int(self.components_.shape[1])

    def weights(self, k: int | None = None) -> np.ndarray:
        """W (P, k): the first k principal directions."""
        k = self.n_inputs if k is None else k
        if k is None or not 0 <= k <= self.max_inputs:
            raise InputError(f"--inputs must be between 0 and {self.max_inputs} for this map (learned from "
                             f"{self.n_samples_} hands), not {k}")
        return self.components_[:, :k]

    def generate(self, z) -> np.ndarray:
        z = np.asarray(z, float)
        W = self.weights(z.shape[-1])
        return np.exp(self.mean_ + z @ W.T).reshape(z.shape[:-1] + self.layout_)

    def project(self, params, k: int | None = None) -> np.ndarray:
        X = np.log(np.asarray(params, float)).reshape(-1, self.n_params_)
        return ((X - self.mean_) @ self.weights(k)).reshape(np.shape(params)[:-3] + (-1,))

    def reconstruction_error(self, params, k: int) -> np.ndarray:
        """RMS log-parameter error (per hand) of the rank-k reconstruction of ``params`` (N, D, 6, J)."""
        X = np.log(np.asarray(params, float)).reshape(-1, self.n_params_) - self.mean_
        W = self.weights(k)
        return np.sqrt(np.mean((X - X @ W @ W.T) ** 2, axis=1))

    def to_dict(self) -> dict:
        seed = self.layout_ == SEED_LAYOUT
        return {"kind": "pca-log-parameters", "n_samples": int(self.n_samples_),
                "layout": ("log of params (4 digits index..little, 6 PARAM_NAMES, 3 joints MCP, PIP, DIP) row-major"
                           if seed else f"log of params {self.layout_} (digits, 6 PARAM_NAMES, joints) row-major"
                           if self.layout_[1] == 6 else f"{self.layout_} (digits, rows, joints) row-major: the log of "
                           "the 6 PARAM_NAMES rows, then theta0 and theta_end in rad (BoundaryInMap vectors)"),
                "shape": list(self.layout_),
                "mean": self.mean_.tolist(), "components": self.components_.tolist(),
                "explained_variance": self.explained_variance_.tolist(),
                "explained_variance_ratio": self.explained_variance_ratio_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, n_inputs: int | None = None) -> "CentralMap":
        try:
            m = cls(n_inputs)
            m.mean_ = np.asarray(d["mean"], float)
            m.components_ = np.asarray(d["components"], float)
            m.explained_variance_ = np.asarray(d["explained_variance"], float)
            m.explained_variance_ratio_ = np.asarray(d["explained_variance_ratio"], float)
            m.n_samples_ = int(d["n_samples"])
            # maps stored before the layout was recorded are the seed hand's; a learned map over vectors that
            # are no rows x joints grid (the stroke maps) records (digits, numbers per digit)
            m.layout_ = tuple(int(v) for v in d.get("shape", d.get("digit_vector", SEED_LAYOUT)))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"not a central-controller map: {e}") from None
        if m.mean_.shape != (m.n_params_,) or m.components_.shape[0] != m.n_params_:
            raise InputError("not a central-controller map: wrong shapes of 'mean'/'components'")
        return m


def noise_floor_k(explained_variance, noise_variance: float, n_samples: int, margin: float = 2.0,
                  n_params: int = N_HAND) -> int:
    """Number of principal components that stand above isotropic noise of the given variance (log-units
    squared): the eigenvalues of a noise-only sample covariance of p = ``n_params`` dimensions (72 for the
    seed hand) from n samples stay
    below the Marchenko-Pastur edge noise_variance (1 + sqrt(p / (n - 1)))^2 (Marchenko & Pastur 1967);
    ``margin`` covers the finite-sample fluctuation of the largest one.  A spectrum criterion for populations
    whose fitting noise is known (generated data)."""
    edge = noise_variance * (1.0 + np.sqrt(n_params / max(n_samples - 1, 1))) ** 2
    return int(np.sum(np.asarray(explained_variance) > margin * edge))


def smallest_k(rmse_by_k: dict, reference: float, tol: float) -> int | None:
    """Smallest k whose mean RMSE (deg) is within ``tol`` (deg) of ``reference``; None if none is."""
    ok = [k for k, v in sorted(rmse_by_k.items()) if np.isfinite(v) and v <= reference + tol]
    return ok[0] if ok else None


# ---------------------------------------------------------------------------------- identification
class CentralResult(NamedTuple):
    """Central fits of R hands of D digits of J joints: inputs z (R, k); params (R, D, 6, J) (the actuator
    parameters); rmse_deg (R, D, J); torque_nmse (R, D, J); cost (R,) LM cost at the solution; n_accepted (R,)
    accepted LM steps; success; message; x (R, P) the hands' digit vectors (for the single actuator the
    log-parameters; with :class:`~handdyn.stage1.parameterisation.BoundaryInMap` also the postures)."""

    z: np.ndarray
    params: np.ndarray
    rmse_deg: np.ndarray
    torque_nmse: np.ndarray
    cost: np.ndarray
    n_accepted: np.ndarray
    success: bool
    message: str
    x: np.ndarray | None = None

    @property
    def code(self) -> FitStatus:
        """:class:`~handdyn.stage1.status.FitStatus` of the batch: NON_FINITE when some hand's simulation is
        not finite, else CONVERGED (the LM's fixed iteration count is its own rule)."""
        return FitStatus.CONVERGED if self.success else FitStatus.NON_FINITE


def stack_hands(datas: list[FitData]) -> FitData:
    """Stack R FitData of D digits each (same padded length n) into one with leading axes (R, D)."""
    ns = {int(d.theta.shape[1]) for d in datas}
    if len(ns) != 1:
        raise InputError("hands fitted together must be padded to the same number of frames")
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *datas)


def digit_bounds(digit, cfg: dict, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (p,) of one digit's vector under the parameterisation ``digit``: the log of the actuator's
    bounds (``[stage1]``); for :class:`~handdyn.stage1.parameterisation.RelativeStrokeActuator` then each
    stroke's (onset and duration as fractions of the window, target shifts within +-max_shift_deg of
    ``[stage1.strokes]``); for :class:`~handdyn.stage1.parameterisation.BoundaryInMap` the inner vector's,
    then the postures' (POSTURE_BOUNDS_RAD per joint, a numerical guard, not a joint range).  A
    :class:`~handdyn.stage1.parameterisation.StrokeActuator` (timing in s) has bounds that depend on each
    window: refused."""
    if isinstance(digit, BoundaryInMap):
        ilo, ihi = digit_bounds(digit.inner, cfg, n_joints)
        a, b = POSTURE_BOUNDS_RAD
        return (np.concatenate([ilo, np.full(2 * n_joints, a)]), np.concatenate([ihi, np.full(2 * n_joints, b)]))
    lo, hi = bounds_array(cfg, n_joints)
    llo, lhi = np.log(lo).ravel(), np.log(hi).ravel()
    if isinstance(digit, RelativeStrokeActuator):
        slo, shi = digit.stroke_bounds(np.radians(float(cfg["strokes"]["max_shift_deg"])), n_joints)
        K = int(digit.n_extra)
        return np.concatenate([llo] + [slo] * K), np.concatenate([lhi] + [shi] * K)
    if not isinstance(digit, SingleActuator):
        raise InputError(f"no bounds for a central map over {digit!r} (its bounds depend on each window: "
                         "use RelativeStrokeActuator for strokes)")
    return llo, lhi


def actuator_params(x, digit, D: int, J: int) -> np.ndarray:
    """The actuator parameters (..., D, 6, J) of digit vectors ``x`` (..., D * p)."""
    x = np.asarray(x, float)
    p = digit.size(J)
    return np.exp(x.reshape(x.shape[:-1] + (D, p))[..., :6 * J]).reshape(x.shape[:-1] + (D, 6, J))


def fit_central(data: FitData, dt: float, mu, W, cfg: dict, family: str = "gamma", *, starts=None,
                digit_w=None, iterations: int | None = None, digit=SINGLE, bounds=None) -> CentralResult:
    """Identify the k inputs of R hands (``data`` with leading axes (R, D): D digits of J joints, P = D x
    ``digit.size(J)`` (6 D J for the single actuator) map outputs per hand); ``mu`` (R, P) or (P,), ``W``
    (R, P, k) or (P, k); ``starts`` (R, S, k) (default z = 0, the population mean); ``digit_w`` (R, D) which
    digits are fitted (default all).  Metrics are over every digit (the unfitted ones are then predictions).
    ``cfg`` is the ``[stage1]`` table.  ``bounds``: (lo, hi) of the hands' vectors, each (R, P) or (P,)
    (default :func:`digit_bounds` of ``digit`` for every digit; a parameterisation whose bounds depend on
    the windows, such as :class:`~handdyn.stage1.parameterisation.StrokeActuator`, needs them given)."""
    R = int(data.theta.shape[0])
    D, J = int(data.theta.shape[1]), int(data.theta.shape[-1])
    P = D * digit.size(J)
    mu = np.asarray(mu, float)
    if mu.shape[-1] != P:
        raise InputError(f"the map has {mu.shape[-1]} parameters per hand; the hands' data need {P} "
                         f"({D} digits x {digit.size(J)})")
    mu = np.broadcast_to(mu, (R, P))
    W = np.asarray(W, float)
    W = np.broadcast_to(W, (R,) + W.shape[-2:])
    k = W.shape[-1]
    starts = np.zeros((R, 1, k)) if starts is None else np.asarray(starts, float).reshape(R, -1, k)
    digit_w = np.ones((R, D)) if digit_w is None else np.asarray(digit_w, float)
    if bounds is None:
        dlo, dhi = digit_bounds(digit, cfg, J)
        llo, lhi = np.tile(dlo, D), np.tile(dhi, D)
    else:
        llo, lhi = (np.broadcast_to(np.asarray(b, float), (R, P)) for b in bounds)
    lmc = cfg["lm"]
    n = int(data.theta.shape[2])
    kw = dict(family=family, n_grade=int(cfg["grade_steps"]))
    if k == 0:
        z = np.zeros((R, 0)); cost = np.full(R, np.nan); nacc = np.zeros(R, int)
    else:
        solver = LevenbergMarquardt(int(iterations or lmc["iterations"]), float(lmc["initial_damping"]))
        free = np.full((R, k), np.inf)      # z is unbounded: the map's output is clipped to the bounds instead
        aux = (jnp.asarray(mu), jnp.asarray(W), jnp.asarray(digit_w), jnp.asarray(np.broadcast_to(llo, (R, P))),
               jnp.asarray(np.broadcast_to(lhi, (R, P))))
        zz, cc, na, _ = solve_units(CentralInputs(digit), solver, np.asarray(starts, float), data, -free, free, aux,
                                    dt, np.radians(float(lmc["angle_scale_deg"])), float(lmc["torque_weight"]),
                                    n=n, n_sub=int(cfg.get("fit_substeps", cfg["substeps"])),
                                    **kw)
        best = np.argmin(np.where(np.isfinite(cc), cc, np.inf), axis=1)
        z = zz[np.arange(R), best]; cost = cc[np.arange(R), best]; nacc = na[np.arange(R), best]
    x = np.clip(mu + np.einsum("rpk,rk->rp", W, z), llo, lhi)
    params = actuator_params(x, digit, D, J)
    if isinstance(digit, SingleActuator):
        rmse, nmse = evaluate_hands(params, data, dt, cfg, family)
    else:
        rmse, nmse = hand_metrics(x, data, dt, cfg, family, digit)
    ok = bool(np.isfinite(rmse).all())
    return CentralResult(z, params, rmse, nmse, cost, nacc, ok,
                         f"{k} inputs, {starts.shape[1]} start(s)" if ok else "non-finite simulation for some hand", x)


def evaluate_hands(params, data: FitData, dt: float, cfg: dict, family: str = "gamma"):
    """RMSE (deg) and torque NMSE (R, D, J) of parameters (R, D, 6, J) simulated on hands ``data`` (R, D)
    with the final-metric step count (``substeps``)."""
    R = int(data.theta.shape[0])
    D, _, J = hand_layout(data)
    flat = jax.tree_util.tree_map(lambda a: a.reshape((R * D,) + a.shape[2:]), data)
    n = int(flat.theta.shape[1])
    sim = simulate_fit(jnp.asarray(np.asarray(params).reshape(R * D, 6, J)), flat, dt, n=n, family=family,
                       n_sub=int(cfg["substeps"]), n_grade=int(cfg["grade_steps"]))
    rm, nm = (a.reshape(R, D, J) for a in host_fit_metrics(sim.theta, sim.tau, flat))
    return rm, nm


def metrics_from_residuals(r, data: FitData):
    """RMSE (deg) and torque NMSE (..., D, J) from unit-weighted residual vectors ``r`` (..., D, m) of digits
    ``data`` (leading axes (..., D)): residuals made with angle scale 1 rad and torque weight 1, laid out as
    :func:`~handdyn.stage1.parameterisation.residual_function` makes them (kinematic (n, J), torque (n, J),
    the pre-onset part (2 J)).  The same quantities as :func:`~handdyn.stage1.identify.fit_metrics`, for any
    parameterisation (its residuals carry its own boundary and pre-onset posture)."""
    n, J = int(data.theta.shape[-2]), int(data.theta.shape[-1])
    r = np.asarray(r, float)
    rk = r[..., :n * J].reshape(r.shape[:-1] + (n, J))
    rt = r[..., n * J:2 * n * J].reshape(r.shape[:-1] + (n, J))
    rp = r[..., 2 * n * J:]
    cnt = np.maximum(np.asarray(data.mask).sum(axis=-1) + np.asarray(data.pre_n), 1.0)[..., None]
    rmse = np.degrees(np.sqrt(((rk**2).sum(axis=-2) + rp[..., :J] ** 2) / cnt))
    nmse = ((rt**2).sum(axis=-2) + rp[..., J:] ** 2) / cnt
    return rmse, nmse


def hand_metrics(x, data: FitData, dt: float, cfg: dict, family: str, digit):
    """RMSE (deg) and torque NMSE (R, D, J) of hands' digit vectors ``x`` (R, P) under the parameterisation
    ``digit`` on ``data`` (R, D), with the final-metric step count (``substeps``)."""
    R, D = int(data.theta.shape[0]), int(data.theta.shape[1])
    flat = jax.tree_util.tree_map(lambda a: a.reshape((R * D,) + a.shape[2:]), data)
    n = int(flat.theta.shape[1])
    xf = jnp.asarray(np.asarray(x, float).reshape(R * D, -1))
    r = residual_batch(digit, xf, flat, None, dt, 1.0, 1.0, n=n, family=family, n_sub=int(cfg["substeps"]),
                       n_grade=int(cfg["grade_steps"]))
    rm, nm = metrics_from_residuals(np.asarray(r), flat)
    return rm.reshape(R, D, -1), nm.reshape(R, D, -1)


def rmse_vs_k(data: FitData, dt: float, maps: list[CentralMap], ks, cfg: dict, family: str = "gamma", *,
              extra_starts=None, iterations: int | None = None, pad_to: int | None = None,
              callback=None) -> dict:
    """Central fits of R hands for every k in ``ks`` (increasing), each hand with its own map (``maps`` (R,),
    e.g. learned without the hand's subject).  Each k starts from the solution for the previous k padded
    with 0 (the maps are nested, so the fit cannot get worse with k) and, if given, from
    ``extra_starts(k)`` -> (R, S, k).  ``pad_to``: run every k with W padded by zero columns to that many
    inputs, so one compiled solver serves all k (inputs on zero columns have zero gradient and stay 0) at
    the price of pad_to + 1 simulations per Jacobian.  ``callback(k, result)`` is called after each k.
    Returns {k: CentralResult}."""
    out = {}
    R = int(data.theta.shape[0])
    mus = np.stack([m.mean_ for m in maps])
    prev = np.zeros((R, 0))
    for k in ks:
        W = np.stack([m.weights(k) for m in maps])
        chain = np.concatenate([prev, np.zeros((R, k - prev.shape[1]))], axis=1)[:, None, :]
        starts = chain if extra_starts is None else np.concatenate([chain, extra_starts(k)], axis=1)
        kk = k if pad_to is None else max(int(pad_to), k)
        if kk > k:
            W = np.concatenate([W, np.zeros(W.shape[:2] + (kk - k,))], axis=2)
            starts = np.concatenate([starts, np.zeros(starts.shape[:2] + (kk - k,))], axis=2)
        r = fit_central(data, dt, mus, W, cfg, family, starts=starts, iterations=iterations)
        r = r._replace(z=r.z[:, :k])
        out[k] = r
        prev = r.z
        if callback is not None:
            callback(k, r)
    return out


# ------------------------------------------------------------------------------------ from kinematics
def prepare_each(kins, chains, model=None, onsets=None, gain_max: float | None = None, same_joints: bool = True):
    """Per-hand Stage I preparation (windows, onsets): returns (problems, onsets, stage-I config with the
    gain ceiling ``gain_max``, None: the model's).  ``same_joints`` False: the chains need only the same
    number of joints (:meth:`~handdyn.stage1.identify.ActuatorIdentifier.prepare`)."""
    cfg = stage1_config(model, gain_max)
    preps, ons = [], []
    for i, (kin, chain) in enumerate(zip(kins, chains)):
        idf = ActuatorIdentifier("lm", model=model, gain_max=gain_max)
        on = idf.prepare(kin, chain, None, cfg, same_joints)
        names = idf.digit_names_
        if len(idf.digits_) != len(names):
            # every whole-hand controller (central, learned, shared timing, the kinematic baseline) needs them all
            raise InputError(f"a controller of the whole hand drives all {len(names)} chains; this trial "
                             "lacks " + ", ".join(d for k, d in enumerate(names) if k not in idf.digits_))
        preps.append(idf.problem_)
        ons.append(np.asarray(onsets[i]) if onsets is not None else on)
    return preps, ons, cfg


def _window_len(prep: FitProblem, onset) -> int:
    """Frames from a hand's earliest onset to its last frame (the hand's fit window)."""
    return int(prep.window_lengths(onset).max())


def _stack_prepared(preps, ons, cfg):
    """FitData (R, 4) of prepared hands padded to one length, and their common sampling interval (s)."""
    n = padded_length(max(_window_len(p, o) for p, o in zip(preps, ons)), int(cfg["pad_frames"]))
    datas = [p.data(o, n) for p, o in zip(preps, ons)]
    dts = {round(p.dt, 12) for p in preps}
    if len(dts) != 1:
        raise InputError("hands fitted together must share one sampling interval")
    return stack_hands(datas), preps[0].dt


def prepare_hands(kins, chains, model=None, onsets=None, gain_max: float | None = None, same_joints: bool = True):
    """FitData (R, 4) of R hands from their kinematics and (4, 3) chains, with the onsets of Stage I (detected
    as :class:`~handdyn.stage1.identify.ActuatorIdentifier` does, or ``onsets`` (R, 4) given), padded to one
    length.  Every hand needs all four digits recorded.  Returns (data, dt, onsets (R, 4), preps)."""
    preps, ons, cfg = prepare_each(kins, chains, model, onsets, gain_max, same_joints)
    data, dt = _stack_prepared(preps, ons, cfg)
    return data, dt, np.stack(ons), preps


class CentralIdentifier:
    """Identify the k inputs of the centralized controller for one or several hands (scikit-learn-like).

    Parameters
    ----------
    n_inputs : k, the number of inputs (0 ... the map's ``max_inputs``).
    central_map : a fitted :class:`CentralMap` (or one per hand, passed to ``fit_many``).
    model, family, iterations : as for :class:`~handdyn.stage1.identify.ActuatorIdentifier`.
    digit : what the map generates per digit: the single actuator's log-parameters (default), or with
        :class:`~handdyn.stage1.parameterisation.BoundaryInMap` also the start and end postures (a map of
        layout (D, 8, J): 6 parameter rows, then theta0 and theta_end in rad).
    gain_max : the gains' ceiling (N m/rad, N m s/rad) the map's output is clipped to; None: the model's
        ``[stage1] gain_max`` (chains with passive moments: ``[stage1.complete_moments] gain_max``).

    ``fit(kin, chain)`` sets ``z_`` (k,), ``params_`` (4, 6, 3), ``rmse_deg_`` (4, 3), ``torque_nmse_`` (4, 3),
    ``onset_index_`` (4,) and ``result_`` (:class:`CentralResult`).  Starts: z = 0 (the population mean) and
    +-1 SD along the first principal direction, plus any given in ``starts``.
    """

    def __init__(self, n_inputs: int, central_map: CentralMap | None = None, *, model=None,
                 family: str | None = None, iterations: int | None = None, digit=SINGLE,
                 gain_max: float | None = None):
        self.n_inputs = int(n_inputs)
        self.gain_max = gain_max
        self.central_map = central_map
        self.model = model
        self.family = family
        self.iterations = iterations
        self.digit = digit

    def fit(self, kin, chain, starts=None) -> "CentralIdentifier":
        r = self.fit_many([kin], [chain], starts=None if starts is None else np.asarray(starts)[None])[0]
        self.__dict__.update({k: v for k, v in r.__dict__.items() if k.endswith("_")})
        return self

    def fit_many(self, kins, chains, maps=None, starts=None, onsets=None) -> list["CentralIdentifier"]:
        """Fit R hands in one batch; ``maps`` one CentralMap per hand (default ``central_map`` for all),
        ``starts`` (R, S, k) extra starts; returns one fitted CentralIdentifier per hand."""
        maps = list(maps) if maps is not None else [self.central_map] * len(kins)
        if any(m is None for m in maps):
            raise InputError("the central controller needs a map (learn one from fitted trials first)")
        preps, ons, cfg = prepare_each(kins, chains, self.model, onsets, self.gain_max)
        return self._fit_problems(preps, ons, maps, starts, cfg)

    def fit_arrays(self, theta, dtheta, ddtheta, chain, dt: float, starts=None) -> "CentralIdentifier":
        """Fit one hand of D chains of J joints given as arrays (angles rad, velocities rad/s, accelerations
        rad/s^2, each (D, N, J) on one grid of spacing ``dt`` s; ``chain`` the D chains, leading axis D),
        with the onsets of Stage I (:meth:`ActuatorIdentifier.prepare_arrays`).  The map must have been
        learned for 6 D J parameters.  Sets the same attributes as :meth:`fit`, ``params_`` (D, 6, J)."""
        if self.central_map is None:
            raise InputError("the central controller needs a map (learn one from fitted trials first)")
        cfg = stage1_config(self.model, self.gain_max)
        idf = ActuatorIdentifier("lm", model=self.model, gain_max=self.gain_max)
        on = idf.prepare_arrays(theta, dtheta, ddtheta, chain, dt, cfg)
        r = self._fit_problems([idf.problem_], [on], [self.central_map],
                               None if starts is None else np.asarray(starts)[None], cfg)[0]
        self.__dict__.update({k: v for k, v in r.__dict__.items() if k.endswith("_")})
        return self

    def _fit_problems(self, preps, ons, maps, starts, cfg) -> list["CentralIdentifier"]:
        """Fit prepared hands (FitProblem and onsets each) with their maps."""
        fam = self.family or cfg.get("family", "gamma")
        # One batch per padded window length: a batch is padded to its longest hand, which changes the
        # rounding of the time reductions, and the LM could then end elsewhere; so a hand's fit must not
        # depend on the other hands it is fitted with (the one batching rule, FitProblem.by_padded_length).
        out: list = [None] * len(preps)
        for idx in padded_length_classes([_window_len(p, o) for p, o in zip(preps, ons)], int(cfg["pad_frames"])):
            data, dt = _stack_prepared([preps[i] for i in idx], [ons[i] for i in idx], cfg)
            sub = self._fit_prepared(data, dt, [ons[i] for i in idx], [maps[i] for i in idx],
                                     None if starts is None else np.asarray(starts)[idx], cfg, fam)
            for i, fitted in zip(idx, sub):
                out[i] = fitted
        return out

    def _fit_prepared(self, data, dt, ons, maps, starts, cfg, fam) -> list["CentralIdentifier"]:
        """Fit the hands of one stacked batch (all of one padded window length)."""
        R, k = len(ons), self.n_inputs
        W = np.stack([m.weights(k) for m in maps])
        mus = np.stack([m.mean_ for m in maps])
        base = [np.zeros((R, k))]
        if k > 0:
            for sgn in (1.0, -1.0):
                z = np.zeros((R, k))
                z[:, 0] = sgn * np.sqrt([m.explained_variance_[0] for m in maps])
                base.append(z)
        st = np.stack(base, axis=1)
        if starts is not None and k > 0:
            st = np.concatenate([st, np.asarray(starts, float).reshape(R, -1, k)], axis=1)
        res = fit_central(data, dt, mus, W, cfg, fam, starts=st, iterations=self.iterations, digit=self.digit)
        out = []
        for r in range(R):
            c = CentralIdentifier(k, maps[r], model=self.model, family=fam, iterations=self.iterations,
                                  digit=self.digit, gain_max=self.gain_max)
            c.z_, c.params_ = res.z[r], res.params[r]
            c.rmse_deg_, c.torque_nmse_ = res.rmse_deg[r], res.torque_nmse[r]
            c.onset_index_ = ons[r]
            c.result_ = CentralResult(*(np.asarray(v)[r] if isinstance(v, np.ndarray) else v for v in res))
            out.append(c)
        return out
