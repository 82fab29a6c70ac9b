"""The Stage I fitting problem: prepared analysis windows of D digits (chains), and their padded stacks.

:class:`FitProblem` holds what the identification needs of a trial's digits before any parameter is chosen:
the smoothed measurement, the inverse-dynamics torque tau* and the chain of each digit, on one sampling
interval.  It concatenates the digits of several trials (they are independent, so fitting them together is
only a batching), takes a subset, and stacks the windows from given onsets into the padded arrays of
:class:`FitData` that the compiled simulation and solvers take.

One batching rule, :meth:`FitProblem.by_padded_length`: digits are batched only with digits whose windows
pad to the same length, so that a digit's fit does not depend on what it is fitted with (see there).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

from ..core.dynamics import Chain, as_jax, concat_chains, n_joints, take_chains
from ..errors import InputError
from .simulate import Boundary


class FitData(NamedTuple):
    """Per-digit data for fitting, stacked over D digits and padded to n frames from each digit's onset.

    Each digit is a chain of J joints (3 for the seed hand).  theta (D, n, J) rad smoothed measurement;
    dtheta (D, n, J) rad/s; tau_star (D, n, J) N m; mask (D, n) 1.0 on frames inside the movement; boundary
    fields (D, J) / T (D,); chain a ChainParams with (D, 3) fields or a SerialChain with leading axis D.

    The frames of the analysis window *before* a digit's onset are not simulated (the model holds its
    initial posture there and its torque is zero) but they are part of the movement it claims to model,
    so every metric and the identification objective include them through three constants:
    pre_sse (D, J) rad^2, the squared distance of the measurement from the held posture summed over those
    frames; pre_tau2 (D, J) N^2 m^2, the summed tau*^2 there (the model's torque is 0); pre_n (D,) their
    count; pre_sum (D, J) rad, their summed deviation from the onset posture (the first moment, from which
    the squared distance from any other held posture follows, for a start posture that is a parameter:
    :class:`~handdyn.stage1.parameterisation.BoundaryInMap`; None: no frames before the onset)."""

    theta: jnp.ndarray
    dtheta: jnp.ndarray
    tau_star: jnp.ndarray
    mask: jnp.ndarray
    boundary: Boundary
    chain: Chain
    pre_sse: jnp.ndarray
    pre_tau2: jnp.ndarray
    pre_n: jnp.ndarray
    pre_sum: jnp.ndarray | None = None


def padded_length(n: int, pad: int) -> int:
    """``n`` frames rounded up to a multiple of ``pad`` (compiled kernels are shared by padded lengths)."""
    return int(np.ceil(n / pad) * pad)


def build_fit_data(theta, dtheta, tau_star, chain: Chain, onset_idx, end_idx, dt, pad: int) -> FitData:
    """Stack D digits into :class:`FitData`: ``theta``/``dtheta``/``tau_star`` are sequences of (N_d, J)
    arrays (rad, rad/s, N m) on uniform grids of spacing ``dt`` (s), ``chain`` has leading axis D (a
    ChainParams with (D, 3) fields or a SerialChain of J joints); digit d's window runs from
    ``onset_idx[d]`` to ``end_idx[d]`` (inclusive), padded to a common multiple of ``pad`` frames."""
    D = len(theta)
    J = int(np.shape(theta[0])[-1])
    lens = [int(end_idx[d] - onset_idx[d] + 1) for d in range(D)]
    n = padded_length(max(lens), pad)
    th = np.zeros((D, n, J)); dth = np.zeros((D, n, J)); ts = np.zeros((D, n, J)); mk = np.zeros((D, n))
    the = np.zeros((D, J)); dthe = np.zeros((D, J))
    pre_sse = np.zeros((D, J)); pre_tau2 = np.zeros((D, J)); pre_n = np.zeros(D); pre_sum = np.zeros((D, J))
    for d in range(D):
        i0, i1 = int(onset_idx[d]), int(end_idx[d])
        L = lens[d]
        a, b, c = (np.asarray(x[d], float) for x in (theta, dtheta, tau_star))
        th[d, :L] = a[i0:i1 + 1]; dth[d, :L] = b[i0:i1 + 1]; ts[d, :L] = c[i0:i1 + 1]
        th[d, L:] = a[i1]
        mk[d, :L] = 1.0
        the[d], dthe[d] = a[i1], b[i1]
        # before the onset the model holds the onset posture with zero torque (see FitData)
        pre_sse[d] = ((a[:i0] - a[i0]) ** 2).sum(axis=0)
        pre_sum[d] = (a[:i0] - a[i0]).sum(axis=0)
        pre_tau2[d] = (c[:i0] ** 2).sum(axis=0)
        pre_n[d] = i0
    T = np.array([(lens[d] - 1) * dt for d in range(D)])
    bd = Boundary(jnp.asarray(th[:, 0]), jnp.asarray(dth[:, 0]), jnp.asarray(the), jnp.asarray(dthe), jnp.asarray(T))
    return FitData(jnp.asarray(th), jnp.asarray(dth), jnp.asarray(ts), jnp.asarray(mk), bd, chain,
                   jnp.asarray(pre_sse), jnp.asarray(pre_tau2), jnp.asarray(pre_n), jnp.asarray(pre_sum))


def padded_length_classes(lengths, pad: int) -> list[np.ndarray]:
    """Indices of the items (digits, or hands) grouped by the padded length of their ``lengths`` (frames),
    shortest class first: the one batching rule of Stage I (see :meth:`FitProblem.by_padded_length`)."""
    n = np.array([padded_length(int(v), int(pad)) for v in lengths])
    return [np.flatnonzero(n == c) for c in np.unique(n)]


class FitProblem(NamedTuple):
    """The analysis windows of D digits, ready to fit (constants only: no parameters, no onsets).

    theta, dtheta, tau_star : tuples of D arrays (N_d, J): rad, rad/s, N m (tau* by inverse dynamics of the
    smoothed measurement), frame 0 the window start; chain : the D chains of J joints (a
    :class:`~handdyn.core.dynamics.ChainParams` with (D, 3) fields or a SerialChain with leading axis D);
    dt : s, the common sampling interval; end : (D,) index of each window's last frame; onset_limit : (D,)
    the latest admissible onset of each digit (the last frame before a joint moved more than the motion
    tolerance from its posture at the window start; :func:`handdyn.stage1.onset.motion_limit`)."""

    theta: tuple
    dtheta: tuple
    tau_star: tuple
    chain: Chain
    dt: float
    end: np.ndarray
    onset_limit: np.ndarray

    @property
    def n_digits(self) -> int:
        return len(self.theta)

    @property
    def n_joints(self) -> int:
        """J, the joints of each digit's chain (every digit of a problem has the same number)."""
        return n_joints(self.chain)

    @property
    def frames(self) -> np.ndarray:
        """(D,) frames of each digit's analysis window."""
        return np.array([len(a) for a in self.theta], int)

    @classmethod
    def concat(cls, problems: Sequence["FitProblem"]) -> "FitProblem":
        """The digits of several problems as one (they must share the sampling interval)."""
        problems = list(problems)
        if len({round(float(p.dt), 12) for p in problems}) != 1:
            raise InputError("trials fitted together must share one sampling interval")
        try:
            chain = as_jax(concat_chains([p.chain for p in problems]))
        except ValueError:
            raise InputError("trials fitted together must have chains of one type and number of joints") from None
        return cls(tuple(a for p in problems for a in p.theta), tuple(a for p in problems for a in p.dtheta),
                   tuple(a for p in problems for a in p.tau_star), chain, float(problems[0].dt),
                   np.concatenate([np.asarray(p.end) for p in problems]),
                   np.concatenate([np.asarray(p.onset_limit) for p in problems]))

    def take(self, idx) -> "FitProblem":
        """The digits ``idx`` (indices into this problem) only."""
        idx = np.asarray(idx, int)
        return FitProblem(tuple(self.theta[i] for i in idx), tuple(self.dtheta[i] for i in idx),
                          tuple(self.tau_star[i] for i in idx),
                          as_jax(take_chains(self.chain, idx)), self.dt,
                          np.asarray(self.end)[idx], np.asarray(self.onset_limit)[idx])

    def data(self, onset, pad: int) -> FitData:
        """The windows from ``onset`` (D,) frame indices to their ends, padded to a multiple of ``pad``."""
        return build_fit_data(self.theta, self.dtheta, self.tau_star, self.chain, onset, self.end, self.dt,
                              int(pad))

    def window_lengths(self, onset) -> np.ndarray:
        """(D,) frames of each digit's window from ``onset`` to its end."""
        onset = np.asarray(onset)
        return np.array([int(self.end[d] - onset[d] + 1) for d in range(len(onset))])

    def by_padded_length(self, onset, pad: int, fn: Callable) -> tuple:
        """Apply ``fn(problem_sub, onset_sub, idx)`` per class of digits whose windows pad to the same length
        and merge its per-digit outputs (a tuple of lists or arrays over the class's digits) into digit order.

        Why: a batch is padded to its longest window, and XLA's reductions over the time axis (residual norms,
        J^T J) round differently for another length; the multi-start LM is path-sensitive, so a digit fitted
        beside a longer window could end in another local minimum.  Batching only equal padded lengths makes
        a digit's fit independent of what it is fitted with."""
        onset = np.asarray(onset)
        classes = padded_length_classes(self.window_lengths(onset), pad)
        if len(classes) <= 1:
            return fn(self, onset, np.arange(len(onset)))
        parts = [(idx, fn(self.take(idx), onset[idx], idx)) for idx in classes]
        D = len(onset)
        merged = []
        for j, first in enumerate(parts[0][1]):
            if isinstance(first, list):
                m = [None] * D
                for idx, o in parts:
                    for i, v in zip(idx, o[j]):
                        m[i] = v
            else:
                first = np.asarray(first)
                m = np.empty((D,) + first.shape[1:],
                             dtype=np.result_type(*[np.asarray(o[j]).dtype for _, o in parts]))
                for idx, o in parts:
                    m[idx] = np.asarray(o[j])
            merged.append(m)
        return tuple(merged)


__all__ = ["FitData", "FitProblem", "build_fit_data", "padded_length", "padded_length_classes"]
