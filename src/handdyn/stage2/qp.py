"""A batched interior-point solver for many small, sparse, separable convex QPs, with active-set polishing.

Every problem in the batch has the same *sparsity structure* (a static list of nonzero positions of the
equality matrix) but its own numbers::

    minimize   1/2 sum_k h_k x_k^2          (h_k >= 0: a diagonal, positive semi-definite Hessian)
    subject to A x = b,   0 <= x <= u       (u_k may be +inf)

This is the form the Stage II tendon problem takes once the bilinear alpha*F products are lifted (see
``forces.py``).  Arrays carry the batch on their LAST axis, so that every operation below is a
vector operation over problems; the sparse products and the small dense Cholesky factorisation of the
Schur complement ``A D^-1 A^T`` are unrolled in Python over the (static) structure.  That keeps XLA's CPU code free of per-problem
LAPACK calls, which dominate the cost for 10x20 problems.

Method: Mehrotra predictor-corrector primal-dual interior point (equal primal and dual steps, fraction
to the boundary 0.995) run to tight absolute tolerances; a problem counts as solved only when its own
KKT residuals (primal, stationarity, complementarity) are below them.  Nothing here decides success from
an iteration count alone.  (An active-set polishing step was tried and dropped: with costless variables
next to near-silent virtual muscles its Schur complement spans 15 orders of magnitude.)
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
    iterations (B,); converged (B,) the KKT tolerances are met; polished (B,) reserved (always False);
    primal_res (B,) max |A x - b|; dual_res (B,) max stationarity residual; kkt_ok (B,) = converged."""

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
# sparse products and a small dense Cholesky, unrolled over the static structure into (B,) vector ops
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


def _schur(st: QPStructure, a, dinv, reg):
    """Lower triangle of S = A diag(dinv) A^T as {(i, j): (B,)}, i >= j, with reg added on the diagonal."""
    by_col: dict[int, list[tuple[int, int]]] = {}
    for e, (i, k) in enumerate(zip(st.rows, st.cols)):
        by_col.setdefault(k, []).append((i, e))
    s: dict[tuple[int, int], jnp.ndarray] = {}
    for k, ents in by_col.items():
        for (i, ei) in ents:
            w = a[ei] * dinv[k]
            for (j, ej) in ents:
                if j > i:
                    continue
                t = w * a[ej]
                s[(i, j)] = t if (i, j) not in s else s[(i, j)] + t
    for i in range(st.m):
        s[(i, i)] = s[(i, i)] + reg if (i, i) in s else jnp.full_like(dinv[0], reg)
    return s


def _cholesky(s: dict, m: int):
    """Cholesky factor {(i, j): (B,)} of an SPD matrix given by its lower triangle, unrolled."""
    L: dict[tuple[int, int], jnp.ndarray] = {}
    for j in range(m):
        acc = s[(j, j)]
        for k in range(j):
            if (j, k) in L:
                acc = acc - L[(j, k)] * L[(j, k)]
        # a non-positive pivot means a rank-deficient Schur complement; keep it finite so that the
        # convergence checks, not a NaN, report the failure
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


def _computed_once(v, true):
    """``v`` itself, computed once.  XLA's CPU fusion copies a cheap producer into every fusion that reads it,
    so a value read by many (the Schur complement's largest diagonal entry, which regularises every pivot of
    the dual Newton step) was recomputed in each: ten copies of the whole diagonal, a quarter of the step's
    instructions.  The operand of a conditional is materialised instead (``optimization_barrier`` is removed
    by XLA's CPU pipeline before fusion).  ``true`` is a traced predicate that is always true; the other branch
    differs only so that XLA cannot merge the two, and is never taken.  The arithmetic is unchanged, but XLA
    then fuses the rest of the step differently, so results move at the rounding level (the bundled example's
    ``handdyn.forces``: one frame of 960 by +1.4e-9 in its objective, the a_LE search's stopping tolerance).
    Measured on 6 x 1,024 warm problems of the Monte-Carlo workload, one core: the whole compiled evaluation
    (4 dual steps) 3.4-3.9 -> 2.3-3.0 us per problem (minima of 15 alternated rounds)."""
    return jax.lax.cond(true, lambda u: u, lambda u: u * 0.0, v)


# ------------------------------------------------------------------------------------------------
PRIMAL_REG = 1e-8
DUAL_REG = 1e-12


def _max_step(v, dv):
    """Largest s in (0, 1] with v + s dv >= 0 for all entries (per problem)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio, axis=0))


def solve_batch(st: QPStructure, qp: QPBatch, *, max_iter: int = 40, tol: float = 1e-11) -> QPSolution:
    """Solve every problem of ``qp``; pure and jit-able (``st`` static).  Scale the problems so that b and
    the typical x are O(1) before calling: the tolerances are absolute in those units.

    ``converged`` is an approximate-KKT certificate: primal residual <= tol (1 + |b|), stationarity
    residual <= tol (1 + |H x|), mean complementarity <= tol / 10, with x, z strictly inside their bounds.
    """
    h, a, b, u = qp
    ax = lambda x: _ax(st, a, x)            # noqa: E731
    atl = lambda l: _atl(st, a, l)          # noqa: E731
    n = st.n
    fin = jnp.isfinite(u)
    uf = jnp.where(fin, u, 1.0)
    nfin = jnp.sum(fin, axis=0)
    ncomp = n + nfin
    x0 = jnp.where(fin, jnp.minimum(1.0, 0.5 * uf), 1.0)
    zl0 = jnp.ones_like(h)
    # balanced start: t z_u = x z_l = 1 (z_u = 1 with a far bound starts badly off-centre and jams)
    zu0 = jnp.where(fin, 1.0 / jnp.where(fin, uf - x0, 1.0), 0.0)
    lam0 = jnp.zeros_like(b)
    bnorm = 1.0 + jnp.max(jnp.abs(b), axis=0)

    def residuals(x, zl, zu, lam):
        rd = h * x - atl(lam) - zl + zu
        rp = ax(x) - b
        t = jnp.where(fin, uf - x, 1.0)
        mu = (jnp.sum(x * zl, axis=0) + jnp.sum(jnp.where(fin, t * zu, 0.0), axis=0)) / ncomp
        return rd, rp, t, mu

    def is_done(rd, rp, mu, x):
        scale = 1.0 + jnp.max(jnp.abs(h * x), axis=0)
        return ((jnp.max(jnp.abs(rp), axis=0) <= tol * bnorm) & (jnp.max(jnp.abs(rd), axis=0) <= tol * scale)
                & (mu <= tol * 0.1))

    def body(carry):
        x, zl, zu, lam, it, done, rd, rp, t, mu = carry
        # primal regularisation: costless interior variables would otherwise give D ~ z/x -> 0 and a Schur
        # complement too ill-conditioned to factor; the residuals stay exact, only the direction changes
        D = h + zl / x + jnp.where(fin, zu / t, 0.0) + PRIMAL_REG
        dinv = 1.0 / D
        L = _cholesky(_schur(st, a, dinv, DUAL_REG), st.m)

        def direction(rcl, rcu):
            rhs = -rd + rcl / x - jnp.where(fin, rcu / t, 0.0)
            dl = _chol_solve(L, st.m, -rp - ax(rhs * dinv))
            dx = (rhs + atl(dl)) * dinv
            dzl = (rcl - zl * dx) / x
            dzu = jnp.where(fin, (rcu + zu * dx) / t, 0.0)
            return dx, dl, dzl, dzu

        def step_len(dx, dzl, dzu):
            sp = jnp.minimum(_max_step(x, dx), _max_step(t, jnp.where(fin, -dx, 0.0)))
            sd = jnp.minimum(_max_step(zl, dzl), _max_step(jnp.where(fin, zu, 1.0), jnp.where(fin, dzu, 0.0)))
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
        xn = x + s * dx
        zln = zl + s * dzl
        zun = zu + s * dzu
        lamn = lam + s * dl
        # a step that produced non-finite numbers (an infeasible or unbounded problem) freezes the problem
        bad = ~(jnp.all(jnp.isfinite(xn) & jnp.isfinite(zln) & jnp.isfinite(zun), axis=0)
                & jnp.all(jnp.isfinite(lamn), axis=0))
        keep = done | bad
        xn = jnp.where(keep, x, xn)
        zln = jnp.where(keep, zl, zln)
        zun = jnp.where(keep, zu, zun)
        lamn = jnp.where(keep, lam, lamn)
        rd2, rp2, t2, mu2 = residuals(xn, zln, zun, lamn)
        donen = keep | is_done(rd2, rp2, mu2, xn)
        itn = it + (~done).astype(it.dtype)
        return xn, zln, zun, lamn, itn, donen, rd2, rp2, t2, mu2

    def cond(carry):
        return (jnp.max(carry[4]) < max_iter) & ~jnp.all(carry[5])

    it0 = jnp.zeros(h.shape[1:], dtype=jnp.int32)
    rd0, rp0, t0, mu0 = residuals(x0, zl0, zu0, lam0)
    carry = (x0, zl0, zu0, lam0, it0, is_done(rd0, rp0, mu0, x0), rd0, rp0, t0, mu0)
    x, zl, zu, lam, it, _, rd, rp, t, mu = jax.lax.while_loop(cond, body, carry)
    converged = is_done(rd, rp, mu, x) & jnp.all(x >= 0, axis=0)
    prim = jnp.max(jnp.abs(rp), axis=0)
    dual = jnp.max(jnp.abs(rd), axis=0)
    return QPSolution(x, lam, zl, zu, it, converged, jnp.zeros_like(converged), prim, dual, converged)


def structure(pairs: Sequence[tuple[int, int]], n: int, m: int) -> QPStructure:
    """Build a :class:`QPStructure` from ``(row, col)`` pairs (duplicates rejected)."""
    if len(set(pairs)) != len(pairs):
        raise ValueError("duplicate nonzero positions")
    rows, cols = zip(*pairs)
    return QPStructure(tuple(rows), tuple(cols), n, m)


# ------------------------------------------------------------------------------------------------
# Warm-startable dual semismooth Newton with proximal regularisation (for many related problems)
class DualState(NamedTuple):
    """Warm-start state of :func:`solve_batch_dual`: lam (m, B) equality multipliers and xbar (n, B) the
    proximal centre (the previous solution)."""

    lam: jnp.ndarray
    xbar: jnp.ndarray


def _exact_step(c, e, ht, bd, t_max: float = 1.0):
    """Exact maximiser in [0, t_max] of the concave, piecewise quadratic dual along a direction (per problem).

    Along lam + t dl the dual is phi(t) = b^T lam + t b^T dl - 1/2 sum_k ht_k x_k(t)^2 with
    x_k(t) = max(0, (c_k + t e_k) / ht_k) (c = A^T lam + d xbar, e = A^T dl), so
    phi'(t) = b^T dl - sum_k e_k x_k(t) is piecewise linear and non-increasing, with kinks at
    t_k = -c_k / e_k.  phi' is evaluated at every kink in (0, t_max) and at t_max; its root lies between
    the last kink where phi' >= 0 and the next one, where phi' is linear.  Why not backtracking: a Newton
    step that ignores a variable about to turn positive overshoots, Armijo then accepts a short step that
    stops before that variable's kink, and the next direction is the same one again; the exact step reaches
    the kink (or the maximum beyond it) at once, so the next Newton system has the right active set.
    Uses derivatives only (no comparison of dual values, which near the optimum differ by rounding)."""
    tk = jnp.where(e != 0, -c / jnp.where(e != 0, e, 1.0), -1.0)
    tk = jnp.where((tk > 0) & (tk < t_max), tk, t_max)              # (n, B); t_max stands for "none"
    ts = jnp.concatenate([tk, jnp.full_like(tk[:1], t_max)], axis=0)      # (n + 1, B)
    # phi'(t_j) for every candidate t_j: (n + 1, n, B) -> (n + 1, B)
    xs = jnp.maximum(0.0, (c[None] + ts[:, None] * e[None]) / ht[None])
    dphi = bd[None] - jnp.sum(e[None] * xs, axis=1)
    pos = dphi >= 0
    t_lo = jnp.maximum(jnp.max(jnp.where(pos, ts, 0.0), axis=0), 0.0)
    d0 = bd - jnp.sum(e * jnp.maximum(0.0, c / ht), axis=0)
    d_lo = jnp.where(t_lo > 0, jnp.max(jnp.where(pos & (ts == t_lo[None]), dphi, -jnp.inf), axis=0), d0)
    t_hi = jnp.min(jnp.where(pos, jnp.inf, ts), axis=0)
    d_hi = jnp.max(jnp.where(~pos & (ts == t_hi[None]), dphi, -jnp.inf), axis=0)
    lin = (t_hi < jnp.inf) & (d_lo - d_hi > 0)
    t = jnp.where(lin, t_lo + d_lo * (t_hi - t_lo) / jnp.where(lin, d_lo - d_hi, 1.0), t_max)
    # not an ascent direction (rounding at the optimum): the full step, the residual decides
    t = jnp.where(d0 > 0, t, t_max)
    return jnp.clip(jnp.where(jnp.isfinite(t), t, t_max), 0.0, t_max)


def solve_batch_dual(st: QPStructure, qp: QPBatch, warm: DualState | None = None, *, max_iter: int = 40,
                     tol: float = 1e-10, prox: float = 1e-3):
    """Solve the same problems as :func:`solve_batch` by a proximal dual Newton method; pure, jit-able.

    Why a second method: the interior point cannot be warm-started, but the Stage II scan over a_LE solves
    chains of nearly identical problems.  Here each problem is solved through its dual

        maximise_lam  b^T lam - 1/2 sum_k (h_k + d) x_k(lam)^2,   x_k(lam) = max(0, (A^T lam + d xbar)_k / (h_k + d))

    which is concave, piecewise quadratic and once differentiable: semismooth Newton steps (Hessian
    A diag(1[x > 0] / (h + d)) A^T) with an exact line search (:func:`_exact_step`) find its maximum, typically in
    2-4 steps from a neighbour's multipliers.  The proximal term d/2 |x - xbar|^2 (d = ``prox`` times the
    smallest positive h) makes every subproblem strictly convex, so costless variables (h = 0) cause no
    singularity; re-centring xbar at the subproblem's solution (the proximal-point method) removes its
    effect, so the converged point solves the original problem exactly.  Upper bounds are NOT imposed:
    a solution above u is reported as not converged (the caller falls back to :func:`solve_batch`).

    ``converged``: primal residual <= tol (1 + |b|), stationarity on positive variables and dual
    feasibility (A^T lam <= 0 where x = 0) <= 10 tol (1 + |h x|), x <= u.  Returns the solution and the
    state to warm-start the next, related, solve, and ``infeasible`` (B,): a Farkas certificate was found
    (y with b^T y > 0 and A^T y <= 0: no x >= 0 solves A x = b, so the dual grew without bound).
    """
    h, a, b, u = qp
    ax = lambda x: _ax(st, a, x)            # noqa: E731
    atl = lambda l: _atl(st, a, l)          # noqa: E731
    hpos = jnp.where(h > 0, h, jnp.inf)
    d = prox * jnp.where(jnp.isfinite(jnp.min(hpos, axis=0)), jnp.min(hpos, axis=0), 1.0)
    ht = h + d
    bnorm = 1.0 + jnp.max(jnp.abs(b), axis=0)
    if warm is None:
        lam0 = jnp.zeros_like(b)
        xbar0 = jnp.zeros_like(h)
        cold = True
    else:
        lam0, xbar0 = warm
        cold = False

    def xof(lam, xbar):
        return jnp.maximum(0.0, (atl(lam) + d * xbar) / ht)

    def xofg(g, xbar):
        # x(lam) from g = A^T lam (A^T is linear: the line search below combines g + t A^T dl)
        return jnp.maximum(0.0, (g + d * xbar) / ht)

    def kkt(lam, x, g=None):
        g = atl(lam) if g is None else g
        rp = jnp.max(jnp.abs(ax(x) - b), axis=0)
        scale = 1.0 + jnp.max(jnp.abs(h * x), axis=0)
        stat = jnp.max(jnp.where(x > 0, jnp.abs(h * x - g), jnp.maximum(g, 0.0)), axis=0)
        return rp, stat, scale

    def farkas(lam, g=None):
        return farkas_certificate(st, qp, lam, g)

    def body(carry):
        lam, xbar, it, done = carry
        g = atl(lam)
        x = xofg(g, xbar)
        r = b - ax(x)
        # a solved subproblem re-centres the proximal term (the proximal-point step), and the Newton step
        # below then works on the new subproblem at once
        sub_ok = (jnp.max(jnp.abs(r), axis=0) <= 10 * tol * bnorm) & ~done
        xbar = jnp.where(sub_ok, x, xbar)
        x = jnp.where(sub_ok, xofg(g, xbar), x)
        r = jnp.where(sub_ok, b - ax(x), r)
        # Newton direction on the current subproblem; a cold start's first step treats every variable as
        # positive (the least-norm solution of A x = b), which lands near the right active set
        first = (it == 0) & cold
        dinv = jnp.where((x > 0) | first, 1.0 / ht, 0.0)
        S = _schur(st, a, dinv, 0.0)
        diag_max = _computed_once(jnp.max(jnp.stack([S[(i, i)] for i in range(st.m)]), axis=0), jnp.min(it) >= 0)
        for i in range(st.m):
            S[(i, i)] = S[(i, i)] + 1e-13 * diag_max + 1e-300
        L = _cholesky(S, st.m)
        dl = _chol_solve(L, st.m, r)
        gd = atl(dl)
        best_t = _exact_step(g + d * xbar, gd, ht, jnp.sum(b * dl, axis=0))
        lam_new = lam + best_t * dl
        xbar_new = xbar
        gn = atl(lam_new)
        xn = xofg(gn, xbar_new)
        rp, stat, scale = kkt(lam_new, xn, gn)
        fin = jnp.all(jnp.isfinite(lam_new), axis=0)
        done_new = done | (fin & (rp <= tol * bnorm) & (stat <= 10 * tol * scale)) | ~fin | farkas(lam_new, gn)
        lam_new = jnp.where(done, lam, lam_new)
        xbar_new = jnp.where(done, xbar, xbar_new)
        it_new = it + (~done).astype(it.dtype)
        return lam_new, xbar_new, it_new, done_new

    def cond(carry):
        return (jnp.max(carry[2]) < max_iter) & ~jnp.all(carry[3])

    it0 = jnp.zeros(h.shape[1:], dtype=jnp.int32)
    x0 = xof(lam0, xbar0)
    rp0, stat0, sc0 = kkt(lam0, x0)
    done0 = (rp0 <= tol * bnorm) & (stat0 <= 10 * tol * sc0)
    if not cold:
        # a warm start from an infeasible neighbour carries its Farkas direction: checked before any step
        done0 = done0 | (jnp.all(jnp.isfinite(lam0), axis=0) & farkas(lam0))
    lam, xbar, it, _ = jax.lax.while_loop(cond, body, (lam0, xbar0, it0, done0))
    x = xof(lam, xbar)
    rp, stat, scale = kkt(lam, x)
    fin = jnp.all(jnp.isfinite(x), axis=0) & jnp.all(jnp.isfinite(lam), axis=0)
    within = jnp.all(x <= u * (1 + 1e-12), axis=0)
    conv = fin & (rp <= tol * bnorm) & (stat <= 10 * tol * scale) & within
    g = atl(lam)
    zl = jnp.maximum(h * x - g, 0.0)
    sol = QPSolution(x, lam, zl, jnp.zeros_like(zl), it, conv, jnp.zeros_like(conv), rp, stat, conv)
    return sol, DualState(lam, x), farkas(lam) & ~conv


def farkas_certificate(st: QPStructure, qp: QPBatch, lam, g_lam=None):
    """True where ``lam`` (m, B) proves that A x = b has no solution 0 <= x <= u of practical size
    (Farkas' lemma): with y = lam / max|lam| and g = A^T y, b^T y - sum_{u finite} u max(0, g) > 1e-6 (1 + |b|)
    while g <= 1e-12 wherever u is infinite.  A feasible x would give b^T y = x^T g <= that sum + 1e-12 sum x,
    so it would need sum x > 1e6 (1 + |b|): forces a million times the frame's force scale.  Both solvers'
    multipliers grow along such a y on an infeasible problem."""
    _, a, b, u = qp
    bnorm = 1.0 + jnp.max(jnp.abs(b), axis=0)
    big = jnp.max(jnp.abs(lam), axis=0)
    y = lam / jnp.maximum(big, 1e-300)
    # A^T y from A^T lam when the caller has it (A^T is linear)
    g = _atl(st, a, y) if g_lam is None else g_lam / jnp.maximum(big, 1e-300)
    fin = jnp.isfinite(u)
    bound_part = jnp.sum(jnp.where(fin, jnp.where(fin, u, 0.0) * jnp.maximum(g, 0.0), 0.0), axis=0)
    free_ok = jnp.max(jnp.where(fin, -jnp.inf, g), axis=0) <= 1e-12
    return (jnp.sum(b * y, axis=0) - bound_part > 1e-6 * bnorm) & free_ok & (big > 0)
