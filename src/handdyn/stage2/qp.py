"""A batched interior-point solver for many small, sparse, separable convex QPs, with active-set polishing.

Every problem in the batch has the same *sparsity structure* (a static list of nonzero positions of the
equality matrix) but its own numbers::

    minimize   1/2 sum_k h_k x_k^2          (h_k >= 0: a diagonal, positive semi-definite Hessian)
    subject to A x = b,   0 <= x <= u       (u_k may be +inf)

This is the form the Stage II tendon problem takes once the bilinear alpha*F products are lifted (see
``forces.py``).  Arrays carry the batch on their LAST axis, so that every operation below is a
vector operation over problems; the sparse products and the small dense Cholesky factorisation of the
Schur complement ``A D^-1 A^T`` are unrolled in Python over the (static) structure.  That keeps XLA's
CPU code free of per-problem LAPACK calls, which dominate the cost for 10x20 problems.

Method: Mehrotra predictor-corrector primal-dual interior point (equal primal and dual steps, fraction
to the boundary 0.995), then polishing: the active bounds are guessed from the interior-point iterate
(x_k < z_k), the equality-constrained problem on the free variables is solved exactly by two proximal
Newton steps, and the result is accepted only if it is feasible and its bound multipliers have the right
sign (a KKT certificate).  Nothing here decides success from an iteration count alone.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp


class QPStructure(NamedTuple):
    """Static sparsity of A: nonzero ``(row, col)`` pairs; n variables, m equality rows."""

    rows: tuple[int, ...]
    cols: tuple[int, ...]
    n: int
    m: int


class QPBatch(NamedTuple):
    """Numbers of a batch of B problems (batch on the last axis).

    h: (n, B) diagonal Hessian >= 0; a: (nnz, B) values of A at ``QPStructure`` positions; b: (m, B);
    u: (n, B) upper bounds (``inf`` allowed).
    """

    h: jnp.ndarray
    a: jnp.ndarray
    b: jnp.ndarray
    u: jnp.ndarray


class QPSolution(NamedTuple):
    """x (n, B); lam (m, B) equality multipliers (H x - A^T lam - z_l + z_u = 0); z_l, z_u (n, B);
    iterations (B,); converged (B,) interior point reached its tolerances; polished (B,) the polished
    active-set solution passed its KKT checks (then x, lam, z are the polished ones); primal_res (B,)
    max |A x - b|; dual_res (B,) max stationarity residual; kkt_ok (B,) bound multipliers have the right
    sign and x is within its bounds."""

    x: jnp.ndarray
    lam: jnp.ndarray
    z_l: jnp.ndarray
    z_u: jnp.ndarray
    iterations: jnp.ndarray
    converged: jnp.ndarray
    polished: jnp.ndarray
    primal_res: jnp.ndarray
    dual_res: jnp.ndarray
    kkt_ok: jnp.ndarray


# ------------------------------------------------------------------------------------------------
# sparse products unrolled over the static structure
def _ax(st: QPStructure, a, x):
    out = [None] * st.m
    for e, (i, k) in enumerate(zip(st.rows, st.cols)):
        t = a[e] * x[k]
        out[i] = t if out[i] is None else out[i] + t
    zero = jnp.zeros_like(x[0])
    return jnp.stack([zero if o is None else o for o in out])


def _atl(st: QPStructure, a, lam):
    out = [None] * st.n
    for e, (i, k) in enumerate(zip(st.rows, st.cols)):
        t = a[e] * lam[i]
        out[k] = t if out[k] is None else out[k] + t
    zero = jnp.zeros_like(lam[0])
    return jnp.stack([zero if o is None else o for o in out])


def _col_entries(st: QPStructure):
    by_col: dict[int, list[tuple[int, int]]] = {}
    for e, (i, k) in enumerate(zip(st.rows, st.cols)):
        by_col.setdefault(k, []).append((i, e))
    return by_col


def _schur(st: QPStructure, a, dinv, reg):
    """Lower triangle of S = A diag(dinv) A^T as a dict {(i, j): (B,)} with i >= j, plus reg on the diagonal."""
    s: dict[tuple[int, int], jnp.ndarray] = {}
    for k, ents in _col_entries(st).items():
        for (i, ei) in ents:
            w = a[ei] * dinv[k]
            for (j, ej) in ents:
                if j > i:
                    continue
                t = w * a[ej]
                s[(i, j)] = t if (i, j) not in s else s[(i, j)] + t
    for i in range(st.m):
        s[(i, i)] = s.get((i, i), 0.0) + reg
    return s


def _cholesky(s: dict, m: int):
    """Dense Cholesky of an m x m SPD matrix given as {(i, j): (B,)} (lower), unrolled; returns L as dict."""
    L: dict[tuple[int, int], jnp.ndarray] = {}
    for j in range(m):
        acc = s.get((j, j))
        for k in range(j):
            if (j, k) in L:
                acc = acc - L[(j, k)] * L[(j, k)]
        # Guard: a non-positive pivot means a rank-deficient Schur complement (e.g. a free set that does
        # not span the rows); keep it finite so the caller's checks, not a NaN, report the failure.
        d = jnp.sqrt(jnp.maximum(acc, 1e-300))
        L[(j, j)] = d
        for i in range(j + 1, m):
            acc = s.get((i, j))
            for k in range(j):
                if (i, k) in L and (j, k) in L:
                    t = L[(i, k)] * L[(j, k)]
                    acc = -t if acc is None else acc - t
            if acc is not None:
                L[(i, j)] = acc / d
    return L


def _chol_solve(L: dict, m: int, r):
    y = []
    for i in range(m):
        acc = r[i]
        for k in range(i):
            if (i, k) in L:
                acc = acc - L[(i, k)] * y[k]
        y.append(acc / L[(i, i)])
    x = [None] * m
    for i in reversed(range(m)):
        acc = y[i]
        for k in range(i + 1, m):
            if (k, i) in L:
                acc = acc - L[(k, i)] * x[k]
        x[i] = acc / L[(i, i)]
    return jnp.stack(x)


# ------------------------------------------------------------------------------------------------
def _max_step(v, dv):
    """Largest s in (0, 1] with v + s dv >= 0 for all entries (per problem)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, axis=0))


def solve_batch(st: QPStructure, qp: QPBatch, *, max_iter: int = 40, tol: float = 1e-11) -> QPSolution:
    """Solve every problem of ``qp``; pure and jit-able (``st`` static).  Scale the problems so that b and
    the typical x are O(1) before calling: the tolerances are absolute in those units."""
    h, a, b, u = qp
    n, m = st.n, st.m
    fin = jnp.isfinite(u)
    uf = jnp.where(fin, u, 1.0)
    nfin = jnp.sum(fin, axis=0)
    ncomp = n + nfin
    x0 = jnp.where(fin, jnp.minimum(1.0, 0.5 * uf), 1.0)
    zl0 = jnp.ones_like(h)
    zu0 = jnp.where(fin, 1.0, 0.0)
    lam0 = jnp.zeros_like(b)
    bnorm = 1.0 + jnp.max(jnp.abs(b), axis=0)

    def residuals(x, zl, zu, lam):
        rd = h * x - _atl(st, a, lam) - zl + zu
        rp = _ax(st, a, x) - b
        t = jnp.where(fin, uf - x, 1.0)
        mu = (jnp.sum(x * zl, axis=0) + jnp.sum(jnp.where(fin, t * zu, 0.0), axis=0)) / ncomp
        return rd, rp, t, mu

    def is_done(rd, rp, mu, x):
        scale = 1.0 + jnp.max(jnp.abs(h * x), axis=0)
        return (jnp.max(jnp.abs(rp), axis=0) <= tol * bnorm) & (jnp.max(jnp.abs(rd), axis=0) <= tol * scale) & (mu <= tol * 0.1)

    def body(carry):
        x, zl, zu, lam, it, done = carry
        rd, rp, t, mu = residuals(x, zl, zu, lam)
        D = h + zl / x + jnp.where(fin, zu / t, 0.0)
        dinv = 1.0 / D
        L = _cholesky(_schur(st, a, dinv, 1e-14), m)

        def direction(rcl, rcu):
            rhs = -rd + rcl / x - jnp.where(fin, rcu / t, 0.0)
            dl = _chol_solve(L, m, -rp - _ax(st, a, rhs * dinv))
            dx = (rhs + _atl(st, a, dl)) * dinv
            dzl = (rcl - zl * dx) / x
            dzu = jnp.where(fin, (rcu + zu * dx) / t, 0.0)
            return dx, dl, dzl, dzu

        def step_len(dx, dzl, dzu):
            sp = jnp.minimum(_max_step(x, dx), _max_step(t, jnp.where(fin, -dx, 0.0)))
            sd = jnp.minimum(_max_step(zl, dzl), _max_step(zu + (~fin), jnp.where(fin, dzu, 0.0)))
            return jnp.minimum(sp, sd)

        dx, dl, dzl, dzu = direction(-x * zl, jnp.where(fin, -t * zu, 0.0))
        s_aff = step_len(dx, dzl, dzu)
        mu_aff = (jnp.sum((x + s_aff * dx) * (zl + s_aff * dzl), axis=0)
                  + jnp.sum(jnp.where(fin, (t - s_aff * dx) * (zu + s_aff * dzu), 0.0), axis=0)) / ncomp
        sigma = jnp.clip((mu_aff / jnp.maximum(mu, 1e-300)) ** 3, 0.0, 1.0)
        rcl = sigma * mu - x * zl - dx * dzl
        rcu = jnp.where(fin, sigma * mu - t * zu + dx * dzu, 0.0)
        dx, dl, dzl, dzu = direction(rcl, rcu)
        s = 0.995 * step_len(dx, dzl, dzu)
        keep = done
        xn = jnp.where(keep, x, x + s * dx)
        zln = jnp.where(keep, zl, zl + s * dzl)
        zun = jnp.where(keep, zu, zu + s * dzu)
        lamn = jnp.where(keep, lam, lam + s * dl)
        # A step that produced non-finite numbers (an infeasible or unbounded problem) freezes the problem.
        bad = ~(jnp.all(jnp.isfinite(xn), axis=0) & jnp.all(jnp.isfinite(zln), axis=0)
                & jnp.all(jnp.isfinite(lamn), axis=0) & jnp.all(jnp.isfinite(zun), axis=0))
        xn = jnp.where(bad, x, xn)
        zln = jnp.where(bad, zl, zln)
        zun = jnp.where(bad, zu, zun)
        lamn = jnp.where(bad, lam, lamn)
        rd2, rp2, _, mu2 = residuals(xn, zln, zun, lamn)
        donen = done | bad | is_done(rd2, rp2, mu2, xn)
        itn = it + (~done).astype(it.dtype)
        return xn, zln, zun, lamn, itn, donen

    def cond(carry):
        return (carry[4].max() < max_iter) & ~jnp.all(carry[5])

    it0 = jnp.zeros(h.shape[1:], dtype=jnp.int32)
    rd0, rp0, _, mu0 = residuals(x0, zl0, zu0, lam0)
    carry = (x0, zl0, zu0, lam0, it0, is_done(rd0, rp0, mu0, x0))
    x, zl, zu, lam, it, _ = jax.lax.while_loop(cond, body, carry)
    rd, rp, t, mu = residuals(x, zl, zu, lam)
    converged = is_done(rd, rp, mu, x)

    # --- polishing: exact solution of the equality-constrained problem on the guessed free set ---------
    at_lo = x < zl
    at_up = fin & (t < zu) & ~at_lo
    free = ~(at_lo | at_up)
    xfix = jnp.where(at_up, uf, 0.0)
    rho = 1e-9
    xp = jnp.where(free, x, xfix)
    lamp = lam
    bfix = b - _ax(st, a, jnp.where(free, 0.0, xfix))
    for _ in range(2):
        D = h + rho
        dinv = jnp.where(free, 1.0 / D, 0.0)
        L = _cholesky(_schur(st, a, dinv, 1e-15), m)
        # minimize 1/2 x^T H x + rho/2 |x - xp|^2 over free x subject to A_F x_F = bfix
        r = bfix - _ax(st, a, rho * xp * dinv)
        lamp = _chol_solve(L, m, r)
        xp = jnp.where(free, (rho * xp + _atl(st, a, lamp)) * dinv, xfix)
    g = h * xp - _atl(st, a, lamp)          # = z_l - z_u at the polished point
    zlp = jnp.where(at_lo, g, 0.0)
    zup = jnp.where(at_up, -g, 0.0)
    rpp = jnp.max(jnp.abs(_ax(st, a, xp) - b), axis=0)
    rdp = jnp.max(jnp.abs(jnp.where(free, g, 0.0)), axis=0)
    gscale = 1.0 + jnp.max(jnp.abs(h * xp), axis=0) + jnp.max(jnp.abs(_atl(st, a, lamp)), axis=0)
    xtol = 1e-12 * (1.0 + jnp.max(jnp.abs(xp), axis=0))
    in_bounds = jnp.all((xp >= -xtol) & (~fin | (xp <= uf + xtol)), axis=0)
    signs_ok = jnp.all((zlp >= -1e-9 * gscale) & (zup >= -1e-9 * gscale), axis=0)
    polished = (in_bounds & signs_ok & (rpp <= 1e-12 * bnorm) & (rdp <= 1e-9 * gscale)
                & jnp.all(jnp.isfinite(xp), axis=0))
    # Clip round-off below zero so that returned forces are >= 0 exactly (|change| <= xtol, checked above).
    xp = jnp.clip(xp, 0.0, jnp.where(fin, uf, jnp.inf))
    x_out = jnp.where(polished, xp, x)
    lam_out = jnp.where(polished, lamp, lam)
    zl_out = jnp.where(polished, zlp, zl)
    zu_out = jnp.where(polished, zup, zu)
    prim = jnp.where(polished, rpp, jnp.max(jnp.abs(rp), axis=0))
    dual = jnp.where(polished, rdp, jnp.max(jnp.abs(rd), axis=0))
    kkt = jnp.where(polished, True, converged & jnp.all(x >= 0, axis=0))
    return QPSolution(x_out, lam_out, zl_out, zu_out, it, converged, polished, prim, dual, kkt)


def structure(pairs: Sequence[tuple[int, int]], n: int, m: int) -> QPStructure:
    """Build a :class:`QPStructure` from ``(row, col)`` pairs (duplicates rejected)."""
    if len(set(pairs)) != len(pairs):
        raise ValueError("duplicate nonzero positions")
    rows, cols = zip(*pairs)
    return QPStructure(tuple(rows), tuple(cols), n, m)
