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


def _mjcf_bodies(chain: SerialChain, bodies_n: list[str], joints_n: list[str], ranges_rad=None) -> str:
    """Nested MJCF bodies of one chain.  MuJoCo rejects a moving body without mass, so a massless link (the
    link between two axes of one joint) is no body of its own: its joint goes into the next body with mass,
    as a second hinge, its anchor and axis expressed in that body's frame at q = 0 (MuJoCo applies a body's
    joints one after the other, each about its anchor in the body frame the previous ones have turned: the
    product of exponentials of the serial chain).  ``ranges_rad`` (J pairs) are written as each hinge's
    ``range``, not enforced (``limited="false"``: the dynamics do not see them)."""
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
        rng = (lambda j: "") if ranges_rad is None else (
            lambda j: f'range="{_f(ranges_rad[j][0])} {_f(ranges_rad[j][1])}" limited="false" ')
        hinges = "".join(
            f'<joint name="{joints_n[j]}" type="hinge" pos="{_anchor(R.T @ (pt - p))}" axis="{_v(R.T @ ax)}" '
            + rng(j) + 'damping="0" armature="0" frictionloss="0"/>' for j, (pt, ax) in zip(run, anchors))
        i = np.asarray(chain.inertia[k])
        opened.append(
            f'<body name="{bodies_n[k]}" pos="{_v(p)}" xyaxes="{_v(R[:, :2].T)}">' + hinges +
            f'<inertial pos="{_v(chain.com[k])}" mass="{_f(chain.mass[k])}" '
            f'fullinertia="{_v([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}"/>')
        run = []
    return "".join(opened) + "</body>" * len(opened)


def _mjcf_document(name: str, gravity, worldbody: str, actuators: str = "", comment: str = "") -> str:
    g = np.zeros(3) if gravity is None else np.asarray(gravity, float)
    return (f'<mujoco model="{_attr(name)}">' + (f"<!-- {_comment(comment)} -->" if comment else "")
            + '<compiler angle="radian" inertiafromgeom="false" balanceinertia="false" '
            'boundmass="0" boundinertia="0"/>'
            f'<option gravity="{_v(g)}"><flag contact="disable"/></option>'
            "<worldbody>" + worldbody + "</worldbody>"
            + (f"<actuator>{actuators}</actuator>" if actuators else "") + "</mujoco>")


def _attr(text: str) -> str:
    """``text`` safe in an XML attribute or element."""
    from xml.sax.saxutils import escape

    return escape(str(text), {'"': "&quot;"})


def _comment(text: str) -> str:
    """``text`` safe in an XML comment (no "--", no trailing "-")."""
    out = str(text)
    while "--" in out:
        out = out.replace("--", "- -")
    return out.rstrip("-")


def to_mjcf(chain: SerialChain, gravity=None, *, name: str = "chain",
            joint_names: Sequence[str] | None = None) -> str:
    """MJCF text of one unbatched chain; ``gravity`` (3,) m/s^2 or None (none)."""
    n = np.shape(chain.axis)[0]
    jn = _names(n, joint_names, "j")
    return _mjcf_document(name, gravity, _mjcf_bodies(chain, [f"seg{k}" for k in range(n)], jn))


def placed_chains(model, hand_length_m: float, hand_breadth_m: float | None = None, chains=None):
    """The chains ``chains`` (indices; default every chain) of ``model`` for a hand of ``hand_length_m`` (and
    breadth) m, placed in the hand frame at their bases (:func:`placed_chain`): yields (the model's
    :class:`~handdyn.model.Chain`, its placed :class:`~handdyn.core.chain.SerialChain`), in that order."""
    scale = model.thickness_scale(hand_length_m, hand_breadth_m)
    for i in range(model.n_chains) if chains is None else chains:
        c = model.chains[i]
        sc = model.serial_chain(i, hand_length_m, scale)
        yield c, placed_chain(sc, c.base_position(hand_length_m), c.base_rotation())


def _ranges_rad(chain) -> list[tuple[float, float]]:
    return [(float(np.radians(j.range_deg[0])), float(np.radians(j.range_deg[1]))) for j in chain.joints]


def hand_to_urdf(model, hand_length_m: float, hand_breadth_m: float | None = None, *, comment: str = "") -> str:
    """URDF text of a whole :class:`~handdyn.model.Model` for a hand of ``hand_length_m`` (and breadth) m: a
    fixed link ``palm`` (the hand frame) and every chain as a branch placed at its base
    (:meth:`~handdyn.model.Chain.base_position`, :meth:`~handdyn.model.Chain.base_rotation`); links
    ``<chain>_<segment>``, joints ``<chain>_<joint>`` (the layout's labels), in the model's order, with the
    joints' ``range_deg`` as their limits (rad); ``comment`` (the provenance) as an XML comment."""
    links, joints = ['<link name="palm"/>'], []
    for c, pc in placed_chains(model, hand_length_m, hand_breadth_m):
        lk, jt = _urdf_parts(pc, "palm", [f"{c.name}_{s.name}" for s in c.segments],
                             [f"{c.name}_{j.name}" for j in c.joints], _ranges_rad(c))
        links += lk
        joints += jt
    head = f"<!-- {_comment(comment)} -->" if comment else ""
    return f'<?xml version="1.0"?>{head}<robot name="{_attr(model.name)}">' + "".join(links + joints) + "</robot>"


def hand_to_mjcf(model, hand_length_m: float, hand_breadth_m: float | None = None, gravity=None, *,
                 actuators: bool = False, comment: str = "") -> str:
    """MJCF text of a whole :class:`~handdyn.model.Model` (as :func:`hand_to_urdf`: the world body is the palm,
    each chain a branch of bodies ``<chain>_<segment>`` with hinges ``<chain>_<joint>``, their ``range_deg``
    as ranges that are not enforced); ``gravity`` (3,) m/s^2 in the hand frame or None; ``actuators``: one
    torque motor ``<chain>_<joint>_torque`` per hinge (gear 1: ctrl is the joint torque in N m, unlimited);
    ``comment`` (the provenance) as an XML comment."""
    parts, motors = [], []
    for c, pc in placed_chains(model, hand_length_m, hand_breadth_m):
        jn = [f"{c.name}_{j.name}" for j in c.joints]
        parts.append(_mjcf_bodies(pc, [f"{c.name}_{s.name}" for s in c.segments], jn, _ranges_rad(c)))
        motors += [f'<motor name="{j}_torque" joint="{j}" gear="1" ctrllimited="false"/>' for j in jn]
    return _mjcf_document(model.name, gravity, "".join(parts), "".join(motors) if actuators else "", comment)


def xyz_body_fixed(r) -> np.ndarray:
    """OpenSim's orientation of a frame (rad): body-fixed X-Y-Z Euler angles (a, b, c) of a rotation matrix
    (3, 3), ``R = Rx(a) Ry(b) Rz(c)``."""
    r = np.asarray(r, float)
    return np.array([np.arctan2(-r[1, 2], r[2, 2]), np.arcsin(np.clip(r[0, 2], -1.0, 1.0)),
                     np.arctan2(-r[0, 1], r[0, 0])])


def _z_to(axis) -> np.ndarray:
    """A rotation (3, 3) whose third column is the unit vector ``axis`` (the frame in which a pin about z is a
    hinge about ``axis``)."""
    z = _unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _unit(np.cross(helper, z))
    return np.stack([x, np.cross(z, x), z], axis=1)


def hand_to_osim(model, hand_length_m: float, hand_breadth_m: float | None = None, gravity=None, *,
                 comment: str = "", markers=None) -> str:
    """OpenSim model (``.osim``, document version 40000) of a whole :class:`~handdyn.model.Model`: ``ground`` is
    the palm (the hand frame), one body ``<chain>_<segment>`` per segment (mass, COM, inertia about the
    COM in the body frame) and one ``PinJoint`` ``<chain>_<joint>`` per joint with its coordinate of the same
    name (range from ``range_deg``, not clamped), and a ``CoordinateActuator`` ``<chain>_<joint>_torque`` per
    coordinate (optimal force 1 N m: control = torque).  A PinJoint turns about the z axis of its frames, so
    the joint's parent frame is the segment's fixed rotation times a rotation taking z onto the joint axis,
    and its child frame that same alignment in the child body.  ``gravity`` (3,) m/s^2 in the hand frame
    (default none); ``comment`` (the provenance) goes into the model's ``credits``; ``markers`` (a
    :class:`handdyn.core.markers.MarkerMap`) adds a ``MarkerSet`` (``palm`` markers on ground, the others on
    their segment's body, whose frame is the segment frame), for OpenSim's inverse kinematics."""
    bodies, joints, forces = [], [], []
    for c, pc in placed_chains(model, hand_length_m, hand_breadth_m):
        rot = chain_rotations(pc)
        ranges = _ranges_rad(c)
        parent = "/ground"
        for k, (j, sgt) in enumerate(zip(c.joints, c.segments)):
            body, name = f"{c.name}_{sgt.name}", f"{c.name}_{j.name}"
            i = np.asarray(pc.inertia[k], float)
            bodies.append(f'<Body name="{body}"><mass>{_f(pc.mass[k])}</mass><mass_center>{_v(pc.com[k])}'
                          f'</mass_center><inertia>{_v([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}'
                          "</inertia></Body>")
            align = _z_to(rot[k].T @ _unit(pc.axis[k]))      # in the segment frame at q = 0
            joints.append(
                f'<PinJoint name="{name}"><socket_parent_frame>{name}_parent</socket_parent_frame>'
                f"<socket_child_frame>{name}_child</socket_child_frame>"
                f'<coordinates><Coordinate name="{name}"><default_value>0</default_value>'
                f"<default_speed_value>0</default_speed_value><range>{_f(ranges[k][0])} {_f(ranges[k][1])}</range>"
                "<clamped>false</clamped><locked>false</locked></Coordinate></coordinates><frames>"
                f'<PhysicalOffsetFrame name="{name}_parent"><socket_parent>{parent}</socket_parent>'
                f"<translation>{_v(pc.origin[k])}</translation>"
                f"<orientation>{_v(xyz_body_fixed(rot[k] @ align))}</orientation></PhysicalOffsetFrame>"
                f'<PhysicalOffsetFrame name="{name}_child"><socket_parent>/bodyset/{body}</socket_parent>'
                f"<translation>0 0 0</translation><orientation>{_v(xyz_body_fixed(align))}</orientation>"
                "</PhysicalOffsetFrame></frames></PinJoint>")
            forces.append(f'<CoordinateActuator name="{name}_torque"><coordinate>{name}</coordinate>'
                          "<optimal_force>1</optimal_force><min_control>-Inf</min_control>"
                          "<max_control>Inf</max_control></CoordinateActuator>")
            parent = f"/bodyset/{body}"
    marker_set = ""
    if markers is not None:
        known = {f"{c.name}.{s.name}" for c in model.chains for s in c.segments}
        items = []
        for name, seg, pos in zip(markers.names, markers.segment, markers.position):
            if seg != "palm" and seg not in known:
                raise ValueError(f"marker {name!r}: segment {seg!r} is not 'palm' or a <chain>.<segment> of the model")
            frame = "/ground" if seg == "palm" else "/bodyset/" + seg.replace(".", "_", 1)
            items.append(f'<Marker name="{_attr(name)}"><socket_parent_frame>{frame}</socket_parent_frame>'
                         f"<location>{_v(pos)}</location><fixed>false</fixed></Marker>")
        marker_set = f'<MarkerSet name="markerset"><objects>{"".join(items)}</objects></MarkerSet>'
    g = np.zeros(3) if gravity is None else np.asarray(gravity, float)
    return ('<?xml version="1.0" encoding="UTF-8" ?><OpenSimDocument Version="40000">'
            f'<Model name="{_attr(model.name)}"><credits>{_attr(comment)}</credits>'
            "<publications>see the model file's citations</publications>"
            f"<length_units>meters</length_units><force_units>N</force_units><gravity>{_v(g)}</gravity>"
            '<Ground name="ground"/>'
            f'<BodySet name="bodyset"><objects>{"".join(bodies)}</objects></BodySet>'
            f'<JointSet name="jointset"><objects>{"".join(joints)}</objects></JointSet>'
            f'<ForceSet name="forceset"><objects>{"".join(forces)}</objects></ForceSet>'
            + marker_set + "</Model></OpenSimDocument>")


def stage1_actuators_mjcf(joint_names: Sequence[str], params, theta_end, dtheta_end) -> str:
    """MJCF ``<actuator>`` children that make MuJoCo apply the Stage I actuator law itself (source eq. 2.3):
    per joint two affine-gain ``general`` actuators, ``<joint>_flexor`` and ``<joint>_extensor``, each
    force = ctrl x (-Kp (theta - theta_end) - Kd (dtheta - dtheta_end)) N m, with ctrl the component's
    activation (the fitted q(t) for the flexor, s(t) for the extensor: unitless, set by the caller every
    step).  ``params`` (6, J) in the order of :data:`handdyn.stage1.actuator.PARAM_NAMES` (Kp_f, Kp_e, Kd_f,
    Kd_e in N m/rad and N m s/rad; alpha, beta are the caller's, in the activations); ``theta_end``,
    ``dtheta_end`` (J,) rad, rad/s: the posture and velocity the actuator pulls toward.  MuJoCo's affine gain
    is gainprm[0] + gainprm[1] x length + gainprm[2] x velocity, with the joint's angle and velocity as
    length and velocity (gear 1)."""
    p = np.asarray(params, float)
    the, dthe = np.asarray(theta_end, float), np.asarray(dtheta_end, float)
    out = []
    for k, j in enumerate(joint_names):
        for comp, kp, kd in (("flexor", p[0, k], p[2, k]), ("extensor", p[1, k], p[3, k])):
            out.append(f'<general name="{j}_{comp}" joint="{j}" gear="1" dyntype="none" gaintype="affine" '
                       f'gainprm="{_f(kp * the[k] + kd * dthe[k])} {_f(-kp)} {_f(-kd)}" biastype="none" '
                       'ctrllimited="false"/>')
    return "".join(out)
