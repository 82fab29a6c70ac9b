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


def placed_chain(chain: SerialChain, base_origin, base_rotation) -> SerialChain:
    """``chain`` (unbatched) with its base frame placed at ``base_origin`` (3,) m, turned by ``base_rotation``
    (3, 3) in the hand frame: the first joint's origin, axis and fixed rotation expressed in the hand frame.
    The chain's joint-space dynamics are unchanged (without gravity; with gravity g in the hand frame they
    are the unplaced chain's under ``base_rotation^T g``)."""
    rb = np.asarray(base_rotation, float)
    origin = np.array(chain.origin, float)
    axis = np.array(chain.axis, float)
    rot = np.array(chain_rotations(chain), float)
    origin[0] = np.asarray(base_origin, float) + rb @ origin[0]
    axis[0] = rb @ axis[0]
    rot[0] = rb @ rot[0]
    return SerialChain(origin=origin, axis=axis, mass=np.asarray(chain.mass), com=np.asarray(chain.com),
                       inertia=np.asarray(chain.inertia), rotation=rot)


def _urdf_parts(chain: SerialChain, parent0: str, links_n: list[str], joints_n: list[str], limits_rad=None):
    rot = chain_rotations(chain)
    links, joints = [], []
    for k in range(len(joints_n)):
        i = np.asarray(chain.inertia[k])
        lo, hi = (-100.0, 100.0) if limits_rad is None else limits_rad[k]
        links.append(
            f'<link name="{links_n[k]}"><inertial><origin xyz="{_v(chain.com[k])}" rpy="0 0 0"/>'
            f'<mass value="{_f(chain.mass[k])}"/>'
            f'<inertia ixx="{_f(i[0, 0])}" ixy="{_f(i[0, 1])}" ixz="{_f(i[0, 2])}" iyy="{_f(i[1, 1])}" '
            f'iyz="{_f(i[1, 2])}" izz="{_f(i[2, 2])}"/></inertial></link>')
        parent = parent0 if k == 0 else links_n[k - 1]
        joints.append(
            f'<joint name="{joints_n[k]}" type="revolute"><parent link="{parent}"/><child link="{links_n[k]}"/>'
            f'<origin xyz="{_v(chain.origin[k])}" rpy="{_v(matrix_rpy(rot[k]))}"/>'
            f'<axis xyz="{_v(rot[k].T @ _unit(chain.axis[k]))}"/>'
            f'<limit lower="{_f(lo)}" upper="{_f(hi)}" effort="1000" velocity="1000"/></joint>')
    return links, joints


def to_urdf(chain: SerialChain, *, name: str = "chain", joint_names: Sequence[str] | None = None,
            limits_rad: Sequence[tuple[float, float]] | None = None) -> str:
    """URDF text of one unbatched chain.  ``limits_rad`` (J pairs) sets the joint limits (default +-100 rad,
    i.e. none: the dynamics do not see them)."""
    n = np.shape(chain.axis)[0]
    jn = _names(n, joint_names, "j")
    links, joints = _urdf_parts(chain, "base", [f"seg{k}" for k in range(n)], jn, limits_rad)
    return f'<?xml version="1.0"?><robot name="{name}">' + "".join(['<link name="base"/>'] + links + joints) + "</robot>"


def _anchor(x) -> str:
    # a hinge at the body origin is written as before the massless links existed ("0 0 0")
    return "0 0 0" if not np.any(x) else _v(x)


def _massless(chain: SerialChain, k: int) -> bool:
    return float(chain.mass[k]) == 0.0 and not np.any(np.asarray(chain.inertia[k]))


def _mjcf_bodies(chain: SerialChain, bodies_n: list[str], joints_n: list[str]) -> str:
    """Nested MJCF bodies of one chain.  MuJoCo rejects a moving body without mass, so a massless link (the
    link between two axes of one joint) is no body of its own: its joint goes into the next body with mass,
    as a second hinge, its anchor and axis expressed in that body's frame at q = 0 (MuJoCo applies a body's
    joints one after the other, each about its anchor in the body frame the previous ones have turned: the
    product of exponentials of the serial chain)."""
    rot = chain_rotations(chain)
    n = len(joints_n)
    if _massless(chain, n - 1):
        raise ValueError("the last segment of a chain is massless; no body carries its joint")
    opened, run = [], []
    for k in range(n):
        run.append(k)
        if _massless(chain, k):
            continue
        # the run's frames relative to the enclosing body (the last massive segment), at q = 0
        R, p = np.eye(3), np.zeros(3)
        anchors = []
        for j in run:
            point = p + R @ np.asarray(chain.origin[j], float)
            anchors.append((point, R @ _unit(chain.axis[j])))
            p, R = point, R @ rot[j]
        hinges = "".join(
            f'<joint name="{joints_n[j]}" type="hinge" pos="{_anchor(R.T @ (pt - p))}" axis="{_v(R.T @ ax)}" '
            'damping="0" armature="0" frictionloss="0"/>' for j, (pt, ax) in zip(run, anchors))
        i = np.asarray(chain.inertia[k])
        opened.append(
            f'<body name="{bodies_n[k]}" pos="{_v(p)}" xyaxes="{_v(R[:, :2].T)}">' + hinges +
            f'<inertial pos="{_v(chain.com[k])}" mass="{_f(chain.mass[k])}" '
            f'fullinertia="{_v([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}"/>')
        run = []
    return "".join(opened) + "</body>" * len(opened)


def _mjcf_document(name: str, gravity, worldbody: str) -> str:
    g = np.zeros(3) if gravity is None else np.asarray(gravity, float)
    return (f'<mujoco model="{name}"><compiler angle="radian" inertiafromgeom="false" balanceinertia="false" '
            'boundmass="0" boundinertia="0"/>'
            f'<option gravity="{_v(g)}"><flag contact="disable"/></option>'
            "<worldbody>" + worldbody + "</worldbody></mujoco>")


def to_mjcf(chain: SerialChain, gravity=None, *, name: str = "chain",
            joint_names: Sequence[str] | None = None) -> str:
    """MJCF text of one unbatched chain; ``gravity`` (3,) m/s^2 or None (none)."""
    n = np.shape(chain.axis)[0]
    jn = _names(n, joint_names, "j")
    return _mjcf_document(name, gravity, _mjcf_bodies(chain, [f"seg{k}" for k in range(n)], jn))


def placed_chains(model, hand_length_m: float, hand_breadth_m: float | None = None):
    """Every chain of ``model`` for a hand of ``hand_length_m`` (and breadth) m, placed in the hand frame at its
    base (:func:`placed_chain`): yields (the model's :class:`~handdyn.model.Chain`, its placed
    :class:`~handdyn.core.chain.SerialChain`), in the model's order."""
    scale = model.thickness_scale(hand_length_m, hand_breadth_m)
    for i, c in enumerate(model.chains):
        sc = model.serial_chain(i, hand_length_m, scale)
        yield c, placed_chain(sc, c.base_position(hand_length_m), c.base_rotation())


def hand_to_urdf(model, hand_length_m: float, hand_breadth_m: float | None = None) -> str:
    """URDF text of a whole :class:`~handdyn.model.Model` for a hand of ``hand_length_m`` (and breadth) m: a
    fixed link ``palm`` (the hand frame) and every chain as a branch placed at its base
    (:meth:`~handdyn.model.Chain.base_position`, :meth:`~handdyn.model.Chain.base_rotation`); links
    ``<chain>_<segment>``, joints ``<chain>_<joint>`` (the layout's labels), in the model's order."""
    links, joints = ['<link name="palm"/>'], []
    for c, pc in placed_chains(model, hand_length_m, hand_breadth_m):
        lk, jt = _urdf_parts(pc, "palm", [f"{c.name}_{s.name}" for s in c.segments],
                             [f"{c.name}_{j.name}" for j in c.joints])
        links += lk
        joints += jt
    return f'<?xml version="1.0"?><robot name="{model.name}">' + "".join(links + joints) + "</robot>"


def hand_to_mjcf(model, hand_length_m: float, hand_breadth_m: float | None = None, gravity=None) -> str:
    """MJCF text of a whole :class:`~handdyn.model.Model` (as :func:`hand_to_urdf`: the world body is the palm,
    each chain a branch of bodies ``<chain>_<segment>`` with hinges ``<chain>_<joint>``); ``gravity`` (3,)
    m/s^2 in the hand frame or None."""
    body = "".join(_mjcf_bodies(pc, [f"{c.name}_{s.name}" for s in c.segments], [f"{c.name}_{j.name}" for j in c.joints])
                   for c, pc in placed_chains(model, hand_length_m, hand_breadth_m))
    return _mjcf_document(model.name, gravity, body)
