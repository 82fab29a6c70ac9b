"""QP solvers behind one small interface, and the compiled evaluation of a batch of Stage II problems.

A backend solves a batch of convex QPs of one :class:`~handdyn.stage2.qp.QPStructure` (``qp.py``'s form,
batch on the last axis) from an optional warm start and says, per problem, whether it solved it and whether
it proved it infeasible::

    backend.solve(structure, batch, warm, max_iter) -> BackendSolution

Two backends: :class:`InteriorPoint` (``qp.solve_batch``: cold start, upper bounds imposed) and
:class:`DualNewton` (``qp.solve_batch_dual``: warm-startable from a neighbouring problem's multipliers and
solution; upper bounds only checked).  Backends are frozen, field-less dataclasses: hashable, with a repr
that names them, so they can be static arguments of a compiled call (``_jitcache``).

:func:`evaluate_packed` builds the QPs of a batch of frames from a :class:`~handdyn.stage2.qp_layout.QPLayout`,
solves them with a backend and returns an :class:`Eval` in the cell layout, packed into one array.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit
from .qp_layout import Frames, QPLayout
from .qp import DualState, QPBatch, QPStructure, farkas_certificate, solve_batch, solve_batch_dual


class BackendSolution(NamedTuple):
    """What a backend returns for a batch of B problems (n variables, m rows, scaled units).

    x (n, B); lam (m, B) equality multipliers; ok (B,) solved to the KKT tolerances with primal residual
    <= 1e-9; feas_res (B,) primal residual (>= 1 where proved infeasible); infeasible (B,) a Farkas
    certificate was found; polished (B,) (reserved); iterations (B,) int."""

    x: jnp.ndarray
    lam: jnp.ndarray
    ok: jnp.ndarray
    feas_res: jnp.ndarray
    infeasible: jnp.ndarray
    polished: jnp.ndarray
    iterations: jnp.ndarray


class QPBackend(Protocol):
    """A batched QP solver (module docstring).  ``warm``: (lam (m, B), x (n, B)) or None; ``warm_start``
    says whether the backend uses it."""

    warm_start: bool

    def solve(self, st: QPStructure, qp: QPBatch, warm, max_iter) -> BackendSolution: ...


@dataclass(frozen=True)
class InteriorPoint:
    """Mehrotra interior point (``qp.solve_batch``); ignores a warm start."""

    warm_start = False

    def solve(self, st: QPStructure, qp: QPBatch, warm, max_iter) -> BackendSolution:
        sol = solve_batch(st, qp, max_iter=max_iter)
        ok = sol.kkt_ok & (sol.primal_res <= 1e-9)
        return BackendSolution(sol.x, sol.lam, ok, sol.primal_res, farkas_certificate(st, qp, sol.lam) & ~ok,
                               sol.polished, sol.iterations)


@dataclass(frozen=True)
class DualNewton:
    """Proximal dual semismooth Newton (``qp.solve_batch_dual``), warm-started from (lam, x) when given."""

    warm_start = True

    def solve(self, st: QPStructure, qp: QPBatch, warm, max_iter) -> BackendSolution:
        sol, _, infeas = solve_batch_dual(st, qp, None if warm is None else DualState(*warm), max_iter=max_iter)
        ok = sol.kkt_ok & (sol.primal_res <= 1e-9)
        feas = jnp.where(infeas, jnp.maximum(sol.primal_res, 1.0), sol.primal_res)
        return BackendSolution(sol.x, sol.lam, ok, feas, infeas, sol.polished, sol.iterations)


class Eval(NamedTuple):
    """A batch of evaluated problems, in the cell layout (point problems padded: ``QPLayout.pad_point``).

    x (n_cell, B) scaled solution; obj (B,) scaled objective sum h x^2 (inf where not solved); dobj (B,)
    dJ/da at lo = hi (envelope theorem); ok (B,) solved; feas_res (B,) scaled primal residual; scale (B,)
    force scale s (N); polished (B,); iterations (B,); lam (m_cell, B) equality multipliers (point problems:
    interval rows zero); infeasible (B,) certified infeasible."""

    x: jnp.ndarray
    obj: jnp.ndarray
    dobj: jnp.ndarray
    ok: jnp.ndarray
    feas_res: jnp.ndarray
    scale: jnp.ndarray
    polished: jnp.ndarray
    iterations: jnp.ndarray
    lam: jnp.ndarray
    infeasible: jnp.ndarray


def eval_rows(layout: QPLayout) -> tuple[int, ...]:
    """Rows of the :class:`Eval` fields in a packed evaluation (x in the cell layout, lam with the cell rows)."""
    return (layout.n_cell, 1, 1, 1, 1, 1, 1, 1, layout.m_cell, 1)


def split(a, sizes, axis: int):
    """Consecutive slices of ``a`` along ``axis`` of the given sizes (numpy or traced arrays alike)."""
    ends = np.cumsum(sizes)
    return [a[(slice(None),) * axis + (slice(e - w, e),)] for e, w in zip(ends, sizes)]


def pack_eval(ev: Eval, layout: QPLayout) -> jnp.ndarray:
    """All fields of an evaluation as the rows of one float array (n_rows, B): the host then fetches one
    array per compiled call instead of ten (each fetch has a fixed cost, ~30 us here, which dominates the
    solves of small batches)."""
    rows = [jnp.atleast_2d(f).astype(float) for f in ev]
    assert tuple(r.shape[0] for r in rows) == eval_rows(layout), [r.shape for r in rows]
    return jnp.concatenate(rows, axis=0)


def unpack_eval(a: np.ndarray, layout: QPLayout) -> Eval:
    """Inverse of :func:`pack_eval` on the host (flags back to bool, the iteration count to int)."""
    x, obj, dobj, ok, feas, scale, pol, its, lam, inf = split(a, eval_rows(layout), 0)
    return Eval(x, obj[0], dobj[0], ok[0] > 0.5, feas[0], scale[0], pol[0] > 0.5, its[0].astype(np.int32), lam,
                inf[0] > 0.5)


def pack_frames(fr: Frames) -> np.ndarray:
    """The frames as one (B, cols) array: a pass then gathers its rows with one fancy index, and the compiled
    call takes one argument instead of five."""
    B = fr.M.shape[0]
    return np.concatenate([np.asarray(f, float).reshape(B, -1) for f in fr], axis=1)


def unpack_frames(a, layout: QPLayout) -> Frames:
    """Inverse of :func:`pack_frames` (numpy or traced)."""
    M, tau, fmax, wgt, P = split(a, layout.frame_cols, 1)
    return Frames(M.reshape(-1, layout.n_axes, layout.n_tendons), tau, fmax, wgt, P)


def evaluate(fr: Frames, lo, hi, warm, max_iter, *, layout: QPLayout, backend: QPBackend, kappa: int) -> Eval:
    """The problems of ``fr`` at a in [lo, hi] (``layout.cell``) or a = lo, solved by ``backend`` from ``warm``
    ((lam, x) in ``layout``'s own sizes, or None); an :class:`Eval` in the cell layout."""
    qp, s = layout.build(fr, lo, hi, kappa)
    sol = backend.solve(layout.structure, qp, warm, max_iter)
    x = sol.x if layout.cell else layout.pad_point(sol.x)
    nt = layout.n_tendons
    obj = jnp.sum(qp.h[:nt] * x[:nt] ** 2, axis=0)
    obj = jnp.where(sol.ok, obj, jnp.inf)
    lam = sol.lam
    if layout.m_cell > layout.m:
        lam = jnp.concatenate([lam, jnp.zeros((layout.m_cell - layout.m,) + lam.shape[1:], lam.dtype)], axis=0)
    return Eval(x, obj, layout.dobj(x, lam, kappa), sol.ok, sol.feas_res, s, sol.polished, sol.iterations, lam,
                sol.infeasible)


def _evaluate_packed(frp, lo, hi, warm, max_iter, kappa, layout, backend):
    """:func:`evaluate` over packed frames in (:func:`pack_frames`), a packed evaluation out."""
    return pack_eval(evaluate(unpack_frames(frp, layout), lo, hi, warm, max_iter, layout=layout, backend=backend,
                              kappa=kappa), layout)


# max_iter is traced (a loop bound), so the short first pass and the long second pass share one compilation;
# so is kappa (the form), so the printed form and its variant comparison share one too: a kernel loaded from
# the persistent cache costs 0.15-0.3 s, which is what a short ``forces`` spends on its own work (issue 22)
_evaluate_packed_jit = cached_jit(_evaluate_packed, static_argnames=("layout", "backend"))


def evaluate_packed(frp, lo, hi, warm, max_iter, *, layout: QPLayout, backend: QPBackend, kappa: int):
    """Compiled :func:`evaluate` over packed frames (:func:`pack_frames`) with ``kappa`` 0 (printed form) or 1
    (variant): one compilation serves both; a packed evaluation (:func:`pack_eval`) out."""
    return _evaluate_packed_jit(frp, lo, hi, warm, max_iter, np.float64(kappa), layout=layout, backend=backend)


def preload_packed(frp, lo, hi, warm, max_iter, *, layout: QPLayout, backend: QPBackend) -> None:
    """Compile (load) the kernel :func:`evaluate_packed` would call with these arguments, without running it
    (:meth:`handdyn._jitcache.CachedJit.preload`; either form: kappa is traced)."""
    _evaluate_packed_jit.preload(frp, lo, hi, warm, max_iter, np.float64(0), layout=layout, backend=backend)


__all__ = ["BackendSolution", "QPBackend", "InteriorPoint", "DualNewton", "Eval", "eval_rows", "split",
           "pack_eval", "unpack_eval", "pack_frames", "unpack_frames", "evaluate", "evaluate_packed", "preload_packed"]
