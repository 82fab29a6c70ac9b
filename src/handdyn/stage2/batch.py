"""The batching rule of Stage II, defined once: frames in, problems solved in chunks, results out.

:func:`run` evaluates the QP of every frame of a :class:`FrameView` (host arrays in, host arrays out):
chunks of at most ``chunk`` problems, each padded to one of a few sizes (:func:`bucket`; every size is one
compilation, cached on disk afterwards), run on host threads (XLA releases the GIL); a short first pass and
the stragglers again; warm-started problems first by the problem's warm backend, the rest and its failures
by the cold one.  The problem (its layouts and backends) travels with the frames in the view, so the search
(``search.py``) only passes views around.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..parallel import CORES, host_threads, in_background, run_indexed
from .backends import (DualNewton, Eval, InteriorPoint, QPBackend, evaluate_packed, pack_frames, preload_packed,
                       unpack_eval)
from .qp_layout import Frames, QPLayout

# Host threads running the chunks of a solve: one more than the cores, so that a core keeps doing compiled
# work while a thread runs its Python between the small compiled calls (on this project's 2-core machine,
# 30,000 Monte-Carlo frames: 3 threads 3.7 s wall against 4.0 s with 2 and 6.4 s with 1; same results).
DEFAULT_THREADS = min(4, CORES + 1)

# Frames a solve searches at a time (``frame_blocks``): larger batches are cut into blocks of whole
# movements.  The search's host arrays scale with the frames searched together; beyond glibc's largest
# reused allocation (32 MB) every array is a fresh mapping whose pages fault in on first touch.  300,000
# Monte-Carlo frames (bench_stage2_forces): one block 9.6 s and 2.6 GB peak memory, blocks of 37,500
# frames 7.5 s and 1.1 GB, the objectives equal to 4e-11 relative (padding of the last chunk differs);
# with this value, 32,768 (a whole number of 1,024-problem chunks), 8.45 s and 1.1 GB.
FRAME_BLOCK = 32768

# Smallest part of a batch split over the cores (chunk_ranges): below it a call's fixed cost (~0.3 ms)
# outweighs the halved work.
SPLIT_MIN = 128

# Extra interior-point iterations of the first pass in batches of <= 256 problems (see run.cold_eval;
# 150 frames: 31.0 instead of 32.2 ms median, measured side by side).
SMALL_EXTRA_ITER = 4


@dataclass(frozen=True, eq=False)
class Problem:
    """What is solved for a batch of frames: the cell layout (a in an interval) and the point layout (a fixed)
    of one network, the cold backend (first solves, fall-backs) and the warm one (problems with a warm start).
    """

    cell: QPLayout
    point: QPLayout
    cold: QPBackend = InteriorPoint()
    warm: QPBackend = DualNewton()


def bucket(n: int, chunk: int, floor: int = 0) -> int:
    """Padded batch size: few distinct sizes (each costs one compilation, cached on disk afterwards), at
    least ``floor`` (see :func:`size_floor`)."""
    # small sizes too: the stragglers of a chunk (a few problems) are re-solved alone
    for b in (16, 64, 128, 256, 512, 1024):
        if n <= b and b < chunk and b >= floor:
            return b
    return chunk


def size_floor(n_frames: int, chunk: int) -> int:
    """Smallest padded size of the calls of a solve of ``n_frames`` frames: a solve that fits in one chunk
    pads every call (relaxation, candidates, search rounds, stragglers) to at least the size of its first,
    so that it loads a kernel or two per backend instead of one per size.  A kernel loaded from the persistent cache costs
    0.15-0.2 s (XLA deserialising 1.7 MB of code; measured on the 2-core machine), the padding a few ms per
    call: the bundled example's ``forces`` loaded 13 kernels, 2.0 s of its 5.5 s.  Larger solves keep every
    size (0): there compute, not loading, dominates."""
    return bucket(n_frames, chunk) if n_frames <= chunk else 0


def chunk_ranges(B: int, chunk: int, floor: int = 0, threads: int = DEFAULT_THREADS) -> list[tuple[int, int]]:
    """[start, stop) ranges of the compiled calls of a batch of ``B`` problems: consecutive chunks of
    ``chunk``.  A batch of one chunk is split over the cores when that shrinks each call's padded size
    (:func:`bucket`) and no ``floor`` pads it back: the later rounds of a large search (a few hundred
    frames still active) otherwise ran on one core while the other waited.  Each problem is solved alone
    whatever its batch (only the last bits can differ with the padded size, see :func:`run`)."""
    cores = min(int(threads), host_threads())
    if floor == 0 and cores > 1 and SPLIT_MIN * cores <= B <= chunk:
        k = cores
        size = -(-B // k)
        if bucket(size, chunk) < bucket(B, chunk):
            return [(a, min(B, a + size)) for a in range(0, B, size)]
    return [(a, min(B, a + chunk)) for a in range(0, B, chunk)] or [(0, 0)]


def frame_blocks(n: int, row: int = 1, block: int = FRAME_BLOCK) -> list[tuple[int, int]]:
    """[start, stop) ranges that cut ``n`` frames into consecutive blocks of at most ``block`` frames, each a
    whole number of rows of ``row`` frames (a movement's time axis stays in one block; at least one row per
    block, however long).  One block when ``n <= block``."""
    per = max(1, block // max(1, row)) * max(1, row)
    return [(a, min(n, a + per)) for a in range(0, n, per)] or [(0, 0)]


def _cold_args(sub, lo, hi, iters: int) -> tuple:
    # the dynamic arguments of a cold backend's call, as run and preload both pass them (the same types,
    # so that a preloaded kernel is the one the call finds)
    return sub, lo, hi, None, jnp.int32(iters)


def _warm_args(sub, lo, lam, x, iters: int) -> tuple:
    return sub, lo, lo, (np.ascontiguousarray(lam), np.ascontiguousarray(x)), np.int32(iters)


def preload(problem: Problem, size: int, *, point: bool = True) -> list[threading.Thread]:
    """Start loading the compiled kernels of a solve whose calls have ``size`` problems, beside the caller
    (:func:`handdyn.parallel.in_background`): the cold backend on the cell layout, and with ``point`` the cold
    and warm backends on the point layout (the printed form's search).  Returns at once (the started
    threads).  A fresh process spends 0.1-0.3 s of CPU loading each kernel from the persistent cache, one
    after another at its first call; loaded beside each other and beside the first pass they cost less wall
    time on two cores.  A call waits for a kernel still loading instead of loading it again (JAX's rule;
    ``_jitcache``); a preload never changes what is computed.  Kernels already in memory cost a lookup (2-4
    ms for the three)."""
    def load(calls):
        for layout, warm in calls:
            sub = np.zeros((size, sum(layout.frame_cols)))
            lo = np.zeros(size)
            if warm:
                args = _warm_args(sub, lo, np.zeros((layout.m, size)), np.zeros((layout.n, size)), 0)
            else:
                args = _cold_args(sub, lo, lo, 0)
            preload_packed(*args, layout=layout, backend=problem.warm if warm else problem.cold)

    # (layout, warm backend?): the first kernel a solve calls and the warm one (needed last) share a thread;
    # the point layout's cold kernel loads beside them
    groups = [[(problem.cell, False)] + ([(problem.point, True)] if point else []),
              [(problem.point, False)] if point else []]
    return in_background(*[lambda g=g: load(g) for g in groups if g])


class FrameView(NamedTuple):
    """Rows ``idx`` of packed frames ``base`` (``backends.pack_frames``) of ``problem``, as the solver passes
    subsets around: a subset of a subset only composes the indices, and the rows are gathered once, per
    compiled call's chunk (before: one copy per subset, then the chunk's gather; ~3 % of a 300,000-frame
    solve)."""

    base: np.ndarray
    idx: np.ndarray
    problem: Problem


def take(fr: FrameView, idx) -> FrameView:
    """The frames ``idx`` of the view ``fr``."""
    return FrameView(fr.base, fr.idx[idx], fr.problem)


def view(fr: Frames, problem: Problem) -> FrameView:
    """All frames of ``fr`` as a view (packed once)."""
    return FrameView(pack_frames(fr), np.arange(fr.M.shape[0]), problem)


def run(fr: FrameView, lo, hi, kappa: int, *, cell: bool = True, chunk: int = 1024, max_iter: int = 80,
         first_pass_iter: int = 12, threads: int = DEFAULT_THREADS, warm=None, dual_iter: int = 12,
         dual_first: int = 4, fallback: bool = True, floor: int = 0) -> Eval | None:
    """Evaluate the QP for every frame in ``fr`` (host arrays in, host arrays out), pass by pass (first
    passes, stragglers, fall-backs), each pass's problems chunked (:func:`chunk_ranges`) and padded to a few
    fixed sizes (one compilation each), the chunks run on ``threads`` threads (XLA releases the GIL).

    ``cell``: a in [lo, hi] (the problem's cell layout), else a = lo (its point layout); ``kappa``: 1 for the
    variant form.  ``warm`` = (lam (m_cell, B), x (n_cell, B), valid (B,)) for point problems: frames with a
    valid warm start are first solved by the problem's warm backend (default the dual method, at most
    ``dual_iter`` steps); the rest, and every frame the warm backend neither solved nor proved infeasible, by
    its cold backend (default the interior point).  Problems in a batch never interact,
    but a frame's solution can differ in the last bits with the padded batch size (XLA's vectorised code
    depends on it); at a near-tie between two local minima of J(a_LE) that can decide which one the search
    returns (docs/stage2.md, "Speed").
    ``fallback=False``: no cold-backend fall-back (the caller only wants what the warm pass proves).
    ``floor``: smallest padded size of a compiled call (:func:`size_floor`).
    Returns an :class:`~handdyn.stage2.backends.Eval` (host arrays, cell layout), None for no frames.
    ``fr``: the frames as a :class:`FrameView`.
    """
    frp, rows, problem = fr
    layout = problem.cell if cell else problem.point
    B = rows.size
    lo = np.broadcast_to(np.asarray(lo, float), (B,))
    hi = np.broadcast_to(np.asarray(hi, float), (B,))

    def padded(idx):
        size = bucket(idx.size, chunk, floor)
        return np.concatenate([idx, np.full(size - idx.size, idx[0])])

    def to_host(packed, n):
        # one transfer of the whole result (a packed array: see backends.pack_eval)
        return unpack_eval(np.array(jax.device_get(packed)[:, :n]), layout)

    def put(ev, where, part):
        # results of a sub-batch ``part`` into the columns ``where`` of ``ev``
        for name in Eval._fields:
            getattr(ev, name)[..., where] = getattr(part, name)

    def each_call(n, one):
        # one pass over n problems: one(a, b) evaluates problems [a, b) of the pass in one compiled call;
        # the calls (chunk_ranges) run on the host threads and their results are joined in order.  A pass
        # takes every problem of the batch that is at that stage (all first passes, then all stragglers
        # together, then all fall-backs), so the few stragglers of many chunks share one call instead of
        # one small call each (~1 ms apiece, a quarter of a large search's dual Newton time).
        rs = chunk_ranges(n, chunk, floor, threads)
        out: list = [None] * len(rs)

        def call(i):
            out[i] = one(*rs[i])

        run_indexed(call, len(rs), threads)
        if len(out) == 1:
            return out[0]
        return Eval(**{k: np.concatenate([getattr(r, k) for r in out], axis=-1) for k in Eval._fields})

    def cold_pass(idx, iters):
        pad = padded(idx)
        # numpy arguments go to the compiled call as they are (no per-array jnp conversion on the host)
        sub = frp[rows[pad]]
        return to_host(evaluate_packed(*_cold_args(sub, lo[pad], hi[pad], iters), layout=layout,
                                       backend=problem.cold, kappa=kappa), idx.size)

    def cold_eval(idx):
        # First pass with a short iteration cap (the loop runs as long as its slowest problem), then the
        # few stragglers again, alone, with the full cap.
        # In a small batch the pass's iterations are cheap against a second call (~0.5 ms fixed cost, and
        # the stragglers restart from scratch): there the first pass may run a few iterations longer
        # (150 frames: 99 % of the relaxations need <= 12 iterations, all <= 14).
        ev = each_call(idx.size, lambda a, b: cold_pass(
            idx[a:b], first_pass_iter + (SMALL_EXTRA_ITER if b - a <= 256 else 0)))
        # Stragglers that are provably infeasible (a Farkas certificate from the multipliers, which grow
        # without bound there) are not worth the long pass: scans over a_LE meet many of them.
        late = np.where(~ev.ok & (ev.iterations >= first_pass_iter) & ~ev.infeasible)[0]
        if late.size:
            gl = idx[late]
            put(ev, late, each_call(gl.size, lambda a, b: cold_pass(gl[a:b], max_iter)))
        return ev

    def warm_pass(idx, wl, wx, iters):
        pad = padded(idx)
        sub = frp[rows[pad]]
        pw = np.concatenate([np.arange(idx.size), np.zeros(pad.size - idx.size, int)])
        # the warm start in the point layout's own sizes (an evaluation carries the cell layout's)
        return to_host(evaluate_packed(*_warm_args(sub, lo[pad], wl[:layout.m, pw], wx[:layout.n, pw], iters),
                                       layout=layout, backend=problem.warm, kappa=kappa), idx.size)

    def warm_eval(idx):
        # a short first pass (most warm starts settle in 2-3 Newton steps, and a batch runs as long as
        # its slowest problem), then the stragglers alone, continued from where they stopped
        wl, wx, _ = warm
        ev = each_call(idx.size, lambda a, b: warm_pass(idx[a:b], wl[:, idx[a:b]], wx[:, idx[a:b]], dual_first))
        late = np.where(~(ev.ok | ev.infeasible) & (ev.iterations >= dual_first))[0]
        if late.size and dual_iter > dual_first:
            gl, L, X = idx[late], ev.lam[:, late], ev.x[:, late]
            put(ev, late, each_call(gl.size, lambda a, b: warm_pass(gl[a:b], L[:, a:b], X[:, a:b],
                                                                     dual_iter - dual_first)))
        return ev

    if B == 0:
        return None
    every = np.arange(B)
    if warm is None or cell or not warm[2].any():
        return cold_eval(every)
    valid = np.asarray(warm[2], bool)
    ev_d = warm_eval(every[valid])
    if valid.all():
        ev = ev_d
    else:
        ev = Eval(*[np.zeros(a.shape[:-1] + (B,), a.dtype) for a in ev_d])
        put(ev, valid, ev_d)
    redo = ~valid | ~(ev.ok | ev.infeasible)
    if redo.any() and fallback:
        put(ev, redo, cold_eval(every[redo]))
    return ev


def warm_of(ev: Eval, valid=None):
    """Warm-start triple for :func:`run` from an evaluation (valid where it was solved)."""
    ok = ev.ok if valid is None else (ev.ok & valid)
    return ev.lam, ev.x, ok & np.all(np.isfinite(ev.x), axis=0) & np.all(np.isfinite(ev.lam), axis=0)



def take_eval(ev: Eval, idx) -> Eval:
    """The columns ``idx`` of an evaluation."""
    return Eval(*[np.asarray(a)[..., idx] for a in ev])


__all__ = ["DEFAULT_THREADS", "SMALL_EXTRA_ITER", "SPLIT_MIN", "FRAME_BLOCK", "Problem", "FrameView", "bucket", "size_floor",
           "chunk_ranges", "frame_blocks", "take", "view", "run", "preload",
           "warm_of", "take_eval"]
