"""A general-purpose reference for one frame: scipy SLSQP on the original bilinear problem, many starts.

Used by the optimality tests and the benchmark to check :func:`handdyn.stage2.forces.solve_tendon_forces`
(SPEC section 6: SLSQP stops at spurious stationary points while reporting success, so every start's
result is checked for feasibility here and the best feasible one is kept).  The problem is solved in the
scaled variables (forces / s, s = max|tau| / 1 cm) with the exact analytic gradients.  Slow by design:
one frame at a time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize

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
