"""Model exchange: URDF and MJCF text of a serial chain (for Pinocchio, MuJoCo and the other tools).

One chain (an unbatched :class:`~handdyn.core.chain.SerialChain`, SI units) becomes a URDF robot or an MJCF
model with a fixed base link ``base``, one body ``seg<k>`` per segment and one revolute joint ``j<k>`` per
joint (names may be given).  The mapping of frames, the same in both:

* URDF places the joint frame at ``<origin xyz rpy>`` in the parent link frame (our ``origin`` and fixed
  ``rotation``) and expresses ``<axis>`` in that joint frame, hence ``rotation^T axis``; the child link frame
  is the joint frame turned by q; ``<inertial>`` is about the COM in the link frame.
* MJCF nests the bodies at ``pos = origin``, oriented by the fixed rotation (``xyaxes``: its first two
  columns, the body's x and y axes in the parent frame), with a hinge at the body origin whose axis is in
  the body frame (``rotation^T axis``) and the full inertia about the COM (``fullinertia``: xx yy zz xy xz
  yz).  No geoms, contacts, damping or armature; gravity as given (default none), so the engines' dynamics
  are the rigid-body dynamics of :mod:`handdyn.core.chain` and nothing else.

Numbers are written with ``repr`` (17 significant digits), so a round trip loses nothing.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..core.chain import SerialChain


def _f(x) -> str:
    return repr(float(x))


def _v(x) -> str:
    return " ".join(_f(c) for c in np.asarray(x).ravel())


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def chain_rotations(chain: SerialChain) -> np.ndarray:
    """The fixed rotations (J, 3, 3) of an unbatched chain (identity where it has none)."""
    n = np.shape(chain.axis)[-2]
    return np.eye(3)[None].repeat(n, 0) if chain.rotation is None else np.asarray(chain.rotation)


def matrix_rpy(r) -> np.ndarray:
    """URDF roll-pitch-yaw (rad; ``R = Rz(yaw) Ry(pitch) Rx(roll)``) of a rotation matrix (3, 3)."""
    r = np.asarray(r, float)
    return np.array([np.arctan2(r[2, 1], r[2, 2]), np.arctan2(-r[2, 0], np.hypot(r[2, 1], r[2, 2])),
                     np.arctan2(r[1, 0], r[0, 0])])


def _names(n: int, joint_names, prefix: str) -> list[str]:
    if joint_names is None:
        return [f"{prefix}{k}" for k in range(n)]
    if len(joint_names) != n:
        raise ValueError(f"{len(joint_names)} names for {n} joints")
    return [str(s) for s in joint_names]


def to_urdf(chain: SerialChain, *, name: str = "chain", joint_names: Sequence[str] | None = None,
            limits_rad: Sequence[tuple[float, float]] | None = None) -> str:
    """URDF text of one unbatched chain.  ``limits_rad`` (J pairs) sets the joint limits (default +-100 rad,
    i.e. none: the dynamics do not see them)."""
    rot = chain_rotations(chain)
    n = np.shape(chain.axis)[0]
    jn = _names(n, joint_names, "j")
    links, joints = ['<link name="base"/>'], []
    for k in range(n):
        i = np.asarray(chain.inertia[k])
        lo, hi = (-100.0, 100.0) if limits_rad is None else limits_rad[k]
        links.append(
            f'<link name="seg{k}"><inertial><origin xyz="{_v(chain.com[k])}" rpy="0 0 0"/>'
            f'<mass value="{_f(chain.mass[k])}"/>'
            f'<inertia ixx="{_f(i[0, 0])}" ixy="{_f(i[0, 1])}" ixz="{_f(i[0, 2])}" iyy="{_f(i[1, 1])}" '
            f'iyz="{_f(i[1, 2])}" izz="{_f(i[2, 2])}"/></inertial></link>')
        parent = "base" if k == 0 else f"seg{k - 1}"
        joints.append(
            f'<joint name="{jn[k]}" type="revolute"><parent link="{parent}"/><child link="seg{k}"/>'
            f'<origin xyz="{_v(chain.origin[k])}" rpy="{_v(matrix_rpy(rot[k]))}"/>'
            f'<axis xyz="{_v(rot[k].T @ _unit(chain.axis[k]))}"/>'
            f'<limit lower="{_f(lo)}" upper="{_f(hi)}" effort="1000" velocity="1000"/></joint>')
    return f'<?xml version="1.0"?><robot name="{name}">' + "".join(links + joints) + "</robot>"


def to_mjcf(chain: SerialChain, gravity=None, *, name: str = "chain",
            joint_names: Sequence[str] | None = None) -> str:
    """MJCF text of one unbatched chain; ``gravity`` (3,) m/s^2 or None (none)."""
    g = np.zeros(3) if gravity is None else np.asarray(gravity, float)
    rot = chain_rotations(chain)
    n = np.shape(chain.axis)[0]
    jn = _names(n, joint_names, "j")
    opened = []
    for k in range(n):
        i = np.asarray(chain.inertia[k])
        opened.append(
            f'<body name="seg{k}" pos="{_v(chain.origin[k])}" xyaxes="{_v(rot[k][:, :2].T)}">'
            f'<joint name="{jn[k]}" type="hinge" pos="0 0 0" axis="{_v(rot[k].T @ _unit(chain.axis[k]))}" '
            'damping="0" armature="0" frictionloss="0"/>'
            f'<inertial pos="{_v(chain.com[k])}" mass="{_f(chain.mass[k])}" '
            f'fullinertia="{_v([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}"/>')
    return (f'<mujoco model="{name}"><compiler angle="radian" inertiafromgeom="false" balanceinertia="false" '
            'boundmass="0" boundinertia="0"/>'
            f'<option gravity="{_v(g)}"><flag contact="disable"/></option>'
            "<worldbody>" + "".join(opened) + "</body>" * len(opened) + "</worldbody></mujoco>")
