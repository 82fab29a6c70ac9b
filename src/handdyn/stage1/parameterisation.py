"""Parameterisations of the Stage I identification: what a parameter vector means, as a residual function.

A parameterisation maps the parameter vector ``z`` of one *unit* (a digit, or a whole hand) to the residual
vector of its simulated movement against the measurement over the whole analysis window (SPEC 5.3 weights:
kinematic residuals in rad / angle_scale, torque residuals sqrt(w) (tau - tau*) / rms(tau*), and the frames
before the onset as one residual per joint and kind).  Five are implemented:

* :class:`SingleActuator` -- the source's two-component actuator per joint: z = the 6J log-parameters of a
  chain of J joints (PARAM_NAMES rows x joints, row-major);
* :class:`StrokeActuator` -- the same actuator with ``n_extra`` sub-movements (:mod:`handdyn.stage1.strokes`):
  z = 6J log-parameters then ``n_extra`` x (onset s, duration s, J target shifts rad);
* :class:`RelativeStrokeActuator` -- the same with the strokes' onsets and durations as fractions of the
  window's movement time, so that its bounds are the same for every window (a population map needs that);
* :class:`BoundaryInMap` -- any of these with the start and end postures as parameters too (instead of
  the recording's): what a model that generates the whole movement from a few inputs needs;
* :class:`CentralInputs` -- the central controller (:mod:`handdyn.stage1.central`,
  :mod:`handdyn.stage1.population`): z = the k inputs of one hand of D digits; their digit vectors (the
  6DJ log-parameters for the single actuator) are ``clip(mu + W z, llo, lhi)``, with ``mu``/``W``/bounds and
  the digit weights per hand in the unit's ``aux`` data.

A new scheme is one class with a ``residual`` method; :func:`solve_batch` (any device solver of
:mod:`handdyn.stage1.solvers`) and :func:`cost_batch` serve every one of them, batched over units and starts
by ``vmap`` (the one batching rule of Stage I's solvers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit, release_kernels_if_crowded
from ..parallel import host_threads, run_indexed
from .actuator import n_params
from .problem import FitData
from .simulate import simulate_one
from .status import FitStatus
from .solvers import DeviceSolver, HostSolver, LeastSquaresSolution, StartsResult, forward_jacobian


def simulate_actuator(p, d: FitData, dt, n: int, family: str, n_sub: int, n_grade: int):
    """Simulate one digit (actuator parameters ``p`` (6, J)) on the data ``d`` of one digit (FitData without
    leading axis), ``n`` frames from its onset."""
    return simulate_one(p, d.chain, d.boundary, dt, n_frames=n, family=family, n_sub=n_sub, n_grade=n_grade)


def residual_function(d: FitData, dt, n, family, n_sub, n_grade, angle_scale, torque_w, n_extra: int = 0):
    """Residual vector of one digit (a chain of J joints, ``d`` its FitData without leading axis) as a function
    of its parameter vector: 6J log-parameters of the actuator, followed by ``n_extra`` x (2 + J)
    sub-movement parameters (:mod:`handdyn.stage1.strokes`, linear units) when ``n_extra`` > 0.  Kinematic
    residuals (rad / angle_scale) then weighted torque residuals, then the frames before the onset (one
    residual per joint and kind, the root of its summed squares: they do not depend on the parameters, but
    they make the cost that of the whole analysis window, so that no comparison of costs across onsets or
    strokes can gain by leaving motion out)."""
    cnt = jnp.maximum(d.mask.sum() + d.pre_n, 1.0)
    tau_rms = jnp.sqrt(((d.tau_star**2 * d.mask[:, None]).sum(0) + d.pre_tau2) / cnt)
    tau_rms = jnp.maximum(tau_rms, 1e-12)
    r_pre = jnp.concatenate([jnp.sqrt(d.pre_sse) / angle_scale, jnp.sqrt(torque_w * d.pre_tau2) / tau_rms])

    J = d.theta.shape[-1]
    npar = n_params(J)

    def res(z):
        p = jnp.exp(z[:npar]).reshape(6, J)
        if n_extra:
            s = simulate_one(p, d.chain, d.boundary, dt, n_frames=n, family=family, n_sub=n_sub, n_grade=n_grade,
                             strokes=z[npar:].reshape(n_extra, 2 + J))
        else:
            s = simulate_actuator(p, d, dt, n, family, n_sub, n_grade)
        rk = (s.theta - d.theta) * d.mask[:, None] / angle_scale
        rt = jnp.sqrt(torque_w) * (s.tau - d.tau_star) * d.mask[:, None] / tau_rms
        return jnp.concatenate([rk.ravel(), rt.ravel(), r_pre])
    return res


class Parameterisation(Protocol):
    """What a unit's parameter vector means: ``residual(d, aux, dt, angle_scale, torque_w, n=, family=, n_sub=,
    n_grade=)`` returns the residual function z -> r of one unit with data ``d`` (FitData without the unit
    axis) and per-unit extra data ``aux`` (a pytree or None).  Implementations are frozen dataclasses (they
    are static arguments of the compiled kernels: hashable, with a repr that names their configuration)."""

    def residual(self, d: FitData, aux: Any, dt, angle_scale, torque_w, *, n: int, family: str, n_sub: int,
                 n_grade: int) -> Callable[[jax.Array], jax.Array]: ...


@dataclass(frozen=True)
class SingleActuator:
    """z = the 6J log-parameters of one chain's actuator; ``aux`` unused."""

    def size(self, n_joints: int) -> int:
        """Length of z for a chain of ``n_joints`` joints."""
        return n_params(n_joints)

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        return residual_function(d, dt, n, family, n_sub, n_grade, angle_scale, torque_w)


@dataclass(frozen=True)
class StrokeActuator:
    """z = 6J log-parameters then ``n_extra`` x (2 + J) sub-movement parameters; ``aux`` unused."""

    n_extra: int

    def size(self, n_joints: int) -> int:
        return n_params(n_joints) + int(self.n_extra) * (2 + n_joints)

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        return residual_function(d, dt, n, family, n_sub, n_grade, angle_scale, torque_w, int(self.n_extra))


@dataclass(frozen=True)
class RelativeStrokeActuator:
    """The N-stroke actuator with its strokes' timing in units of the window: z = 6J log-parameters, then
    ``n_extra`` x (onset u, duration v, J target shifts rad), the stroke starting u T after the digit's onset
    and lasting v T, with T the window's movement time (``d.boundary.T``, s).  :class:`StrokeActuator` holds
    onsets and durations in seconds, so its bounds depend on each window; here they do not (u in
    [0, 1 - ``duration_min``], v in [``duration_min``, 1]), which is what a population map over many hands'
    vectors needs (the same u means the same phase of every movement).  ``duration_min``: the shortest
    stroke, a fraction of T (0.15 of a 1 s movement is the ``[stage1.strokes]`` min_duration_s).  ``aux``
    unused."""

    n_extra: int
    duration_min: float = 0.15

    def size(self, n_joints: int) -> int:
        return n_params(n_joints) + int(self.n_extra) * (2 + n_joints)

    def stroke_bounds(self, max_shift_rad: float, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (2 + J,) of one stroke's (u, v, shifts)."""
        dmin = float(self.duration_min)
        lo = np.concatenate([[0.0, dmin], np.full(n_joints, -float(max_shift_rad))])
        hi = np.concatenate([[1.0 - dmin, 1.0], np.full(n_joints, float(max_shift_rad))])
        return lo, hi

    def null_strokes(self, n_joints: int) -> np.ndarray:
        """(n_extra * (2 + J),) strokes that change nothing (no shift), lasting half of the window and
        starting 30 % of it apart, centred on 30 % (one stroke: at 30 %; two: at 15 % and 45 %): the stroke
        part of a vector built from a single-actuator fit, where a population map over these vectors starts
        (what it learns about the strokes it learns from the tracking error).  Apart, because two null
        strokes at one phase would have equal derivatives, and a map could never tell them apart."""
        K = int(self.n_extra)
        return np.concatenate([np.concatenate([[0.3 + 0.3 * (e - (K - 1) / 2), 0.5], np.zeros(n_joints)])
                               for e in range(K)]) if K else np.zeros(0)

    def absolute(self, z, T, n_joints: int):
        """z with the strokes' (u, v) as (onset s, duration s) for a window of movement time ``T`` (s): the
        :class:`StrokeActuator` vector of the same movement (numpy or traced)."""
        xp = jnp if isinstance(z, jax.Array) or isinstance(T, jax.Array) else np
        npar = n_params(n_joints)
        st = z[npar:].reshape(int(self.n_extra), 2 + n_joints)
        timing = st[:, :2] * T
        return xp.concatenate([z[:npar], xp.concatenate([timing, st[:, 2:]], axis=1).ravel()])

    def relative(self, z, T, n_joints: int):
        """Inverse of :meth:`absolute`: a :class:`StrokeActuator` vector (onsets, durations in s) in units of
        ``T``."""
        z = np.asarray(z, float)
        npar = n_params(n_joints)
        st = z[npar:].reshape(int(self.n_extra), 2 + n_joints).copy()
        st[:, :2] /= float(T)
        return np.concatenate([z[:npar], st.ravel()])

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        J = d.theta.shape[-1]
        inner = residual_function(d, dt, n, family, n_sub, n_grade, angle_scale, torque_w, int(self.n_extra))
        return lambda z: inner(self.absolute(z, d.boundary.T, J))


SINGLE = SingleActuator()


@dataclass(frozen=True)
class BoundaryInMap:
    """z = ``inner``'s vector, then the start posture theta0 (J, rad) and the end posture theta_end (J, rad):
    the simulation's boundary comes from the parameters instead of the recording, so that a model which
    generates them (a population map, :mod:`handdyn.stage1.population`) does not take them from the
    movement it claims to model.  The movement starts and ends at rest (both velocities 0); the movement
    time T stays the window's.  The frames before the onset are compared with the parameterised start
    posture (exactly, through ``FitData.pre_sum``).  ``aux`` is passed to ``inner``."""

    inner: SingleActuator | StrokeActuator | RelativeStrokeActuator = SINGLE

    def size(self, n_joints: int) -> int:
        return self.inner.size(n_joints) + 2 * n_joints

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        J = d.theta.shape[-1]
        m = self.inner.size(J)
        rest = jnp.zeros((J,), d.theta.dtype)

        def res(z):
            th0, the = z[m:m + J], z[m + J:m + 2 * J]
            # squared distance of the pre-onset frames from th0, from their distance from the onset posture
            e = d.theta[0] - th0
            s1 = rest if d.pre_sum is None else d.pre_sum
            pre_sse = jnp.maximum(d.pre_sse + 2.0 * e * s1 + d.pre_n * e**2, 0.0)
            dd = d._replace(boundary=d.boundary._replace(theta0=th0, dtheta0=rest, theta_end=the, dtheta_end=rest),
                            pre_sse=pre_sse)
            return self.inner.residual(dd, aux, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub,
                                       n_grade=n_grade)(z[:m])
        return res


@dataclass(frozen=True)
class CentralInputs:
    """z = the k inputs of one hand of D digits (``d`` with a leading digit axis).  ``aux`` = (mu (P,),
    W (P, k), digit weights (D,) 0/1 (which digits' residuals count), llo (P,), lhi (P,)) with P = D x the
    ``digit`` parameterisation's size (6 D J for the single actuator, the hand's log-parameters): the hand's
    digit vectors are ``clip(mu + W z, llo, lhi)`` (z itself is unbounded: the map's output is clipped to the
    bounds instead)."""

    digit: SingleActuator | StrokeActuator | RelativeStrokeActuator | BoundaryInMap = SINGLE

    def residual(self, d, aux, dt, angle_scale, torque_w, *, n, family, n_sub, n_grade):
        mu, W, digit_w, llo, lhi = aux
        D, J = d.theta.shape[0], d.theta.shape[-1]
        p = self.digit.size(J)

        def res_p(x):
            def one(zd, dd, w):
                return self.digit.residual(dd, None, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub,
                                           n_grade=n_grade)(zd) * w
            return jax.vmap(one)(x.reshape(D, p), d, digit_w).ravel()
        return lambda z: res_p(jnp.clip(mu + W @ z, llo, lhi))


@cached_jit(static_argnames=("param", "solver", "n", "family", "n_sub", "n_grade"))
def solve_batch(param: Parameterisation, solver: DeviceSolver, z0, data: FitData, lo, hi, aux, dt, angle_scale,
                torque_w, *, n: int, family: str, n_sub: int, n_grade: int) -> LeastSquaresSolution:
    """Run ``solver`` on ``param``'s residuals for starts ``z0`` (U, S, P) of U units (``data`` with leading
    axis U; ``aux`` per-unit extra data with leading axis U, or None), bounds ``lo``/``hi`` (U, P).  Returns
    the :class:`~handdyn.stage1.solvers.LeastSquaresSolution` fields with leading axes (U, S)."""
    def one_unit(zs, lo_u, hi_u, d, a):
        res = param.residual(d, a, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub, n_grade=n_grade)
        return jax.vmap(lambda z: solver.minimize(res, z, lo_u, hi_u))(zs)
    return jax.vmap(one_unit)(z0, lo, hi, data, aux)


@cached_jit(static_argnames=("param", "n", "family", "n_sub", "n_grade"))
def cost_batch(param: Parameterisation, z, data: FitData, aux, dt, angle_scale, torque_w, *, n: int, family: str,
               n_sub: int, n_grade: int):
    """The least-squares cost 0.5 |r|^2 (inf where not finite) of parameter vectors ``z`` (U, P) (one per unit)
    or (U, C, P) (C candidates per unit): one simulation each.  Returns (U,) or (U, C)."""
    def one(zu, d, a):
        res = param.residual(d, a, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub, n_grade=n_grade)
        f = lambda zz: 0.5 * jnp.sum(res(zz) ** 2)
        c = jax.vmap(f)(zu) if zu.ndim == 2 else f(zu)
        return jnp.where(jnp.isfinite(c), c, jnp.inf)
    return jax.vmap(one)(z, data, aux)


@cached_jit(static_argnames=("param", "n", "family", "n_sub", "n_grade"))
def residual_batch(param: Parameterisation, z, data: FitData, aux, dt, angle_scale, torque_w, *, n: int,
                   family: str, n_sub: int, n_grade: int):
    """Residual vectors (U, m) of one parameter vector per unit ``z`` (U, P) (host solvers)."""
    def one(zu, d, a):
        return param.residual(d, a, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub, n_grade=n_grade)(zu)
    return jax.vmap(one)(z, data, aux)


@cached_jit(static_argnames=("param", "n", "family", "n_sub", "n_grade"))
def jacobian_batch(param: Parameterisation, z, data: FitData, aux, hi, dt, angle_scale, torque_w, *, n: int,
                   family: str, n_sub: int, n_grade: int):
    """Forward-difference Jacobians (U, m, P) of the residuals at ``z`` (U, P) (host solvers; the step goes
    inwards at the upper bounds ``hi`` (U, P))."""
    def one(zu, d, a, h):
        res = param.residual(d, a, dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub, n_grade=n_grade)
        return forward_jacobian(res, zu, res(zu), h)
    return jax.vmap(one)(z, data, aux, hi)


def unit_groups(n_units: int, threads: int) -> list[np.ndarray]:
    """Units of a batch split into ``min(threads, n_units)`` groups of equal size (the last padded with
    repeats of its first unit, so that every group is one compiled shape): indices into the batch."""
    g = max(1, min(int(threads), n_units))
    size = -(-n_units // g)
    out = []
    for a in range(0, n_units, size):
        idx = np.arange(a, min(n_units, a + size))
        out.append(np.concatenate([idx, np.full(size - idx.size, idx[0])]))
    return out


def _unit_batches(z0, data: FitData, lo, hi, aux, threads: int | None):
    """The host-thread groups of units (:func:`unit_groups`) and ``batch(k)``: group k's (z0, data, lo, hi,
    aux) as :func:`solve_batch` takes them (one group: the whole batch as given; several: sliced on the host,
    numpy gathers, since eager JAX indexing compiles per shape)."""
    z0 = np.asarray(z0, float)
    U = z0.shape[0]
    lo, hi = (np.broadcast_to(np.asarray(b, float), (U,) + np.shape(b)[-1:]) for b in (lo, hi))
    groups = unit_groups(U, host_threads() if threads is None else threads)
    if len(groups) == 1:
        return groups, lambda k: (jnp.asarray(z0), data, jnp.asarray(lo), jnp.asarray(hi), aux)
    host = jax.tree_util.tree_map(np.asarray, (data, aux))

    def batch(k):
        idx = groups[k]
        d, a = jax.tree_util.tree_map(lambda x: x[idx], host)
        return z0[idx], d, lo[idx], hi[idx], a
    return groups, batch


def preload_starts(solver: DeviceSolver | HostSolver, param: Parameterisation, z0, data: FitData, lo, hi, aux,
                   dt, angle_scale, torque_w, *, n: int, family: str, n_sub: int, n_grade: int) -> None:
    """Compile (load from the persistent cache) the kernel :func:`run_starts` will call with these arguments,
    without running it (``z0``'s values are not used): e.g. beside the screening of the starts
    (:func:`handdyn.parallel.in_background`).  A host solver's kernels are left to their calls."""
    if not hasattr(solver, "minimize"):
        return
    groups, batch = _unit_batches(z0, data, lo, hi, aux, None)
    solve_batch.preload(param, solver, *batch(0), dt, angle_scale, torque_w, n=n, family=family, n_sub=n_sub,
                        n_grade=n_grade)


def solve_units(param: Parameterisation, solver: DeviceSolver, z0, data: FitData, lo, hi, aux, dt, angle_scale,
                torque_w, *, n: int, family: str, n_sub: int, n_grade: int, threads: int | None = None):
    """:func:`solve_batch` on host arrays, its units split over ``threads`` host threads (default
    :func:`handdyn.parallel.host_threads`; :func:`unit_groups`): (z, cost, n_accepted, J^T J) with leading
    axes (U, S).  One compiled batch runs on one core and XLA releases the GIL, so the groups run side by
    side.  Units never interact: the split changes no result beyond the rounding of the batch's vectorised
    code.  The kernels must not wait on XLA's own thread pool (a LAPACK custom call did, and two of them
    deadlocked: the LM step solves by ``core.chain.solve_spd_rolled``; tested)."""
    release_kernels_if_crowded()
    kw = dict(n=n, family=family, n_sub=n_sub, n_grade=n_grade)
    U = np.shape(z0)[0]
    groups, batch = _unit_batches(z0, data, lo, hi, aux, threads)
    if len(groups) == 1:
        sol = solve_batch(param, solver, *batch(0), dt, angle_scale, torque_w, **kw)
        return tuple(np.asarray(a) for a in sol)
    results: list = [None] * len(groups)

    def work(k):
        sol = solve_batch(param, solver, *batch(k), dt, angle_scale, torque_w, **kw)
        results[k] = [np.asarray(x) for x in sol]

    # the groups side by side on the pooled host threads (an error in one is raised here)
    run_indexed(work, len(groups), len(groups))
    # the groups in order, less the padding repeats at the end of the last
    return tuple(np.concatenate([r[i] for r in results], axis=0)[:U] for i in range(4))


def run_starts(solver: DeviceSolver | HostSolver, param: Parameterisation, z0, data: FitData, lo, hi, aux, dt,
               angle_scale, torque_w, *, n: int, family: str, n_sub: int, n_grade: int) -> StartsResult:
    """Solve ``param``'s problem from starts ``z0`` (U, S, P) of U units (bounds ``lo``/``hi`` (U, P), ``aux``
    per-unit data or None) with any solver: a device solver (``minimize``) as compiled batches over
    units and starts (:func:`solve_units`), a host solver (``minimize_host``) start by start over one
    unit's compiled residual and Jacobian.  This is the one place that knows the two kinds apart."""
    kw = dict(n=n, family=family, n_sub=n_sub, n_grade=n_grade)
    z0 = np.asarray(z0, float)
    U, S, P = z0.shape
    if hasattr(solver, "minimize"):
        z, cost, nacc, jtj = solve_units(param, solver, z0, data, lo, hi, aux, dt, angle_scale, torque_w,
                                         **kw)
        it = int(solver.iterations)
        evals = np.full((U, S), solver.evaluations_per_start(P))
        msg = [[f"{it} Levenberg-Marquardt iterations, {int(a)} steps accepted" for a in row] for row in nacc]
        # a fixed iteration count is the LM's own rule: it has converged unless its cost is not finite
        code = np.where(np.isfinite(cost), FitStatus.CONVERGED, FitStatus.NON_FINITE).astype(int)
        return StartsResult(z, cost, jtj, evals, np.full((U, S), it + 1), np.full((U, S), it), msg, code)
    lo_h, hi_h = np.broadcast_to(np.asarray(lo, float), (U, P)), np.broadcast_to(np.asarray(hi, float), (U, P))
    # each unit's data (a leading axis of 1: one compiled kernel serves every unit), sliced once, not per call
    units = [jax.tree_util.tree_map(lambda a: a[u:u + 1], (data, aux, jnp.asarray(hi_h))) for u in range(U)]

    def residuals(u, x):
        d, a, _ = units[u]
        return residual_batch(param, jnp.asarray(x)[None], d, a, dt, angle_scale, torque_w, **kw)[0]

    def jacobians(u, x):
        d, a, h = units[u]
        return jacobian_batch(param, jnp.asarray(x)[None], d, a, h, dt, angle_scale, torque_w, **kw)[0]
    parts = [solver.minimize_host(residuals, jacobians, z0[:, s], lo_h, hi_h) for s in range(S)]
    st = lambda f: np.concatenate([getattr(p, f) for p in parts], axis=1)
    msg = [[p.message[u][0] for p in parts] for u in range(U)]
    # evaluations: each Jacobian is P forward differences and its point
    evals = st("n_evaluations") + st("n_jacobians") * (P + 1)
    return StartsResult(st("z"), st("cost"), st("jtj"), evals, st("n_jacobians"), st("n_iterations"), msg,
                        st("code"))
