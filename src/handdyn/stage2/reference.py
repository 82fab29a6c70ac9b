"""References for one frame, to check :func:`handdyn.stage2.forces.solve_tendon_forces` (tests, benchmark).

* :func:`slsqp_reference`: scipy SLSQP on the original bilinear problem, many starts (SPEC section 6:
  SLSQP stops at spurious stationary points while reporting success, so every start's result is checked
  for feasibility here and the best feasible one is kept; it can also find no feasible point at all).
* :func:`dual_lower_bound` on :func:`convex_form`: a certificate that needs no second solver to converge,
  a weak-duality lower bound on the lifted convex QP (the variant, or either form at a fixed a_LE).
* :func:`scan_a_le`: the convex QP on a grid of a_LE, each by SLSQP (an upper bound on the minimum).

All work in the scaled variables (forces / s, s = max|tau| / 1 cm) with exact analytic gradients.  Slow by
design: one frame at a time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import linprog, lsq_linear, minimize

_MREF = 0.01


class ReferenceResult(NamedTuple):
    """forces (11,) N or NaN; alpha (3,); objective Pa^2 (inf if no start was feasible); n_feasible starts;
    residual (largest equation residual, scaled units); nit total SLSQP iterations."""

    forces: np.ndarray
    alpha: np.ndarray
    objective: float
    n_feasible: int
    residual: float
    nit: int


def _pieces(M, tau_net, chi_rb, chi_ub, keu, ker, variant):
    s = max(np.max(np.abs(tau_net)) / _MREF, abs(keu), abs(ker))
    s = s if s > 0 else 1.0
    Mr = np.asarray(M) / _MREF
    tr = np.asarray(tau_net) / _MREF / s
    ku, kr = keu / s, ker / s
    k11 = 1.0 if variant else 0.0

    def cons(z):
        F = z[:11]
        aui, alum, ale = z[11:]
        return np.array([
            Mr[0] @ F - tr[0], Mr[1] @ F - tr[1], Mr[2] @ F - tr[2], Mr[3] @ F,
            F[2] - chi_rb * F[5] - chi_ub * F[4],
            F[3] - (1 - aui) * F[8] - (1 - alum) * F[6] - (1 - 2 * ale) * (F[9] + k11 * F[10]) - ku - kr,
            F[4] - ale * (F[9] + F[10]) - alum * F[6] + ku,
            F[5] - ale * (F[9] + F[10]) - alum * F[6] + kr])

    def jac(z):
        F = z[:11]
        aui, alum, ale = z[11:]
        J = np.zeros((8, 14))
        J[0, :11], J[1, :11], J[2, :11], J[3, :11] = Mr[0], Mr[1], Mr[2], Mr[3]
        J[4, 2], J[4, 5], J[4, 4] = 1.0, -chi_rb, -chi_ub
        J[5, 3], J[5, 8], J[5, 6] = 1.0, -(1 - aui), -(1 - alum)
        J[5, 9], J[5, 10] = -(1 - 2 * ale), -(1 - 2 * ale) * k11
        J[5, 11], J[5, 12], J[5, 13] = F[8], F[6], 2 * (F[9] + k11 * F[10])
        for r, c in ((6, 4), (7, 5)):
            J[r, c] = 1.0
            J[r, 9] = J[r, 10] = -ale
            J[r, 6] = -alum
            J[r, 12] = -F[6]
            J[r, 13] = -(F[9] + F[10])
        return J

    return s, cons, jac


def slsqp_reference(M, tau_net, fmax, weight, chi_rb, chi_ub, keu=0.0, ker=0.0, *, variant=False,
                    n_starts: int = 8, seed: int = 0, ftol: float = 1e-14, maxiter: int = 500,
                    feas_tol: float = 1e-9) -> ReferenceResult:
    """Best feasible SLSQP result over ``n_starts`` starts for one frame.

    M (4, 11) moment arms (m; rows mcp, pip, dip, abd); tau_net (3,) N m (mcp, pip, dip; passive torque
    already removed); fmax (11,) N; weight (11,) 1/PCSA^2 (m^-4) on the objective set, 0 elsewhere.
    Starts: alpha_LE on an even grid over [0, 1] (the non-convex variable), the other alphas and the
    forces random.
    """
    s, cons, jac = _pieces(M, tau_net, chi_rb, chi_ub, keu, ker, variant)
    h = np.asarray(weight) * 1e-8
    ub = np.where(np.isfinite(fmax), np.asarray(fmax) / s, None)
    bounds = [(0.0, u) for u in ub] + [(0.0, 1.0)] * 3
    rng = np.random.default_rng(seed)

    def f(z):
        return float(np.sum(h * z[:11] ** 2))

    def g(z):
        out = np.zeros(14)
        out[:11] = 2 * h * z[:11]
        return out

    best = None
    nfeas = 0
    nit = 0
    grid = np.linspace(0.0, 1.0, n_starts) if n_starts > 1 else np.array([0.5])
    for k in range(n_starts):
        z0 = np.concatenate([rng.uniform(0, 1, 11), rng.uniform(0, 1, 2), [grid[k]]])
        z0[:11] = np.minimum(z0[:11], [b[1] if b[1] is not None else 10.0 for b in bounds[:11]])
        try:
            r = minimize(f, z0, jac=g, method="SLSQP", bounds=bounds,
                         constraints=[{"type": "eq", "fun": cons, "jac": jac}],
                         options={"ftol": ftol, "maxiter": maxiter})
        except Exception:        # noqa: BLE001  (a reference start that crashes is just a failed start)
            continue
        nit += int(getattr(r, "nit", 0))
        z = np.clip(r.x, [b[0] for b in bounds], [b[1] if b[1] is not None else np.inf for b in bounds])
        res = float(np.max(np.abs(cons(z))))
        if res <= feas_tol:
            nfeas += 1
            val = f(z)
            if best is None or val < best[0]:
                best = (val, z, res)
    if best is None:
        return ReferenceResult(np.full(11, np.nan), np.full(3, np.nan), np.inf, 0, np.nan, nit)
    val, z, res = best
    F = z[:11] * s
    return ReferenceResult(F, z[11:], float(np.sum(np.asarray(weight) * F * F)), nfeas, res, nit)


# --------------------------------------------------------------------------------------------------------
# An independent certificate: the problem at a fixed a_LE (or the variant with a_LE free) is a convex QP
# once a_UI F9, a_LUM F7 (and, in the variant, a_LE (F10 + F11)) are lifted into variables of their own.
# Weak duality then bounds its minimum from below for ANY equality multipliers, so a test can check a
# solver's answer without trusting a second solver to converge: the multipliers are only estimated (from
# the answer's own stationarity), the bound is evaluated exactly, and a poor estimate can only make the
# bound weaker, never wrong.  Built here from the equations directly (dense, in the reference's scaled
# variables), not from the solver's sparse structure, so that it shares no code with what it checks.

class ConvexQP(NamedTuple):
    """min sum h z^2 s.t. A z = b, lo <= z <= hi, in scaled variables z = x / s.  Columns 0-10 F1..F11,
    11 w = a_UI F9, 12 w' = (1 - a_UI) F9, 13 v = a_LUM F7, 14 v' = (1 - a_LUM) F7, and with a_LE free
    (variant only) 15 P = a_LE (F10 + F11), 16 P' = (1 - a_LE)(F10 + F11).  ``a_le`` is the fixed value or
    NaN; ``unit`` converts the scaled objective to Pa^2."""

    h: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    scale: float
    unit: float
    a_le: float
    variant: bool


def convex_form(M, tau_net, fmax, weight, chi_rb, chi_ub, keu=0.0, ker=0.0, *, variant=False,
                a_le=None) -> ConvexQP:
    """The lifted convex QP of one frame: at a fixed ``a_le`` (either form) or, for the variant with
    ``a_le=None``, over a_LE in [0, 1] (where only P = a_LE (F10 + F11) enters, 0 <= P <= F10 + F11)."""
    if a_le is None and not variant:
        raise ValueError("the printed problem is convex only at a fixed a_LE")
    s = max(np.max(np.abs(tau_net)) / _MREF, abs(keu), abs(ker))
    s = s if s > 0 else 1.0
    Mr = np.asarray(M, float) / _MREF
    tr = np.asarray(tau_net, float) / _MREF / s
    ku, kr = keu / s, ker / s
    k11 = 1.0 if variant else 0.0
    free = a_le is None
    n, m = (17, 11) if free else (15, 10)
    A = np.zeros((m, n))
    b = np.zeros(m)
    A[:4, :11] = Mr
    b[:3] = tr
    A[4, [2, 5, 4]] = 1.0, -chi_rb, -chi_ub                          # eq. 2.12
    A[5, [3, 12, 14]] = 1.0, -1.0, -1.0                              # eq. 2.13
    A[6, [4, 13]] = A[7, [5, 13]] = 1.0, -1.0                        # eq. 2.14, 2.15
    if free:
        A[5, [9, 10, 15]] = -1.0, -1.0, 2.0                          # (1 - 2 a_LE)(F10 + F11) = F10 + F11 - 2P
        A[6, 15] = A[7, 15] = -1.0
        A[10, [9, 10, 15, 16]] = 1.0, 1.0, -1.0, -1.0
    else:
        A[5, 9], A[5, 10] = -(1 - 2 * a_le), -(1 - 2 * a_le) * k11
        A[6, [9, 10]] = A[7, [9, 10]] = -a_le
    b[5], b[6], b[7] = ku + kr, -ku, -kr
    A[8, [8, 11, 12]] = 1.0, -1.0, -1.0                              # F9 = w + w'
    A[9, [6, 13, 14]] = 1.0, -1.0, -1.0                              # F7 = v + v'
    h = np.zeros(n)
    h[:11] = np.asarray(weight, float) * 1e-8
    lo = np.zeros(n)
    hi = np.full(n, np.inf)
    hi[:11] = np.where(np.isfinite(fmax), np.asarray(fmax, float) / s, np.inf)
    return ConvexQP(h, A, b, lo, _implied_upper(A, b, lo, hi), s, s * s / 1e-8,
                    np.nan if free else float(a_le), bool(variant))


def _implied_upper(A, b, lo, hi, passes: int = 20):
    """Upper bounds implied by the rows and the other bounds (interval propagation), so that the zero-weight
    columns without an F_max (TE, ES, UB, RB, the lifts) get a finite bound and the dual stays finite.  They
    remove no feasible point; a relative slack of 1e-9 covers the rounding of the propagation itself.

    Row r, column j with A_rj != 0: A_rj x_j = b_r - sum_{k != j} A_rk x_k, and the sum's extreme over the
    box (its least value where A_rj > 0, its largest where A_rj < 0) bounds x_j from above."""
    nz = A != 0
    hi = hi.copy()

    def rest(terms):
        # sum over k != j of the row's terms, each finite or one infinite sign (counted, never subtracted)
        inf = ~np.isfinite(terms)
        n_inf = inf.sum(axis=1, keepdims=True)
        fin = np.where(inf, 0.0, terms).sum(axis=1, keepdims=True)
        sign = np.sign(np.where(inf, terms, 0.0).sum(axis=1, keepdims=True))
        alone = fin - np.where(inf, 0.0, terms)
        return np.where(n_inf - inf == 0, alone, np.where(sign < 0, -np.inf, np.inf))

    for _ in range(passes):
        ahi = np.where(nz, A * np.where(nz, hi, 0.0), 0.0)
        alo = np.where(nz, A * lo, 0.0)
        low = np.where(nz, np.minimum(alo, ahi), 0.0)        # least a_k x_k (finite or -inf)
        high = np.where(nz, np.maximum(alo, ahi), 0.0)       # largest a_k x_k (finite or +inf)
        s = np.where(A > 0, rest(low), rest(high))
        with np.errstate(invalid="ignore", divide="ignore"):
            bound = np.where(nz, (b[:, None] - s) / np.where(nz, A, 1.0), np.inf)
        bound = np.where(np.isfinite(bound), np.maximum(bound, 0.0) * (1 + 1e-9) + 1e-12, np.inf)
        new = np.minimum(hi, bound.min(axis=0))
        done = np.all(new >= hi * (1 - 1e-3))         # a looser bound only weakens the dual bound a little
        hi = new
        if done:
            break
    return hi


def lift(qp: ConvexQP, forces, alpha) -> np.ndarray:
    """A solver's answer (forces (11,) N, alpha (3,) a_UI, a_LUM, a_LE; NaN where the muscle it multiplies is
    silent) as a point of ``qp``.  An undefined alpha multiplies zero force, so 0 stands in for it."""
    F = np.asarray(forces, float) / qp.scale
    a_ui, a_lum, a_le = np.nan_to_num(np.asarray(alpha, float))
    z = np.concatenate([F, [a_ui * F[8], (1 - a_ui) * F[8], a_lum * F[6], (1 - a_lum) * F[6]]])
    if np.isnan(qp.a_le):
        tot = F[9] + F[10]
        z = np.concatenate([z, [a_le * tot, (1 - a_le) * tot]])
    return z


def infeasibility(qp: ConvexQP, z) -> float:
    """Largest equation residual or bound violation of ``z`` (scaled units, like ``ReferenceResult.residual``)."""
    return float(max(np.max(np.abs(qp.A @ z - qp.b)), np.max(qp.lo - z), np.max(z - qp.hi), 0.0))


def dual_lower_bound(qp: ConvexQP, z) -> float:
    """A lower bound (Pa^2) on the minimum of ``qp``, from equality multipliers estimated at the point ``z``
    (a feasible point: check :func:`infeasibility` first).

    Weak duality: for any y and any feasible x, sum h x^2 = b^T y + sum_i (h_i x_i^2 - c_i x_i) with
    c = A^T y, and each term is at least its minimum over [lo_i, hi_i] (closed form).  y solves the
    stationarity equations 2 h z = A^T y + mu at z, the bound multipliers mu restricted to the columns at a
    bound and signed (bounded least squares); at an optimal z the bound equals the minimum (strong duality
    of a convex QP), at any other z it is still a lower bound.

    The box is first cut to the level set {h_i x_i^2 <= 2 f(z)} and propagated through the rows: the
    minimiser lies inside it (f(minimiser) <= f(z) for a feasible z, the factor 2 covers z's rounding-level
    infeasibility), so the minimum is unchanged, but a zero-weight column's term -c_i hi_i, where rounding
    leaves c_i slightly positive, is then of the solution's size instead of F_max's (bounds 1e3-1e4 times
    the forces at small torques: gaps of 1e-6 relative from rounding alone without the cut).
    """
    z = np.asarray(z, float)
    n, m = qp.A.shape[1], qp.A.shape[0]
    pos = qp.h > 0
    level = 2.0 * float(np.sum(qp.h * z * z))
    hi = qp.hi.copy()
    hi[pos] = np.minimum(hi[pos], np.sqrt(level / qp.h[pos]))
    hi = _implied_upper(qp.A, qp.b, qp.lo, hi)
    zs = max(np.max(np.abs(z)), 1e-300)

    def bound(y):
        c = qp.A.T @ y
        x = np.clip(np.where(pos, c / np.where(pos, 2 * qp.h, 1.0), 0.0), qp.lo, hi)
        # weighted columns: the clipped stationary point; zero-weight ones: linear, minimised at a bound
        at = np.where(c > 0, hi, qp.lo)
        val = np.where(pos, qp.h * x * x - c * x, np.where(c == 0, 0.0, -c * np.where(c == 0, 0.0, at)))
        return float(qp.b @ y + np.sum(val))

    best = -np.inf
    # Which columns sit at a bound is a judgement on an iterative solver's z (a force of 1e-7 x the largest
    # may be a zero): both readings are tried, and since every y gives a valid bound the best one is kept.
    for tol in (1e-7, 1e-5):
        at_lo = z <= qp.lo + tol * zs
        at_hi = ~at_lo & (z >= hi - tol * zs)
        K = np.hstack([qp.A.T, np.eye(n)[:, at_lo], -np.eye(n)[:, at_hi]])
        lb = np.r_[np.full(m, -np.inf), np.zeros(int(at_lo.sum() + at_hi.sum()))]
        # z is optimal to its solver's tolerance only, and a fit at z inherits that error: a free
        # zero-weight column's c_i of +1e-10 costs c_i hi_i (1e-8 relative).  So the fit is also made at z
        # polished on its active set: the columns at a bound held there, the free ones from the
        # equality-constrained QP's KKT system (least squares: singular where the optimum is not unique).
        fr = ~(at_lo | at_hi)
        nf = int(fr.sum())
        held = np.where(at_lo, qp.lo, np.where(at_hi, hi, 0.0))
        kkt = np.block([[np.diag(2 * qp.h[fr]), -qp.A[:, fr].T], [qp.A[:, fr], np.zeros((m, m))]])
        polished = held.copy()
        polished[fr] = np.linalg.lstsq(kkt, np.r_[np.zeros(nf), qp.b - qp.A @ held], rcond=None)[0][:nf]
        for x in (z, polished):
            # bounded least-squares fit of stationarity at x: y free, the bound multipliers signed
            y = lsq_linear(K, 2 * qp.h * x, bounds=(lb, np.full(lb.size, np.inf)), method="bvls",
                           tol=1e-15).x[:m]
            best = max(best, bound(y))
    return best * qp.unit


def convex_reference(qp: ConvexQP, x0=None, feas_tol: float = 1e-9, maxiter: int = 500):
    """(minimum Pa^2, point) of ``qp`` by SLSQP from ``x0`` (default: the middle of the box), or (inf, None)
    when it returns no feasible point.  The lifted problem is convex, so one start suffices where SLSQP
    converges: for a scan over a_LE, each point started from its neighbour's solution."""
    if x0 is None:
        x0 = np.where(np.isfinite(qp.hi), 0.5 * (qp.lo + qp.hi), qp.lo + 1.0)
    try:
        r = minimize(lambda z: float(np.sum(qp.h * z * z)), x0, jac=lambda z: 2 * qp.h * z, method="SLSQP",
                     bounds=list(zip(qp.lo, qp.hi)),
                     constraints=[{"type": "eq", "fun": lambda z: qp.A @ z - qp.b, "jac": lambda z: qp.A}],
                     options={"ftol": 1e-14, "maxiter": maxiter})
    except Exception:        # noqa: BLE001  (a failed solve is reported as no point, like a failed start)
        return np.inf, None
    z = np.clip(r.x, qp.lo, qp.hi)
    if infeasibility(qp, z) > feas_tol:
        return np.inf, None
    return float(np.sum(qp.h * z * z) * qp.unit), z


def scan_a_le(M, tau_net, fmax, weight, chi_rb, chi_ub, keu=0.0, ker=0.0, *, variant=False,
              grid: int = 101) -> np.ndarray:
    """J(a_LE) (Pa^2, inf where SLSQP returned no feasible point) on ``grid`` even points of [0, 1]: the
    convex QP at each a_LE by :func:`convex_reference`, warm-started from the last feasible point."""
    out = np.full(grid, np.inf)
    prev = None
    for k, a in enumerate(np.linspace(0.0, 1.0, grid)):
        qp = convex_form(M, tau_net, fmax, weight, chi_rb, chi_ub, keu, ker, variant=variant, a_le=a)
        # an a_LE without feasible forces (a third to a half of [0, 1] on these frames) is told apart by
        # an LP first: SLSQP would spend its iteration limit on it
        lp = linprog(np.zeros(qp.h.size), A_eq=qp.A, b_eq=qp.b, bounds=list(zip(qp.lo, qp.hi)), method="highs")
        if lp.status == 2:
            continue
        out[k], z = convex_reference(qp, prev)
        if z is None and prev is not None:        # a warm start that fails is retried cold
            out[k], z = convex_reference(qp)
        prev = z if z is not None else prev
    return out
