"""Shared timing: the digits of a hand share their onset and time functions, each digit keeps its gains.

A structured hypothesis of issue 23 (minimum input): one central command times the whole hand, and the
digits differ only in how strongly each joint is driven.  For a hand of D chains of J joints:

* one movement onset for the hand: the earliest of its digits' Stage I onsets (so that no digit's motion
  falls before its window; SPEC 5.4, docs/fit-window.md), searched from there as Stage I searches a digit's
  when the model asks for it (``[stage1.lm] onset_search = "always"``, the whole hand's setting: the earliest
  of twenty noisy joints' detections is early);
* the chains may differ in their joints (the whole hand: a thumb of CMC flexion and ab/adduction, MCP and
  IP beside fingers of MCP ab/adduction and flexion, PIP and DIP): their joints are paired by role
  (:func:`joint_roles`: flexion joints counted from the tip, the others from the base);
* the time functions shared across the digits, per joint role (``by_joint=True``: alpha_j and beta_j of
  role j are the same in every digit, 2R inputs; R = J for the seed's fingers) or for the whole hand
  (``by_joint=False``: one alpha and one beta, 2 inputs);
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
from .central import CentralResult, digit_bounds, fit_central, prepare_each, stack_hands
from .identify import latest_onsets, onset_candidates, onset_step, screened_starts
from .problem import padded_length, padded_length_classes
from .strokes import vector_bounds

#: rows of the 6 actuator parameters (PARAM_NAMES order) that the digits share: alpha and beta
TIMING_ROWS = (4, 5)


def joint_roles(model) -> tuple[np.ndarray, tuple[str, ...]]:
    """Which joints of a model's chains share their time functions under ``by_joint`` shared timing: roles
    (C, J) (an index per chain and joint; the chains must have J joints each) and a label per role.

    Joints are paired by homology, not by their place in the chain.  A flexion joint is one whose axis is
    parallel (within 10 deg, at the zero posture, in the chain's base frame) to the chain's last joint's,
    and flexion joints are counted from the tip: every chain's distal flexion joint shares one role, the
    next proximal another, and so on, so that the thumb's CMC flexion, MCP and IP pair with a finger's MCP,
    PIP and DIP (the project's rule: the CMC is the two-degree-of-freedom joint at the base of the thumb's
    mobile chain, as the MCP is a finger's).  The other joints (ab/adduction, rotation) are counted from the
    base in a role of their own per place: the thumb's CMC ab/adduction pairs with a finger's MCP
    ab/adduction.  For the seed's planar fingers every joint is a flexion joint and the roles are the
    joints' places (0, 1, 2).  Roles are numbered in order of first appearance, chain by chain."""
    sizes = {c.n_joints for c in model.chains}
    if len(sizes) != 1:
        raise InputError(f"shared timing pairs the joints of chains of one size; the model's chains have "
                         f"{sorted(sizes)} joints")
    keys, labels = {}, {}
    roles = np.zeros((model.n_chains, sizes.pop()), int)
    for i, c in enumerate(model.chains):
        sc = model.serial_chain(i, 1.0, 1.0)
        axes, R = [], np.eye(3)
        for k in range(c.n_joints):
            a = np.asarray(sc.axis[k], float)
            axes.append(R @ (a / np.linalg.norm(a)))
            if sc.rotation is not None:
                R = R @ np.asarray(sc.rotation[k], float)
        flex = [abs(float(a @ axes[-1])) > np.cos(np.radians(10.0)) for a in axes]
        n_flex, n_other = sum(flex), 0
        for k, j in enumerate(c.joints):
            if flex[k]:
                n_flex -= 1
                key = ("flexion", n_flex)          # 0: the distal one
            else:
                key, n_other = ("other", n_other), n_other + 1
            roles[i, k] = keys.setdefault(key, len(keys))
            labels.setdefault(key, [])
            if j.name not in labels[key]:
                labels[key].append(j.name)
    return roles, tuple("/".join(labels[k]) for k in keys)


def _roles(D: int, J: int, roles) -> np.ndarray:
    r = np.tile(np.arange(J), (D, 1)) if roles is None else np.asarray(roles, int)
    if r.shape != (D, J) or r.min() < 0:
        raise InputError(f"shared-timing roles must be ({D}, {J}) non-negative integers, not shape {r.shape}")
    return r


def shared_timing_weights(n_digits: int, n_joints: int, by_joint: bool = True, n_extra: int = 0,
                          roles=None) -> np.ndarray:
    """W (D p, k) with p = 6J + (2 + J) ``n_extra`` (a :class:`~handdyn.stage1.parameterisation.StrokeActuator`
    vector per digit) and k = n_timing + 4 D J + (2 + D J) ``n_extra``: column c of z sets the entries of the
    digits' vectors where W is 1.  The first 2R (``by_joint``: R roles, ``roles`` (D, J), default the joint's
    place j, so R = J; :func:`joint_roles`) or 2 columns are the shared log alpha and log beta, then the
    gains of every digit (digit-major, PARAM_NAMES rows 0-3, joints), then each extra stroke's shared onset
    and duration (s), then the digits' target shifts (stroke-major, digit, joint; rad)."""
    D, J, K = int(n_digits), int(n_joints), int(n_extra)
    rl = _roles(D, J, roles)
    nr = int(rl.max()) + 1
    nt = 2 * nr if by_joint else 2
    ng = nt + 4 * D * J
    W = np.zeros((D, 6 * J + (2 + J) * K, ng + (2 + D * J) * K))
    for d in range(D):
        lp = W[d, :6 * J].reshape(6, J, -1)
        for i, row in enumerate(TIMING_ROWS):
            for j in range(J):
                lp[row, j, i * nr + rl[d, j] if by_joint else i] = 1.0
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


def inputs_per_hand(n_digits: int, n_joints: int, by_joint: bool = True, n_strokes: int = 1, roles=None) -> int:
    """Every number of one hand's shared-timing model: the fitted inputs, the shared onset, the D window ends
    and the recorded start and end angles and velocities (4 D J)."""
    D, J = int(n_digits), int(n_joints)
    return shared_timing_weights(D, J, by_joint, int(n_strokes) - 1, roles).shape[1] + 1 + D + 4 * D * J


#: phases of the shortest window where the extra strokes start (onset, duration as fractions of it)
STROKE_STARTS = ((0.2, 0.3), (0.2, 0.55), (0.45, 0.3), (0.45, 0.55))


def project(log_params, W) -> np.ndarray:
    """Least-squares inputs z (..., k) of hand log-parameters (..., 6 D J) under the 0/1 map ``W``: each input
    the mean of the log-parameters it sets."""
    x = np.asarray(log_params, float)
    return (x @ W) / W.sum(axis=0)


def _hand_rows(res: CentralResult, rows) -> CentralResult:
    """The hands ``rows`` of a batch's result: a list keeps the arrays' leading hand axis, an int drops it."""
    rows = rows if isinstance(rows, (int, np.integer)) else list(rows)
    return CentralResult(*(np.asarray(v)[rows] if isinstance(v, np.ndarray) else v for v in res))


def _stack_rows(parts: list[CentralResult]) -> CentralResult:
    """Results of single hands (or batches) as one batch, in order."""
    first = parts[0]
    vals = []
    for k, v in enumerate(first):
        if isinstance(v, np.ndarray):
            vals.append(np.concatenate([np.asarray(p[k]) for p in parts]))
        elif k == CentralResult._fields.index("success"):
            vals.append(all(bool(p.success) for p in parts))
        else:
            vals.append(v)
    return CentralResult(*vals)


def _per_unit(a, U: int):
    """``a`` repeated on a new leading axis of ``U`` units (the per-unit ``aux`` of a batch)."""
    return np.broadcast_to(np.asarray(a, float), (U,) + np.shape(a)).copy()


class SharedTimingIdentifier:
    """Identify hands under shared timing (scikit-learn-like).

    Parameters
    ----------
    by_joint : share alpha and beta per joint role (True, 2R timing inputs: R = J places by default) or per
        hand (False, 2).
    roles : (D, J) the role of every chain's joints (:func:`joint_roles`; default the joint's place j).
    onset_search : search the hand's shared onset (True), keep the detected one (False), or follow the model's
        ``[stage1.lm] onset_search`` (None: search when it is "always", as the whole hand's model sets it).
    n_strokes : N, strokes per digit (1: the source's actuator); the extra strokes' onsets and durations
        are shared by the digits, their target shifts are each digit's.
    model, family, iterations, n_starts, gain_max : as for :class:`~handdyn.stage1.identify.ActuatorIdentifier`.

    ``fit(kin, chain)`` sets ``params_`` (D, 6, J), ``strokes_`` (D, N - 1, 2 + J) (onset and duration s
    after the hand's onset, shifts rad), ``z_`` (k,), ``n_inputs_`` (k), ``rmse_deg_`` (D, J),
    ``single_stroke_rmse_deg_`` (D, J) (the N = 1 fit the strokes started from; ``rmse_deg_`` for N = 1),
    ``torque_nmse_`` (D, J) (over each digit's whole analysis window of ``n_frames_`` (D,) frames),
    ``onset_index_`` (D,) (all equal: the hand's onset), ``onset_moves_`` (the onset moves kept) and ``result_``
    (:class:`~handdyn.stage1.central.CentralResult`).  ``fit_many(kins, chains)`` returns one fitted
    identifier per hand (batched by padded window length).
    """

    def __init__(self, by_joint: bool = True, *, n_strokes: int = 1, roles=None, onset_search: bool | None = None,
                 model=None, family: str | None = None, iterations: int | None = None, n_starts: int | None = None,
                 gain_max: float | None = None):
        self.by_joint = bool(by_joint)
        self.onset_search = onset_search
        self.roles = None if roles is None else np.asarray(roles, int)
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
        # the chains may differ in their joints (the whole hand: a thumb beside the fingers), paired by roles
        preps, ons, cfg = prepare_each(kins, chains, self.model, gain_max=self.gain_max, same_joints=False)
        # the hand's onset: its earliest digit's, so that every digit's motion lies in the shared window
        ons = [np.full_like(np.asarray(o), int(np.min(o))) for o in ons]
        fam = self.family or cfg.get("family", "gamma")
        pad = int(cfg["pad_frames"])
        lmc = cfg["lm"]
        S = int(self.n_starts or lmc["n_starts"])
        search = (lmc["onset_search"] == "always") if self.onset_search is None else bool(self.onset_search)
        K = self.n_strokes - 1
        out: list = [None] * len(preps)
        single: list = [None] * len(preps)              # each hand's N = 1 result (R = 1)
        moves = np.zeros(len(preps), int)
        if search:
            ons = [self._grid_onset(p, o, cfg, fam, S) for p, o in zip(preps, ons)]
        lengths = [int(p.window_lengths(o).max()) for p, o in zip(preps, ons)]
        batches = {}                     # the N = 1 batches' data, for the rest of the fit where no onset moved
        # one batch per padded length (the batching rule of Stage I: a hand's fit does not depend on the others)
        for idx in padded_length_classes(lengths, pad):
            idx = [int(i) for i in idx]
            n = padded_length(max(lengths[i] for i in idx), pad)
            datas = [preps[i].data(ons[i], n) for i in idx]
            data = batches[tuple(idx)] = stack_hands(datas)
            dt = preps[idx[0]].dt
            W = shared_timing_weights(int(data.theta.shape[1]), int(data.theta.shape[-1]), self.by_joint,
                                      roles=self.roles)
            res = fit_central(data, dt, np.zeros(W.shape[0]), W, cfg, fam, starts=self._starts(datas, dt, cfg, fam, S, W),
                              iterations=self.iterations)
            if not res.success:
                raise InputError("shared-timing fit: the simulation is not finite for some hand")
            for r, i in enumerate(idx):
                single[i] = _hand_rows(res, [r])
        if search:
            for i in range(len(preps)):
                ons[i], single[i], moves[i] = self._move_onset(preps[i], ons[i], single[i], cfg, fam)
            batches = {}
            lengths = [int(p.window_lengths(o).max()) for p, o in zip(preps, ons)]
        for idx in padded_length_classes(lengths, pad):
            idx = [int(i) for i in idx]
            n = padded_length(max(lengths[i] for i in idx), pad)
            data = batches.get(tuple(idx))
            if data is None:
                data = stack_hands([preps[i].data(ons[i], n) for i in idx])
            dt = preps[idx[0]].dt
            D, J = int(data.theta.shape[1]), int(data.theta.shape[-1])
            res = one = _stack_rows([single[i] for i in idx])
            strokes = np.zeros((len(idx), D, 0, 2 + J))
            if K:
                res, strokes = self._add_strokes(one, data, dt, cfg, fam, K)
            W = shared_timing_weights(D, J, self.by_joint, K, self.roles)
            frames = np.asarray(data.mask).sum(axis=-1) + np.asarray(data.pre_n)     # (R, D) whole windows
            for r, i in enumerate(idx):
                f = SharedTimingIdentifier(self.by_joint, n_strokes=self.n_strokes, roles=self.roles,
                                           onset_search=self.onset_search, model=self.model, family=fam,
                                           iterations=self.iterations, n_starts=self.n_starts,
                                           gain_max=self.gain_max)
                f.z_, f.params_, f.strokes_ = res.z[r], res.params[r], strokes[r]
                f.single_stroke_rmse_deg_ = one.rmse_deg[r]
                f.n_inputs_ = int(W.shape[1])
                f.rmse_deg_, f.torque_nmse_ = res.rmse_deg[r], res.torque_nmse[r]
                f.onset_index_ = np.asarray(ons[i])
                f.onset_moves_ = int(moves[i])
                f.n_frames_ = frames[r].astype(int)
                f.result_ = _hand_rows(res, r)
                out[i] = f
        return out

    @staticmethod
    def _starts(datas, dt, cfg, fam, S: int, W) -> np.ndarray:
        """Starts (R, S, k) of hands ``datas`` (FitData (D, ...) each, one padded length): the full
        identification's screened starts per digit (rank s of every digit together), projected on ``W``."""
        kw = dict(n=int(datas[0].theta.shape[1]), family=fam, n_sub=int(cfg.get("fit_substeps", cfg["substeps"])),
                  n_grade=int(cfg["grade_steps"]))
        z0 = np.stack([screened_starts(d, dt, cfg, S, **kw)[0] for d in datas])      # (R, D, S, 6J)
        return project(np.moveaxis(z0, 2, 1).reshape(len(datas), S, -1), W)

    def _grid_onset(self, prep, onset, cfg, fam, S: int) -> np.ndarray:
        """Where the hand's onset search starts: onsets from the detected one (the earliest digit's) to the
        latest admissible one (no digit's first motion left out) in steps of ``[stage1.gps] onset_step_s``,
        at most 2 ``max_onset_moves`` + 1 of them spread evenly, each fitted from its own projected starts by
        a short Levenberg-Marquardt (a quarter of the iterations, at least 3) in one batch; the cheapest.
        Why: the earliest of many noisy joints' detections is early, and a solution fitted there (a slow
        activation that waits out the early frames) makes a later onset look worse to the local moves of
        :meth:`_move_onset` than it is."""
        pad = int(cfg["pad_frames"])
        first, latest = int(onset[0]), int(np.min(latest_onsets(prep, cfg)))
        grid = np.arange(first, max(first, latest) + 1, onset_step(cfg, prep.dt))
        M = 2 * int(cfg["gps"]["max_onset_moves"]) + 1
        if grid.size > M:
            grid = np.unique(np.round(np.linspace(first, grid[-1], M)).astype(int))
        if grid.size <= 1:
            return np.asarray(onset)
        D, J = prep.n_digits, prep.n_joints
        W = shared_timing_weights(D, J, self.by_joint, roles=self.roles)
        n = padded_length(int(prep.window_lengths(np.full(D, grid[0])).max()), pad)
        datas = [prep.data(np.full(D, c), n) for c in grid]
        its = max(3, int(self.iterations or cfg["lm"]["iterations"]) // 4)
        r = fit_central(stack_hands(datas), prep.dt, np.zeros(W.shape[0]), W, cfg, fam,
                        starts=self._starts(datas, prep.dt, cfg, fam, S, W), iterations=its)
        c = np.where(np.isfinite(r.cost), r.cost, np.inf)
        return np.full_like(np.asarray(onset), int(grid[int(np.argmin(c))]) if np.isfinite(c).any() else int(onset[0]))

    def _move_onset(self, prep, onset, res1, cfg, fam):
        """The hand's shared onset searched as Stage I's least-squares identification searches a digit's
        (SPEC 5.4): candidates up to ``[stage1.gps]
        max_onset_moves`` steps of ``onset_step_s`` either way, never past the first motion of any digit, are
        screened with one simulation of the current solution each; the Levenberg-Marquardt restarts from it at
        the cheapest, and the move is kept when the whole-window cost falls (it includes the frames before
        the onset, so a later onset cannot gain by leaving motion out); repeated from a kept move.  Returns
        (onset (D,), the hand's N = 1 result, moves kept)."""
        from .parameterisation import SINGLE, CentralInputs, cost_batch

        pad = int(cfg["pad_frames"])
        latest = int(np.min(latest_onsets(prep, cfg)))
        lmc = cfg["lm"]
        weights = (np.radians(float(lmc["angle_scale_deg"])), float(lmc["torque_weight"]))
        kw = dict(family=fam, n_sub=int(cfg.get("fit_substeps", cfg["substeps"])), n_grade=int(cfg["grade_steps"]))
        D, J = prep.n_digits, prep.n_joints
        W = shared_timing_weights(D, J, self.by_joint, roles=self.roles)
        P = W.shape[0]
        dlo, dhi = digit_bounds(SINGLE, cfg, J)
        aux1 = (np.zeros(P), W, np.ones(D), np.tile(dlo, D), np.tile(dhi, D))
        on, res, moves = int(onset[0]), res1, 0
        for _ in range(int(cfg["gps"]["max_onset_moves"])):
            cands = onset_candidates(on, cfg, prep.dt, latest)
            if not cands:
                break
            # one batch of the candidates, padded to the longest: a screening only picks where to restart
            n = padded_length(int(prep.window_lengths(np.full(D, min(cands))).max()), pad)
            data = stack_hands([prep.data(np.full(D, c), n) for c in cands])
            U = len(cands)
            aux = tuple(_per_unit(a, U) for a in aux1)
            cost = np.asarray(cost_batch(CentralInputs(SINGLE), np.repeat(res.z, U, 0), data, aux, prep.dt,
                                         *weights, n=n, **kw))
            if not np.isfinite(cost).any():
                break
            c = cands[int(np.argmin(cost))]
            nc = padded_length(int(prep.window_lengths(np.full(D, c)).max()), pad)
            rc = fit_central(stack_hands([prep.data(np.full(D, c), nc)]), prep.dt, np.zeros(P), W, cfg, fam,
                             starts=res.z[:, None], iterations=self.iterations)
            if not (rc.success and np.isfinite(rc.cost[0]) and rc.cost[0] < res.cost[0]):
                break
            on, res, moves = c, rc, moves + 1
        return np.full_like(np.asarray(onset), on), res, moves

    def _add_strokes(self, res1, data, dt, cfg, fam, K: int):
        """The shared-stroke fit of the hands of ``data`` from their N = 1 result ``res1``: starts at the N = 1
        inputs with K null strokes (no shift: every start is the N = 1 movement) at the phases of
        :data:`STROKE_STARTS`, one LM over all inputs, the best start kept.  Returns the result and the strokes (R, D, K, 2 + J)."""
        from .parameterisation import StrokeActuator
        R, D, J = int(data.theta.shape[0]), int(data.theta.shape[1]), int(data.theta.shape[-1])
        W = shared_timing_weights(D, J, self.by_joint, K, self.roles)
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
