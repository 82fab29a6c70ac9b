"""Shared timing: the digits of a hand share their onset and time functions, each digit keeps its gains.

A structured hypothesis of issue 23 (minimum input): one central command times the whole hand, and the
digits differ only in how strongly each joint is driven.  For a hand of D chains of J joints:

* one movement onset for the hand: the earliest of its digits' Stage I onsets (so that no digit's motion
  falls before its window; SPEC 5.4, docs/fit-window.md);
* the time functions shared across the digits, per joint position (``by_joint=True``: alpha_j and beta_j of
  joint j are the same in every digit, 2J inputs) or for the whole hand (``by_joint=False``: one alpha and
  one beta, 2 inputs);
* the four gains (Kp_f, Kp_e, Kd_f, Kd_e) of every joint of every digit free (4DJ inputs).

In log-parameters this is an affine map with a fixed 0/1 matrix, ``log p = clip(W z)``
(:func:`shared_timing_weights`), so the identification is the central controller's
(:func:`~handdyn.stage1.central.fit_central`, one Levenberg-Marquardt over z per hand, the digits coupled
through the shared entries).  The starts are those of the full identification
(:func:`~handdyn.stage1.identify.screened_starts`, per digit) projected onto the shared subspace (the
least-squares projection averages the digits' log alpha and log beta).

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

#: rows of the 6 actuator parameters (PARAM_NAMES order) that the digits share: alpha and beta
TIMING_ROWS = (4, 5)


def shared_timing_weights(n_digits: int, n_joints: int, by_joint: bool = True) -> np.ndarray:
    """W (6 D J, k) with k = n_timing + 4 D J: column c of z sets the log-parameters of the rows where W is 1.
    The first 2J (``by_joint``) or 2 columns are the shared log alpha and log beta, then the gains of every
    digit (digit-major, PARAM_NAMES rows 0-3, joints)."""
    D, J = int(n_digits), int(n_joints)
    nt = 2 * J if by_joint else 2
    W = np.zeros((D, 6, J, nt + 4 * D * J))
    for d in range(D):
        for i, row in enumerate(TIMING_ROWS):
            for j in range(J):
                W[d, row, j, i * J + j if by_joint else i] = 1.0
        for row in range(4):
            for j in range(J):
                W[d, row, j, nt + (d * 4 + row) * J + j] = 1.0
    return W.reshape(D * 6 * J, -1)


def inputs_per_hand(n_digits: int, n_joints: int, by_joint: bool = True) -> int:
    """Every number of one hand's shared-timing model: the fitted inputs, the shared onset, the D window ends
    and the recorded start and end angles and velocities (4 D J)."""
    D, J = int(n_digits), int(n_joints)
    return shared_timing_weights(D, J, by_joint).shape[1] + 1 + D + 4 * D * J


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
    model, family, iterations, n_starts, gain_max : as for :class:`~handdyn.stage1.identify.ActuatorIdentifier`.

    ``fit(kin, chain)`` sets ``params_`` (D, 6, J), ``z_`` (k,), ``n_inputs_`` (k), ``rmse_deg_`` (D, J),
    ``torque_nmse_`` (D, J) (over each digit's whole analysis window of ``n_frames_`` (D,) frames),
    ``onset_index_`` (D,) (all equal: the hand's onset) and ``result_``
    (:class:`~handdyn.stage1.central.CentralResult`).  ``fit_many(kins, chains)`` returns one fitted
    identifier per hand (batched by padded window length).
    """

    def __init__(self, by_joint: bool = True, *, model=None, family: str | None = None,
                 iterations: int | None = None, n_starts: int | None = None, gain_max: float | None = None):
        self.by_joint = bool(by_joint)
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
            frames = np.asarray(data.mask).sum(axis=-1) + np.asarray(data.pre_n)     # (R, D) whole windows
            for r, i in enumerate(idx):
                f = SharedTimingIdentifier(self.by_joint, model=self.model, family=fam,
                                           iterations=self.iterations, n_starts=self.n_starts,
                                           gain_max=self.gain_max)
                f.z_, f.params_ = res.z[r], res.params[r]
                f.n_inputs_ = int(W.shape[1])
                f.rmse_deg_, f.torque_nmse_ = res.rmse_deg[r], res.torque_nmse[r]
                f.onset_index_ = np.asarray(ons[i])
                f.n_frames_ = frames[r].astype(int)
                f.result_ = CentralResult(*(np.asarray(v)[r] if isinstance(v, np.ndarray) else v for v in res))
                out[i] = f
        return out
