"""Closed-form skeletal dynamics of a planar 3-segment finger (SPEC section 4, source eq. 2.1 and 4.1).

The fast path of :mod:`handdyn.core.dynamics` for chains given as :class:`ChainParams` (the seed hand's
digits); any other chain is a :class:`handdyn.core.chain.SerialChain` and goes through the generic
algorithms of :mod:`handdyn.core.chain`.  Call the dynamics through :mod:`handdyn.core.dynamics`, which
chooses the path by the chain's type; this module is the kernel behind it.

Each digit is an open chain proximal -> distal of three rigid segments joined by revolute joints about
parallel flexion axes, no gravity.  Joint angles are relative (flexion positive), segment ``k`` has length
``l_k``, mass ``m_k``, COM at ``c_k`` from its proximal joint, and transverse inertia ``I_k`` about its COM.

The equation of motion is written as the source writes it::

    M(theta) theta_dd = V(theta, theta_d) + tau,      V = -(Coriolis and centrifugal terms)

All functions broadcast over any leading axes: the trailing axis of ``theta`` is the joint (MCP, PIP, DIP),
and segment arrays have the same trailing axis, so one call handles (time, digit), (trial, time, digit) or
(sample, time, digit) batches.  They are pure and jit/vmap/grad-compatible; with plain numpy inputs they
compute in numpy (see :func:`array_namespace`).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import jax.numpy as jnp
else:
    class jnp:  # noqa: N801 -- annotations only: this module does not import JAX (see array_namespace)
        ndarray = Any


def array_namespace(*xs):
    """``jax.numpy`` if any argument is a JAX array or tracer (or a tuple, such as a chain, holding one), else
    ``numpy``.

    Plain numpy inputs stay in numpy: eager JAX recompiles every primitive for every new array shape, which
    made inverse dynamics of 140 recordings of different lengths take minutes instead of a second.  JAX is
    not imported here: if it has not been imported, no argument can be a JAX array, and commands that only
    compute in numpy (``handdyn inverse``) never pay for loading it.
    """
    if "jax" not in sys.modules:
        return np
    import jax
    import jax.numpy as jnp

    for x in xs:
        if isinstance(x, jax.Array):
            return jnp
        if isinstance(x, tuple):  # ChainParams, SerialChain, a base motion
            if any(isinstance(f, jax.Array) for f in x):
                return jnp
    return np


class ChainParams(NamedTuple):
    """Inertial parameters of one or more chains; each field has trailing axis 3 (segment), SI units."""

    length: jnp.ndarray   # m
    mass: jnp.ndarray     # kg
    com: jnp.ndarray      # m from the proximal joint
    inertia: jnp.ndarray  # kg m^2 about the COM

    @classmethod
    def from_segments(cls, seg) -> "ChainParams":
        return cls(seg.length, seg.mass, seg.com, seg.inertia)

    def digit(self, i: int) -> "ChainParams":
        """Parameters of digit ``i`` of a (4, 3) hand."""
        return ChainParams(*(f[..., i, :] for f in self))


def mass_coefficients(p: ChainParams):
    """The six coefficients of the closed-form mass matrix, each of the chains' leading shape: k11, k22, k33
    (kg m^2, its constant parts) and a, b, c (kg m^2, the amplitudes of cos(t2), cos(t2 + t3), cos(t3))."""
    l1, l2 = p.length[..., 0], p.length[..., 1]
    m1, m2, m3 = p.mass[..., 0], p.mass[..., 1], p.mass[..., 2]
    c1, c2, c3 = p.com[..., 0], p.com[..., 1], p.com[..., 2]
    i1, i2, i3 = p.inertia[..., 0], p.inertia[..., 1], p.inertia[..., 2]
    # Constant parts of M and the coefficients of cos(t2), cos(t2 + t3) and cos(t3).
    k33 = i3 + m3 * c3**2
    k22 = i2 + m2 * c2**2 + m3 * l2**2 + k33
    k11 = i1 + m1 * c1**2 + m2 * l1**2 + m3 * l1**2 + k22
    a = m2 * l1 * c2 + m3 * l1 * l2
    b = m3 * l1 * c3
    c = m3 * l2 * c3
    return k11, k22, k33, a, b, c


def mass_matrix(theta: jnp.ndarray, p: ChainParams) -> jnp.ndarray:
    """Mass matrix M(theta) (kg m^2), shape (..., 3, 3), from joint angles ``theta`` (rad, (..., 3))."""
    xp = array_namespace(theta, p)
    k11, k22, k33, a, b, c = mass_coefficients(p)
    c2 = xp.cos(theta[..., 1])
    c3 = xp.cos(theta[..., 2])
    c23 = xp.cos(theta[..., 1] + theta[..., 2])
    m11 = k11 + 2 * a * c2 + 2 * b * c23 + 2 * c * c3
    m12 = k22 + a * c2 + b * c23 + 2 * c * c3
    m13 = k33 + b * c23 + c * c3
    m22 = k22 + 2 * c * c3
    m23 = k33 + c * c3
    m33 = xp.broadcast_to(k33, m22.shape)
    row1 = xp.stack([m11, m12, m13], axis=-1)
    row2 = xp.stack([m12, m22, m23], axis=-1)
    row3 = xp.stack([m13, m23, m33], axis=-1)
    return xp.stack([row1, row2, row3], axis=-2)


def bias(theta: jnp.ndarray, dtheta: jnp.ndarray, p: ChainParams) -> jnp.ndarray:
    """V(theta, dtheta) (N m), the negated Coriolis and centrifugal terms, shape (..., 3).

    With h = M_dot dtheta - 1/2 [dtheta^T dM/dtheta_i dtheta]_i (the Lagrangian velocity terms), V = -h.
    dM/dtheta_1 = 0; dM/dtheta_2 and dM/dtheta_3 are written out from :func:`mass_matrix`.
    """
    xp = array_namespace(theta, dtheta, p)
    _, _, _, a, b, c = mass_coefficients(p)
    s2 = xp.sin(theta[..., 1])
    s3 = xp.sin(theta[..., 2])
    s23 = xp.sin(theta[..., 1] + theta[..., 2])
    w1, w2, w3 = dtheta[..., 0], dtheta[..., 1], dtheta[..., 2]
    # Christoffel-symbol form, expanded by hand and checked against Pinocchio's RNEA in the tests.
    A = a * s2 + b * s23          # d/dtheta2 of the cos(t2), cos(t23) terms (sign included below)
    B = b * s23 + c * s3          # d/dtheta3 of the cos(t23), cos(t3) terms
    h1 = -A * (2 * w1 * w2 + w2**2) - B * (2 * w1 * w3 + 2 * w2 * w3 + w3**2)
    h2 = A * w1**2 - c * s3 * (2 * w1 * w3 + 2 * w2 * w3 + w3**2)
    h3 = B * w1**2 + c * s3 * (2 * w1 * w2 + w2**2)
    return -xp.stack([h1, h2, h3], axis=-1)


def solve3(m: jnp.ndarray, rhs: jnp.ndarray) -> jnp.ndarray:
    """Solve the symmetric 3x3 systems ``m x = rhs`` (batched) by cofactors.

    Closed form because it is several times faster than a batched LU in XLA on CPU for 3x3 blocks, and the
    mass matrix is symmetric positive definite with condition numbers of 1e3-1e4, well inside float64.
    """
    xp = array_namespace(m, rhs)
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 1], m[..., 1, 2], m[..., 2, 2]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    r0, r1, r2 = rhs[..., 0], rhs[..., 1], rhs[..., 2]
    x0 = (A * r0 + B * r1 + C * r2) / det
    x1 = (B * r0 + D * r1 + E * r2) / det
    x2 = (C * r0 + E * r1 + F * r2) / det
    return xp.stack([x0, x1, x2], axis=-1)


def inverse_dynamics(theta, dtheta, ddtheta, p: ChainParams) -> jnp.ndarray:
    """Joint torques tau = M(theta) ddtheta - V(theta, dtheta) (N m) from angles (rad), angular velocities
    (rad/s) and accelerations (rad/s^2), each (..., 3)."""
    xp = array_namespace(theta, dtheta, ddtheta, p)
    # Written out rather than mass_matrix + einsum + bias: on CPU most of the time goes to the
    # transcendentals, and cos/sin(t2 + t3) from the addition theorems saves two of six; the explicit
    # products also avoid a batched 3x3 dot.  About 1.7x faster under jit on 10,000 x 4 frames.
    k11, k22, k33, a, b, c = mass_coefficients(p)
    s2, c2 = xp.sin(theta[..., 1]), xp.cos(theta[..., 1])
    s3, c3 = xp.sin(theta[..., 2]), xp.cos(theta[..., 2])
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    m11 = k11 + 2 * a * c2 + 2 * b * c23 + 2 * c * c3
    m12 = k22 + a * c2 + b * c23 + 2 * c * c3
    m13 = k33 + b * c23 + c * c3
    m22 = k22 + 2 * c * c3
    m23 = k33 + c * c3
    a1, a2, a3 = ddtheta[..., 0], ddtheta[..., 1], ddtheta[..., 2]
    w1, w2, w3 = dtheta[..., 0], dtheta[..., 1], dtheta[..., 2]
    A = a * s2 + b * s23
    B = b * s23 + c * s3
    q12 = 2 * w1 * w2 + w2**2
    q13 = 2 * w1 * w3 + 2 * w2 * w3 + w3**2
    h1 = -A * q12 - B * q13          # h = -V, as in bias()
    h2 = A * w1**2 - c * s3 * q13
    h3 = B * w1**2 + c * s3 * q12
    return xp.stack([m11 * a1 + m12 * a2 + m13 * a3 + h1,
                     m12 * a1 + m22 * a2 + m23 * a3 + h2,
                     m13 * a1 + m23 * a2 + k33 * a3 + h3], axis=-1)


def forward_dynamics(theta, dtheta, tau, p: ChainParams) -> jnp.ndarray:
    """Joint accelerations ddtheta = M^-1 (V + tau) (rad/s^2) from angles (rad), velocities (rad/s) and
    torques (N m), each (..., 3)."""
    return solve3(mass_matrix(theta, p), bias(theta, dtheta, p) + tau)


def kinetic_energy(theta, dtheta, p: ChainParams) -> jnp.ndarray:
    """Kinetic energy 1/2 dtheta^T M dtheta (J), shape (...)."""
    xp = array_namespace(theta, dtheta, p)
    m = mass_matrix(theta, p)
    return 0.5 * xp.einsum("...i,...ij,...j->...", dtheta, m, dtheta)


def joint_positions(theta, length) -> jnp.ndarray:
    """Positions (m) of the MCP, PIP, DIP joints and the fingertip in the flexion plane, shape (..., 4, 2).

    The MCP is at the origin, the extended finger lies along +x and flexion turns it towards -y (palm).
    """
    xp = array_namespace(theta, length)
    phi = xp.cumsum(theta, axis=-1)
    seg = xp.stack([length * xp.cos(phi), -length * xp.sin(phi)], axis=-1)
    pts = xp.cumsum(seg, axis=-2)
    zero = xp.zeros_like(pts[..., :1, :])
    return xp.concatenate([zero, pts], axis=-2)
