"""Rigid-body dynamics of a serial chain of revolute joints with arbitrary axes in 3-D (issue 19, item 2).

The generalisation of the planar 3-segment kernel of :mod:`handdyn.core.planar`: any number ``n`` of
revolute joints, each with its own position, axis (offset and non-intersecting axes allowed) and optional
fixed rotation of the segment frame, each segment with a full 3x3 inertia tensor, optional uniform gravity.
:mod:`handdyn.core.dynamics` dispatches to this module for every chain given as a :class:`SerialChain` (and
to the closed form for a :class:`~handdyn.core.planar.ChainParams`); :func:`planar_chain` builds the chain of
today's planar digit, and the tests hold the two paths equal so that the closed form can stay as an
optimisation.

Model (one chain; every field may carry leading batch axes, which broadcast against those of the state).
Frames: the base frame (the frame of "segment -1") and the frame ``F_k`` of segment ``k``, the body moved by
joint ``k``.  With ``R_k`` (rotation base <- ``F_k``) and ``p_k`` (origin of ``F_k`` in base coordinates),
``R_{-1} = 1`` and ``p_{-1} = 0``::

    p_k = p_{k-1} + R_{k-1} origin_k
    R_k = R_{k-1} Rot(axis_k, q_k) rotation_k

so joint ``k`` sits at ``origin_k`` (parent coordinates) and turns segment ``k`` by ``q_k`` (right-hand rule)
about ``axis_k`` (a unit vector in the parent frame) through that point; at ``q_k = 0`` the segment frame is
the parent frame translated to ``origin_k`` and turned by the fixed ``rotation_k`` (default identity; the
joint frame of a URDF ``<origin rpy>`` or of an MJCF ``<body quat>``).  ``com_k`` and ``inertia_k`` (about
the COM) are in ``F_k``.

Sign convention of the equation of motion (the usual robotics one)::

    M(q) q_dd + b(q, q_d) = tau,      b = C(q, q_d) q_d + g(q)

``b`` is :func:`bias_forces`: the velocity-product (Coriolis and centrifugal) terms plus the generalized
gravity force ``g(q) = dU/dq``.  The planar kernel writes the same equation as ``M q_dd = V + tau``; without
gravity, ``V = -b``.

Algorithms (R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008): spatial vectors (ch. 2),
written as pairs (angular, linear) of 3-vectors; the recursive Newton-Euler algorithm (RNEA, section 5.3)
for inverse dynamics and the bias forces, with gravity as a fictitious acceleration ``-g`` of the base
(ibid.); the composite-rigid-body algorithm (CRBA, ch. 6) for the mass matrix.  Every spatial quantity is
expressed in base coordinates about the base origin (the recurrences hold in any coordinates).  There a
joint's motion subspace ``S_k`` is a fixed vector of its segment, the transforms between neighbouring bodies
are the identity, and the two passes become prefix sums (velocities, accelerations) and suffix sums
(transmitted forces, composite inertias) over the joints.

Implementation: the kinematics and the segments' spatial inertias run joint after joint in one
``lax.scan`` (inside it a 3-vector is a tuple of three arrays of the batch shape, so all work is elementwise
over the batch); the velocities, accelerations, body forces, the suffix sums and the CRBA products are then
elementwise over (joint, batch) arrays with prefix and suffix sums along the joint axis, and the solve is an
unrolled Cholesky factorisation.  Why not a Python loop over the joints (everything unrolled, about 2x
faster on the forward path): XLA on CPU then fused the whole chain into a few huge kernels whose compilation
took 4-40 s (forward dynamics, its gradient, nested derivatives) and whose derivatives ran pathologically
slowly (a Lagrangian identity on 40 states: over a minute, against milliseconds now).  See
``benchmarks/bench_chain_dynamics.py`` for the cost against the closed form.

All public functions are pure, float64, and broadcast over leading axes.  Given JAX arrays or tracers
they are jitted (one compilation per input shape); given only numpy arrays they compute in numpy with the
same code (the joint loop a plain Python loop instead of ``lax.scan``) and return numpy, without importing
JAX -- what ``handdyn inverse`` and the 3-D views need (issue 22).  In both cases the trailing axis of
``q``, ``dq``, ``ddq`` and ``tau`` is the joint, and the chain's fields have leading axes that broadcast
against those of the state (e.g. states (time, digit, n) against a chain of (digit, n, ...)).  They compose
with jit, vmap and grad (forward and reverse mode).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, NamedTuple, Optional

import numpy as np

from handdyn.core.planar import ChainParams, array_namespace

if TYPE_CHECKING:
    from jax import Array
    from jax.typing import ArrayLike
else:
    Array = ArrayLike = Any


class SerialChain(NamedTuple):
    """A serial chain of ``n`` revolute joints (a JAX pytree; SI units; leading batch axes allowed).

    Joint ``k`` (parent: segment ``k - 1``, or the base for ``k = 0``) and segment ``k`` (the body after it):

    ``origin``   (..., n, 3) m: position of joint ``k`` in the parent segment's frame.
    ``axis``     (..., n, 3): unit vector of the joint axis in the parent segment's frame (normalised when
                 used, so a non-unit vector means its direction).
    ``mass``     (..., n) kg: mass of segment ``k``.
    ``com``      (..., n, 3) m: its centre of mass in its own frame.
    ``inertia``  (..., n, 3, 3) kg m^2: its inertia tensor about the COM in its own frame (symmetric).
    ``rotation`` (..., n, 3, 3) or None: fixed rotation of segment ``k``'s frame relative to the parent's at
                 ``q_k = 0`` (columns: the segment's axes in parent coordinates); None means identity.
    ``gravity``  (..., 3) m/s^2 or None: the gravitational acceleration in base coordinates, a constant of the
                 model as in Pinocchio's ``Model.gravity`` and MuJoCo's ``opt.gravity``; None means none
                 (the seed's and the source's case).  Every function below uses it when it is not given a
                 ``gravity`` argument of its own, so a forward simulation of this chain falls under it.
    ``passive``  (..., n, 4) or None: the passive joint moment of each joint, a cubic in its angle,
                 ``tau_p(q) = ((a q + b) q + c) q + d`` (N m, q in rad; columns a, b, c, d), the moment the
                 joint's passive tissue applies to segment ``k``; None means none (the source's Stage I).
                 Like MuJoCo's joint springs (``qfrc_passive``) it is part of the model: the equation of
                 motion is ``M q_dd + b = tau + tau_p``, :func:`inverse_dynamics` returns the torque the
                 actuators must supply besides it (MuJoCo's ``mj_inverse`` convention) and a forward
                 simulation falls under it (:func:`passive_moments`).
    """

    origin: Array
    axis: Array
    mass: Array
    com: Array
    inertia: Array
    rotation: Optional[Array] = None
    gravity: Optional[Array] = None
    passive: Optional[Array] = None


class SegmentPoses(NamedTuple):
    """Poses of the segment frames in base coordinates."""

    rotation: Array  # (..., n, 3, 3): base <- segment rotation (columns: the segment's axes)
    position: Array  # (..., n, 3) m: origin of the segment frame (= the position of its joint)


# ------------------------------------------------------------------------------------- small vector algebra
# A 3-vector is a tuple of three arrays (its components, each of the batch shape), a 3x3 matrix a tuple of
# three row vectors: every operation is elementwise over the batch.  With (..., 3) and (..., 3, 3) arrays
# instead, the same code ran about 10-20x slower on CPU (tiny trailing axes do not vectorise).

Vec = tuple
Mat = tuple


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(s, a: Vec) -> Vec:
    return (s * a[0], s * a[1], s * a[2])


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec, b: Vec):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _matvec(m: Mat, v: Vec) -> Vec:
    return (_dot(m[0], v), _dot(m[1], v), _dot(m[2], v))


def _matmul(a: Mat, b: Mat) -> Mat:
    cols = tuple(tuple(b[j][i] for j in range(3)) for i in range(3))
    return tuple(tuple(_dot(row, col) for col in cols) for row in a)


def _rodrigues(u: Vec, s, c) -> Mat:
    """Rotation by the angle of sine ``s`` and cosine ``c`` about the unit vector ``u``:
    c 1 + (1 - c) u u^T + s [u]x."""
    t = 1.0 - c
    x, y, z = u
    return ((c + t * x * x, t * x * y - s * z, t * x * z + s * y),
            (t * y * x + s * z, c + t * y * y, t * y * z - s * x),
            (t * z * x - s * y, t * z * y + s * x, c + t * z * z))


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the entries kept of a symmetric 3x3 matrix


def _symmetric(upper: tuple) -> Mat:
    """The 3x3 matrix of the six entries ``upper`` (in ``_UPPER`` order)."""
    e = dict(zip(_UPPER, upper))
    return tuple(tuple(e[min(i, j), max(i, j)] for j in range(3)) for i in range(3))


# ------------------------------------------------------------------------------------------- forward pass

def _float(x, xp) -> Array:
    return xp.asarray(x, dtype=xp.float64)


def _per_joint(x, trailing: int, n: int, name: str, xp) -> Array:
    """``x`` (..., n, *comp) with ``trailing`` component axes, as (n, ..., *comp): the joint axis first."""
    x = _float(x, xp)
    if x.ndim < trailing + 1 or x.shape[x.ndim - trailing - 1] != n:
        raise ValueError(f"{name} has shape {x.shape}; expected (..., {n}{', 3' * trailing})")
    return xp.moveaxis(x, x.ndim - trailing - 1, 0)


def tree_map(f, *trees):
    """``f`` of the corresponding arrays of one or more identically nested trees of dicts, tuples and
    NamedTuples (a chain, the passes' carries), in numpy or JAX alike without importing JAX.  A NamedTuple
    keeps its type and its None fields (a chain's absent rotation); ``f`` sees only arrays."""
    first = trees[0]
    if first is None:
        return None
    if isinstance(first, dict):
        return {k: tree_map(f, *(t[k] for t in trees)) for k in first}
    if isinstance(first, tuple):
        items = [tree_map(f, *parts) for parts in zip(*trees)]
        return type(first)(*items) if hasattr(first, "_fields") else tuple(items)
    return f(*trees)


def _scan(xp, body, carry, xs: dict, n: int):
    """``lax.scan`` over the leading (joint) axis of the nest ``xs``: under JAX the scan itself (why not an
    unrolled loop: see the module docstring), in numpy the plain loop."""
    if xp is np:
        ys = []
        for k in range(n):
            carry, y = body(carry, tree_map(lambda a: a[k], xs))
            ys.append(y)
        return carry, tree_map(lambda *a: np.stack(a), *ys)
    import jax

    return jax.lax.scan(body, carry, xs)


def _components(x: Array, trailing: int):
    """Split the trailing component axes of (n, ..., *comp) into nested tuples of (n, ...) arrays."""
    if trailing == 0:
        return x
    return tuple(_components(x[..., i, :] if trailing == 2 else x[..., i], trailing - 1)
                 for i in range(3))


class _Pass(NamedTuple):
    """Per-joint results of the forward pass, each (n, *batch) (tuples: vector components)."""

    rotation: Optional[Mat]  # R_k
    position: Optional[Vec]  # p_k, m
    s_ang: Vec               # joint axis in base coordinates (angular part of S_k)
    s_lin: Vec               # p_k x axis, m (linear part of S_k about the base origin)
    mass: Array              # m_k, kg
    h: Vec                   # first moment m_k c_k, kg m (c_k: the COM in base coordinates)
    ibar: tuple              # rotational inertia about the base origin, kg m^2 (six entries, _UPPER)
    kinetic: Optional[Array]  # v_k . I_k v_k (twice the segment's kinetic energy), J
    force_ang: Optional[Vec]  # body force f_k = I_k a_k + v_k x* I_k v_k: moment about the base origin, N m
    force_lin: Optional[Vec]  # and force, N


def _forward_pass(xp, q, chain: SerialChain, dq=None, ddq=None, gravity=None, *, poses: bool = False,
                  forces: bool = False, base=None) -> tuple[_Pass, tuple]:
    """The RNEA's forward pass (Featherstone section 5.3) over the joints, in base coordinates.

    Velocities and kinetic energies need ``dq``; body forces (``forces``) also use ``ddq`` (None: zero) and
    ``gravity`` (None: the chain's own, :attr:`SerialChain.gravity`).  ``base``: the base's motion (angular velocity (..., 3) rad/s, angular
    acceleration rad/s^2, linear acceleration of its origin m/s^2, in base coordinates; None: fixed).
    Returns the per-joint results, each (n, *batch), and the batch shape (the broadcast of the leading axes of
    all inputs).  ``xp``: the array namespace (numpy or jax.numpy) it computes in.
    """
    q = _float(q, xp)
    n = q.shape[-1]
    if gravity is None:
        gravity = chain.gravity
    # sin and cos of the angles and the unit axes are computed before the scan so that they are computed
    # once: XLA on CPU duplicates an operation into every fused consumer of it, and the joint's dozens of
    # outputs made it evaluate each sine and cosine dozens of times (most of the run time)
    angle = xp.moveaxis(q, -1, 0)
    axis = _per_joint(chain.axis, 1, n, "axis", xp)
    xs = {"sin": xp.sin(angle), "cos": xp.cos(angle),
          "axis": axis / xp.linalg.norm(axis, axis=-1, keepdims=True),
          "origin": _per_joint(chain.origin, 1, n, "origin", xp),
          "mass": _per_joint(chain.mass, 0, n, "mass", xp), "com": _per_joint(chain.com, 1, n, "com", xp),
          "inertia": _per_joint(chain.inertia, 2, n, "inertia", xp)}
    if chain.rotation is not None:
        xs["rotation"] = _per_joint(chain.rotation, 2, n, "rotation", xp)
    comp = {"origin": 1, "axis": 1, "com": 1, "inertia": 2, "rotation": 2}
    shapes = [x.shape[1:x.ndim - comp.get(k, 0)] for k, x in xs.items()]
    rates = {k: _per_joint(r, 0, n, k, xp) for k, r in (("dq", dq), ("ddq", ddq)) if r is not None}
    shapes += [r.shape[1:] for r in rates.values()]
    g = None if gravity is None else _float(gravity, xp)
    if g is not None:
        shapes.append(g.shape[:-1])
    if base is not None:
        base = tuple(_float(b, xp) for b in base)
        shapes += [b.shape[:-1] for b in base]
    batch = np.broadcast_shapes(*shapes)
    xs = {k: _components(x, comp.get(k, 0)) for k, x in xs.items()}

    # the rates with their batch axes aligned against the scan's (n, *batch) outputs
    rates = {k: r.reshape((n,) + (1,) * (len(batch) - (r.ndim - 1)) + r.shape[1:]) for k, r in rates.items()}
    zero, one = xp.zeros(batch), xp.ones(batch)
    carry0 = (((one, zero, zero), (zero, one, zero), (zero, zero, one)), (zero, zero, zero))

    def joint(carry, x):
        r_prev, p_prev = carry
        # kinematics: R_{k-1} Rot(a, q) = Rot(R_{k-1} a, q) R_{k-1}
        s_ang = _matvec(r_prev, x["axis"])
        p = _add(p_prev, _matvec(r_prev, x["origin"]))
        r = _matmul(_rodrigues(s_ang, x["sin"], x["cos"]), r_prev)
        if "rotation" in x:
            r = _matmul(r, x["rotation"])
        s_lin = _cross(p, s_ang)
        # spatial inertia about the base origin: mass, first moment h = m c, and
        # Ibar = R I_c R^T + m (|c|^2 1 - c c^T) (parallel axes), of which the upper triangle
        m = x["mass"]
        c = _add(p, _matvec(r, x["com"]))
        ri = _matmul(r, x["inertia"])
        cc = _dot(c, c)
        ibar = tuple(_dot(ri[i], r[j]) + m * ((cc if i == j else 0.0) - c[i] * c[j]) for i, j in _UPPER)
        h = _scale(m, c)
        out = {"s_ang": s_ang, "s_lin": s_lin, "mass": m, "h": h, "ibar": ibar}
        if poses:
            out.update(rotation=r, position=p)
        # every per-joint output has the batch shape (a scan output must not change shape)
        return (r, p), tree_map(lambda y: xp.broadcast_to(y, batch), out)

    _, ys = _scan(xp, joint, carry0, xs, n)
    out = dict(rotation=None, position=None, kinetic=None, force_ang=None, force_lin=None)
    out.update(ys)
    s_ang, s_lin, m, h, ibar = (ys[k] for k in ("s_ang", "s_lin", "mass", "h", "ibar"))
    # the dynamics, vectorised over (joint, batch): the forward recursions are prefix sums
    if dq is not None:
        qd = rates["dq"]
        # v_k = v_{k-1} + S_k dq_k, and I_k v_k (moment, force)
        dw, dv = _scale(qd, s_ang), _scale(qd, s_lin)
        w, v = _prefix(dw, xp), _prefix(dv, xp)
        if base is not None:
            # a moving base: its spatial velocity (omega, 0) starts the recursion.  The linear part is 0 by
            # choosing, at each instant, the inertial frame in which the base origin is at rest (forces do not
            # depend on a uniform velocity), so the spatial acceleration's linear part is the origin's
            # classical acceleration
            w = tuple(wi + base[0][..., i] for i, wi in enumerate(w))
        inertia = _symmetric(ibar)
        hn = _add(_matvec(inertia, w), _cross(h, v))
        hf = _add(_scale(m, v), _cross(w, h))
        out["kinetic"] = _dot(w, hn) + _dot(v, hf)
        if forces:
            # a_k = a_{k-1} + S_k ddq_k + v_k x S_k dq_k, a_{-1} = (0, -g): S_k is fixed in segment k, so
            # its rate is v_k x S_k, with (w, v) x (s, t) = (w x s, w x t + v x s)
            da, dl = _cross(w, dw), _add(_cross(w, dv), _cross(v, dw))
            if ddq is not None:
                qdd = rates["ddq"]
                da, dl = _add(da, _scale(qdd, s_ang)), _add(dl, _scale(qdd, s_lin))
            alpha, acc = _prefix(da, xp), _prefix(dl, xp)
            if base is not None:
                alpha = tuple(a + base[1][..., i] for i, a in enumerate(alpha))
                acc = tuple(a + base[2][..., i] for i, a in enumerate(acc))
            if g is not None:  # gravity as an acceleration -g of the base (Featherstone section 5.3)
                acc = tuple(a - g[..., i] for i, a in enumerate(acc))
            # f_k = I_k a_k + v_k x* I_k v_k, with (w, v) x* (n, f) = (w x n + v x f, w x f)
            fn = _add(_matvec(inertia, alpha), _cross(h, acc))
            ff = _add(_scale(m, acc), _cross(alpha, h))
            out["force_ang"] = _add(_add(fn, _cross(w, hn)), _cross(v, hf))
            out["force_lin"] = _add(ff, _cross(w, hf))
    return _Pass(**out), batch


def _prefix(x, xp):
    """sum_{j <= k} x_j over the joint axis (the forward recursions of velocity and acceleration)."""
    if xp is np:
        return tree_map(lambda y: np.cumsum(y, axis=0), x)
    import jax

    return tree_map(lambda y: jax.lax.cumsum(y, axis=0), x)


def _suffix(x, xp):
    """sum_{j >= k} x_j over the joint axis (the backward pass: joint k carries all that lies beyond it)."""
    if xp is np:
        return tree_map(lambda y: np.flip(np.cumsum(np.flip(y, axis=0), axis=0), axis=0), x)
    import jax

    return tree_map(lambda y: jax.lax.cumsum(y, axis=0, reverse=True), x)


def _joint_torques(fp: _Pass, xp) -> Array:
    """tau_k = S_k . (sum_{j >= k} f_j), (n, *batch) (the RNEA's backward pass)."""
    return _dot(fp.s_ang, _suffix(fp.force_ang, xp)) + _dot(fp.s_lin, _suffix(fp.force_lin, xp))


def _last_axis(x: Array, xp) -> Array:
    """(n, ...) -> (..., n)."""
    return xp.moveaxis(x, 0, -1)


def _numpy_or_jit(fn):
    """The public form of a kernel ``fn(xp, *args)``: evaluated in numpy when no argument is a JAX array
    (numpy in, numpy out: a command that only needs inverse dynamics or kinematics, such as ``handdyn
    inverse``, then never imports JAX nor loads a compiled kernel), else jitted (one compilation per input
    shape), so it composes with jit, vmap and grad as before.  The same code computes both; the two agree to
    rounding (tests/test_chain_dynamics.py)."""
    jitted = None

    @functools.wraps(fn)
    def call(*args, **kwargs):
        nonlocal jitted
        if array_namespace(*args, *kwargs.values()) is np:
            return fn(np, *args, **kwargs)
        if jitted is None:
            import jax
            import jax.numpy as jnp

            jitted = jax.jit(functools.partial(fn, jnp))
        return jitted(*args, **kwargs)

    return call


def cubic_moment(q, coeffs, xp=None):
    """The cubic passive moment ``((a q + b) q + c) q + d`` (N m) of angles ``q`` (rad, (...)) with
    coefficients ``coeffs`` (..., 4) (a, b, c, d in N m/rad^3, N m/rad^2, N m/rad, N m), broadcast: the one
    definition of the passive moment-angle curve that Stage I (:attr:`SerialChain.passive`) and Stage II
    (:func:`handdyn.stage2.tendons.passive_torque`) evaluate."""
    xp = xp or array_namespace(q, coeffs)
    c = xp.asarray(coeffs)
    return ((c[..., 0] * q + c[..., 1]) * q + c[..., 2]) * q + c[..., 3]


def cubic_stiffness(q, coeffs, xp=None):
    """d(:func:`cubic_moment`)/dq = 3 a q^2 + 2 b q + c (N m/rad), shapes as there."""
    xp = xp or array_namespace(q, coeffs)
    c = xp.asarray(coeffs)
    return (3.0 * c[..., 0] * q + 2.0 * c[..., 1]) * q + c[..., 2]


def _passive(xp, q, chain: SerialChain):
    """The chain's passive joint moments (..., n) N m at ``q`` in the namespace ``xp``, or None."""
    return None if chain.passive is None else cubic_moment(_float(q, xp), chain.passive, xp)


def passive_moments(q: ArrayLike, chain: SerialChain):
    """The chain's passive joint moments ``tau_p(q)`` (N m, (..., n); :attr:`SerialChain.passive`) at
    angles ``q`` (rad, (..., n)), or None when the chain has none.  numpy in, numpy out; JAX in, JAX out."""
    return None if chain.passive is None else _passive(array_namespace(q, chain.passive), q, chain)


def passive_stiffness(q: ArrayLike, chain: SerialChain):
    """d tau_p / dq of each joint (N m/rad, (..., n)): the diagonal of the passive moments' Jacobian (each
    joint's moment depends on its own angle only), or None when the chain has none."""
    if chain.passive is None:
        return None
    xp = array_namespace(q, chain.passive)
    return cubic_stiffness(_float(q, xp), chain.passive, xp)


def _minus_passive(xp, tau, q, chain: SerialChain):
    """``tau`` (..., n) less the chain's passive moments (unchanged without them)."""
    tp = _passive(xp, q, chain)
    return tau if tp is None else tau - tp


# ----------------------------------------------------------------------------------------- public functions

@_numpy_or_jit
def forward_kinematics(xp, q: ArrayLike, chain: SerialChain) -> SegmentPoses:
    """Poses of the ``n`` segment frames in base coordinates from joint angles ``q`` (rad, (..., n)).

    Returns :class:`SegmentPoses` with rotations (..., n, 3, 3) and origins (..., n, 3) in m; the origin of
    segment ``k``'s frame is the position of joint ``k``.
    """
    fp, batch = _forward_pass(xp, q, chain, poses=True)
    rot = xp.stack([c for row in fp.rotation for c in row], axis=-1)       # (n, ..., 9)
    rot = xp.moveaxis(rot.reshape(rot.shape[:-1] + (3, 3)), 0, -3)
    return SegmentPoses(rot, xp.moveaxis(xp.stack(fp.position, axis=-1), 0, -2))


@_numpy_or_jit
def inverse_dynamics(xp, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, chain: SerialChain,
                     gravity: Optional[ArrayLike] = None, base=None) -> Array:
    """Joint torques tau = M(q) ddq + C(q, dq) dq + g(q) (N m, (..., n)) by the RNEA.

    ``q`` (rad), ``dq`` (rad/s), ``ddq`` (rad/s^2), each (..., n); ``gravity`` (m/s^2, (..., 3)) is the
    gravitational acceleration in base coordinates (e.g. (0, 0, -9.81)); None means the chain's own
    (:attr:`SerialChain.gravity`, itself None for none).  With passive moments (:attr:`SerialChain.passive`)
    the result is the torque besides them, ``M ddq + C dq + g - tau_p``.  ``base``:
    the base's motion as (angular velocity rad/s, angular acceleration rad/s^2, linear acceleration of the
    base origin m/s^2), each (..., 3) in base coordinates; None: a fixed base.
    """
    fp, _ = _forward_pass(xp, q, chain, dq, ddq, gravity, forces=True, base=base)
    return _minus_passive(xp, _last_axis(_joint_torques(fp, xp), xp), q, chain)


@_numpy_or_jit
def bias_forces(xp, q: ArrayLike, dq: ArrayLike, chain: SerialChain, gravity: Optional[ArrayLike] = None) -> Array:
    """Bias forces b(q, dq) = C(q, dq) dq + g(q) (N m, (..., n)): the torques that hold ``ddq = 0``.

    ``q`` (rad), ``dq`` (rad/s), ``gravity`` as :func:`inverse_dynamics`.  In the source convention of
    :mod:`handdyn.core.dynamics` (``M q_dd = V + tau``), ``V = -b`` (with no gravity, as there).  With
    passive moments (:attr:`SerialChain.passive`) ``b`` is less them: ``b = C dq + g - tau_p``.
    """
    fp, _ = _forward_pass(xp, q, chain, dq, None, gravity, forces=True)
    return _minus_passive(xp, _last_axis(_joint_torques(fp, xp), xp), q, chain)


@_numpy_or_jit
def mass_matrix_and_bias_forces(xp, q: ArrayLike, dq: ArrayLike, chain: SerialChain,
                                gravity: Optional[ArrayLike] = None) -> tuple[Array, Array]:
    """:func:`mass_matrix` (kg m^2, (..., n, n)) and :func:`bias_forces` (N m, (..., n)) from one forward
    pass: what a forward simulation needs at every stage (the kinematics, the most expensive part, is
    shared).  ``q`` (rad), ``dq`` (rad/s), ``gravity`` as :func:`inverse_dynamics`."""
    fp, _ = _forward_pass(xp, q, chain, dq, None, gravity, forces=True)
    b = _joint_torques(fp, xp)
    return (xp.moveaxis(_crba(fp, b.shape[1:], xp), (0, 1), (-2, -1)),
            _minus_passive(xp, _last_axis(b, xp), q, chain))


def _crba(fp: _Pass, batch: tuple, xp) -> Array:
    """M as an (n, n, *batch) array by the CRBA: H_ij = S_i . (I^c_j S_j) for i <= j, the composite inertia
    I^c_j of segments j..n-1 being, in common base coordinates, the plain sum of their inertias."""
    mass, h, ibar = _suffix((fp.mass, fp.h, fp.ibar), xp)
    s_ang, s_lin = fp.s_ang, fp.s_lin
    f_ang = _add(_matvec(_symmetric(ibar), s_ang), _cross(h, s_lin))       # F_j = I^c_j S_j
    f_lin = _add(_scale(mass, s_lin), _cross(s_ang, h))
    g = sum(s[:, None] * f[None, :] for s, f in zip(s_ang + s_lin, f_ang + f_lin))   # G_ij = S_i . F_j
    n = g.shape[0]
    upper = (np.arange(n)[:, None] <= np.arange(n)[None, :]).reshape((n, n) + (1,) * len(batch))
    return xp.where(upper, g, xp.swapaxes(g, 0, 1))  # i <= j from the CRBA, the rest by symmetry (exact)


@_numpy_or_jit
def mass_matrix(xp, q: ArrayLike, chain: SerialChain) -> Array:
    """Joint-space mass matrix M(q) (kg m^2, (..., n, n)), symmetric positive definite, by the CRBA
    (Featherstone ch. 6).  ``q`` in rad, (..., n)."""
    fp, batch = _forward_pass(xp, q, chain)
    return xp.moveaxis(_crba(fp, batch, xp), (0, 1), (-2, -1))


def _cholesky_solve(m: Array, rhs: Array, xp) -> Array:
    """Solve the SPD systems m x = rhs, m (n, n, ...) and rhs (n, ...), by an unrolled Cholesky
    factorisation: elementwise over the batch (a batched LAPACK-style call on many tiny matrices is slow on
    CPU, see ``dynamics.solve3``), one division per column."""
    n = rhs.shape[0]
    low = [[None] * n for _ in range(n)]
    inv = [None] * n
    for j in range(n):
        d = m[j, j]
        for k in range(j):
            d = d - low[j][k] ** 2
        low[j][j] = xp.sqrt(d)
        inv[j] = 1.0 / low[j][j]
        for i in range(j + 1, n):
            s = m[i, j]
            for k in range(j):
                s = s - low[i][k] * low[j][k]
            low[i][j] = s * inv[j]
    y = [None] * n
    for i in range(n):  # L y = rhs
        s = rhs[i]
        for k in range(i):
            s = s - low[i][k] * y[k]
        y[i] = s * inv[i]
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        s = y[i]
        for k in range(i + 1, n):
            s = s - low[k][i] * x[k]
        x[i] = s * inv[i]
    return xp.stack(x)


def solve_spd(m: ArrayLike, rhs: ArrayLike) -> Array:
    """Solve the symmetric positive definite systems ``m x = rhs`` (``m`` (..., n, n), ``rhs`` (..., n),
    leading axes broadcast) by an unrolled Cholesky factorisation, elementwise over the batch (see
    ``_cholesky_solve``): the n x n solve of a mass matrix of any size.  numpy in, numpy out; JAX arrays or
    tracers in, JAX out."""
    xp = array_namespace(m, rhs)
    m, rhs = _float(m, xp), _float(rhs, xp)
    batch = np.broadcast_shapes(m.shape[:-2], rhs.shape[:-1])
    m = xp.moveaxis(xp.broadcast_to(m, batch + m.shape[-2:]), (-2, -1), (0, 1))
    rhs = xp.moveaxis(xp.broadcast_to(rhs, batch + rhs.shape[-1:]), -1, 0)
    return _last_axis(_cholesky_solve(m, rhs, xp), xp)


def solve_spd_rolled(m, rhs):
    """Solve the symmetric positive definite systems ``m x = rhs`` (``m`` (..., n, n), ``rhs`` (..., n), JAX
    arrays or tracers) by a Cholesky factorisation written as three ``lax.fori_loop`` over the columns
    (factor, forward and back substitution): code of constant size, whatever ``n``.

    Why beside :func:`solve_spd`: the unrolled factorisation there is the fast one for a mass matrix
    (n <= 6), but its code grows as n^3, and inside Stage I's Levenberg-Marquardt step (n up to the 60-odd
    parameters of a sub-movement fit) it blew up XLA's compilation (a test worker reached 18 GB).  LAPACK's
    batched LU (``jnp.linalg.solve``) is a custom call that waits on XLA's own thread pool, so kernels with it
    must not run on several host threads at once (they deadlocked); this one is plain XLA code."""
    import jax
    import jax.numpy as jnp

    m = jnp.asarray(m, dtype=jnp.float64)
    rhs = jnp.asarray(rhs, dtype=jnp.float64)
    n = m.shape[-1]
    rows = jnp.arange(n)

    def factor(j, low):
        # column j of L: (m[:, j] - L L[j, :]^T) / L[j, j]; L's columns >= j are still zero
        col = m[..., :, j] - jnp.einsum("...ik,...k->...i", low, low[..., j, :])
        d = jnp.sqrt(col[..., j])
        return low.at[..., :, j].set(jnp.where(rows >= j, col / d[..., None], 0.0))

    low = jax.lax.fori_loop(0, n, factor, jnp.zeros(jnp.broadcast_shapes(m.shape, rhs.shape[:-1] + (n, n)), m.dtype))
    diag = jnp.diagonal(low, axis1=-2, axis2=-1)

    def forward(i, y):  # L y = rhs (y's entries >= i still zero)
        return y.at[..., i].set((rhs[..., i] - jnp.sum(low[..., i, :] * y, -1)) / diag[..., i])

    def back(t, x):  # L^T x = y (x's entries <= i still zero)
        i = n - 1 - t
        return x.at[..., i].set((y[..., i] - jnp.sum(low[..., :, i] * x, -1)) / diag[..., i])

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros(diag.shape, m.dtype))
    return jax.lax.fori_loop(0, n, back, jnp.zeros(diag.shape, m.dtype))


@_numpy_or_jit
def forward_dynamics(xp, q: ArrayLike, dq: ArrayLike, tau: ArrayLike, chain: SerialChain,
                     gravity: Optional[ArrayLike] = None) -> Array:
    """Joint accelerations ddq = M(q)^-1 (tau + tau_p(q) - b(q, dq)) (rad/s^2, (..., n)), ``tau_p`` the
    chain's passive moments (none: 0).

    ``q`` (rad), ``dq`` (rad/s), ``tau`` (N m), each (..., n); ``gravity`` as :func:`inverse_dynamics`.
    M from the CRBA and b from the RNEA (one forward pass for both), solved by Cholesky factorisation.
    """
    fp, batch = _forward_pass(xp, q, chain, dq, None, gravity, forces=True)
    rhs = xp.moveaxis(_float(tau, xp), -1, 0) - _joint_torques(fp, xp)
    tp = _passive(xp, q, chain)
    if tp is not None:
        rhs = rhs + xp.moveaxis(tp, -1, 0)
    return _last_axis(_cholesky_solve(_crba(fp, rhs.shape[1:], xp), rhs, xp), xp)


@_numpy_or_jit
def kinetic_energy(xp, q: ArrayLike, dq: ArrayLike, chain: SerialChain) -> Array:
    """Kinetic energy T = 1/2 dq^T M(q) dq (J, (...)) from ``q`` (rad) and ``dq`` (rad/s), each (..., n).

    Summed over the segments as 1/2 v_k . I_k v_k with their spatial velocities v_k, without forming M.
    """
    fp, _ = _forward_pass(xp, q, chain, dq)
    return 0.5 * xp.sum(fp.kinetic, axis=0)


@_numpy_or_jit
def potential_energy(xp, q: ArrayLike, chain: SerialChain, gravity: Optional[ArrayLike] = None) -> Array:
    """Gravitational potential energy U = -sum_k m_k gravity . c_k (J, (...)), zero at the base origin.

    ``q`` in rad, (..., n); ``gravity`` (m/s^2, (..., 3)) in base coordinates, None meaning the chain's own
    (none: U = 0).  Its gradient in ``q`` is the gravity part g(q) of :func:`bias_forces`.
    """
    if gravity is None:
        gravity = chain.gravity
    fp, batch = _forward_pass(xp, q, chain, gravity=gravity)
    if gravity is None:
        return xp.zeros(batch)
    g = _float(gravity, xp)
    return -xp.sum(_dot(fp.h, tuple(g[..., i] for i in range(3))), axis=0)


# ------------------------------------------------------------------------------------------------ builders

def planar_chain(params: ChainParams, longitudinal_fraction: float = 0.1) -> SerialChain:
    """The :class:`SerialChain` of the planar 3-segment digit of :mod:`handdyn.core.dynamics`.

    ``params`` (any leading axes, trailing axis 3: segment) gives lengths (m), masses (kg), COM distances
    from the proximal joint (m) and transverse inertias I_k about the COM (kg m^2).  Segment frames: the
    segment lies along +x (COM at (c_k, 0, 0), next joint at (l_k, 0, 0)), the flexion axes are all -z so
    that flexion (positive) turns the finger from +x towards -y, as ``dynamics.joint_positions`` draws it.

    The inertia tensor about the COM is diag(longitudinal_fraction * I_k, I_k, I_k): the zz entry (about the
    flexion axis) is the one planar motion about parallel axes sees; the other two do not enter the planar
    dynamics, and these values (a body of revolution about its long axis, thin along it) are physically
    consistent (I_x + I_y >= I_z and cyclic), as engines such as MuJoCo require.
    """
    xp = array_namespace(params)
    length, mass, com, inertia = (xp.asarray(f) for f in (params.length, params.mass, params.com,
                                                           params.inertia))
    zero = xp.zeros_like(length)
    # joint 0 at the base origin, joint k at the distal end (l_{k-1}, 0, 0) of segment k-1
    prev = xp.concatenate([xp.zeros_like(length[..., :1]), length[..., :-1]], axis=-1)
    origin = xp.stack([prev, zero, zero], axis=-1)
    axis = xp.broadcast_to(xp.array([0.0, 0.0, -1.0]), origin.shape)
    com3 = xp.stack([com, zero, zero], axis=-1)
    diag = xp.stack([longitudinal_fraction * inertia, inertia, inertia], axis=-1)
    return SerialChain(origin=origin, axis=axis, mass=mass, com=com3, inertia=diag[..., None] * xp.eye(3))
