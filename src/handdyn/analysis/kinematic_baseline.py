"""A kinematic baseline for the minimum-input controllers: minimum-jerk movements in a few postural synergies.

A dynamic model that claims to describe a movement from k inputs must do better than a purely kinematic
description with the same k numbers, or its dynamics buy nothing.  This one is the classical pair of
descriptions of the field: every joint moves on a **minimum-jerk** path from its start to its end posture
(Flash & Hogan 1985), and the postures of a hand lie in a few **postural synergies** (Santello, Flanders &
Soechting 1998).  For a hand of C = D x J joint angles::

    theta(t) = a + (b - a) m((t - t0) / T),   m(s) = 10 s^3 - 15 s^4 + 6 s^5 on [0, 1] (0 before, 1 after)
    [a; b] = mean + V c                       (2C,): start and end posture of every joint

``mean`` and ``V`` (2C, q) are the mean and the first q principal directions of the training hands' start
and end postures (deg); a hand's k = q + 2 inputs are c (q,) and the shared timing (t0, T) s: every digit
starts and ends together.  Everything comes from the inputs: nothing is taken from the recording it
describes.  Fitted by least squares on all joints' angles over each digit's whole window (the same frames
as the dynamic models' RMSE): c in closed form for a given timing (the path is linear in it), the timing by
a grid then a bounded local search (variable projection).

Units: angles in the windows rad, postures deg inside, times s.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..errors import InputError
from ..stage1.actuator import minimum_jerk


def minimum_jerk_profile(s) -> np.ndarray:
    """m(s) on [0, 1], 0 before and 1 after (:func:`handdyn.stage1.actuator.minimum_jerk`, the one
    definition)."""
    return np.asarray(minimum_jerk(np.asarray(s, float))[0])


class KinematicFit(NamedTuple):
    """One hand's fit: ``inputs`` (k,) = (c..., t0 s, T s); ``theta`` the D paths (N_d, J) rad;
    ``rmse_deg`` (D, J) over each digit's window; ``start``/``end`` (D, J) rad the postures."""

    inputs: np.ndarray
    theta: list
    rmse_deg: np.ndarray
    start: np.ndarray
    end: np.ndarray


def _postures(hand) -> np.ndarray:
    """[start; end] posture (2C,) deg of one hand: the first and last frame of each digit's window."""
    a = np.concatenate([np.asarray(w, float)[0] for w in hand])
    b = np.concatenate([np.asarray(w, float)[-1] for w in hand])
    return np.degrees(np.concatenate([a, b]))


class MinimumJerkSynergies:
    """Minimum-jerk movements in postural synergies, ``n_inputs`` = k >= 2 numbers per hand (k - 2 synergy
    coefficients and the shared onset and duration).  ``fit(hands)`` learns ``mean_`` (2C,) and
    ``components_`` (2C, k - 2) from training hands (each a sequence of D windows (N_d, J) rad, frame 0 the
    window start); ``fit_hand(hand, dt)`` returns a :class:`KinematicFit`."""

    def __init__(self, n_inputs: int, *, grid: int = 16):
        if int(n_inputs) < 2:
            raise InputError("the minimum-jerk baseline needs at least 2 inputs (its onset and duration)")
        self.n_inputs = int(n_inputs)
        self.grid = int(grid)

    def fit(self, hands: Sequence[Sequence[np.ndarray]]) -> "MinimumJerkSynergies":
        X = np.stack([_postures(h) for h in hands])
        if len(X) < 2:
            raise InputError("the minimum-jerk baseline needs at least two training hands")
        self.mean_ = X.mean(axis=0)
        q = self.n_inputs - 2
        _, s, vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        V = vt[:min(q, len(X) - 1)].T
        if V.shape[1] < q:
            V = np.linalg.qr(np.concatenate([V, np.eye(X.shape[1])], axis=1))[0][:, :q]
        self.components_ = V
        self.shape_ = tuple((int(np.shape(w)[-1])) for w in hands[0])
        return self

    def _design(self, hand, dt, t0, T):
        """The path as affine in c: theta = base + G c for every frame of every digit (rows stacked), deg."""
        C = sum(self.shape_)
        q = self.components_.shape[1]
        rows_base, rows_G, obs = [], [], []
        col = 0
        for d, w in enumerate(hand):
            w = np.asarray(w, float)
            N, J = w.shape
            m = minimum_jerk_profile((np.arange(N) * dt - t0) / T)[:, None]         # (N, 1)
            sl = slice(col, col + J)
            ma, mb = self.mean_[sl], self.mean_[C + col:C + col + J]
            Va, Vb = self.components_[sl], self.components_[C + col:C + col + J]     # (J, q)
            rows_base.append((ma + (mb - ma) * m).ravel())
            rows_G.append((Va[None] + (Vb - Va)[None] * m[..., None]).reshape(N * J, q))
            obs.append(np.degrees(w).ravel())
            col += J
        return np.concatenate(rows_base), np.concatenate(rows_G), np.concatenate(obs)

    def _solve(self, hand, dt, t0, T):
        base, G, y = self._design(hand, dt, t0, T)
        if G.shape[1]:
            c = np.linalg.lstsq(G, y - base, rcond=None)[0]
        else:
            c = np.zeros(0)
        return c, float(np.sum((base + G @ c - y) ** 2))

    def paths(self, inputs, lengths, dt: float) -> list:
        """The D paths (N_d, J) rad that ``inputs`` (k,) describe on windows of ``lengths`` (N_d,) frames
        (e.g. inputs identified on a part of a movement, applied to the whole of it)."""
        inputs = np.asarray(inputs, float)
        c, t0, T = inputs[:-2], float(inputs[-2]), float(inputs[-1])
        dummy = [np.zeros((int(N), J)) for N, J in zip(lengths, self.shape_)]
        base, G, _ = self._design(dummy, dt, t0, T)
        path = np.radians(base + G @ c)
        out, i = [], 0
        for N, J in zip(lengths, self.shape_):
            out.append(path[i:i + int(N) * J].reshape(int(N), J))
            i += int(N) * J
        return out

    def fit_hand(self, hand, dt: float) -> KinematicFit:
        """Fit the k inputs of one hand (D windows (N_d, J) rad at interval ``dt`` s)."""
        from scipy.optimize import minimize

        if tuple(int(np.shape(w)[-1]) for w in hand) != self.shape_:
            raise InputError("the hand's digits and joints differ from the training hands'")
        Tw = max((len(w) - 1) * dt for w in hand)
        t0s = np.linspace(0.0, 0.9 * Tw, self.grid)
        Ts = np.linspace(0.1, Tw, self.grid)
        best = min(((self._solve(hand, dt, a, b)[1], a, b) for a in t0s for b in Ts), key=lambda v: v[0])

        def f(v):
            return self._solve(hand, dt, v[0], v[1])[1]
        res = minimize(f, [best[1], best[2]], method="L-BFGS-B", bounds=[(-0.5 * Tw, Tw), (0.05, 2.0 * Tw)])
        t0, T = (res.x if res.fun <= best[0] else (best[1], best[2]))
        c, _ = self._solve(hand, dt, t0, T)
        base, G, _ = self._design(hand, dt, t0, T)
        path = np.radians(base + G @ c)
        C = sum(self.shape_)
        post = self.mean_ + self.components_ @ c
        out, rm, col, i = [], [], 0, 0
        for w in hand:
            w = np.asarray(w, float)
            N, J = w.shape
            th = path[i:i + N * J].reshape(N, J)
            out.append(th)
            rm.append(np.degrees(np.sqrt(np.mean((th - w) ** 2, axis=0))))
            i += N * J
            col += J
        D = len(hand)
        J0 = self.shape_[0]
        start = np.radians(post[:C]).reshape(D, J0) if len(set(self.shape_)) == 1 else np.radians(post[:C])
        end = np.radians(post[C:]).reshape(D, J0) if len(set(self.shape_)) == 1 else np.radians(post[C:])
        return KinematicFit(np.concatenate([c, [t0, T]]), out, np.stack(rm) if len(set(self.shape_)) == 1 else rm,
                            start, end)


__all__ = ["KinematicFit", "MinimumJerkSynergies"]
