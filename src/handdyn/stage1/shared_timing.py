"""Shared timing: the digits of a hand share their onset and time functions, each digit keeps its gains.

A structured hypothesis of issue 23 (minimum input): one central command times the whole hand, and the
digits differ only in how strongly each joint is driven.  For a hand of D chains of J joints:

* one movement onset for the hand: the earliest of its digits' Stage I onsets (so that no digit's motion
  falls before its window; SPEC 5.4, docs/fit-window.md);
* the time functions shared across the digits, per joint position (``by_joint=True``: alpha_j and beta_j of
  joint j are the same in every digit, 2J inputs) or for the whole hand (``by_joint=False``: one alpha and
  one beta, 2 inputs);
* the four gains (Kp_f, Kp_e, Kd_f, Kd_e) of every joint of every digit free (4DJ inputs);
* with ``n_strokes`` N > 1, the sub-movement actuator (:mod:`handdyn.stage1.strokes`): the onset and the
  duration of every extra stroke shared by the digits too (2 (N - 1) inputs; they all start at the hand's
  onset, so the same seconds are the same instant for every digit), each digit's target shifts its own
  (J (N - 1) per digit).

In log-parameters this is an affine map with a fixed 0/1 matrix, ``log p = clip(W z)``
(:func:`shared_timing_weights`), so the identification is the central controller's
(:func:`~handdyn.stage1.central.fit_central`, one Levenberg-Marquardt over z per hand, the digits coupled
through the shared entries).  The starts are those of the full identification
(:func:`~handdyn.stage1.identify.screened_starts`, per digit) projected onto the shared subspace (the
least-squares projection averages the digits' log alpha and log beta).

With strokes the identification starts from the N = 1 solution (every extra stroke null: no shift, so the
start is that solution's movement) at a few phases of the shortest window (onset at 20 % and 45 %, lasting
30 % and 55 %), and keeps the best, so it is never worse than N = 1 in the cost.

How it counts inputs (the issue's rule: every number fitted per hand or taken from its recording): the
``n_inputs`` fitted numbers, the onset (1), the digits' window ends (D) and the recorded start and end
angles and velocities (4DJ).  :attr:`SharedTimingIdentifier.n_inputs_` is the fitted part,
:func:`inputs_per_hand` the whole count.

Units: z in log-parameter units; parameters as in :data:`handdyn.stage1.actuator.PARAM_UNITS`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .central import CentralResult, fit_central, prepare_each, stack_hands
from .identify import screened_starts
from .problem import padded_length, padded_length_classes
from .strokes import vector_bounds

#: rows of the 6 actuator parameters (PARAM_NAMES order) that the digits share: alpha and beta
TIMING_ROWS = (4, 5)


def shared_timing_weights(n_digits: int, n_joints: int, by_joint: bool = True, n_extra: int = 0) -> np.ndarray:
    """W (D p, k) with p = 6J + (2 + J) ``n_extra`` (a :class:`~handdyn.stage1.parameterisation.StrokeActuator`
    vector per digit) and k = n_timing + 4 D J + (2 + D J) ``n_extra``: column c of z sets the entries of the
    digits' vectors where W is 1.  The first 2J (``by_joint``) or 2 columns are the shared log alpha and log
    beta, then the gains of every digit (digit-major, PARAM_NAMES rows 0-3, joints), then each extra
    stroke's shared onset and duration (s), then the digits' target shifts (stroke-major, digit, joint; rad)."""
    D, J, K = int(n_digits), int(n_joints), int(n_extra)
    nt = 2 * J if by_joint else 2
    ng = nt + 4 * D * J
    W = np.zeros((D, 6 * J + (2 + J) * K, ng + (2 + D * J) * K))
    for d in range(D):
        lp = W[d, :6 * J].reshape(6, J, -1)
        for i, row in enumerate(TIMING_ROWS):
            for j in range(J):
                lp[row, j, i * J + j if by_joint else i] = 1.0
        for row in range(4):
            for j in range(J):
                lp[row, j, nt + (d * 4 + row) * J + j] = 1.0
        for e in range(K):
            base = 6 * J + (2 + J) * e
            W[d, base, ng + 2 * e] = 1.0                       # onset, shared
            W[d, base + 1, ng + 2 * e + 1] = 1.0               # duration, shared
            for j in range(J):
                W[d, base + 2 + j, ng + 2 * K + (e * D + d) * J + j] = 1.0
    return W.reshape(D * W.shape[1], -1)


def inputs_per_hand(n_digits: int, n_joints: int, by_joint: bool = True, n_strokes: int = 1) -> int:
    """Every number of one hand's shared-timing model: the fitted inputs, the shared onset, the D window ends
    and the recorded start and end angles and velocities (4 D J)."""
    D, J = int(n_digits), int(n_joints)
    return shared_timing_weights(D, J, by_joint, int(n_strokes) - 1).shape[1] + 1 + D + 4 * D * J


#: phases of the shortest window where the extra strokes start (onset, duration as fractions of it)
STROKE_STARTS = ((0.2, 0.3), (0.2, 0.55), (0.45, 0.3), (0.45, 0.55))


def project(log_params, W) -> np.ndarray:
    """Least-squares inputs z (..., k) of hand log-parameters (..., 6 D J) under the 0/1 map ``W``: each input
    the mean of the log-parameters it sets."""
    x = np.asarray(log_params, float)
    return (x @ W) / W.sum(axis=0)


class SharedTimingIdentifier:
    """Identify hands under shared timing (scikit-learn-like).

    Parameters
    ----------
    by_joint : share alpha and beta per joint position (True, 2J timing inputs) or per hand (False, 2).
    n_strokes : N, strokes per digit (1: the source's actuator); the extra strokes' onsets and durations
        are shared by the digits, their target shifts are each digit's.
    model, family, iterations, n_starts, gain_max : as for :class:`~handdyn.stage1.identify.ActuatorIdentifier`.

    ``fit(kin, chain)`` sets ``params_`` (D, 6, J), ``strokes_`` (D, N - 1, 2 + J) (onset and duration s
    after the hand's onset, shifts rad), ``z_`` (k,), ``n_inputs_`` (k), ``rmse_deg_`` (D, J),
    ``single_stroke_rmse_deg_`` (D, J) (the N = 1 fit the strokes started from; ``rmse_deg_`` for N = 1),
    ``torque_nmse_`` (D, J) (over each digit's whole analysis window of ``n_frames_`` (D,) frames),
    ``onset_index_`` (D,) (all equal: the hand's onset) and ``result_``
    (:class:`~handdyn.stage1.central.CentralResult`).  ``fit_many(kins, chains)`` returns one fitted
    identifier per hand (batched by padded window length).
    """

    def __init__(self, by_joint: bool = True, *, n_strokes: int = 1, model=None, family: str | None = None,
                 iterations: int | None = None, n_starts: int | None = None, gain_max: float | None = None):
        self.by_joint = bool(by_joint)
        self.n_strokes = int(n_strokes)
        if self.n_strokes < 1:
            raise InputError(f"n_strokes must be at least 1, not {n_strokes}")
        self.gain_max = gain_max
        self.model = model
        self.family = family
        self.iterations = iterations
        self.n_starts = n_starts

    def fit(self, kin, chain) -> "SharedTimingIdentifier":
        r = self.fit_many([kin], [chain])[0]
        self.__dict__.update({k: v for k, v in r.__dict__.items() if k.endswith("_")})
        return self

    def fit_many(self, kins, chains) -> list["SharedTimingIdentifier"]:
        preps, ons, cfg = prepare_each(kins, chains, self.model, gain_max=self.gain_max)
        # the hand's onset: its earliest digit's, so that every digit's motion lies in the shared window
        ons = [np.full_like(np.asarray(o), int(np.min(o))) for o in ons]
        fam = self.family or cfg.get("family", "gamma")
        pad = int(cfg["pad_frames"])
        lmc = cfg["lm"]
        S = int(self.n_starts or lmc["n_starts"])
        out: list = [None] * len(preps)
        lengths = [int(p.window_lengths(o).max()) for p, o in zip(preps, ons)]
        # one batch per padded length (the batching rule of Stage I: a hand's fit does not depend on the others)
        for idx in padded_length_classes(lengths, pad):
            idx = [int(i) for i in idx]
            n = padded_length(max(lengths[i] for i in idx), pad)
            datas = [preps[i].data(ons[i], n) for i in idx]
            data = stack_hands(datas)
            dt = preps[idx[0]].dt
            D, J = int(data.theta.shape[1]), int(data.theta.shape[-1])
            W = shared_timing_weights(D, J, self.by_joint)
            kw = dict(n=n, family=fam, n_sub=int(cfg.get("fit_substeps", cfg["substeps"])),
                      n_grade=int(cfg["grade_steps"]))
            # the full identification's starts per digit (rank s of every digit together), projected
            z0 = np.stack([screened_starts(d, dt, cfg, S, **kw)[0] for d in datas])      # (R, D, S, 6J)
            starts = project(np.moveaxis(z0, 2, 1).reshape(len(idx), S, -1), W)       # (R, S, k)
            res = fit_central(data, dt, np.zeros(W.shape[0]), W, cfg, fam, starts=starts,
                              iterations=self.iterations)
            if not res.success:
                raise InputError("shared-timing fit: the simulation is not finite for some hand")
            K = self.n_strokes - 1
            strokes = np.zeros((len(idx), D, 0, 2 + J))
            single = res
            if K:
                res, strokes = self._add_strokes(res, data, dt, cfg, fam, K)
                W = shared_timing_weights(D, J, self.by_joint, K)
            frames = np.asarray(data.mask).sum(axis=-1) + np.asarray(data.pre_n)     # (R, D) whole windows
            for r, i in enumerate(idx):
                f = SharedTimingIdentifier(self.by_joint, n_strokes=self.n_strokes, model=self.model, family=fam,
                                           iterations=self.iterations, n_starts=self.n_starts,
                                           gain_max=self.gain_max)
                f.z_, f.params_, f.strokes_ = res.z[r], res.params[r], strokes[r]
                f.single_stroke_rmse_deg_ = single.rmse_deg[r]
                f.n_inputs_ = int(W.shape[1])
                f.rmse_deg_, f.torque_nmse_ = res.rmse_deg[r], res.torque_nmse[r]
                f.onset_index_ = np.asarray(ons[i])
                f.n_frames_ = frames[r].astype(int)
                f.result_ = CentralResult(*(np.asarray(v)[r] if isinstance(v, np.ndarray) else v for v in res))
                out[i] = f
        return out

    def _add_strokes(self, res1, data, dt, cfg, fam, K: int):
        """The shared-stroke fit of the hands of ``data`` from their N = 1 result ``res1``: starts at the N = 1
        inputs with K null strokes (no shift: every start is the N = 1 movement) at the phases of
        :data:`STROKE_STARTS`, one LM over all inputs, the best start kept.  Returns the result and the strokes (R, D, K, 2 + J)."""
        from .parameterisation import StrokeActuator
        R, D, J = int(data.theta.shape[0]), int(data.theta.shape[1]), int(data.theta.shape[-1])
        W = shared_timing_weights(D, J, self.by_joint, K)
        k1 = int(res1.z.shape[1])
        T = np.asarray(data.boundary.T)
        tmin = T.min(axis=1)
        starts = []
        for u, v in STROKE_STARTS:
            z = np.zeros((R, W.shape[1]))
            z[:, :k1] = res1.z
            z[:, k1:k1 + 2 * K:2] = u * tmin[:, None]
            z[:, k1 + 1:k1 + 2 * K:2] = v * tmin[:, None]
            starts.append(z)
        starts = np.stack(starts, 1)                                        # (R, S, k)
        # every digit's strokes bounded by the hand's shortest window: a shared onset or duration is never
        # clipped differently in two digits
        lo, hi = (b.reshape(R, -1) for b in vector_bounds(cfg, np.repeat(tmin, D), K, J))
        res = fit_central(data, dt, np.zeros(W.shape[0]), W, cfg, fam, starts=starts, iterations=self.iterations,
                          digit=StrokeActuator(K), bounds=(lo, hi))
        if not res.success:
            raise InputError("shared-timing fit with strokes: the simulation is not finite for some hand")
        strokes = res.x.reshape(R, D, -1)[..., 6 * J:].reshape(R, D, K, 2 + J)
        return res, strokes
