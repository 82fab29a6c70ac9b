"""Solvers of the Stage I identification, interchangeable over one objective.

Every identification in Stage I (the single actuator, the N-stroke actuator, the central controller) is a
bounded nonlinear least-squares problem: a parameterisation (:mod:`handdyn.stage1.parameterisation`) turns a
parameter vector ``z`` of one unit (a digit, or a hand for the central controller) into the residual vector of
its simulated movement against the measurement.  A solver only sees that residual function and the bounds.

Two kinds of solver:

* **device solvers** (:class:`LevenbergMarquardt`) run inside ``jax.jit``/``vmap``: ``minimize(res, z, lo,
  hi)`` for one start of one unit, batched over starts and units by
  :func:`handdyn.stage1.parameterisation.solve_batch` (the one batching rule: ``vmap`` over units, then over
  starts);
* **host solvers** (:class:`BoundedTrustRegion`) drive a jitted, batched residual and Jacobian from Python:
  ``minimize_host(residuals, jacobians, z0, lo, hi)``, where ``residuals(u, x)`` is unit u's residual vector.

A device solver returns a :class:`LeastSquaresSolution` per start; :func:`~handdyn.stage1.parameterisation.run_starts`
turns either kind's work into one :class:`StartsResult`.  The source's pattern search (GPS,
:func:`handdyn.stage1.identify.gps_batch`) minimizes another objective (the L2 norm of the per-joint RMSEs,
the source's ``objfun``) and stays with the identification that reproduces the source.

The step and damping rules are the project's (SPEC 5.3); values come from ``[stage1.lm]`` of the model file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from ..core.chain import solve_spd_rolled
from .status import FitStatus

FD_STEP = 1e-6  # forward-difference step in log-parameters (the fixed-step integrator is smooth in them)


class LeastSquaresSolution(NamedTuple):
    """One start's solution: ``z`` (..., P) parameters, ``cost`` 0.5 |r|^2 (inf where not finite),
    ``n_accepted`` accepted steps, ``jtj`` (..., P, P) Gauss-Newton matrix J^T J at ``z``."""

    z: jax.Array
    cost: jax.Array
    n_accepted: jax.Array
    jtj: jax.Array


class StartsResult(NamedTuple):
    """Solutions of S starts for each of U units, as host arrays: ``z`` (U, S, P), ``cost`` (U, S) (inf where
    not finite), ``jtj`` (U, S, P, P), ``n_evaluations`` (U, S) residual evaluations (simulations) spent,
    ``n_jacobians`` (U, S), ``n_iterations`` (U, S), ``message`` (U lists of S strings), ``code`` (U, S) the
    solver's :class:`~handdyn.stage1.status.FitStatus` (CONVERGED, MAX_ITERATIONS or NON_FINITE)."""

    z: np.ndarray
    cost: np.ndarray
    jtj: np.ndarray
    n_evaluations: np.ndarray
    n_jacobians: np.ndarray
    n_iterations: np.ndarray
    message: list
    code: np.ndarray

    def best(self) -> np.ndarray:
        """Index (U,) of each unit's cheapest start."""
        return np.argmin(np.where(np.isfinite(self.cost), self.cost, np.inf), axis=1)


class DeviceSolver(Protocol):
    """A least-squares solver that runs under ``jit``/``vmap`` for one start of one unit."""

    iterations: int

    def minimize(self, res: Callable[[jax.Array], jax.Array], z: jax.Array, lo: jax.Array,
                 hi: jax.Array) -> LeastSquaresSolution: ...


def _perturbed(z: jax.Array, hi: jax.Array, step: float) -> tuple[jax.Array, jax.Array]:
    """The P forward-difference points (P, P) around ``z`` (P,) and their signs: the step goes inwards at
    the upper bound ``hi`` so the perturbed point stays feasible."""
    sgn = jnp.where(z + step > hi, -1.0, 1.0)
    return z[None, :] + jnp.eye(z.shape[-1]) * step * sgn[:, None], sgn


def _differences(R: jax.Array, r: jax.Array, sgn: jax.Array, step: float) -> jax.Array:
    return ((R - r[None, :]) / (step * sgn[:, None])).T


def forward_jacobian(res: Callable[[jax.Array], jax.Array], z: jax.Array, r: jax.Array, hi: jax.Array,
                     step: float = FD_STEP) -> jax.Array:
    """Forward-difference Jacobian (m, P) of ``res`` at ``z`` (P,) with residual ``r`` = res(z), computed as one
    batch of P perturbed evaluations: on CPU that batch costs little more than one simulation (the step is
    overhead-bound on J-vectors), whereas forward-mode AD through the scan was about 15x slower per
    iteration.  The step goes inwards at the upper bound ``hi`` so the perturbed point stays feasible."""
    pts, sgn = _perturbed(z, hi, step)
    return _differences(jax.vmap(res)(pts), r, sgn, step)


def point_and_jacobian(res: Callable[[jax.Array], jax.Array], z: jax.Array, hi: jax.Array,
                       step: float = FD_STEP) -> tuple[jax.Array, jax.Array]:
    """``(res(z), J)``: the residual at ``z`` and the forward-difference Jacobian of :func:`forward_jacobian`,
    from one batch of P + 1 evaluations (the point first), so that a loop needs the residual's code once."""
    pts, sgn = _perturbed(z, hi, step)
    R = jax.vmap(res)(jnp.concatenate([z[None, :], pts]))
    return R[0], _differences(R[1:], R[0], sgn, step)


@dataclass(frozen=True)
class LevenbergMarquardt:
    """Bounded Levenberg-Marquardt: Marquardt scaling (damping on diag(J^T J)), projection of every step on
    the bounds, a step kept only when it lowers the cost (the damping /3 on success, x4 on failure, within
    [1e-9, 1e9]), a fixed number of ``iterations`` (a fixed count keeps the batched loop one compiled scan).
    ``initial_damping`` is the starting damping; the residual and Jacobian come from :func:`point_and_jacobian`."""

    iterations: int = 20
    initial_damping: float = 1e-2
    fd_step: float = FD_STEP

    def minimize(self, res, z, lo, hi) -> LeastSquaresSolution:
        """Minimize 0.5 |res(z)|^2 from one start ``z`` (P,) within ``lo``/``hi`` (P,).

        ``iterations`` + 1 passes, each one batch of P + 1 evaluations (:func:`point_and_jacobian`): the
        first at the start, every later one at the trial point of a step.  The trial point's Jacobian is
        thus computed with its residual, speculatively: kept with the point when the step is accepted,
        discarded with it when not (the current point's residual and Jacobian stay in the loop's state).
        On CPU the batched simulation is bound by its sequential steps, not by its width (a batch of P + 1
        costs little more than one), so one batch per pass instead of a batch and a single trial
        evaluation halves the sequential work; and the simulation appears once in the compiled loop,
        which is what the persistent compilation cache loads and a cold start compiles.  The iterates are
        those of the textbook loop (a Jacobian at every accepted point, one trial step per iteration);
        only the trial cost's rounding is the batch's.  Work: :meth:`evaluations_per_start`."""
        step_ = self.fd_step
        n_it = int(self.iterations)
        P = z.shape[-1]

        def body(carry, k):
            z, r, J, cost, lam, nacc = carry
            H = J.T @ J
            g = J.T @ r
            dg = jnp.diag(H)
            # the damped normal matrix is symmetric positive definite: a Cholesky solve of constant code
            # size (core.chain.solve_spd_rolled), not LAPACK's LU, whose custom call waits on XLA's own
            # thread pool and deadlocked two kernels on host threads (parameterisation.solve_units)
            step = solve_spd_rolled(H + lam * jnp.diag(dg + 1e-12 * jnp.max(dg)), g)
            first = k == 0
            # the first pass evaluates the start itself (its J is still zero, so its step is meaningless)
            zn = jnp.where(first, z, jnp.clip(z - step, lo, hi))
            rn, Jn = point_and_jacobian(res, zn, hi, step_)
            cn = 0.5 * rn @ rn
            cn = jnp.where(jnp.isfinite(cn), cn, jnp.inf)
            ok = first | (jnp.isfinite(cn) & (cn < cost))
            z = jnp.where(ok, zn, z); r = jnp.where(ok, rn, r); J = jnp.where(ok, Jn, J)
            cost = jnp.where(ok, cn, cost)
            lam = jnp.where(first, lam, jnp.clip(jnp.where(ok, lam / 3.0, lam * 4.0), 1e-9, 1e9))
            return (z, r, J, cost, lam, nacc + (ok & ~first)), None
        r0 = jax.eval_shape(res, z)
        init = (z, jnp.zeros(r0.shape, z.dtype), jnp.zeros(r0.shape + (P,), z.dtype), jnp.asarray(jnp.inf, z.dtype),
                jnp.asarray(self.initial_damping, z.dtype), 0)
        (z, r, J, cost, lam, nacc), _ = jax.lax.scan(body, init, jnp.arange(n_it + 1))
        return LeastSquaresSolution(z, cost, nacc, J.T @ J)

    def evaluations_per_start(self, n_params: int) -> int:
        """Residual evaluations (simulations) of one start: a point and its P perturbations at the start and
        at every iteration's trial point."""
        return (n_params + 1) * (self.iterations + 1)


class HostSolver(Protocol):
    """A least-squares solver driven from Python over batched residual and Jacobian functions."""

    def minimize_host(self, residuals: Callable, jacobians: Callable, z0: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray) -> StartsResult: ...


@dataclass(frozen=True)
class BoundedTrustRegion:
    """``scipy.optimize.least_squares`` (trust-region reflective, bounds honoured at every iterate) on the
    host, one unit at a time, over a jitted batched residual and Jacobian.  Slower per unit than the
    batched :class:`LevenbergMarquardt` (one device call per evaluation instead of one for the whole batch),
    but with scipy's convergence tests (``ftol``/``xtol``/``gtol``) instead of a fixed iteration count: a
    check on the LM's optimum and a reference for new parameterisations.  ``max_evaluations`` bounds the
    residual evaluations of a start (scipy's ``max_nfev``)."""

    max_evaluations: int = 200
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-8

    def minimize_host(self, residuals, jacobians, z0, lo, hi) -> StartsResult:
        """Minimize each unit's 0.5 |r|^2 from ``z0`` (U, P) within ``lo``/``hi`` (U, P).  ``residuals(u, x)``
        returns unit ``u``'s residual vector (m,) at ``x`` (P,); ``jacobians(u, x)`` its Jacobian (m, P).
        Returns a :class:`StartsResult` of one start per unit (S = 1); ``n_evaluations`` counts residual
        evaluations only (the caller adds the Jacobians' work)."""
        from scipy.optimize import least_squares

        z0 = np.array(z0, float)
        lo, hi = np.broadcast_to(lo, z0.shape), np.broadcast_to(hi, z0.shape)
        U, P = z0.shape
        zs, costs, jtj = np.clip(z0, lo, hi), np.full(U, np.inf), np.zeros((U, P, P))
        nfev, njev, status = np.zeros(U, int), np.zeros(U, int), np.zeros(U, int)
        messages = []
        for u in range(U):
            def fun(x, u=u):
                return np.asarray(residuals(u, x))

            def jac(x, u=u):
                return np.asarray(jacobians(u, x))
            # strictly inside the bounds: trust-region reflective needs an interior start
            span = np.where(np.isfinite(hi[u] - lo[u]), hi[u] - lo[u], 1.0)
            x0 = np.clip(zs[u], lo[u] + 1e-10 * span, hi[u] - 1e-10 * span)
            try:
                sol = least_squares(fun, x0, jac=jac, bounds=(lo[u], hi[u]), method="trf", x_scale="jac",
                                    ftol=self.ftol, xtol=self.xtol, gtol=self.gtol, max_nfev=self.max_evaluations)
            except ValueError as e:        # a non-finite residual at the start: scipy refuses it
                zs[u], status[u] = x0, -1
                messages.append(f"not started: {e}")
            else:
                c = 0.5 * float(sol.fun @ sol.fun)
                zs[u], costs[u] = sol.x, (c if np.isfinite(c) else np.inf)
                nfev[u], njev[u], status[u] = sol.nfev, int(sol.njev or 0), sol.status
                jtj[u] = sol.jac.T @ sol.jac
                messages.append(str(sol.message))
        # scipy: status > 0 a convergence test held, 0 the evaluation cap, -1 not started (our code)
        code = np.where(status > 0, FitStatus.CONVERGED,
                        np.where(status == 0, FitStatus.MAX_ITERATIONS, FitStatus.NON_FINITE))
        code = np.where(np.isfinite(costs), code, FitStatus.NON_FINITE).astype(int)
        col = lambda a: np.asarray(a)[:, None]
        return StartsResult(col(zs), col(costs), col(jtj), col(nfev), col(njev), col(njev),
                            [[m] for m in messages], col(code))
